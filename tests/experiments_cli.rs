//! motor-test, gyro-idle and calibrate from the command line, on the virtual brick, in process and
//! served over TCP (where Ctrl-C is tried for real).

use assert_cmd::Command;
use predicates::prelude::*;
use std::time::Duration;

fn nxtbal() -> Command {
    Command::cargo_bin("nxtbal").unwrap()
}

mod common;
use common::KillOnDrop;

fn json_of(out: &[u8]) -> serde_json::Value {
    serde_json::from_slice(out).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(out)))
}

#[test]
fn motor_test_json_csv_plot_and_write_config() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("robot.toml");
    std::fs::copy(
        concat!(env!("CARGO_MANIFEST_DIR"), "/data/simplebalance.toml"),
        &cfg,
    )
    .unwrap();
    let out = nxtbal()
        .args([
            "motor-test",
            "--brick",
            "sim",
            "--json",
            "--set",
            "virtual.motor.no_load_speed_deg_s=640.0",
            "--out",
        ])
        .arg(dir.path().join("mt"))
        .arg("--write-config")
        .arg(&cfg)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let j = json_of(&out);
    for key in [
        "samples",
        "period_ms_mean",
        "max_velocity_deg_s",
        "max_accel_deg_s2",
        "fitted_speed_deg_s",
        "fitted_time_constant_s",
        "fitted_max_accel_deg_s2",
    ] {
        assert!(j[key].is_number(), "{key} missing: {j}");
    }
    assert_eq!(j["samples"], 1001);
    let speed = j["fitted_speed_deg_s"].as_f64().unwrap();
    assert!((speed - 640.0).abs() < 0.05 * 640.0, "{speed}");
    let csv = std::fs::read_to_string(dir.path().join("mt/motor_test.csv")).unwrap();
    assert!(csv.starts_with("t_s,rotation_deg,velocity_deg_s,accel_deg_s2,power\n"));
    assert_eq!(csv.lines().count(), 1002);
    assert!(
        dir.path().join("mt/motor_test.png").is_file()
            && dir.path().join("mt/motor_test.svg").is_file()
    );
    // The config got the fitted saturations and kept its comments.
    let text = std::fs::read_to_string(&cfg).unwrap();
    assert!(
        text.contains(&format!("max_velocity_deg_s = {}", speed.round())),
        "{text}"
    );
    assert!(text.contains("# velo_top, at full battery"));
}

#[test]
fn gyro_idle_and_calibrate_json() {
    let dir = tempfile::tempdir().unwrap();
    let out = nxtbal()
        .args([
            "gyro-idle",
            "--brick",
            "sim",
            "--json",
            "--samples",
            "200",
            "--period-ms",
            "10",
            "--out",
        ])
        .arg(dir.path())
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let j = json_of(&out);
    for key in [
        "samples",
        "period_ms_mean",
        "mean_counts",
        "std_counts",
        "drift_counts_per_min",
    ] {
        assert!(j[key].is_number(), "{key} missing: {j}");
    }
    assert_eq!(j["samples"], 200);
    assert!((j["period_ms_mean"].as_f64().unwrap() - 10.0).abs() < 0.1);
    let csv = std::fs::read_to_string(dir.path().join("gyro_idle.csv")).unwrap();
    assert!(csv.starts_with("tick_ms,raw_counts\n"));
    for f in ["gyro_idle.png", "allan.png"] {
        assert!(dir.path().join(f).is_file(), "{f}");
    }

    let out = nxtbal()
        .args(["calibrate", "--brick", "sim", "--json"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let j = json_of(&out);
    assert!(
        (j["offset_counts"].as_f64().unwrap() - 599.6).abs() < 0.5,
        "{j}"
    );
    assert_eq!(j["attempts"], 1);
    nxtbal()
        .args([
            "calibrate",
            "--brick",
            "sim",
            "--set",
            "virtual.gyro.noise_std_counts=3.0",
        ])
        .assert()
        .code(1)
        .stderr(predicate::str::contains("the gyro did not hold still"));
    nxtbal()
        .args(["motor-test", "--port", "D", "--brick", "sim"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("use A, B or C"));
}

#[test]
fn signals_during_motor_test_brake_the_motor_and_keep_the_records() {
    let (_server, addr) = common::serve_virtual_brick();
    let tcp: nxtbal::nxt::tcp::TcpAddr = addr.parse().unwrap();
    for (signal, name) in [
        (libc::SIGINT, "Ctrl-C"),
        (libc::SIGTERM, "SIGTERM"),
        (libc::SIGHUP, "SIGHUP"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let test = std::process::Command::new(assert_cmd::cargo::cargo_bin("nxtbal"))
            .args(["motor-test", "--brick", &format!("tcp:{addr}"), "--out"])
            .arg(dir.path())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let pid = test.id() as libc::pid_t;
        let mut test = KillOnDrop(test);
        // Once more than 50 records are on disk (the handlers are in by then: they go in before
        // the first sample), at most 20 s on a loaded machine.
        let csv_path = dir.path().join("motor_test.csv");
        let deadline = std::time::Instant::now() + Duration::from_secs(20);
        while std::fs::read_to_string(&csv_path).map_or(0, |t| t.lines().count()) <= 60 {
            assert!(
                std::time::Instant::now() < deadline,
                "{name}: no records after 20 s"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        // SAFETY: kill(2) on our own child's pid.
        assert_eq!(unsafe { libc::kill(pid, signal) }, 0);
        let status = test.0.wait().unwrap();
        let exited = std::time::Instant::now();
        let mut stderr = String::new();
        std::io::Read::read_to_string(test.0.stderr.as_mut().unwrap(), &mut stderr).unwrap();
        assert_eq!(status.code(), Some(128 + signal), "{name}: {stderr}");
        assert!(stderr.contains("stopped by the user"), "{stderr}");
        assert!(stderr.contains(name), "{stderr}");
        assert!(stderr.contains("nxtbal brick stop"), "{stderr}");
        let csv = std::fs::read_to_string(dir.path().join("motor_test.csv")).unwrap();
        let rows = csv.lines().count() - 1;
        assert!(rows > 50 && rows < 1001, "{name}: {rows} records kept");
        assert!(
            stderr.contains(&format!("{rows} records are kept")),
            "{stderr}"
        );

        // Ask the brick itself: within 0.5 s of the exit motor A stands still, and it coasts.
        let transport =
            nxtbal::nxt::tcp::TcpTransport::connect(&tcp, Duration::from_secs(2)).unwrap();
        let mut brick = nxtbal::nxt::brick::Brick::new(Box::new(transport));
        std::thread::sleep(Duration::from_millis(500).saturating_sub(exited.elapsed()));
        let before = brick.get_output_state(0).unwrap();
        std::thread::sleep(Duration::from_millis(300));
        let after = brick.get_output_state(0).unwrap();
        let moved = (after.rotation_count_deg - before.rotation_count_deg).abs();
        assert!(moved <= 3, "{name}: motor A still turned {moved} deg");
        assert_eq!(after.power_pct, 0);
        assert_eq!(after.run_state, nxtbal::nxt::protocol::RunState::Idle);
        assert_eq!(after.mode, nxtbal::nxt::protocol::OutputMode::COAST);
    }
}
