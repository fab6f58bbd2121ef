//! `run --sim` on the realistic NXTway-GS robot.

mod common;

use common::load_robot;
use nxtbal::config::Config;
use nxtbal::control::program::ProgramGains;
use nxtbal::control::robust::RobotConfig;
use nxtbal::control::servo::{LqrDesign, ServoLqrSettings};
use nxtbal::model::Gains;
use nxtbal::workflows::run::robot::{run_robot, RobotRunOptions};

fn robot(file: &str) -> RobotConfig {
    load_robot(std::path::Path::new(&format!(
        "{}/data/{file}",
        env!("CARGO_MANIFEST_DIR")
    )))
    .unwrap()
}

fn servo_config() -> Config {
    let mut c = Config::seed();
    c.deploy.loop_period_ms = 4;
    c.run.overhead_ms = 1.0;
    c
}

#[test]
fn the_lqr_servo_stays_up_for_a_minute_with_the_default_gyro_and_survives_a_push() {
    for file in ["nxtway-gs.toml", "simplebalance-full.toml"] {
        let r = robot(file);
        let gains = ServoLqrSettings::default().design(&r.params).unwrap();
        let config = servo_config();
        let opts = RobotRunOptions {
            program: ProgramGains::Servo(gains.vector()),
            duration_s: 60.0,
            push_at_s: Some(30.0),
        };
        let report = run_robot(&r.params, &config, &opts, &mut |_| {});
        assert!(report.stayed_up, "{file}: {report:?}");
        assert!(report.rms_pitch_deg < 3.0, "{file}: {report:?}");
    }
}

#[test]
fn the_seeds_gains_on_the_seeds_robot_fail() {
    let r = robot("simplebalance-full.toml");
    let config = Config::seed();
    let opts = RobotRunOptions {
        program: ProgramGains::Seed(Gains::state_feedback(19800.0, 630.0)),
        duration_s: 60.0,
        push_at_s: None,
    };
    let report = run_robot(&r.params, &config, &opts, &mut |_| {});
    // The seed's huge gains saturate the power (bang-bang, the "jerky" motion) and lose the robot.
    assert!(!report.stayed_up, "{report:?}");
    assert!(
        report.saturated_fraction > 0.9 && report.power_reversals_per_s > 2.0,
        "{report:?}"
    );
}

#[test]
fn run_sim_on_the_robot_from_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let robot = concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml");
    let out = assert_cmd::Command::cargo_bin("nxtbal")
        .unwrap()
        .args([
            "run",
            "--sim",
            "--config",
            robot,
            "--duration",
            "20",
            "--push",
            "10",
            "--json",
            "--out",
        ])
        .arg(dir.path())
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let j: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(j["stayed_up"], true, "{j}");
    assert!(j["fell_at_s"].is_null());
    assert_eq!(j["loop_period_ms"], 4.0);
    assert!(dir.path().join("run.csv").is_file());
    assert_cmd::Command::cargo_bin("nxtbal")
        .unwrap()
        .args(["run", "--sim", "--config", robot, "--gains", "1,2,3"])
        .assert()
        .code(1)
        .stderr(predicates::str::contains("5 gains"));
}

#[test]
fn robust_pso_gains_stay_up_in_run_sim_on_both_robots() {
    use nxtbal::control::robust::{tune_robot, RobotMethod};
    for file in ["nxtway-gs.toml", "simplebalance-full.toml"] {
        let mut r = robot(file);
        // A small budget keeps the test quick; the CLI's default is larger.
        r.tune.evaluations = 300;
        r.tune.scenarios = 6;
        let tuned = tune_robot(&r, RobotMethod::Pso, true, &mut ()).unwrap();
        let gains = [
            tuned.k_f[0],
            tuned.k_f[1],
            tuned.k_f[2],
            tuned.k_f[3],
            tuned.k_i,
        ];
        let config = servo_config();
        let opts = RobotRunOptions {
            program: ProgramGains::Servo(gains),
            duration_s: 60.0,
            push_at_s: Some(30.0),
        };
        let report = run_robot(&r.params, &config, &opts, &mut |_| {});
        assert!(report.stayed_up, "{file}: {report:?}");
    }
}

#[test]
fn htway_with_its_published_gains_runs_on_the_robot() {
    let r = robot("nxtway-gs.toml");
    let mut config = servo_config();
    config.deploy.loop_period_ms = 8;
    let opts = RobotRunOptions {
        program: ProgramGains::Htway(config.deploy.htway_gains),
        duration_s: 20.0,
        push_at_s: None,
    };
    let report = run_robot(&r.params, &config, &opts, &mut |_| {});
    assert!(report.stayed_up, "{report:?}");
    // Zero gains: nothing holds it.
    let opts = RobotRunOptions {
        program: ProgramGains::Htway([0.0; 4]),
        duration_s: 20.0,
        push_at_s: None,
    };
    assert!(!run_robot(&r.params, &config, &opts, &mut |_| {}).stayed_up);
}

