//! `identify` against a hidden robot: a flight-like record from the one closed-loop driver on
//! parameters the fit never sees (body mass +20 %, centre of mass +15 %, motor inertia ×2, output
//! delay +2 ms, two pushes, 20 s), fitted from the file's defaults.

use nxtbal::analysis::identify::{self, FlightSample, IdentifySetup};
use nxtbal::config::Config;
use nxtbal::control::deployed::ProgramSettings;
use nxtbal::control::driver::{self, Disturbances, DriveSetup, LoopTiming, Plant, Push};
use nxtbal::control::robust::RobotConfig;
use nxtbal::control::servo::LqrDesign;
use nxtbal::model::gyro::GyroParams;
use std::path::Path;

fn robot_file() -> Config {
    Config::load(
        Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml")),
        &[],
    )
    .expect("data/nxtway-gs.toml")
}

/// The hidden robot's flight record, as the servo program would log it (motor frame).
fn hidden_flight(config: &Config) -> (Vec<FlightSample>, nxtbal::model::nxtway::NxtwayParams, f64) {
    let robot = RobotConfig::from_config(config).unwrap();
    let belief = robot.params;
    let gains = robot.lqr.design(&belief).unwrap().vector();
    let mut truth = belief;
    truth.body_mass_kg *= 1.2;
    truth.com_to_axle_m = Some(belief.com_to_axle() * 1.15);
    truth.motor_inertia_kg_m2 *= 2.0;
    let true_delay_ms = config.run.overhead_ms + 2.0;
    let settings = ProgramSettings::from_deploy(&config.deploy, config.wheel_diameter_mm());
    let gyro = GyroParams::for_run(config).0;
    let mut samples = Vec::new();
    let outcome = driver::drive_with_pushes(
        &Plant::Nxtway(truth),
        &nxtbal::control::program::ProgramGains::Servo(gains),
        &settings,
        &Disturbances {
            initial_pitch_deg: 1.0,
            push: None,
            gyro,
            gyro_seed: 7,
            offset_shift_counts: 0.3,
        },
        &[
            Push {
                at_s: 6.0,
                pitch_rate_deg_s: 20.0,
            },
            Push {
                at_s: 13.0,
                pitch_rate_deg_s: -20.0,
            },
        ],
        &DriveSetup {
            timing: LoopTiming {
                period_ms: config.deploy.loop_period_ms,
                overhead_ms: true_delay_ms,
                fall_time_ms: config.deploy.fall_time_ms,
            },
            duration_s: 20.0,
            fall_angle_deg: 30.0,
        },
        &mut |l| {
            samples.push(FlightSample {
                tick_ms: 1000 + (l.t_s * 1000.0).round() as i64,
                gyro_raw: f64::from(l.gyro_raw),
                enc_left_deg: l.encoder_deg as f64,
                enc_right_deg: l.encoder_deg as f64,
                power: f64::from(l.output.power),
                battery_mv: truth.battery_mv,
                pitch_deg: f64::from(l.output.angle_est_deg as f32),
                pitch_rate_deg_s: f64::from(l.output.rate_est_deg_s as f32),
                gyro_offset_counts: f64::from(l.output.offset_counts as f32),
                balancing: true,
            })
        },
    );
    assert!(
        outcome.fell_at_s.is_none(),
        "the hidden robot stays up: {outcome:?}"
    );
    (samples, truth, true_delay_ms)
}

/// identify's setup for the file's program, with a `window_s` horizon.
fn setup_for(config: &Config, window_s: f64) -> IdentifySetup {
    IdentifySetup {
        motor_sign: f64::from(config.deploy.motor_sign),
        max_delay_ms: 2 * config.deploy.loop_period_ms,
        window_s,
        ..IdentifySetup::default()
    }
}

