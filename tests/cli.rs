//! The `nxtbal` binary end to end: help, tune and simulate outputs, and bad configs.

use assert_cmd::Command;
use predicates::prelude::*;
use std::path::Path;

mod common;

fn nxtbal() -> Command {
    Command::cargo_bin("nxtbal").unwrap()
}

const SEED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/data/simplebalance.toml");

#[test]
fn help_lists_the_six_subcommands() {
    let out = nxtbal()
        .arg("--help")
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let text = String::from_utf8(out).unwrap();
    for sub in [
        "motor-test",
        "gyro-idle",
        "calibrate",
        "tune",
        "deploy",
        "run",
    ] {
        assert!(text.contains(sub), "--help lacks {sub}:\n{text}");
    }
}

#[test]
fn help_gives_the_workflow_and_lists_its_steps_in_order() {
    let out = nxtbal()
        .arg("--help")
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let text = String::from_utf8(out).unwrap();
    assert!(text.contains("init -> measure"), "{text}");
    assert!(text.contains("The seed's reproduction"), "{text}");
    let listed = |sub: &str| {
        text.find(&format!("\n  {sub} "))
            .unwrap_or_else(|| panic!("--help does not list {sub}:\n{text}"))
    };
    let order = [
        "init",
        "motor-test",
        "gyro-idle",
        "calibrate",
        "tune",
        "deploy",
        "run",
    ];
    for pair in order.windows(2) {
        assert!(
            listed(pair[0]) < listed(pair[1]),
            "{} after {}:\n{text}",
            pair[0],
            pair[1]
        );
    }
}

#[test]
fn run_on_a_brick_without_one_says_what_to_do() {
    nxtbal()
        .args(["run", "--host-loop", "--gains", "1,1"])
        .assert()
        .code(1)
        .stderr(predicate::str::contains("--brick sim"));
    nxtbal()
        .args([
            "run",
            "--host-loop",
            "--brick",
            "sim",
            "--duration",
            "0.5",
            "--json",
            "--gains",
            "3,0.3",
            "--out",
        ])
        .arg(tempfile::tempdir().unwrap().path())
        .assert()
        .success()
        .stdout(predicate::str::contains("\"within_tolerance\":true"));
}

#[test]
fn run_sim_reports_the_seeds_failure() {
    let dir = tempfile::tempdir().unwrap();
    let out = nxtbal()
        .args(["run", "--sim", "--gains", "19800,630", "--json", "--out"])
        .arg(dir.path())
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let j: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(j["stayed_up"], false);
    assert!(j["fell_at_s"].as_f64().unwrap() > 0.0);
    for key in ["duration_s", "rms_pitch_deg", "max_power"] {
        assert!(j[key].is_number(), "{key}: {j}");
    }
    assert!(dir.path().join("run.csv").is_file() && dir.path().join("run.png").is_file());
    nxtbal()
        .args(["run", "--sim"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("--gains"));
}

#[test]
fn tune_json_and_files() {
    let dir = tempfile::tempdir().unwrap();
    let out = nxtbal()
        .args(["tune", "--config", SEED, "--json", "--out"])
        .arg(dir.path())
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let json: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(json["method"], "pso");
    assert_eq!(json["evaluations"], 4000);
    assert_eq!(json["seed"], 2012);
    assert!(json["wall_s"].as_f64().unwrap() > 0.0);
    let k1 = json["gains"][0].as_f64().unwrap();
    assert!(k1 > 225.6, "{k1}");
    assert!(json["cost"].as_f64().unwrap() < 1e-12);
    for f in [
        "result.toml",
        "response.csv",
        "response.png",
        "response.svg",
        "convergence.csv",
        "convergence.png",
        "convergence.svg",
    ] {
        assert!(dir.path().join(f).is_file(), "{f} missing");
    }
    assert_png(&dir.path().join("response.png"));

    // The result file reloads, with the same gains and a matching config hash.
    let record = nxtbal::config::result::TuneResult::load(&dir.path().join("result.toml")).unwrap();
    assert_eq!(record.gains[0].value, k1);
    assert_eq!(record.gains[0].name, "K1");
    assert_eq!(record.method, "pso");
    assert_eq!(record.config_hash, json["config_hash"].as_str().unwrap());

    let header = std::fs::read_to_string(dir.path().join("response.csv")).unwrap();
    assert!(
        header.starts_with("t_s,theta_rad,theta_dot_rad_s,u_m_s2,accel_m_s2,base_velocity_m_s\n")
    );
    assert_eq!(header.lines().count(), 502, "header + 501 samples");
    let conv = std::fs::read_to_string(dir.path().join("convergence.csv")).unwrap();
    assert!(conv.starts_with("iteration,evaluations,best_cost\n"));
}

fn assert_png(path: &Path) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert!(bytes.len() > 5000, "a plot, not an empty image");
}

