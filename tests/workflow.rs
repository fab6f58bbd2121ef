//! The whole workflow on one robot file, from an empty folder, against a served virtual brick
//! whose motor and gyro are not the file's: measure (motor-test, calibrate, gyro-idle, each
//! `--write-config`), tune robustly, deploy, and run the deployed loop in simulation. The deploy
//! step needs nbc, so it is its own (ignored) test.

use nxtbal::io::config::Config;
use std::path::Path;

mod common;

use common::{nxtbal_in as nxtbal, run_json};

/// A robot file for this robot in `dir`: the NXTway-GS file, with this robot's rotor inertia
/// (which motor-test assumes; the published 1e-5 kg m² is too small for any link to sample).
fn robot_file(dir: &Path, name: &str) {
    // `nxtbal init --model nxtway` is to write this file (issue 10 item 2); until it exists the
    // test starts from the file init would copy.
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml"))
        .unwrap();
    let line = text
        .lines()
        .find(|l| l.starts_with("motor_inertia_kg_m2"))
        .expect("the robot file states Jm")
        .to_string();
    let text = text.replace(
        &line,
        // Heavy enough (with the wheel) that the drive time constant, about 40 ms, stays well
        // above the 5 ms sampling over TCP on a loaded machine.
        "motor_inertia_kg_m2 = 1.5e-3      # Jm, this robot's",
    );
    std::fs::write(dir.join(name), text).unwrap();
}

/// The hidden robot: a weaker motor (Kb and Kt -12 %), Rm +15 %, friction -20 %, and a gyro with
/// another offset and more drift.
const HIDDEN: [(&str, f64); 7] = [
    ("robot.back_emf_v_s_rad", 0.468 * 0.88),
    ("robot.torque_constant_n_m_a", 0.317 * 0.88),
    ("robot.motor_resistance_ohm", 6.69 * 1.15),
    ("robot.friction_body_motor", 0.0022 * 0.8),
    ("virtual.gyro.offset_counts", 604.3),
    ("virtual.gyro.noise_std_counts", 0.2),
    ("virtual.gyro.drift_counts_per_min", 3.0),
];

/// The gains a `tune --json` reports.
fn gains(tune: &serde_json::Value) -> Vec<f64> {
    tune["gains"]
        .as_array()
        .and_then(|a| a.iter().map(|v| v.as_f64()).collect())
        .unwrap_or_else(|| panic!("no gains in {tune}"))
}

#[test]
fn measure_tune_and_run_one_robot_file_against_a_hidden_robot() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    robot_file(dir, "nxtbal.toml");
    robot_file(dir, "unmeasured.toml");
    let served = dir.join("nxtbal.toml");
    let sets: Vec<String> = HIDDEN.iter().map(|(k, v)| format!("{k}={v}")).collect();
    let mut args = vec!["--config", served.to_str().unwrap()];
    for s in &sets {
        args.extend(["--set", s.as_str()]);
    }
    let started = std::time::Instant::now();
    let (_server, addr) = common::serve_virtual_brick_with(&args);
    let brick = format!("tcp:{addr}");
    let common_args = ["--config", "nxtbal.toml", "--brick", brick.as_str()];

    let m = run_json(
        dir,
        &[
            &["motor-test", "--json", "--write-config", "nxtbal.toml"],
            &common_args[..],
        ]
        .concat(),
    );
    let id = &m["dc"]["identified"];
    for (key, want) in &HIDDEN[..4] {
        let field = key.trim_start_matches("robot.");
        let got = id[field].as_f64().unwrap_or_else(|| panic!("{field}: {m}"));
        assert!((got - want).abs() < 0.10 * want, "{field}: {got} vs {want}");
    }
    let c = run_json(
        dir,
        &[
            &["calibrate", "--json", "--write-config", "nxtbal.toml"],
            &common_args[..],
        ]
        .concat(),
    );
    // The served gyro drifts in real time: 3 counts/min since the server started.
    let offset = c["offset_counts"].as_f64().unwrap();
    let drifted = 604.3 + 3.0 * started.elapsed().as_secs_f64() / 60.0;
    assert!(
        offset > 604.3 - 0.6 && offset < drifted + 0.6,
        "{c}, drifted to {drifted}"
    );
    nxtbal(dir)
        .args([
            "gyro-idle",
            "--samples",
            "250",
            "--write-config",
            "nxtbal.toml",
        ])
        .args(common_args)
        .assert()
        .success();
    let file = Config::load(&dir.join("nxtbal.toml"), &[]).unwrap();
    let robot = file.robot.as_ref().expect("still a robot file");
    assert!((robot.motor_resistance_ohm - 6.69 * 1.15).abs() < 0.1 * 6.69 * 1.15);
    let g = file.gyro.as_ref().expect("[gyro] measured");
    assert!(g.offset_counts.is_some() && g.noise_std_counts.is_some());
    assert!(g.drift_counts_per_min.is_some());

    // Tune on the measured file and on the unmeasured one: the measurements change the gains.
    let budget = [
        "--robust",
        "--json",
        "--set",
        "robot.tune.evaluations=300",
        "--set",
        "robot.tune.scenarios=8",
    ];
    let [measured, defaults] = [
        ("nxtbal.toml", "tuned"),
        ("unmeasured.toml", "tuned-defaults"),
    ]
    .map(|(file, out)| {
        gains(&run_json(
            dir,
            &[&["tune", "--config", file, "--out", out], &budget[..]].concat(),
        ))
    });
    assert_eq!(measured.len(), defaults.len());
    assert!(
        measured
            .iter()
            .zip(&defaults)
            .any(|(a, b)| (a - b).abs() > 0.02 * b.abs()),
        "{measured:?} vs {defaults:?}"
    );

    // The deployed loop, on the measured robot: up for 60 s, with a push at 30 s.
    let r = run_json(
        dir,
        &[
            "run",
            "--sim",
            "--config",
            "nxtbal.toml",
            "--result",
            "tuned/result.toml",
            "--duration",
            "60",
            "--push",
            "30",
            "--json",
        ],
    );
    assert_eq!(r["stayed_up"], true, "{r}");
    assert!(r["fell_at_s"].is_null(), "{r}");
    assert_eq!(r["duration_s"], 60.0, "{r}");
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn deploy_ships_the_loop_period_the_robot_file_was_tuned_for() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    robot_file(dir, "nxtbal.toml");
    run_json(
        dir,
        &[
            "tune",
            "--config",
            "nxtbal.toml",
            "--robust",
            "--json",
            "--out",
            "tuned",
            "--set",
            "robot.tune.evaluations=100",
            "--set",
            "robot.tune.scenarios=4",
        ],
    );
    let d = run_json(
        dir,
        &[
            "deploy",
            "--config",
            "nxtbal.toml",
            "--result",
            "tuned/result.toml",
            "--dry-run",
            "--json",
            "--out",
            "deployed",
        ],
    );
    let file = Config::load(&dir.join("nxtbal.toml"), &[]).unwrap();
    assert_eq!(
        d["loop_period_ms"].as_f64(),
        Some(f64::from(file.deploy.loop_period_ms)),
        "{d}"
    );
}
