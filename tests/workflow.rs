//! The whole workflow on one robot file, from an empty folder (`nxtbal init`), against a served
//! virtual brick whose robot and gyro (its `[virtual]` truth, set on the server only) are not the
//! file's: measure (motor-test, calibrate, gyro-idle, each `--write-config`) and check each
//! figure against the hidden truth, tune robustly, and run the tuned loop in simulation and, as
//! the compiled program, on the virtual brick standing the same hidden robot. The steps that need
//! nbc are their own (ignored) tests.

use nxtbal::config::Config;
use std::path::Path;

mod common;

use common::{nxtbal_in as nxtbal, run_json};

/// The tests of this file take turns: motor-test over TCP runs in real time, and a tune in a
/// parallel test (it takes every core) delays the served brick's replies by milliseconds. The fit
/// copes with late replies (see [`measure_and_tune`]), but the fewer the better.
static TURNS: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// This test's turn (a test that failed in its turn does not hold the others up).
fn turn() -> std::sync::MutexGuard<'static, ()> {
    TURNS.lock().unwrap_or_else(|e| e.into_inner())
}

/// The hidden robot, set on the served brick only (`--set`, so no file the measuring commands
/// read holds it): a stronger motor than the file believes (Kb and Kt +12 %, in the assumed
/// ratio), Rm -15 %, friction +40 %, a heavier body, and a gyro with another offset and more
/// drift. The inertia is the file's (motor-test assumes it; the inertia experiment is tested in
/// tests/bench_dc.rs).
const HIDDEN: [(&str, f64); 8] = [
    ("virtual.robot.back_emf_v_s_rad", 0.468 * 1.12),
    ("virtual.robot.torque_constant_n_m_a", 0.317 * 1.12),
    ("virtual.robot.motor_resistance_ohm", 6.69 * 0.85),
    ("virtual.robot.friction_body_motor", 0.0022 * 1.4),
    ("virtual.robot.body_mass_kg", 0.66),
    ("virtual.gyro.offset_counts", 604.3),
    // HTWay's calibration (100 readings within 1 count) fails at 0.3 count whenever the drifting
    // offset passes a whole count (both neighbours then show in 98 % of batches), which this
    // offset does about 14 s after the server starts, while the bench runs; 0.2 passes.
    ("virtual.gyro.noise_std_counts", 0.2),
    ("virtual.gyro.drift_counts_per_min", 3.0),
];

/// `--set` arguments for the hidden robot.
fn hidden_sets() -> Vec<String> {
    HIDDEN
        .iter()
        .flat_map(|(k, v)| ["--set".to_string(), format!("{k}={v}")])
        .collect()
}

/// The hidden value of `key`.
fn hidden(key: &str) -> f64 {
    HIDDEN.iter().find(|(k, _)| *k == key).unwrap().1
}