/// Issue 21 item 4: on the file's realistic rotor inertia (a 37 ms driven time constant, as a
/// real NXT motor's step test gives), HTWay's published gains and the servo LQR stay up at 4, 8,
/// 10 and 12 ms loops, as HTWay robots do; on the published Jm = 1e-5 kg m² HTWay's gains fall
/// at a 10 ms loop (control-reference §3a': the motor's fast mode goes unstable in the sampled
/// loop), which is why the file does not default to it.
#[test]
fn the_realistic_motor_holds_htway_and_the_lqr_servo_from_4_to_12_ms() {
    let r = robot("nxtway-gs.toml");
    assert_eq!(r.params.motor_inertia_kg_m2, 8.8e-4);
    let lqr = ServoLqrSettings::default().design(&r.params).unwrap();
    for period in [4, 8, 10, 12] {
        let mut config = servo_config();
        config.deploy.loop_period_ms = period;
        for program in [
            ProgramGains::Htway(config.deploy.htway_gains),
            ProgramGains::Servo(lqr.vector()),
        ] {
            let opts = RobotRunOptions {
                program,
                duration_s: 20.0,
                push_at_s: None,
            };
            let report = run_robot(&r.params, &config, &opts, &mut |_| {});
            assert!(report.stayed_up, "{period} ms, {program:?}: {report:?}");
            assert!(
                report.saturated_fraction < 0.05,
                "{period} ms, {program:?}: {report:?}"
            );
        }
    }
    let mut published = r.params;
    published.motor_inertia_kg_m2 = 1.0e-5;
    let mut config = servo_config();
    config.deploy.loop_period_ms = 10;
    let opts = RobotRunOptions {
        program: ProgramGains::Htway(config.deploy.htway_gains),
        duration_s: 20.0,
        push_at_s: None,
    };
    let report = run_robot(&published, &config, &opts, &mut |_| {});
    assert!(!report.stayed_up, "published Jm at 10 ms: {report:?}");
}

#[test]
fn run_sim_takes_the_gains_of_a_robot_tune() {
    let dir = tempfile::tempdir().unwrap();
    let robot = concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml");
    let tune = dir.path().join("tune");
    assert_cmd::Command::cargo_bin("nxtbal")
        .unwrap()
        .args([
            "tune", "--config", robot, "--method", "lqr", "--quiet", "--out",
        ])
        .arg(&tune)
        // The published design, on the published rotor inertia (the file's documented alternative).
        .args(["--set", "robot.motor_inertia_kg_m2=1.0e-5"])
        .assert()
        .success();
    let out = assert_cmd::Command::cargo_bin("nxtbal")
        .unwrap()
        .args([
            "run",
            "--sim",
            "--config",
            robot,
            "--duration",
            "10",
            "--json",
            "--result",
        ])
        .arg(tune.join("result.toml"))
        .arg("--out")
        .arg(dir.path().join("run"))
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let j: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(j["stayed_up"], true, "{j}");
    assert!(j["gains"].as_str().unwrap().contains("-34.1896"), "{j}");
}