#[test]
fn tune_text_output_and_reproducibility() {
    let run = |seed: &str| {
        let dir = tempfile::tempdir().unwrap();
        let out = nxtbal()
            .args(["tune", "--quiet", "--seed", seed, "--out"])
            .arg(dir.path())
            .assert()
            .success()
            .get_output()
            .stdout
            .clone();
        String::from_utf8(out).unwrap()
    };
    let a = run("5");
    assert!(a.contains("gains        K = ["), "{a}");
    assert!(a.contains("evaluations  4000"), "{a}");
    let gains = |s: &str| {
        s.lines()
            .find(|l| l.starts_with("gains"))
            .unwrap()
            .to_string()
    };
    assert_eq!(gains(&a), gains(&run("5")));
}

#[test]
fn tune_baselines_from_the_command_line() {
    for method in ["zn", "place", "lqr", "mol"] {
        let dir = tempfile::tempdir().unwrap();
        let out = nxtbal()
            .args(["tune", "--json", "--method", method, "--out"])
            .arg(dir.path())
            .assert()
            .success()
            .get_output()
            .stdout
            .clone();
        let json: serde_json::Value = serde_json::from_slice(&out).unwrap();
        assert_eq!(json["method"], method);
    }
}

#[test]
fn simulate_writes_the_response() {
    let dir = tempfile::tempdir().unwrap();
    nxtbal()
        .args(["simulate", "--gains", "19800,630", "--out"])
        .arg(dir.path())
        .assert()
        .success()
        .stdout(predicate::str::contains("accel saturated     yes"));
    assert!(dir.path().join("response.csv").is_file());
    assert_png(&dir.path().join("response.png"));
    nxtbal()
        .args(["simulate", "--gains", "19800"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("expected K1,K2"));
}

/// Each class of bad config fails, naming the key.
#[test]
fn bad_configs_name_the_key() {
    let cases: &[(&str, &str)] = &[
        ("physical.point_mass_g=-1.0", "physical.point_mass_g"),
        ("sim.step_s=0.0", "sim.step_s"),
        ("sim.step_s=nan", "sim.step_s"),
        ("sim.step_s=0.5", "sim.step_s"),
        ("sim.log_period_s=0.00015", "sim.log_period_s"),
        ("sim.initial_state=[0.1]", "sim.initial_state"),
        ("sim.integrator=\"leapfrog\"", "sim.integrator"),
        ("sim.stepp_s=0.001", "sim.stepp_s"),
        ("tune.init_max=[-1.0, 10.0]", "tune.init_max"),
        ("tune.bounds_min=[0.0, 0.0]", "tune.bounds_min"),
        ("tune.evaluations=0", "tune.evaluations"),
        ("tune.evaluations=\"many\"", "tune.evaluations"),
        ("tune.lqr.r=0.0", "tune.lqr.r"),
        ("tune.place.poles=[[-1.0, 2.0], -3.0]", "tune.place.poles"),
        ("tune.zn.rule=\"fast\"", "tune.zn.rule"),
    ];
    for (set, key) in cases {
        nxtbal()
            .args(["tune", "--quiet", "--set", set])
            .assert()
            .code(1)
            .stderr(predicate::str::contains(*key));
    }
    // A malformed --set, and an unknown key in a file.
    nxtbal()
        .args(["tune", "--set", "sim.step_s"])
        .assert()
        .code(1)
        .stderr(predicate::str::contains("dotted.key=TOML_VALUE"));
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    let text = std::fs::read_to_string(SEED)
        .unwrap()
        .replace("[sim]", "[sim]\nwobble = 3");
    std::fs::write(&bad, text).unwrap();
    nxtbal()
        .args(["tune", "--config"])
        .arg(&bad)
        .assert()
        .code(1)
        .stderr(predicate::str::contains("sim.wobble"));
    nxtbal()
        .args(["tune", "--config", "/nonexistent/x.toml"])
        .assert()
        .code(1)
        .stderr(predicate::str::contains("cannot read it: No such file"));
}

/// A mistyped key, on the command line or in the robot file: the error suggests the key meant,
/// as a dotted key to type; a key near none gets no guess.
#[test]
fn a_mistyped_key_is_answered_with_the_key_meant() {
    let robot = concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml");
    let said = |config: &Path, set: &[&str]| {
        let out = nxtbal()
            .args(["tune", "--quiet", "--config"])
            .arg(config)
            .args(set)
            .assert()
            .code(1)
            .get_output()
            .clone();
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let err = said(Path::new(robot), &["--set", "robot.tune.evaluatons=100"]);
    assert!(
        err.contains("did you mean `robot.tune.evaluations`?"),
        "{err}"
    );
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("robot.toml");
    let text = std::fs::read_to_string(robot).unwrap();
    assert!(text.contains("\nbody_mass_kg"));
    std::fs::write(&bad, text.replace("\nbody_mass_kg", "\nbody_mas_kg")).unwrap();
    let err = said(&bad, &[]);
    assert!(err.contains("did you mean `robot.body_mass_kg`?"), "{err}");
    let err = said(Path::new(robot), &["--set", "robot.tune.colour=1"]);
    assert!(
        err.contains("robot.tune.colour") && !err.contains("did you mean"),
        "{err}"
    );
}

#[test]
fn brick_info_on_the_virtual_brick() {
    let out = nxtbal()
        .args(["brick", "info", "--brick", "sim", "--json"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let json: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(json["name"], "NXT");
    assert_eq!(json["bluetooth_address"], "00:16:53:00:00:01");
    assert_eq!(json["firmware_version"], "1.29");
    assert_eq!(json["protocol_version"], "1.124");
    assert_eq!(json["battery_mv"], 8200);
    assert_eq!(json["free_flash_bytes"], 131072);
    nxtbal()
        .args([
            "brick",
            "info",
            "--brick",
            "sim",
            "--set",
            "virtual.battery_mv=7100",
            "--json",
        ])
        .assert()
        .success()
        .stdout(predicate::str::contains("\"battery_mv\":7100"));
}

#[test]
fn no_usb_brick_is_diagnosed_and_never_falls_back() {
    // This machine has no NXT on USB (usually no USB at all): the default fails and says why.
    nxtbal()
        .args(["brick", "info"])
        .assert()
        .code(1)
        .stderr(predicate::str::contains("--brick sim"));
    nxtbal()
        .args(["brick", "info", "--brick", "serial:/dev/x"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains(
            "use usb, usb:SERIAL, bt:AA:BB:CC:DD:EE:FF, bt:PATH, tcp:HOST:PORT or sim",
        ));
    nxtbal()
        .args(["brick", "serve"])
        .assert()
        .code(1)
        .stderr(predicate::str::contains("--sim"));
}

#[test]
fn brick_files_through_the_served_virtual_brick() {
    let (_server, addr) = common::serve_virtual_brick();
    let brick = format!("tcp:{addr}");
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("notes.txt");
    let text: String = (0..50).map(|i| format!("line {i}\n")).collect();
    std::fs::write(&file, &text).unwrap();
    let run = |args: &[&str]| nxtbal().args(args).args(["--brick", &brick]).assert();
    run(&["brick", "push", file.to_str().unwrap()]).success();
    run(&["brick", "ls"])
        .success()
        .stdout(predicate::str::contains(format!(
            "notes.txt  {}",
            text.len()
        )));
    let out = dir.path().join("out");
    std::fs::create_dir(&out).unwrap();
    run(&["brick", "pull", "notes.txt", "--to", out.to_str().unwrap()]).success();
    assert_eq!(
        std::fs::read_to_string(out.join("notes.txt")).unwrap(),
        text
    );
    run(&[
        "brick",
        "pull",
        "../escape.txt",
        "--to",
        out.to_str().unwrap(),
    ])
    .code(1);
    run(&["brick", "rm", "notes.txt"]).success();
    run(&["brick", "rm", "notes.txt"])
        .code(1)
        .stderr(predicate::str::contains("file not found"));
    run(&[
        "brick",
        "push",
        file.to_str().unwrap(),
        "--as",
        "a_name_that_is_far_too_long.txt",
    ])
    .code(1)
    .stderr(predicate::str::contains("a_name_that_is_far_too_long.txt"));
}

#[test]
fn run_brick_names_a_missing_program_and_ignored_gains_before_recording() {
    let dir = tempfile::tempdir().unwrap();
    // The virtual brick's flash starts empty: nothing was deployed.
    nxtbal()
        .args(["run", "--brick", "sim", "--duration", "1", "--gains", "1,2"])
        .arg("--out")
        .arg(dir.path().join("run"))
        .assert()
        .failure()
        .stderr(predicate::str::contains("--gains is ignored"))
        .stderr(predicate::str::contains(
            "program nxtbal.rxe is not on the brick: the in-process virtual brick",
        ))
        .stderr(predicate::str::contains("nxtbal brick serve --sim"));
    assert!(!dir.path().join("run").join("run.csv").exists());
}

#[test]
fn template_is_refused_where_it_cannot_apply_naming_both_templates() {
    let dir = tempfile::tempdir().unwrap();
    let robot = concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml");
    // An LQR result: the servo template's five gains.
    nxtbal()
        .current_dir(dir.path())
        .args(["tune", "--config", robot, "--method", "lqr", "-q"])
        .args(["--out", "tuned"])
        .assert()
        .success();
    let result = dir.path().join("tuned").join("result.toml");
    let result = result.to_str().unwrap();
    // The same refusal wherever the result's gains meet another --template.
    for args in [
        &["run", "--brick", "sim", "--duration", "1"][..],
        &["run", "--sim", "--duration", "1"][..],
        &["deploy", "--dry-run"][..],
    ] {
        nxtbal()
            .current_dir(dir.path())
            .args(args)
            .args(["--result", result, "--template", "htway"])
            .assert()
            .failure()
            .stderr(predicate::str::contains(
                "holds 5 gains for the servo template, not for --template htway",
            ));
    }
    // Without a result the program on a brick is whatever was built: --template cannot apply.
    nxtbal()
        .current_dir(dir.path())
        .args([
            "run",
            "--brick",
            "sim",
            "--duration",
            "1",
            "--template",
            "servo",
        ])
        .assert()
        .code(2)
        .stderr(predicate::str::contains(
            "--template servo: the program on the brick runs the template it was built with",
        ));
    // The host loop computes the seed's law only.
    nxtbal()
        .current_dir(dir.path())
        .args(["run", "--brick", "sim", "--host-loop", "--duration", "1"])
        .args(["--gains", "1,2,3,4,5", "--template", "servo"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains(
            "--host-loop computes the seed's law on the host",
        ));
}

/// `brick serve --sim` with stdin and stderr piped, `extra` arguments after the listen address:
/// the server, its address, its stdin and its log's lines.
fn serve_with_stdin(
    extra: &[&str],
) -> (
    common::KillOnDrop,
    String,
    std::process::ChildStdin,
    std::sync::mpsc::Receiver<String>,
) {
    use std::io::BufRead;
    let served = common::serve_virtual_brick_piped(std::path::Path::new("."), extra, true, true);
    let (server, addr) = (served.server, served.addr);
    let (stdin, stderr) = (served.stdin.unwrap(), served.stderr.unwrap());
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    (server, addr, stdin, rx)
}

/// The next log line that contains `what`, within 10 s.
fn log_line(log: &std::sync::mpsc::Receiver<String>, what: &str) -> String {
    let until = std::time::Instant::now() + std::time::Duration::from_secs(10);
    loop {
        let left = until.saturating_duration_since(std::time::Instant::now());
        match log.recv_timeout(left) {
            Ok(line) if line.contains(what) => return line,
            Ok(_) => {}
            Err(e) => panic!("no log line with {what:?}: {e}"),
        }
    }
}

#[test]
fn brick_serve_stdin_presses_the_touch_sensor() {
    use nxtbal::nxt::brick::Brick;
    use nxtbal::nxt::protocol::{SensorMode, SensorType};
    use nxtbal::nxt::tcp::TcpTransport;
    use std::io::Write;
    use std::time::{Duration, Instant};
    let (_server, addr, mut stdin, log) = serve_with_stdin(&["--set", "virtual.touch_port=2"]);
    let t = TcpTransport::connect(&addr.parse().unwrap(), Duration::from_secs(2)).unwrap();
    let mut brick = Brick::new(Box::new(t));
    brick
        .set_input_mode(1, SensorType::Switch, SensorMode::Boolean)
        .unwrap();
    // The boolean reading once the input module has valid data again (c_input.c: SET INPUT MODE
    // marks the port invalid for a while).
    let mut boolean = |want: i16| {
        let until = Instant::now() + Duration::from_secs(5);
        loop {
            let v = brick.get_input_values(1).unwrap();
            if v.valid && v.scaled == want {
                return v;
            }
            assert!(Instant::now() < until, "never read {want}: {v:?}");
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    // Released, A/D 1023 (nothing pulls the input down): c_input.c, cInputCalcSensorValue,
    // BOOLEANMODE: 1023 > THRESHOLD_FALSE (1023 * 45 / 100 = 460), so FALSE.
    assert_eq!(boolean(0).raw_adc, 1023);
    writeln!(stdin, "press").unwrap();
    assert!(log_line(&log, "stdin:").contains("the touch sensor on port 2 pressed"));
    // Held, A/D 183 (the switch pulls the input low): 183 < THRESHOLD_TRUE (1023 * 55 / 100 =
    // 562), so TRUE.
    assert_eq!(boolean(1).raw_adc, 183);
    writeln!(stdin, "release").unwrap();
    assert!(log_line(&log, "stdin:").contains("the touch sensor on port 2 released"));
    assert_eq!(boolean(0).raw_adc, 1023);
    writeln!(stdin, "push it").unwrap();
    assert!(log_line(&log, "stdin:").contains("\"push it\" is not a command"));

    // A brick with no touch sensor says so and serves on.
    let (_plain, addr, mut stdin, log) = serve_with_stdin(&[]);
    writeln!(stdin, "press").unwrap();
    assert!(log_line(&log, "stdin:").contains("the brick has no touch sensor"));
    let t = TcpTransport::connect(&addr.parse().unwrap(), Duration::from_secs(2)).unwrap();
    assert!(Brick::new(Box::new(t)).get_battery_level_mv().is_ok());
}
