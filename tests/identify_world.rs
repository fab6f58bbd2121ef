//! The loop closes on the virtual brick: gains tuned on the shipped robot file's defaults run on
//! a hidden robot (its `[virtual]` truth, set with `--set` on the brick's side only), the
//! program's flight recorder logs the run, `identify` learns the robot from `flight.csv` and
//! writes it into the robot file, and gains tuned again on what it learned are checked on the
//! hidden robot.
//!
//! The hidden robot is the file's with body mass +20 %, centre of mass +15 %, motor inertia ×2
//! and 2 ms more output delay (`virtual.output_delay_ms`), pushed twice (+20 and −20 deg/s). Its
//! motor constants are the file's: what `motor-test` would have stored first (identify holds Kb,
//! the friction and the wheels fixed, and the inertias' scale rests on them).

mod common;

use common::{nxtbal_in, run_json};
use std::path::Path;

/// The real-time TCP run and the in-process runs take turns (a busy core delays the served
/// brick's replies).
static TURNS: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn turn() -> std::sync::MutexGuard<'static, ()> {
    TURNS.lock().unwrap_or_else(|e| e.into_inner())
}

const SHIPPED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml");

/// The file's `[robot]` belief, as shipped.
fn belief() -> nxtbal::model::nxtway::NxtwayParams {
    common::load_robot(Path::new(SHIPPED)).unwrap().params
}

/// The hidden robot's `--set`s (no pushes), with `extra_delay_ms` of output delay.
fn hidden_sets(extra_delay_ms: u32) -> Vec<String> {
    let b = belief();
    [
        ("virtual.world", "\"robot\"".to_string()),
        (
            "virtual.robot.body_mass_kg",
            format!("{}", b.body_mass_kg * 1.2),
        ),
        (
            "virtual.robot.com_to_axle_m",
            format!("{}", b.com_to_axle() * 1.15),
        ),
        (
            "virtual.robot.motor_inertia_kg_m2",
            format!("{:e}", b.motor_inertia_kg_m2 * 2.0),
        ),
        // The motor as the bench measured it: the file's (the shipped [virtual.robot] has
        // another, for motor-test to find).
        (
            "virtual.robot.back_emf_v_s_rad",
            format!("{}", b.back_emf_v_s_rad),
        ),
        (
            "virtual.robot.torque_constant_n_m_a",
            format!("{}", b.torque_constant_n_m_a),
        ),
        (
            "virtual.robot.motor_resistance_ohm",
            format!("{}", b.motor_resistance_ohm),
        ),
        (
            "virtual.robot.friction_body_motor",
            format!("{}", b.friction_body_motor),
        ),
        ("virtual.output_delay_ms", extra_delay_ms.to_string()),
    ]
    .iter()
    .flat_map(|(k, v)| ["--set".to_string(), format!("{k}={v}")])
    .collect()
}

/// The two pushes, within the first 8 s the default flight record holds at a 4 ms loop.
const PUSHES: &str = "virtual.pushes=[[3.0, 20.0], [6.5, -20.0]]";

/// The truths `identify` is checked against, by the names of its estimates.
fn truths() -> Vec<(&'static str, f64)> {
    use nxtbal::analysis::identify as id;
    let b = belief();
    let (m, l) = (b.body_mass_kg * 1.2, b.com_to_axle() * 1.15);
    vec![
        (id::ML_NAME, m * l),
        (id::L_NAME, l),
        (id::M_NAME, m),
        (id::JM_NAME, b.motor_inertia_kg_m2 * 2.0),
        (
            id::ALPHA_NAME,
            b.gear_ratio * b.torque_constant_n_m_a / b.motor_resistance_ohm,
        ),
    ]
}

fn args<'a>(base: &[&'a str], sets: &'a [String]) -> Vec<&'a str> {
    base.iter()
        .copied()
        .chain(sets.iter().map(String::as_str))
        .collect()
}

/// A robot file as shipped, and LQR gains tuned on its defaults in `first/`.
fn robot_folder() -> tempfile::TempDir {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::copy(SHIPPED, tmp.path().join("nxtbal.toml")).unwrap();
    run_json(
        tmp.path(),
        &["tune", "--method", "lqr", "--out", "first", "--json", "-q"],
    );
    tmp
}

/// A 20 s run of `result` on the in-process virtual brick's hidden robot, pushed twice: the
/// run's JSON.
fn run_in_process(dir: &Path, result: &str, out: &str, extra_delay_ms: u32) -> serde_json::Value {
    let sets = hidden_sets(extra_delay_ms);
    let base = [
        "run",
        "--brick",
        "sim",
        "--result",
        result,
        "--duration",
        "20",
        "--set",
        PUSHES,
        "--out",
        out,
        "--json",
        "-q",
    ];
    run_json(dir, &args(&base, &sets))
}