/// `nxtbal` with `args`, its stdout parsed as JSON and its stderr.
fn nxtbal_json(args: &[&std::ffi::OsStr]) -> (serde_json::Value, String) {
    let out = assert_cmd::Command::cargo_bin("nxtbal")
        .unwrap()
        .args(args)
        .assert()
        .success()
        .get_output()
        .clone();
    (
        serde_json::from_slice(&out.stdout).unwrap(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `tune --method lqr` on the robot file `data/<file>` into `dir/tune`; the result's path.
fn tune_lqr(file: &str, dir: &std::path::Path) -> std::path::PathBuf {
    let robot = format!("{}/data/{file}", env!("CARGO_MANIFEST_DIR"));
    let tune = dir.join("tune");
    let args = [
        "tune", "--config", &robot, "--method", "lqr", "--json", "--out",
    ];
    let mut all: Vec<std::ffi::OsString> = args.iter().map(|a| a.into()).collect();
    all.push(tune.clone().into_os_string());
    if file == "nxtway-gs.toml" {
        // The published design, on the published rotor inertia (the file's documented
        // alternative to its measured-time-constant one).
        all.extend(["--set".into(), "robot.motor_inertia_kg_m2=1.0e-5".into()]);
    }
    let refs: Vec<&std::ffi::OsStr> = all.iter().map(|a| a.as_os_str()).collect();
    nxtbal_json(&refs);
    tune.join("result.toml")
}

/// `nxtbal <sub> --json --result R --out dir/<sub><n> <extra...>` on the base arguments `base`.
fn with_result(
    base: &[&str],
    result: &std::path::Path,
    out: std::path::PathBuf,
    extra: &[&str],
) -> (serde_json::Value, String) {
    let mut args: Vec<std::ffi::OsString> = base.iter().map(|a| a.into()).collect();
    args.extend([
        "--json".into(),
        "--result".into(),
        result.as_os_str().into(),
    ]);
    args.extend(["--out".into(), out.into_os_string()]);
    args.extend(extra.iter().map(|a| a.into()));
    let refs: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
    nxtbal_json(&refs)
}

#[test]
fn run_sim_result_runs_the_period_the_result_was_tuned_for_and_names_an_override() {
    let dir = tempfile::tempdir().unwrap();
    let result_path = tune_lqr("nxtway-gs.toml", dir.path());
    let result = nxtbal::config::result::TuneResult::load(&result_path).unwrap();
    // The robot file asks for a 4 ms loop; the result records it.
    assert_eq!(result.loop_period_ms, 4);
    assert_eq!(result.template, nxtbal::config::TemplateKind::Servo);
    assert_eq!(result.gains[1].name, "K_PSI");
    // The published NXTway-GS gain (control-reference §3c).
    assert!((result.gains[1].value + 34.1896).abs() < 1e-3);
    let run = |extra: &[&str]| {
        let out = dir.path().join(format!("run{}", extra.len()));
        with_result(
            &["run", "--sim", "--duration", "2"],
            &result_path,
            out,
            extra,
        )
    };
    let (j, stderr) = run(&[]);
    assert_eq!(j["loop_period_ms"], 4.0, "{j}");
    assert!(!stderr.contains("differs"), "{stderr}");
    let (j, stderr) = run(&["--set", "deploy.loop_period_ms=10"]);
    assert_eq!(j["loop_period_ms"], 10.0, "{j}");
    assert!(stderr.contains("deploy.loop_period_ms: 4 → 10"), "{stderr}");
    assert!(stderr.contains("tuned for the first value"), "{stderr}");
    // The virtual brick's world is its truth, which no tune reads: no note about it.
    let (_, stderr) = run(&["--set", "virtual.world=\"robot\""]);
    assert!(!stderr.contains("virtual.world"), "{stderr}");
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn deploy_result_ships_the_period_the_result_was_tuned_for() {
    let dir = tempfile::tempdir().unwrap();
    let result_path = tune_lqr("simplebalance-full.toml", dir.path());
    let result = nxtbal::config::result::TuneResult::load(&result_path).unwrap();
    let deploy = |extra: &[&str]| {
        let out = dir.path().join(format!("deploy{}", extra.len()));
        with_result(&["deploy", "--dry-run"], &result_path, out, extra)
    };
    let (j, _) = deploy(&[]);
    assert_eq!(j["template"], "servo", "{j}");
    assert_eq!(j["loop_period_ms"], u64::from(result.loop_period_ms), "{j}");
    let gains: Vec<f64> = serde_json::from_value(j["gains"].clone()).unwrap();
    assert_eq!(gains, result.gain_values());
    assert_eq!(j["differs_from_result"], serde_json::json!([]));
    let (j, stderr) = deploy(&["--set", "deploy.loop_period_ms=10"]);
    assert_eq!(j["loop_period_ms"], 10, "{j}");
    assert_eq!(
        j["differs_from_result"],
        serde_json::json!(["deploy.loop_period_ms: 4 → 10"])
    );
    assert!(stderr.contains("deploy.loop_period_ms: 4 → 10"), "{stderr}");
}

#[test]
fn run_sim_simulates_the_loop_period_deploy_ships() {
    let robot = concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml");
    let run = |period: &str| {
        let dir = tempfile::tempdir().unwrap();
        let out = assert_cmd::Command::cargo_bin("nxtbal")
            .unwrap()
            .args(["run", "--sim", "--config", robot])
            .args(["--set", &format!("deploy.loop_period_ms={period}")])
            .args([
                "--set",
                "run.overhead_ms=1.0",
                "--duration",
                "5",
                "--json",
                "--out",
            ])
            .arg(dir.path())
            .assert()
            .success()
            .get_output()
            .stdout
            .clone();
        let j: serde_json::Value = serde_json::from_slice(&out).unwrap();
        let rows = std::fs::read_to_string(dir.path().join("run.csv"))
            .unwrap()
            .lines()
            .count();
        (j, rows)
    };
    let (fast, fast_rows) = run("4");
    let (slow, slow_rows) = run("10");
    assert_eq!(fast["loop_period_ms"], 4.0, "{fast}");
    assert_eq!(slow["loop_period_ms"], 10.0, "{slow}");
    // One CSV row a loop (and a header): 5 s at 4 ms and at 10 ms.
    assert_eq!(fast_rows, 1 + 1250);
    assert_eq!(slow_rows, 1 + 500);
    // The same gains hold the robot less tightly at 10 ms: a larger RMS pitch (seen 0.22 deg at
    // 4 ms, 0.25 deg at 10 ms, on the file's rotor inertia).
    let rms = |j: &serde_json::Value| j["rms_pitch_deg"].as_f64().unwrap();
    assert!(rms(&slow) > rms(&fast), "{slow} vs {fast}");
}
