//! The `servo` template (NXTway-GS servo controller): it compiles with the real nbc for several
//! gain sets, takes exactly 5 gains, and writes each gain as its exact 32-bit value.
//!
//! Tests that need nbc are `#[ignore = "needs nbc (apt-get install nbc)"]`: a plain `cargo test`
//! lists them as ignored; `cargo test -- --include-ignored` runs them.

use assert_cmd::Command;
use nxtbal::config::{Config, TemplateKind};
use nxtbal::nxc::generate::{balance_program, gain_names, GainSource, GenerateError, Program};
use nxtbal::nxc::nbc::check_rxe;
use predicates::prelude::*;

mod common;
use common::nbc;

const NOW: &str = "2024-05-01T12:00:00Z";

/// The published NXTway-GS servo gain KK (control-reference §3c).
const NXTWAY_GS_KK: [f64; 5] = [-0.8351, -34.1896, -1.2935, -2.8141, -0.4472];

fn servo(gains: &[f64]) -> Result<Program, GenerateError> {
    balance_program(
        TemplateKind::Servo,
        gains,
        &GainSource::CommandLine,
        &nxtbal::nxc::generate::ProgramSpec::from_config(&Config::seed()),
        NOW,
    )
}

/// The value of a constant's NXC expression as the brick computes it: a plain decimal, or
/// `nxtbal_pow2(m, e)` = m · 2^e.
fn expression_value(expr: &str) -> f64 {
    if let Some(args) = expr
        .strip_prefix("nxtbal_pow2(")
        .and_then(|r| r.strip_suffix(')'))
    {
        let (m, e) = args.split_once(", ").unwrap();
        let m: f64 = m.parse().unwrap();
        let e: i32 = e.parse().unwrap();
        m * 2f64.powi(e)
    } else {
        expr.parse().unwrap()
    }
}

const GAIN_SETS: [[f64; 5]; 6] = [
    NXTWAY_GS_KK,
    // nxtOSEK's balancer_param.c gains for the NXT standard tyre.
    [-0.834434, -38.1749, -1.0985, -3.55477, -0.44721],
    // Signs flipped, and mixed.
    [0.8351, 34.1896, 1.2935, 2.8141, 0.4472],
    // Large.
    [-1e20, 3.0e38, 123456789.123, -16777217.0, 1e10],
    // Tiny.
    [1e-20, -1e-30, 2.5e-12, -1e-7, 0.0000123],
    [0.0, -0.0, 0.0, 0.0, 0.0],
];

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn servo_compiles_for_several_gain_sets() {
    let nbc = nbc();
    for gains in GAIN_SETS {
        let p = servo(&gains).unwrap_or_else(|e| panic!("{gains:?}: {e}"));
        let c = nbc
            .compile(&p.source, "servo.nxc")
            .unwrap_or_else(|e| panic!("{gains:?}: {e}\n{}", p.source));
        assert!(c.warnings.is_empty(), "{gains:?}: {:?}", c.warnings);
        check_rxe(&c.rxe).unwrap();
    }
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn servo_compiles_at_4_ms_with_the_other_motor_sign() {
    let nbc = nbc();
    let mut config = Config::seed();
    config.deploy.loop_period_ms = 4;
    config.deploy.motor_sign = 1;
    config.deploy.gyro_ema_weight = 0.001;
    let p = balance_program(
        TemplateKind::Servo,
        &NXTWAY_GS_KK,
        &GainSource::ServoDesign,
        &nxtbal::nxc::generate::ProgramSpec::from_config(&config),
        NOW,
    )
    .unwrap();
    assert!(
        p.source.contains("#define LOOP_PERIOD_MS 4 "),
        "{}",
        p.source
    );
    check_rxe(&nbc.compile(&p.source, "servo.nxc").unwrap().rxe).unwrap();
}

#[test]
fn servo_rejects_a_wrong_gain_count() {
    for gains in [
        &NXTWAY_GS_KK[..4],
        &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0][..],
        &[][..],
    ] {
        let e = servo(gains).unwrap_err();
        let text = e.to_string();
        assert!(
            matches!(e, GenerateError::GainCount { expected: 5, .. }),
            "{text}"
        );
        assert!(text.contains("servo template takes 5 gains"), "{text}");
        assert!(
            text.contains("K_THETA,K_PSI,K_THETA_DOT,K_PSI_DOT,K_I"),
            "{text}"
        );
        assert!(text.contains(&format!("got {}", gains.len())), "{text}");
    }
}

#[test]
fn servo_rejects_unrepresentable_gains_by_name() {
    let e = servo(&[0.0, 0.0, 1e39, 0.0, 0.0]).unwrap_err();
    assert!(e.to_string().contains("K_THETA_DOT"), "{e}");
    let e = servo(&[0.0, 0.0, 0.0, 0.0, f64::INFINITY]).unwrap_err();
    assert!(e.to_string().contains("K_I"), "{e}");
}

#[test]
fn servo_source_holds_each_gain_exactly() {
    for gains in GAIN_SETS {
        let p = servo(&gains).unwrap();
        for (name, g) in gain_names(TemplateKind::Servo).iter().zip(gains) {
            let c = p.constant(name).unwrap();
            let single = g as f32;
            assert_eq!(c.on_brick.to_bits(), single.to_bits(), "{name} = {g}");
            let line = format!("  {name} = {};", c.expression);
            assert!(p.source.contains(&line), "{line} not in\n{}", p.source);
            let value = expression_value(&c.expression);
            assert_eq!(value, f64::from(single), "{name} = {g}: {}", c.expression);
        }
    }
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn cli_deploys_servo_with_the_design_gains_or_given_ones() {
    let out = Command::cargo_bin("nxtbal")
        .unwrap()
        .args(["deploy", "--template", "servo", "--dry-run", "--json"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(v["template"], "servo");
    let gains: Vec<f64> = serde_json::from_value(v["gains"].clone()).unwrap();
    assert_eq!(gains.len(), 5);
    // The NXTway-GS design with the 0.85 scale on the theta_dot gain.
    for (g, want) in gains
        .iter()
        .zip([-0.8351, -34.1896, -1.2935 * 0.85, -2.8141, -0.4472])
    {
        assert!((g - want).abs() < 1e-3, "{gains:?}");
    }
    assert_eq!(v["gains_on_brick"].as_array().unwrap().len(), 5);

    let dir = tempfile::tempdir().unwrap();
    Command::cargo_bin("nxtbal")
        .unwrap()
        .args(["deploy", "--template", "servo", "--dry-run", "--gains"])
        .arg("-0.8351,-34.1896,-1.2935,-2.8141,-0.4472")
        .arg("--out")
        .arg(dir.path())
        .assert()
        .success()
        .stderr(predicate::str::contains("4 ms"));
    let source = std::fs::read_to_string(dir.path().join("nxtbal.nxc")).unwrap();
    assert!(
        source.contains("Gains from --gains: K_THETA = -0.8351"),
        "{source}"
    );

    Command::cargo_bin("nxtbal")
        .unwrap()
        .args([
            "deploy",
            "--template",
            "servo",
            "--dry-run",
            "--gains",
            "1,2,3,4",
        ])
        .assert()
        .failure()
        .stderr(predicate::str::contains("takes 5 gains"));
}
