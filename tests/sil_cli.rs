//! The software-in-the-loop workflow from the command line (issue 11 items 5 and 6): a tune
//! result's program deployed to the virtual brick and run in the robot world, in process and
//! over TCP; the on-brick captures of motor-test and gyro-idle on the virtual brick, against
//! the constants hidden in its motors and gyro. They compile with nbc.

use std::path::Path;

mod common;

use common::{nxtbal_in as nxtbal, run_json};

fn robot_file() -> String {
    concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml").to_string()
}

/// An LQR result for the NXTway-GS robot file (`tune --method lqr`, no swarm), in `dir`.
fn lqr_result(dir: &Path) -> String {
    nxtbal(dir)
        .args(["tune", "--config", &robot_file(), "--method", "lqr", "-q"])
        .args(["--out", "tuned"])
        .assert()
        .success();
    "tuned/result.toml".into()
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn run_brick_sim_deploys_the_result_and_reports_as_run_sim_does() {
    let dir = tempfile::tempdir().unwrap();
    let result = lqr_result(dir.path());
    let world = "virtual.world=\"robot\"";
    let args = ["--result", &result, "--duration", "10", "--json"];
    let brick = run_json(
        dir.path(),
        &[&["run", "--brick", "sim", "--set", world][..], &args[..]].concat(),
    );
    let sim = run_json(dir.path(), &[&["run", "--sim"][..], &args[..]].concat());
    // The figures come from the program's flight record; the robot world's truth is beside.
    assert_eq!(brick["report_source"], "flight", "{brick}");
    for key in ["stayed_up", "fell_at_s"] {
        assert_eq!(brick[key], sim[key], "{key}: {brick} vs {sim}");
    }
    assert_eq!(brick["stayed_up"], true);
    let rms = |j: &serde_json::Value, key: &str| j[key].as_f64().unwrap();
    assert!(
        (rms(&brick, "true_rms_pitch_deg") - rms(&sim, "rms_pitch_deg")).abs() < 0.1,
        "rms pitch {} (VM) vs {} (run --sim)",
        rms(&brick, "true_rms_pitch_deg"),
        rms(&sim, "rms_pitch_deg")
    );
    // The peak power is the start transient's, and on the VM that depends on which millisecond
    // the loop starts in against the firmware's A/D frames (odd ticks): a Wait(1), Wait(2) or
    // Wait(3) after the calibration gave 50, 17 and 48 % with the same RMS pitch (0.19-0.21
    // deg), and the phase messages move the start by such a fraction. Both stay well short of
    // saturation.
    let power = |j: &serde_json::Value| j["max_power"].as_i64().unwrap();
    assert!(power(&brick) < 70 && power(&sim) < 70, "{brick} vs {sim}");
    let achieved = brick["loop_period_ms"].as_f64().unwrap();
    assert!((achieved - 4.0).abs() < 1e-9, "{brick}");
    assert_eq!(brick["deployed_loop_period_ms"], 4);
    // The program said where it was: balancing after one calibration attempt.
    assert_eq!(brick["phase"], "balancing", "{brick}");
    assert_eq!(brick["calibration_attempts"], 1, "{brick}");
    // On the bench (the default world) the robot is held: the program never balances anything.
    let held = run_json(
        dir.path(),
        &[&["run", "--brick", "sim"][..], &args[..]].concat(),
    );
    assert_eq!(
        held["report_source"], "telemetry (bench: the robot is held)",
        "{held}"
    );
    // Its wheels spin free at full power, and the program reports its fall before it stops.
    assert_eq!(held["phase"], "fallen", "{held}");
}

/// The in-process virtual brick starts empty at every run, so when a result's program and its
/// flight record do not fit its flash, deleting files cannot help: the error says what did not
/// fit once, and the remedy names the two keys that do help; the size it names is enough.
#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn a_program_too_big_for_the_in_process_brick_says_which_key_makes_room() {
    let dir = tempfile::tempdir().unwrap();
    let result = lqr_result(dir.path());
    let run = |flash: &str| {
        nxtbal(dir.path())
            .args([
                "run",
                "--brick",
                "sim",
                "--result",
                &result,
                "--duration",
                "1",
            ])
            .args(["--set", &format!("virtual.flash_bytes={flash}")])
            .output()
            .unwrap()
    };
    let out = run("20000");
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        stderr.matches("20000 bytes of flash free").count(),
        1,
        "{stderr}"
    );
    let fix = stderr
        .lines()
        .find_map(|l| l.strip_prefix("  to fix: "))
        .unwrap_or_else(|| panic!("no remedy: {stderr}"));
    assert!(
        fix.contains("--set virtual.flash_bytes=N") && fix.contains("deploy.flight_recorder_bytes"),
        "{fix}"
    );
    assert!(!fix.contains("brick rm"), "{fix}");
    // "N above X": X is what the program and its record need, and a little more is enough.
    let needed: u64 = fix
        .split("N above ")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{fix}"));
    let out = run(&(needed + 256).to_string());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The rows of a flight.csv: (tick_ms, pitch_deg, phase).