/// From an empty folder: `init`, then motor-test, calibrate and gyro-idle (each
/// `--write-config nxtbal.toml`) against a served virtual brick whose robot is [`HIDDEN`], then a
/// test-sized `tune --robust` into `dir/tuned/`. Checks each measurement against the hidden truth.
fn measure_and_tune(dir: &Path) {
    nxtbal(dir)
        .args(["init", "--model", "nxtway"])
        .assert()
        .success();
    let sets = hidden_sets();
    let set_refs: Vec<&str> = sets.iter().map(String::as_str).collect();
    let started = std::time::Instant::now();
    let (_server, addr) = common::serve_virtual_brick_in(dir, &set_refs);
    let brick = format!("tcp:{addr}");
    let common_args = ["--brick", brick.as_str()];

    let m = run_json(
        dir,
        &[
            &["motor-test", "--json", "--write-config", "nxtbal.toml"],
            &common_args[..],
        ]
        .concat(),
    );
    let id = &m["dc"]["identified"];
    let got = |field: &str| id[field].as_f64().unwrap_or_else(|| panic!("{field}: {m}"));
    let kb = hidden("virtual.robot.back_emf_v_s_rad");
    let kt = hidden("virtual.robot.torque_constant_n_m_a");
    let rm = hidden("virtual.robot.motor_resistance_ohm");
    let fm = hidden("virtual.robot.friction_body_motor");
    // Issue 21's goals: Kb, Kt/Rm, Kt Kb/Rm + fm and fm within 3 % over TCP. The served brick
    // answers in real time, and when other work loads both cores (a build, a tune, a noisy
    // machine) many of its replies wait a scheduler slice: the fit leaves the late reads out and
    // fits each late command's own time (motor_test::LATE_READ_S). Seen within 0.6 % with three
    // busy loops beside this test and 768-889 of 1921 reads late; fitted at their midpoints
    // instead, such a run was 7 % off.
    let alpha = |kt: f64, rm: f64| kt / rm;
    let beta = |kt: f64, kb: f64, rm: f64, fm: f64| kt * kb / rm + fm;
    let measured_alpha = alpha(got("torque_constant_n_m_a"), got("motor_resistance_ohm"));
    let measured_beta = beta(
        got("torque_constant_n_m_a"),
        got("back_emf_v_s_rad"),
        got("motor_resistance_ohm"),
        got("friction_body_motor"),
    );
    for (what, got, want) in [
        ("Kb", got("back_emf_v_s_rad"), kb),
        ("fm", got("friction_body_motor"), fm),
        ("Kt/Rm", measured_alpha, alpha(kt, rm)),
        ("Kt Kb/Rm + fm", measured_beta, beta(kt, kb, rm, fm)),
    ] {
        eprintln!(
            "motor-test over TCP: {what} {:+.2} % ({} late reads)",
            100.0 * (got / want - 1.0),
            m["dc"]["late_reads"]
        );
        assert!(
            (got - want).abs() < 0.03 * want,
            "{what}: measured {got} against the hidden {want}: {m}"
        );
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
    let gyro = run_json(
        dir,
        &[
            &[
                "gyro-idle",
                "--json",
                "-q",
                "--samples",
                "250",
                "--write-config",
                "nxtbal.toml",
            ][..],
            &common_args[..],
        ]
        .concat(),
    );
    let file = Config::load(&dir.join("nxtbal.toml"), &[]).unwrap();
    let robot = file.robot.as_ref().expect("still a robot file");
    assert!((robot.back_emf_v_s_rad - kb).abs() < 0.03 * kb, "{robot:?}");
    // The body is not measured on the bench: the belief keeps the published mass.
    assert_eq!(robot.body_mass_kg, 0.6);
    // No measurement reaches the virtual brick's truth: [virtual.robot] is as init wrote it.
    let template =
        Config::from_toml_str(nxtbal::config::NXTWAY_CONFIG_TOML, "the template", &[]).unwrap();
    assert_eq!(file.virtual_brick, template.virtual_brick);
    let g = file.gyro.as_ref().expect("[gyro] measured");
    assert!(g.offset_counts.is_some() && g.noise_std_counts.is_some());
    // 250 readings (5 s) rarely see the offset drift across a whole count: the drift is then
    // uncertain and not stored (tests/gyro_roundtrip.rs measures it on longer records).
    assert_eq!(
        g.drift_counts_per_min.is_some(),
        gyro["drift_is_uncertain"] == false,
        "{gyro}"
    );

    nxtbal(dir)
        .args([
            "tune",
            "--robust",
            "--json",
            "--out",
            "tuned",
            "--set",
            "robot.tune.evaluations=300",
            "--set",
            "robot.tune.scenarios=8",
        ])
        .assert()
        .success();
}

#[test]
fn measure_tune_and_run_one_robot_file_against_a_hidden_robot() {
    let _turn = turn();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    measure_and_tune(dir);
    // The deployed loop on the robot the file now believes in: up for 60 s, with a push at 30 s.
    let r = run_json(
        dir,
        &[
            "run",
            "--sim",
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
fn the_tuned_program_balances_the_hidden_robot_on_the_virtual_brick() {
    let _turn = turn();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    measure_and_tune(dir);
    // The compiled program on the virtual brick's VM, standing the hidden robot (the same truth
    // the bench measured) on its floor: up for 60 s, with a push at 30 s.
    let sets = hidden_sets();
    let mut args: Vec<&str> = vec![
        "run",
        "--brick",
        "sim",
        "--result",
        "tuned/result.toml",
        "--set",
        "virtual.world=\"robot\"",
        "--duration",
        "60",
        "--push",
        "30",
        "--json",
        "-q",
    ];
    args.extend(sets.iter().map(String::as_str));
    let r = run_json(dir, &args);
    assert_eq!(r["stayed_up"], true, "{r}");
    assert!(r["fell_at_s"].is_null(), "{r}");
    assert!(r["rms_pitch_deg"].as_f64().unwrap() < 3.0, "{r}");
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn deploy_ships_the_loop_period_the_robot_file_was_tuned_for() {
    let _turn = turn();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    nxtbal(dir)
        .args(["init", "--model", "nxtway"])
        .assert()
        .success();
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