#[test]
fn identify_recovers_the_hidden_robot_from_a_flight_record() {
    let config = robot_file();
    let (samples, truth, true_delay_ms) = hidden_flight(&config);
    let belief = RobotConfig::from_config(&config).unwrap().params;
    let started = std::time::Instant::now();
    let fit = identify::identify(
        &samples,
        &belief,
        config.run.overhead_ms,
        &setup_for(&config, IdentifySetup::default().window_s),
    )
    .unwrap();
    let alpha = |p: &nxtbal::model::nxtway::NxtwayParams| {
        p.gear_ratio * p.torque_constant_n_m_a / p.motor_resistance_ohm
    };
    let truths = [
        (identify::ML_NAME, truth.body_mass_kg * truth.com_to_axle()),
        (identify::L_NAME, truth.com_to_axle()),
        (identify::M_NAME, truth.body_mass_kg),
        (identify::JM_NAME, truth.motor_inertia_kg_m2),
        (identify::ALPHA_NAME, alpha(&truth)),
        (identify::DELAY_NAME, true_delay_ms),
    ];
    let mut report = String::new();
    for e in &fit.estimates {
        report += &format!(
            "{:32} start {:10.4e} fit {:10.4e} [{:10.4e}, {:10.4e}] rel {:6.3} {}\n",
            e.name, e.start, e.value, e.ci_low, e.ci_high, e.relative_ci, e.determined
        );
    }
    report += &format!(
        "rms enc {:.3} deg, gyro {:.3} deg/s, windows {} used {} dropped, {:?}\n",
        fit.rms_encoder_deg,
        fit.rms_gyro_deg_s,
        fit.windows_used,
        fit.windows_dropped,
        started.elapsed()
    );
    eprintln!("{report}");
    let mut determined = 0;
    for (name, value) in truths {
        let e = fit.estimate(name).unwrap();
        if e.determined {
            determined += 1;
            assert!(
                (e.value - value).abs() <= 0.1 * value.abs(),
                "{name}: {} against the truth {value}\n{report}",
                e.value
            );
        }
    }
    // The gyro: the offset error is the true offset at the record's middle less the program's
    // mean estimate, and the drift the hidden gyro's own (GyroParams, which identify never sees).
    let gyro = GyroParams::for_run(&config).0;
    let t_mid_s = (samples[0].tick_ms + samples[samples.len() - 1].tick_ms) as f64 / 2000.0 - 1.0;
    let mean_estimate =
        samples.iter().map(|s| s.gyro_offset_counts).sum::<f64>() / samples.len() as f64;
    let true_offset_error =
        gyro.offset_counts + 0.3 + gyro.drift_counts_per_min * t_mid_s / 60.0 - mean_estimate;
    let offset = fit.estimate(identify::GYRO_NAME).unwrap();
    assert!(
        (offset.value - true_offset_error).abs() <= 0.05,
        "gyro offset error {} against the truth {true_offset_error}\n{report}",
        offset.value
    );
    let drift = fit.estimate(identify::DRIFT_NAME).unwrap();
    assert!(
        (drift.value - gyro.drift_counts_per_min).abs() <= 0.25 * gyro.drift_counts_per_min,
        "gyro drift {} against the truth {}\n{report}",
        drift.value,
        gyro.drift_counts_per_min
    );
    // The record determines the inertias and the delay at least.
    assert!(
        fit.estimate(identify::JM_NAME).unwrap().determined,
        "{report}"
    );
    assert!(determined >= 4, "{report}");
    assert!(fit.windows_dropped <= 4, "{report}");
}

/// The program's pitch is its gyro integrated, whole counts and all, so it errs slowly by more
/// than the gyro's noise: taken as exact, that error biased M L low, the more so the longer the
/// window (at 0.5 s on this record's robot, three gyro seeds gave −10.5 … −11.7 % with
/// half-widths of 7–9 %: determined and wrong). The fit's pitch walk takes it up; the truth is
/// the hidden robot's.
#[test]
fn the_integrated_gyros_error_leaves_the_body_mass_unbiased_over_longer_windows() {
    let config = robot_file();
    let (samples, truth, _) = hidden_flight(&config);
    let belief = RobotConfig::from_config(&config).unwrap().params;
    let fit = identify::identify(
        &samples,
        &belief,
        config.run.overhead_ms,
        &setup_for(&config, 0.5),
    )
    .unwrap();
    let ml = fit.estimate(identify::ML_NAME).unwrap();
    let true_ml = truth.body_mass_kg * truth.com_to_axle();
    eprintln!(
        "M L {:+.2} %, half-width {:.1} %",
        100.0 * (ml.value / true_ml - 1.0),
        100.0 * ml.relative_ci
    );
    assert!(
        (ml.value - true_ml).abs() <= 0.06 * true_ml,
        "M L {} against the truth {true_ml}: {ml:?}",
        ml.value
    );
    assert!(
        ml.ci_low <= true_ml && true_ml <= ml.ci_high,
        "the interval holds the truth: {ml:?}"
    );
}