fn flight_rows(path: &Path) -> Vec<(i64, f64, String)> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), nxtbal::nxc::flight::CSV_HEADER);
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), 11, "{l}");
            (
                f[0].parse().unwrap(),
                f[7].parse().unwrap(),
                f[10].to_string(),
            )
        })
        .collect()
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn the_servo_program_records_its_flight_on_the_virtual_robot() {
    let dir = tempfile::tempdir().unwrap();
    let result = lqr_result(dir.path());
    // Standing upright, so the program's pitch (0 at its calibration) is the true one.
    let world = [
        "--set",
        "virtual.world=\"robot\"",
        "--set",
        "run.initial_pitch_deg=0.0",
    ];
    let run = |extra: &[&str]| {
        run_json(
            dir.path(),
            &[
                &[
                    "run",
                    "--brick",
                    "sim",
                    "--result",
                    &result,
                    "--duration",
                    "6",
                    "--json",
                ][..],
                &world[..],
                extra,
            ]
            .concat(),
        )
    };
    let full = run(&[]);
    assert_eq!(full["report_source"], "flight", "{full}");
    let csv = dir.path().join(full["flight_csv"].as_str().unwrap());
    let rows = flight_rows(&csv);
    // One row per loop from the start of balancing (about 0.6 s of calibration) to the stop,
    // less the last block (at most 8 loops) still in RAM when the program was stopped.
    assert!((1250..=1360).contains(&rows.len()), "{} rows", rows.len());
    // Ticks deploy.loop_period_ms apart: the loop keeps an absolute schedule, so a loop late by
    // a millisecond (the VM's A/D frames) is followed by a short one.
    for w in rows.windows(2) {
        assert!((3..=5).contains(&(w[1].0 - w[0].0)), "{w:?}");
    }
    let span = (rows.last().unwrap().0 - rows[0].0) as f64 / (rows.len() - 1) as f64;
    assert!((span - 4.0).abs() < 0.01, "mean tick interval {span}");
    assert!(rows.iter().all(|r| r.2 == "balancing"));
    assert_eq!(full["loop_period_ms"], 4.0, "{full}");
    assert_eq!(full["flight"]["loops"], rows.len());
    // The program's own pitch against the robot world's truth.
    let rms = |j: &serde_json::Value, key: &str| j[key].as_f64().unwrap();
    assert!(
        (rms(&full, "rms_pitch_deg") - rms(&full, "true_rms_pitch_deg")).abs() < 0.1,
        "{full}"
    );
    assert!(rows.iter().all(|r| r.1.abs() < 2.0));
    // A small record (8 pages: 64 loops) stops cleanly when full; the loop keeps its period.
    let small = run(&["--set", "deploy.flight_recorder_bytes=2048"]);
    let rows = flight_rows(&dir.path().join(small["flight_csv"].as_str().unwrap()));
    assert_eq!(rows.len(), 64);
    assert_eq!(small["stayed_up"], true, "{small}");
    // A full record says so (it covers 0.26 s of the 6 s run); the 6 s one is not full.
    assert_eq!(small["flight_full"], true, "{small}");
    assert_eq!(full["flight_full"], false, "{full}");
    let told = nxtbal(dir.path())
        .args([
            "run",
            "--brick",
            "sim",
            "--result",
            &result,
            "--duration",
            "6",
        ])
        .args(world)
        .args(["--set", "deploy.flight_recorder_bytes=2048"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&told.stdout) + String::from_utf8_lossy(&told.stderr);
    assert!(
        text.contains("the flight record is full: 64 loops, the first 0.3 s of the run")
            && text.contains("raise deploy.flight_recorder_bytes"),
        "{text}"
    );
    // Off: no record, the telemetry's figures (the robot world's, in process).
    let off = run(&["--set", "deploy.flight_recorder=false"]);
    assert_eq!(off["report_source"], "robot world", "{off}");
    assert_eq!(off["flight_csv"], serde_json::Value::Null);
    // The loop keeps its 4 ms period with the recorder as without it (the robot world's count of
    // the program's writes to a wheel), to within one late millisecond over the run: since the
    // VM's fidelity changes of issue 22 one loop of the recorded 6 s starts a millisecond late
    // (4.00075 ms mean against 4.0 without the recorder; not traced yet), and the absolute
    // schedule takes it back.
    let period = |j: &serde_json::Value| rms(j, "true_loop_period_ms");
    let loops = full["flight"]["loops"].as_f64().unwrap();
    for j in [&full, &small, &off] {
        assert!((period(j) - 4.0).abs() <= 1.0 / (loops - 1.0) + 1e-9, "{j}");
    }
}

/// `--set`s for a robot world whose gyro is too noisy to calibrate: 100 readings with a 3-count
/// standard deviation never span 1 count. Both gyro tables are set, so the robot world takes it
/// whether its gyro comes from `[virtual.gyro]` or from the measured `[gyro]`.
const NOISY_ROBOT: [&str; 6] = [
    "--set",
    "virtual.world=\"robot\"",
    "--set",
    "virtual.gyro.noise_std_counts=3.0",
    "--set",
    "gyro.noise_std_counts=3.0",
];

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn a_gyro_too_noisy_to_calibrate_is_given_up_on_and_reported() {
    let dir = tempfile::tempdir().unwrap();
    let result = lqr_result(dir.path());
    let run = |duration: &str, json: bool| {
        let mut c = nxtbal(dir.path());
        c.args([
            "run",
            "--brick",
            "sim",
            "--result",
            &result,
            "--duration",
            duration,
        ])
        .args(NOISY_ROBOT);
        if json {
            c.arg("--json");
        }
        c.assert().get_output().clone()
    };
    // 10 s: the program gives up after its 10 attempts (about 5 s) and balances on the last
    // attempt's mean, as run --sim does.
    let out = run("10", true);
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(j["phase"], "balancing", "{j}");
    assert_eq!(j["calibration_attempts"], 10, "{j}");
    assert_eq!(j["stayed_up"], true, "{j}");
    assert!(j["max_power"].as_i64().unwrap() > 0, "{j}");
    // 3 s: the program is still calibrating when the run ends. It never balanced: exit 3, with
    // the JSON on stdout and the reason on stderr.
    let out = run("3", true);
    assert_eq!(out.status.code(), Some(3), "{out:?}");
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(j["phase"], "calibrating", "{j}");
    let attempts = j["calibration_attempts"].as_u64().unwrap();
    assert!(
        (5..=6).contains(&attempts),
        "0.1 s settle + 0.5 s per attempt: {j}"
    );
    assert_eq!(j["max_power"], 0, "{j}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("never balanced"), "{stderr}");
    // In words: where it is, not "ran the whole 3.00 s".
    let out = run("3", false);
    assert_eq!(out.status.code(), Some(3), "{out:?}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains(&format!("still calibrating at 3.0 s (attempt {attempts})")),
        "{stdout}"
    );
    assert!(!stdout.contains("ran the whole"), "{stdout}");
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn deploy_and_run_over_tcp_against_the_served_robot() {
    let dir = tempfile::tempdir().unwrap();
    let result = lqr_result(dir.path());
    let (_server, addr) = common::serve_virtual_brick_with(&[
        "--result",
        &format!("{}/{result}", dir.path().display()),
        "--set",
        "virtual.world=\"robot\"",
    ]);
    let tcp = format!("tcp:{addr}");
    let deployed = run_json(
        dir.path(),
        &["deploy", "--result", &result, "--brick", &tcp, "--json"],
    );
    assert_eq!(deployed["verified"], true, "{deployed}");
    let run = run_json(
        dir.path(),
        &[
            "run",
            "--brick",
            &tcp,
            "--result",
            &result,
            "--duration",
            "4",
            "--json",
        ],
    );
    // The served brick runs the program unchanged: its flight record gives the figures.
    assert_eq!(run["report_source"], "flight", "{run}");
    assert_eq!(run["stayed_up"], true, "{run}");
    assert!(run["max_power"].as_i64().unwrap() > 0, "{run}");
    // The pitch from the integrated gyro telemetry is a rough estimate (seen 0.4-2.3 deg where
    // the robot world says about 0.2; the served brick's gyro noise depends on when the program
    // starts in real time): it tells a balancing robot from a fallen one, which lies at 30 deg
    // and more.
    assert!(run["rms_pitch_deg"].as_f64().unwrap() < 10.0, "{run}");
    assert!(
        (run["loop_period_ms"].as_f64().unwrap() - 4.0).abs() < 0.05,
        "the achieved period, from the flight record's ticks: {run}"
    );
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn on_brick_captures_run_on_the_virtual_brick() {
    let dir = tempfile::tempdir().unwrap();
    // Hidden motor and gyro constants, unlike the file's defaults.
    let hidden = [
        "virtual.motor.no_load_speed_deg_s=780.0",
        "virtual.motor.time_constant_s=0.07",
        "virtual.gyro.offset_counts=612.0",
        "virtual.gyro.noise_std_counts=0.5",
    ];
    let set: Vec<&str> = hidden.iter().flat_map(|h| ["--set", *h]).collect();
    let motor = run_json(
        dir.path(),
        &[
            &["motor-test", "--brick", "sim", "--on-brick", "--json", "-q"][..],
            &set[..],
        ]
        .concat(),
    );
    let speed = motor["fitted_speed_deg_s"]
        .as_f64()
        .unwrap_or_else(|| panic!("{motor}"));
    let tau = motor["fitted_time_constant_s"].as_f64().unwrap();
    assert!((speed - 780.0).abs() < 0.02 * 780.0, "{motor}");
    assert!((tau - 0.07).abs() < 0.1 * 0.07, "{motor}");
    let gyro = run_json(
        dir.path(),
        &[
            &["gyro-idle", "--brick", "sim", "--on-brick", "--json", "-q"][..],
            &set[..],
        ]
        .concat(),
    );
    let mean = gyro["mean_counts"]
        .as_f64()
        .unwrap_or_else(|| panic!("{gyro}"));
    assert!((mean - 612.0).abs() < 0.3, "{gyro}");
}