/// `identify FLIGHT` with the folder's robot file (and `--write-config` when `write`).
fn identify(dir: &Path, flight: &str, out: &str, write: bool) -> serde_json::Value {
    let mut a = vec!["identify", flight, "--out", out, "--json"];
    if write {
        a.extend(["--write-config", "nxtbal.toml"]);
    }
    run_json(dir, &a)
}

fn estimate<'a>(fit: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    fit["estimates"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["name"] == name)
        .unwrap_or_else(|| panic!("no estimate {name} in {fit}"))
}

/// Checks every determined estimate against the truth within 10 %, and that the record
/// determines L, Jm and Kt/Rm. M L (and so M) is reported either way: over 12 in-process records
/// (seeds 1-12) its 95 % interval was ±12-32 %, so it is not determined to 10 % and is not
/// written; where a record does pin it, it is held to 10 % like the rest.
fn check_against_truth(fit: &serde_json::Value) {
    let mut report = String::new();
    for (name, truth) in truths() {
        let e = estimate(fit, name);
        report += &format!(
            "{name:32} fit {:.4e} truth {truth:.4e} ({:+.1} %), 95 % [{:.4e}, {:.4e}], determined {}\n",
            e["value"].as_f64().unwrap(),
            100.0 * (e["value"].as_f64().unwrap() / truth - 1.0),
            e["ci_low"].as_f64().unwrap(),
            e["ci_high"].as_f64().unwrap(),
            e["determined"]
        );
    }
    eprintln!("{report}");
    for (name, truth) in truths() {
        let e = estimate(fit, name);
        if e["determined"] == true {
            let v = e["value"].as_f64().unwrap();
            assert!(
                (v - truth).abs() <= 0.1 * truth,
                "{name}: {v} against the truth {truth}\n{report}"
            );
        }
    }
    use nxtbal::analysis::identify as id;
    for name in [id::L_NAME, id::JM_NAME, id::ALPHA_NAME] {
        assert_eq!(estimate(fit, name)["determined"], true, "{name}\n{report}");
    }
}

/// The output delay the program sees on the VM with no extra delay: the firmware's own (the
/// read, the computing, the output module and the AVR exchange), from a run of its own.
fn firmware_delay_ms(dir: &Path) -> f64 {
    run_in_process(dir, "first/result.toml", "run-base", 0);
    let fit = identify(dir, "run-base/flight.csv", "id-base", false);
    fit["delay_ms"].as_f64().unwrap()
}

