//! `nxtbal init`, `./nxtbal.toml` as the default config, and `--write-config` on a new file.

use assert_cmd::Command;
use nxtbal::config::Config;

fn nxtbal_in(dir: &std::path::Path) -> Command {
    let mut c = Command::cargo_bin("nxtbal").unwrap();
    c.current_dir(dir);
    c
}

#[test]
fn init_writes_the_template_refuses_to_overwrite_and_the_file_loads() {
    let dir = tempfile::tempdir().unwrap();
    nxtbal_in(dir.path()).args(["init"]).assert().success();
    let written = dir.path().join("nxtbal.toml");
    assert_eq!(Config::load(&written, &[]).unwrap(), Config::nxtway());
    let before = std::fs::read(&written).unwrap();
    nxtbal_in(dir.path())
        .args(["init", "--model", "seed"])
        .assert()
        .failure()
        .stderr(predicates::str::contains("already exists"));
    assert_eq!(std::fs::read(&written).unwrap(), before, "left as it was");
    nxtbal_in(dir.path())
        .args(["init", "seed.toml", "--model", "seed"])
        .assert()
        .success();
    let seed = dir.path().join("seed.toml");
    assert_eq!(Config::load(&seed, &[]).unwrap(), Config::seed());
    let text = std::fs::read_to_string(&seed).unwrap();
    assert!(text.contains("kind = \"seed\"") && text.contains("# The seed's SimpleBalance"));
}

#[test]
fn every_subcommand_uses_nxtbal_toml_in_the_current_folder_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    nxtbal_in(dir.path()).args(["init"]).assert().success();
    // On the embedded seed config `run --sim` needs gains; on the robot file it designs the
    // servo LQR, whose published psi gain is -34.1896 (control-reference §3c).
    // (on the published rotor inertia, the template's documented alternative).
    let out = nxtbal_in(dir.path())
        .args(["run", "--sim", "--duration", "1", "--json", "--out", "run"])
        .args(["--set", "robot.motor_inertia_kg_m2=1.0e-5"])
        .assert()
        .success()
        .stderr(predicates::str::contains("config: nxtbal.toml"))
        .get_output()
        .stdout
        .clone();
    let j: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert!(j["gains"].as_str().unwrap().contains("-34.1896"), "{j}");
    assert_eq!(j["loop_period_ms"], 4.0);
}

#[test]
fn write_config_creates_a_missing_file_from_the_template_and_keeps_its_comments() {
    let dir = tempfile::tempdir().unwrap();
    let gs = concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml");
    nxtbal_in(dir.path())
        .args(["calibrate", "--brick", "sim", "--config", gs])
        .args(["--write-config", "robot.toml"])
        .assert()
        .success();
    let text = std::fs::read_to_string(dir.path().join("robot.toml")).unwrap();
    // Every comment line of the template is still there, but for the commented `# [gyro]`
    // header, which is now the live table's (with its comment in the same column).
    for line in nxtbal::config::NXTWAY_CONFIG_TOML
        .lines()
        .filter(|l| l.starts_with('#'))
    {
        match line.strip_prefix("# [gyro]") {
            Some(rest) => assert!(text.contains(&format!("[gyro]  {rest}")), "{text}"),
            None => assert!(text.contains(line), "lost {line:?}"),
        }
    }
    let c = Config::load(&dir.path().join("robot.toml"), &[]).unwrap();
    let offset = c.gyro.and_then(|g| g.offset_counts).unwrap();
    // The virtual gyro rests at 599.6 counts ([virtual.gyro] offset_counts).
    assert!((offset - 599.6).abs() < 1.0, "{offset}");
}

#[test]
fn write_config_that_cannot_be_written_fails_before_the_motor_moves() {
    let dir = tempfile::tempdir().unwrap();
    nxtbal_in(dir.path())
        .args(["motor-test", "--brick", "sim", "--out", "mt"])
        .args(["--write-config", "no/such/folder/robot.toml"])
        .assert()
        .failure()
        .stderr(predicates::str::contains("no/such/folder/robot.toml"));
    // Nothing was recorded: the experiment never started.
    assert!(!dir.path().join("mt").join("motor_test.csv").exists());
}
