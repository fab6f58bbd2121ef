//! The bench subcommands store what they measure: gyro-idle's three figures, motor-test's motor
//! constants on a robot file; an empty sensor port is refused from the command line.

use assert_cmd::Command;
use nxtbal::io::config::Config;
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

#[test]
fn gyro_idle_write_config_stores_the_noise_drift_and_ema_weight_it_printed() {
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