/// `flight.csv` as `run --brick --result` writes it (docs/flight-recorder.md).
fn flight_csv(samples: &[FlightSample]) -> String {
    let mut out = identify::FLIGHT_CSV_COLUMNS.join(",");
    out.push('\n');
    let t0 = samples[0].tick_ms;
    for s in samples {
        out += &format!(
            "{},{:.3},{},{},{},{},{},{},{},{},{}\n",
            s.tick_ms,
            (s.tick_ms - t0) as f64 / 1000.0,
            s.gyro_raw,
            s.enc_left_deg,
            s.enc_right_deg,
            s.power,
            s.battery_mv,
            s.pitch_deg as f32,
            s.pitch_rate_deg_s as f32,
            s.gyro_offset_counts as f32,
            if s.balancing {
                "balancing"
            } else {
                "calibrating"
            }
        );
    }
    out
}

/// `nxtbal identify flight.csv --config nxtbal.toml --write-config nxtbal.toml --out out --json`
/// in a new folder holding `samples` as `flight.csv` and the shipped robot file: the folder and
/// the JSON.
fn identify_cli(samples: &[FlightSample]) -> (tempfile::TempDir, serde_json::Value) {
    let dir = tempfile::tempdir().unwrap();
    let flight = dir.path().join("flight.csv");
    std::fs::write(&flight, flight_csv(samples)).unwrap();
    let robot = dir.path().join("nxtbal.toml");
    std::fs::copy(
        concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml"),
        &robot,
    )
    .unwrap();
    let assert = assert_cmd::Command::cargo_bin("nxtbal")
        .unwrap()
        .arg("identify")
        .arg(&flight)
        .arg("--config")
        .arg(&robot)
        .arg("--write-config")
        .arg(&robot)
        .arg("--out")
        .arg(dir.path().join("out"))
        .arg("--json")
        .assert()
        .success();
    let j = serde_json::from_slice(&assert.get_output().stdout).unwrap();
    (dir, j)
}

#[test]
fn identify_from_the_command_line_writes_the_determined_parameters_and_the_plot() {
    let config = robot_file();
    let (samples, truth, _) = hidden_flight(&config);
    let (dir, j) = identify_cli(&samples);
    let (robot, out) = (dir.path().join("nxtbal.toml"), dir.path().join("out"));
    assert!((j["delay_ms"].as_f64().unwrap() - 3.0).abs() <= 0.3, "{j}");
    assert!(out.join("identify.png").is_file() && out.join("identify.svg").is_file());
    let written = Config::load(&robot, &[]).unwrap();
    let keys = j["written"]["keys"].as_array().unwrap();
    assert!(keys.iter().any(|k| k == "robot.motor_inertia_kg_m2"), "{j}");
    let jm = written.robot.as_ref().unwrap().motor_inertia_kg_m2;
    assert!((jm - truth.motor_inertia_kg_m2).abs() < 0.1 * truth.motor_inertia_kg_m2);
    assert!((written.run.overhead_ms - 3.0).abs() <= 0.3);
    let text = std::fs::read_to_string(&robot).unwrap();
    assert!(text.contains("# M"), "the comments are kept:\n{text}");
}

