//! The bench subcommands store what they measure: gyro-idle's three figures, motor-test's motor
//! constants on a robot file; an empty sensor port is refused from the command line.

use assert_cmd::Command;
use nxtbal::config::Config;
use predicates::prelude::*;

fn nxtbal() -> Command {
    Command::cargo_bin("nxtbal").unwrap()
}

/// The number after `label` on the line that starts with `line_start`.
fn printed(stdout: &str, line_start: &str, label: &str) -> f64 {
    let line = stdout
        .lines()
        .find(|l| l.starts_with(line_start))
        .unwrap_or_else(|| panic!("no {line_start:?} line in {stdout}"));
    let after = &line[line
        .find(label)
        .unwrap_or_else(|| panic!("{label:?} in {line}"))
        + label.len()..];
    let word = after.split_whitespace().next().unwrap();
    word.trim_end_matches([',', ';'])
        .parse()
        .unwrap_or_else(|e| panic!("{word:?} in {line}: {e}"))
}

/// The tests of this file take turns: motor-test over TCP runs in real time, and the in-process
/// captures beside it (they take every core) spread the served brick's reply delays into the
/// fit (seen: Rm 12 % off and a negative dead time on a machine running builds beside it).
static TURNS: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// This test's turn (a test that failed in its turn does not hold the others up).
fn turn() -> std::sync::MutexGuard<'static, ()> {
    TURNS.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn gyro_idle_write_config_stores_the_noise_drift_and_ema_weight_it_printed() {
    let _turn = turn();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("robot.toml");
    std::fs::copy(
        concat!(env!("CARGO_MANIFEST_DIR"), "/data/simplebalance.toml"),
        &file,
    )
    .unwrap();
    let out = nxtbal()
        .args([
            "gyro-idle",
            "--brick",
            "sim",
            "--set",
            "virtual.gyro.drift_counts_per_min=1.5",
            "--set",
            "virtual.gyro.noise_std_counts=0.7",
            "--samples",
            "1000",
            "--out",
        ])
        .arg(dir.path().join("out"))
        .arg("--write-config")
        .arg(&file)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let stdout = String::from_utf8(out).unwrap();
    let drift = printed(&stdout, "drift ", "drift");
    let noise = printed(&stdout, "drift ", "noise around it");
    let ema = printed(&stdout, "ema weight", "ema weight");
    // The brick's drift and noise, as measured (1000 readings 20 ms apart).
    assert!((drift - 1.5).abs() < 0.4 * 1.5, "{stdout}");
    assert!((noise - 0.7).abs() < 0.15 * 0.7, "{stdout}");
    // The EMA whose offset error (noise passed plus drift lag) is least for the 10 ms loop of
    // [deploy]: T = (sigma^2 dt / (4 r^2))^(1/3), weight dt / T.
    let r = drift / 60.0;
    let t = (noise * noise * 0.01 / (4.0 * r * r)).cbrt();
    assert!(t > 1.0, "not at the clamp: {t}");
    assert!((ema - 0.01 / t).abs() < 0.01 * ema, "{ema} vs {}", 0.01 / t);
    let c = Config::load(&file, &[]).unwrap();
    let g = c.gyro.expect("[gyro] written");
    assert_eq!(g.drift_counts_per_min, Some(drift));
    assert_eq!(g.noise_std_counts, Some(noise));
    assert_eq!(c.deploy.gyro_ema_weight, ema);
    let text = std::fs::read_to_string(&file).unwrap();
    assert!(
        text.contains("# The seed's SimpleBalance model"),
        "comments kept"
    );
}

#[test]
fn calibrate_and_gyro_idle_refuse_an_empty_port_by_name() {
    let _turn = turn();
    for sub in ["calibrate", "gyro-idle"] {
        nxtbal()
            .args([sub, "--brick", "sim", "--port", "S3"])
            .assert()
            .code(1)
            .stderr(predicate::str::contains(
                "nothing seems plugged into S3: every reading is 1023",
            ));
    }
}

mod common;

