//! `deploy` and `run --brick` through the library, as a program that embeds nxtbal would call
//! them: the one gain policy ([`nxtbal::workflows::gains`]), the one build-and-install sequence
//! ([`nxtbal::workflows::deploy`]) and the run on a brick, judged
//! ([`nxtbal::workflows::run::brick::run`]), on an in-process virtual brick whose robot is a
//! hidden truth the workflows never read.
//!
//! Tests that need nbc are `#[ignore = "needs nbc (apt-get install nbc)"]`: a plain `cargo test`
//! lists them as ignored; `cargo test -- --include-ignored` runs them.

mod common;

use nxtbal::config::{Config, TemplateKind};
use nxtbal::control::program::ProgramGains;
use nxtbal::nxc::generate::{GainSource, ProgramSpec};
use nxtbal::nxt::brick::Brick;
use nxtbal::virtual_brick::VirtualBrick;
use nxtbal::workflows::gains::{resolve_gains, GainError, GainRequest};
use nxtbal::workflows::run::brick::{self as on_brick, BrickRunOptions, BrickRunPlan, Mode};
use std::path::Path;
use std::sync::atomic::AtomicBool;

const SHIPPED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml");

fn robot_file(sets: &[&str]) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::load(Path::new(SHIPPED), &sets).unwrap()
}

#[test]
fn the_gain_policy_names_its_source_and_refuses_what_cannot_apply() {
    let config = robot_file(&[]);
    // No gains given: the servo's default is the LQR designed on the robot file's own robot.
    let chosen = resolve_gains(Some(TemplateKind::Servo), GainRequest::Default, &config).unwrap();
    assert_eq!(chosen.template, TemplateKind::Servo);
    assert_eq!(chosen.source, GainSource::RobotDesign);
    let ProgramGains::Servo(k) = chosen.gains else {
        panic!("servo gains expected, got {:?}", chosen.gains)
    };
    // The servo law pushes back against a lean: the pitch gain's sign is that of the published
    // NXTway-GS design (K = [-0.86, -44.5, -1.1, -4.7, -0.44] in its sign convention).
    assert!(k[1] < 0.0 && k[3] < 0.0, "{k:?}");
    // On a seed file, the published NXTway-GS robot (the file has none).
    let seed = Config::seed();
    let chosen = resolve_gains(Some(TemplateKind::Servo), GainRequest::Default, &seed).unwrap();
    assert_eq!(chosen.source, GainSource::ServoDesign);
    // HTWay's default is the config's deploy.htway_gains.
    let chosen = resolve_gains(Some(TemplateKind::Htway), GainRequest::Default, &config).unwrap();
    assert_eq!(chosen.gains, ProgramGains::Htway(config.deploy.htway_gains));
    assert_eq!(chosen.source, GainSource::Config);
    // The seed's program has no default: only a tune gives its gains.
    assert!(matches!(
        resolve_gains(Some(TemplateKind::Seed), GainRequest::Default, &config),
        Err(GainError::NoDefault {
            template: TemplateKind::Seed
        })
    ));
    // Numbers are counted against the template's table (the servo takes five).
    let err = resolve_gains(
        Some(TemplateKind::Servo),
        GainRequest::Values(&[1.0, 2.0]),
        &config,
    )
    .unwrap_err();
    assert!(err.to_string().contains("servo"), "{err}");
}