/// The largest push (pitch-rate change, deg/s, at 0.5 s) the hidden robot survives with
/// `result`'s gains, by bisection to 5 deg/s.
fn worst_push_deg_s(dir: &Path, result: &str) -> f64 {
    let sets = hidden_sets(2);
    let survives = |rate: f64| {
        let set = format!("run.push_rate_deg_s={rate}");
        let base = [
            "run",
            "--brick",
            "sim",
            "--result",
            result,
            "--duration",
            "3",
            "--push",
            "0.5",
            "--set",
            &set,
            "--out",
            "run-push",
            "--json",
            "-q",
        ];
        run_json(dir, &args(&base, &sets))["stayed_up"] == true
    };
    let (mut lo, mut hi) = (0.0, 400.0);
    assert!(!survives(hi), "{result} survives any push");
    while hi - lo > 5.0 {
        let mid = (lo + hi) / 2.0;
        if survives(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn identify_learns_the_hidden_robot_from_its_flight_record_and_the_new_gains_hold() {
    let _turn = turn();
    let tmp = robot_folder();
    let dir = tmp.path();
    let base_delay = firmware_delay_ms(dir);
    let run = run_in_process(dir, "first/result.toml", "run-1", 2);
    assert_eq!(run["stayed_up"], true, "{run}");
    assert_eq!(run["report_source"], "flight", "{run}");
    assert_eq!(
        run["next_command"], "nxtbal identify run-1/flight.csv --write-config nxtbal.toml",
        "{run}"
    );
    let fit = identify(dir, "run-1/flight.csv", "id-1", true);
    check_against_truth(&fit);
    let delay = fit["delay_ms"].as_f64().unwrap();
    assert!(
        (delay - (base_delay + 2.0)).abs() <= 0.2 * 2.0,
        "{delay} ms: the hidden 2 ms over the firmware's own {base_delay} ms: {fit}"
    );
    let written = fit["written"]["keys"].as_array().unwrap();
    for key in [
        "robot.motor_inertia_kg_m2",
        "robot.com_to_axle_m",
        "run.overhead_ms",
    ] {
        assert!(written.iter().any(|k| k == key), "{key} not written: {fit}");
    }
    // The VM's delay (the firmware's own 3-5 ms and the hidden 2 ms) is longer than the 4 ms
    // loop: run.overhead_ms takes one period (more would simulate a slower loop), and says so.
    let file = nxtbal::config::Config::load(&dir.join("nxtbal.toml"), &[]).unwrap();
    let period = f64::from(file.deploy.loop_period_ms);
    assert!(delay > period, "{delay} ms: {fit}");
    assert_eq!(file.run.overhead_ms, period, "{fit}");
    let note = fit["notes"][0].as_str().unwrap_or_default();
    assert!(
        note.contains("longer than the 4 ms loop")
            && note.contains("takes it as one period, 4.0 ms"),
        "{fit}"
    );
    let learned = common::load_robot(&dir.join("nxtbal.toml")).unwrap().params;
    let jm_truth = belief().motor_inertia_kg_m2 * 2.0;
    assert!((learned.motor_inertia_kg_m2 - jm_truth).abs() <= 0.1 * jm_truth);

    // Tuned again on what the run taught, and both gains pushed on the hidden robot.
    run_json(
        dir,
        &["tune", "--method", "lqr", "--out", "second", "--json", "-q"],
    );
    let first = worst_push_deg_s(dir, "first/result.toml");
    let second = worst_push_deg_s(dir, "second/result.toml");
    eprintln!("worst survivable push on the hidden robot: first gains {first} deg/s, re-tuned {second} deg/s");
    assert!(
        second >= 0.95 * first,
        "the re-tuned gains survive {second} deg/s against the first gains' {first}"
    );
    if second < first {
        eprintln!(
            "the first gains were already within 5 % of the re-tuned ones on the hidden robot"
        );
    }
}

/// `first/`'s program deployed to a served virtual brick standing the hidden robot (its sets on
/// the server only), pushed twice, and run for `duration` s over TCP: the run's JSON.
fn run_over_tcp(dir: &Path, extra_delay_ms: u32, duration: &str, out: &str) -> serde_json::Value {
    let sets = hidden_sets(extra_delay_ms);
    let mut server_args: Vec<&str> = vec!["--result", "first/result.toml", "--set", PUSHES];
    server_args.extend(sets.iter().map(String::as_str));
    let (_server, addr) = common::serve_virtual_brick_in(dir, &server_args);
    let brick = format!("tcp:{addr}");
    nxtbal_in(dir)
        .args([
            "deploy",
            "--result",
            "first/result.toml",
            "--brick",
            &brick,
            "-q",
        ])
        .assert()
        .success();
    run_json(
        dir,
        &[
            "run",
            "--brick",
            &brick,
            "--result",
            "first/result.toml",
            "--duration",
            duration,
            "--out",
            out,
            "--json",
            "-q",
        ],
    )
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn identify_learns_the_hidden_robot_served_over_tcp() {
    let _turn = turn();
    let tmp = robot_folder();
    let dir = tmp.path();
    // The firmware's own delay, from an in-process run (deterministic).
    let base_delay = firmware_delay_ms(dir);
    let run = run_over_tcp(dir, 2, "20", "run-tcp");
    assert_eq!(run["report_source"], "flight", "{run}");
    assert_eq!(run["stayed_up"], true, "{run}");
    let fit = identify(dir, "run-tcp/flight.csv", "id-tcp", false);
    // The firmware sends the PWM to the AVR on even ticks only (vm::io, c_ioctrl.c's 2 ms
    // exchange), so the loop's phase against it, set by when the program starts, moves the
    // firmware's own delay by about 2 ms (3.0 or 4.8–5.0 ms). In process the start is always on
    // the same phase; over TCP it is wherever real time puts it (seen 3.1, 3.1 and 4.8 ms in
    // three served runs; virtual.command_latency_ms = 1 or 3 moves it in process). So the delay
    // is held to the hidden 2 ms over either phase.
    check_against_truth(&fit);
    let delay = fit["delay_ms"].as_f64().unwrap();
    assert!(
        (delay - (base_delay + 2.0)).abs() <= 2.0 + 0.4,
        "{delay} ms: the hidden 2 ms over the firmware's own {base_delay} ms (±2 ms, by the \
         phase): {fit}"
    );
    // Nothing was written without --write-config.
    let text = std::fs::read_to_string(dir.join("nxtbal.toml")).unwrap();
    assert_eq!(text, std::fs::read_to_string(SHIPPED).unwrap());
}