/// The user's robot file: the shipped NXTway-GS file with the user's rotor inertia (what
/// motor-test assumes), large enough for the driven time constant to be sampled.
fn robot_file(dir: &std::path::Path) -> std::path::PathBuf {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml"))
        .unwrap();
    let line = text
        .lines()
        .find(|l| l.starts_with("motor_inertia_kg_m2"))
        .expect("the robot file states Jm");
    // A heavy rotor (with its wheel) keeps the drive time constant (about 40 ms) well above the
    // 5 ms sampling, so the fit holds over TCP even on a loaded machine (6e-4 gave 17 ms and an
    // Rm 11 % off once under a load average of 12).
    let text = text.replace(line, "motor_inertia_kg_m2 = 1.5e-3      # Jm, this robot's");
    let path = dir.join("robot.toml");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn motor_test_over_tcp_identifies_the_served_robot_and_stores_it() {
    let _turn = turn();
    let dir = tempfile::tempdir().unwrap();
    let file = robot_file(dir.path());
    let file_arg = file.to_str().unwrap();
    // The served robot's motor: stronger (Kb and Kt +15 %), Rm -18 %, friction +30 %, on a
    // battery of 7700 mV; motor-test is told none of it.
    let (kb, kt, rm, fm) = (0.468 * 1.15, 0.317 * 1.15, 6.69 * 0.82, 0.0022 * 1.3);
    // The served brick's own robot ([virtual.robot], its truth) has the file's heavy rotor.
    let sets = [
        format!("virtual.robot.back_emf_v_s_rad={kb}"),
        format!("virtual.robot.torque_constant_n_m_a={kt}"),
        format!("virtual.robot.motor_resistance_ohm={rm}"),
        format!("virtual.robot.friction_body_motor={fm}"),
        "virtual.robot.motor_inertia_kg_m2=1.5e-3".to_string(),
        "virtual.battery_mv=7700".to_string(),
    ];
    let mut args = vec!["--config", file_arg];
    for s in &sets {
        args.extend(["--set", s.as_str()]);
    }
    let (_server, addr) = common::serve_virtual_brick_with(&args);
    // A missing file: created from the robot template, with the identified constants.
    let stored = dir.path().join("measured.toml");
    let out = nxtbal()
        .args(["motor-test", "--json", "--config", file_arg, "--brick"])
        .arg(format!("tcp:{addr}"))
        .arg("--out")
        .arg(dir.path().join("out"))
        .arg("--write-config")
        .arg(&stored)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let j: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(j["dc"]["battery_mv"], 7700, "{j}");
    // The seed's saturations are still reported. The hidden motor's steady speed at full power,
    // by hand: V = 0.001089 * 7700 - 0.625 V, and Kt V / (Kt Kb + Rm fm) rad/s.
    let volts = 0.001089 * 7700.0 - 0.625;
    let full_deg_s = f64::to_degrees(kt * volts / (kt * kb + rm * fm));
    let sat = &j["dc"]["saturations"];
    let fitted = sat["fitted_speed_deg_s"].as_f64().unwrap();
    assert!(
        (fitted - full_deg_s).abs() < 0.03 * full_deg_s,
        "fitted speed {fitted} vs {full_deg_s}"
    );
    // By differences (the seed's way) the 1-degree encoder steps and the link's jitter only add
    // to the largest speed: it is at least the steady one.
    let by_differences = sat["max_velocity_deg_s"].as_f64().unwrap();
    assert!(
        by_differences > 0.95 * full_deg_s,
        "{by_differences} vs {full_deg_s}"
    );
    let id = &j["dc"]["identified"];
    let close = |key: &str, want: f64| {
        let got = id[key].as_f64().unwrap_or_else(|| panic!("{key} in {j}"));
        assert!(
            (got - want).abs() < 0.10 * want,
            "{key}: {got} vs {want}: {j}"
        );
        got
    };
    let got = [
        close("back_emf_v_s_rad", kb),
        close("torque_constant_n_m_a", kt),
        close("motor_resistance_ohm", rm),
        close("friction_body_motor", fm),
    ];
    assert!(
        j["dc"]["fit"]["rms_residual_deg"].as_f64().unwrap() < 3.0,
        "{j}"
    );
    // The file holds what was identified (to four digits), and the template's comments.
    let text = std::fs::read_to_string(&stored).unwrap();
    assert!(text.contains("# Kb, at the output shaft"), "{text}");
    let c = Config::load(&stored, &[]).unwrap();
    let p =
        nxtbal::model::nxtway::NxtwayParams::from_robot(c.robot.as_ref().expect("a robot file"));
    let stored_values = [
        p.back_emf_v_s_rad,
        p.torque_constant_n_m_a,
        p.motor_resistance_ohm,
        p.friction_body_motor,
    ];
    for (s, g) in stored_values.iter().zip(got) {
        assert!((s - g).abs() < 1e-3 * g, "{s} vs {g}");
    }
}

#[test]
fn an_unwritable_write_config_is_refused_before_the_motor_moves() {
    let _turn = turn();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    nxtbal()
        .args(["motor-test", "--brick", "sim", "--write-config"])
        .arg(dir.path().join("no-such-folder/robot.toml"))
        .arg("--out")
        .arg(&out)
        .assert()
        .code(1)
        .stderr(predicate::str::contains("no-such-folder/robot.toml"));
    assert!(!out.join("motor_test.csv").exists(), "nothing was measured");
}