#[test]
fn a_result_for_another_template_is_refused_naming_both() {
    let config = robot_file(&[]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("result.toml");
    let result = servo_result(&config, &path);
    let err = resolve_gains(
        Some(TemplateKind::Htway),
        GainRequest::Result {
            path: &path,
            result: &result,
        },
        &config,
    )
    .unwrap_err();
    match err {
        GainError::TemplateMismatch {
            holds,
            asked,
            count,
            ..
        } => assert_eq!(
            (holds, asked, count),
            (TemplateKind::Servo, TemplateKind::Htway, 5)
        ),
        other => panic!("expected a template mismatch, got {other}"),
    }
    // Without --template the result's own template, and the file's SHA-256 as provenance.
    let chosen = resolve_gains(
        None,
        GainRequest::Result {
            path: &path,
            result: &result,
        },
        &config,
    )
    .unwrap();
    let GainSource::ResultFile { sha256, .. } = &chosen.source else {
        panic!("{:?}", chosen.source)
    };
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(sha256, &sha256_of(&bytes));
}

/// A servo result (the robot file's LQR gains) written to `path`, and read back as the CLI does.
fn servo_result(config: &Config, path: &Path) -> nxtbal::config::result::TuneResult {
    let out = path.parent().unwrap();
    common::run_json(
        out,
        &[
            "tune",
            "--config",
            SHIPPED,
            "--method",
            "lqr",
            "--out",
            out.to_str().unwrap(),
            "--json",
            "-q",
        ],
    );
    let result = nxtbal::config::result::TuneResult::load(path).unwrap();
    assert_eq!(result.template, TemplateKind::Servo, "{config:?}");
    result
}

/// SHA-256, hex, straight from the `sha2` crate.
fn sha256_of(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn deploy_through_the_library_installs_the_program_byte_for_byte() {
    let config = robot_file(&[]);
    let chosen = resolve_gains(Some(TemplateKind::Servo), GainRequest::Default, &config).unwrap();
    let built = nxtbal::workflows::deploy::build_balancing(
        &chosen,
        &ProgramSpec::from_config(&config),
        "nxtbal.nxc",
        "2026-12-24T00:00:00Z",
    )
    .unwrap();
    // The gains as the brick holds them: the nearest 32-bit floats of the chosen ones.
    let ProgramGains::Servo(k) = chosen.gains else {
        panic!()
    };
    let on_brick: Vec<f32> = built
        .constants
        .iter()
        .filter(|(n, _)| TemplateKind::Servo.gains().iter().any(|g| g.name == n))
        .map(|(_, c)| c.on_brick)
        .collect();
    assert_eq!(on_brick, k.iter().map(|&v| v as f32).collect::<Vec<_>>());
    let vb = VirtualBrick::from_config(&config);
    let mut brick = Brick::new(Box::new(vb));
    let name = &config.deploy.program;
    let installed = nxtbal::workflows::deploy::install(
        &mut brick,
        name,
        &built,
        config.deploy.flight_file(),
        &mut |_, _, _| {},
        &mut || None,
    )
    .unwrap();
    assert!(installed.verified);
    let back = brick.download(name, &mut |_, _| {}).unwrap();
    assert_eq!(
        back, built.rxe,
        "the brick holds the .rxe nbc made, byte for byte"
    );
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn a_run_through_the_library_balances_a_hidden_robot_and_its_flight_record_tells_the_truth() {
    // The truth: the in-process brick's robot is 20 % heavier than the file believes, and is
    // pushed at 2 s. The workflows read only the belief (`config`); `truth` is the brick's.
    let config = robot_file(&[]);
    let heavier = config.virtual_robot().unwrap().body_mass_kg * 1.2;
    let truth = robot_file(&[
        "virtual.world=\"robot\"",
        &format!("virtual.robot.body_mass_kg={heavier}"),
        "virtual.pushes=[[2.0, 20.0]]",
    ]);
    let chosen = resolve_gains(Some(TemplateKind::Servo), GainRequest::Default, &config).unwrap();
    let vb = VirtualBrick::from_config(&truth);
    let (clock, fw) = (vb.clock(), vb.shared());
    let mut brick = Brick::new(Box::new(vb));
    on_brick::stage_in_process(&fw, &mut brick, &truth, &config, &chosen, None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let plan = BrickRunPlan {
        options: BrickRunOptions::from_config(
            &config,
            Mode::Program(config.deploy.program.clone()),
            6.0,
        )
        .unwrap(),
        flight_csv: Some(dir.path().join("flight.csv")),
        counts_per_deg_s: nxtbal::model::gyro::GyroParams::for_run(&config)
            .0
            .counts_per_deg_s,
        fall_time_ms: config.deploy.fall_time_ms,
    };
    let mut streamed = 0usize;
    let ran = on_brick::run(
        &plan,
        &mut brick,
        &clock,
        Some(&fw),
        &AtomicBool::new(false),
        &mut |_| {
            streamed += 1;
            Ok(())
        },
    )
    .unwrap();
    assert_eq!(ran.samples.len(), streamed);
    assert!(!ran.bench && ran.fault.is_none(), "{ran:?}");
    let flight = ran
        .flight
        .as_ref()
        .expect("the program keeps a flight record");
    assert!(dir.path().join("flight.csv").is_file());
    assert_eq!(ran.balance.source, "flight");
    let world = ran.world.expect("the brick stands in its robot world");
    // The truth, as the brick's world saw it: it stayed up, pushed and all.
    assert!(
        world.released_at_s.is_some() && world.fell_at_s.is_none(),
        "{world:?}"
    );
    assert!(ran.balance.stayed_up, "{:?}", ran.balance);
    // The program's loop period from its own ticks against the world's count of its writes to
    // the wheels (the firmware's 1 ms tick: within one tick over the run's ~1500 loops).
    let true_period = world.loop_period_ms.unwrap();
    assert!(
        (flight.summary.loop_period_ms - true_period).abs() < 0.05,
        "flight {} ms, world {true_period} ms",
        flight.summary.loop_period_ms
    );
    assert!(
        (true_period - f64::from(config.deploy.loop_period_ms)).abs() < 0.5,
        "{true_period}"
    );
    // The program's own pitch estimate (gyro integrated, EMA offset) against the true pitch: its
    // wobble about its mean, since it reads the 1 degree the robot stood at as a lean of -1.
    let (est, tru) = (flight.summary.rms_pitch_deg, world.rms_pitch_deg);
    assert!(
        tru > 0.0 && (est - tru).abs() < 0.1,
        "estimate {est}, truth {tru}"
    );
    assert!(ran.verdict.starts_with("ran the whole"), "{}", ran.verdict);
}