/// What the record agrees with stays as the file has it: the hidden robot's Kt/Rm is the file's
/// (only M, L, Jm and the delay are hidden), so its determined estimate's interval holds the
/// file's value and `motor_resistance_ohm` is not rewritten (a bench's sharper value survives);
/// and a second identify from the same record, on the file the first one wrote, writes nothing.
#[test]
fn identify_leaves_what_the_record_agrees_with_as_the_file_has_it() {
    let config = robot_file();
    let (samples, _, _) = hidden_flight(&config);
    let (dir, first) = identify_cli(&samples);
    let written = |j: &serde_json::Value| -> Vec<String> {
        serde_json::from_value(j["written"]["keys"].clone()).unwrap()
    };
    let agreed = |j: &serde_json::Value| -> Vec<String> {
        serde_json::from_value(j["agrees_with_file"].clone()).unwrap()
    };
    assert!(
        agreed(&first).iter().any(|n| n == identify::ALPHA_NAME),
        "{first}"
    );
    assert!(
        !written(&first)
            .iter()
            .any(|k| k == "robot.motor_resistance_ohm"),
        "{first}"
    );
    assert!(
        written(&first)
            .iter()
            .any(|k| k == "robot.motor_inertia_kg_m2"),
        "{first}"
    );
    let before = std::fs::read_to_string(dir.path().join("nxtbal.toml")).unwrap();
    let again = assert_cmd::Command::cargo_bin("nxtbal")
        .unwrap()
        .current_dir(dir.path())
        .args([
            "identify",
            "flight.csv",
            "--write-config",
            "nxtbal.toml",
            "--json",
        ])
        .args(["--out", "out2"])
        .assert()
        .success();
    let second: serde_json::Value = serde_json::from_slice(&again.get_output().stdout).unwrap();
    for name in [identify::L_NAME, identify::JM_NAME, identify::ALPHA_NAME] {
        assert!(
            agreed(&second).iter().any(|n| n == name),
            "{name}: {second}"
        );
    }
    let after = std::fs::read_to_string(dir.path().join("nxtbal.toml")).unwrap();
    assert_eq!(before, after, "{second}");
}

/// A quiet record (the first 2.5 s, before either push, the robot settling from its 1° start)
/// moves the body too little to tell its mass from its centre of mass: identify says M L and M
/// are not determined (half-width about 59 %), and `--write-config` leaves `body_mass_kg` as the
/// file has it while it stores what the record does determine (L at least; Jm's ±15 % is not
/// enough).
#[test]
fn a_quiet_record_leaves_the_body_mass_undetermined_and_unwritten() {
    let config = robot_file();
    let (samples, truth, _) = hidden_flight(&config);
    let quiet = &samples[..625];
    assert!(quiet.last().unwrap().tick_ms - quiet[0].tick_ms < 6000 - 1000);
    let (dir, j) = identify_cli(quiet);
    let robot = dir.path().join("nxtbal.toml");
    let e = |name: &str| {
        j["estimates"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["name"] == name)
            .unwrap()
            .clone()
    };
    for name in [identify::ML_NAME, identify::M_NAME] {
        assert_eq!(e(name)["determined"], false, "{name}: {j}");
        assert!(
            e(name)["relative_ci"].as_f64().unwrap() > identify::DETERMINED_RELATIVE,
            "{j}"
        );
    }
    // What it does determine (L, within 10 % of the truth) is stored, and only that.
    assert_eq!(e(identify::L_NAME)["determined"], true, "{j}");
    let keys = j["written"]["keys"].as_array().unwrap();
    assert!(!keys.iter().any(|k| k == "robot.body_mass_kg"), "{j}");
    assert!(keys.iter().any(|k| k == "robot.com_to_axle_m"), "{j}");
    for (name, key) in [
        (identify::JM_NAME, "robot.motor_inertia_kg_m2"),
        (identify::ALPHA_NAME, "robot.motor_resistance_ohm"),
    ] {
        assert_eq!(
            e(name)["determined"] == true,
            keys.iter().any(|k| k == key),
            "{name}: {j}"
        );
    }
    let written = Config::load(&robot, &[]).unwrap();
    let r = written.robot.as_ref().unwrap();
    assert_eq!(r.body_mass_kg, 0.6, "the file's mass stays");
    let l = r.com_to_axle_m.unwrap();
    assert!((l - truth.com_to_axle()).abs() < 0.1 * truth.com_to_axle());
}
