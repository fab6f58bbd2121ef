//! What users of a Rust CLI expect: completions that bash parses, a man page, exit status 2 for
//! bad values naming the argument, a quiet end on a closed pipe, and `--trace`.

use assert_cmd::Command;
use predicates::prelude::*;
use std::io::{BufRead, BufReader};
use std::process::Stdio;

fn nxtbal() -> Command {
    let mut c = Command::cargo_bin("nxtbal").unwrap();
    c.env_remove("NXTBAL_BRICK");
    c
}

#[test]
fn the_bash_completion_script_parses() {
    let script = nxtbal()
        .args(["completions", "bash"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let text = String::from_utf8(script).unwrap();
    assert!(
        text.contains("motor-test") && text.contains("--trace"),
        "{text}"
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nxtbal.bash");
    std::fs::write(&path, &text).unwrap();
    let out = std::process::Command::new("bash")
        .arg("-n")
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for shell in ["zsh", "fish", "powershell"] {
        nxtbal().args(["completions", shell]).assert().success();
    }
}

#[test]
fn the_man_page_is_roff_with_its_title_and_subcommands() {
    let out = nxtbal()
        .arg("man")
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let text = String::from_utf8(out).unwrap();
    assert!(
        text.lines().any(|l| l.starts_with(".TH nxtbal 1")),
        "{text}"
    );
    assert!(text.contains("motor\\-test") || text.contains("motor-test"));
}

#[test]
#[ignore = "needs man (apt-get install man-db)"]
fn man_renders_the_man_page() {
    let out = nxtbal()
        .arg("man")
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let mut child = std::process::Command::new("man")
        .args(["-l", "-"])
        .env("MANPAGER", "cat")
        .env("MANWIDTH", "80")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("man is installed (apt-get install man-db)");
    use std::io::Write;
    child.stdin.take().unwrap().write_all(&out).unwrap();
    let rendered = child.wait_with_output().unwrap();
    let page = String::from_utf8_lossy(&rendered.stdout);
    assert!(page.contains("NAME") && page.contains("SYNOPSIS"), "{page}");
}

#[test]
fn bad_values_exit_2_naming_the_argument() {
    let cases: [(&[&str], &str); 7] = [
        (&["run", "--sim", "--gains", "1,x"], "--gains"),
        (&["deploy", "--dry-run", "--gains", "19800,abc"], "--gains"),
        (
            &["run", "--sim", "--gains", "1,1", "--duration", "0"],
            "--duration",
        ),
        (&["motor-test", "--brick", "sim", "--port", "Z"], "--port"),
        (&["deploy", "--dry-run", "--template", "nope"], "--template"),
        (&["run", "--sim", "--template", "nope"], "--template"),
        (&["brick", "info", "--brick", "usb:zz"], "--brick"),
    ];
    for (args, name) in cases {
        nxtbal()
            .args(args)
            .assert()
            .code(2)
            .stderr(predicate::str::contains(name));
    }
    // From the environment, the same check.
    nxtbal()
        .args(["brick", "info"])
        .env("NXTBAL_BRICK", "bogus")
        .assert()
        .code(2)
        .stderr(predicate::str::contains("--brick").and(predicate::str::contains("bogus")));
}

#[test]
fn the_default_brick_comes_from_the_environment_or_the_config() {
    nxtbal()
        .args(["brick", "info", "--json"])
        .env("NXTBAL_BRICK", "sim")
        .assert()
        .success()
        .stdout(predicate::str::contains("\"link\":\"sim\""));
    nxtbal()
        .args(["brick", "info", "--json", "--set", "brick.default=\"sim\""])
        .assert()
        .success()
        .stdout(predicate::str::contains("\"link\":\"sim\""));
    nxtbal()
        .args(["brick", "info", "--set", "brick.default=\"floppy\""])
        .assert()
        .code(1)
        .stderr(predicate::str::contains("brick.default").and(predicate::str::contains("floppy")));
}

#[test]
fn a_closed_pipe_ends_quietly() {
    let mut child = std::process::Command::new(assert_cmd::cargo::cargo_bin("nxtbal"))
        .args(["tune", "--set", "tune.evaluations=200", "--out"])
        .arg(tempfile::tempdir().unwrap().path())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // `| head -1`: read one line, then close the pipe.
    let mut first = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    assert!(first.starts_with("nxtbal tune:"), "{first}");
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!stderr.contains("Broken pipe"), "{stderr}");
    assert_eq!(out.status.code(), Some(141), "{stderr}");
}

#[test]
fn trace_prints_one_line_per_telegram_with_its_name() {
    let out = nxtbal()
        .args(["brick", "info", "--brick", "sim", "--trace", "-"])
        .assert()
        .success()
        .get_output()
        .clone();
    let trace = String::from_utf8(out.stderr).unwrap();
    // Every subcommand first says which config it used; the rest is the trace.
    let lines: Vec<&str> = trace
        .lines()
        .filter(|l| !l.starts_with("config: "))
        .collect();
    // brick info asks three things (protocol reference §3: 0x9B, 0x88, and direct 0x0B), each a
    // request and a reply.
    let expected = [
        "> 01 9b  GET DEVICE INFO",
        "< 02 9b 00 ",
        "> 01 88  GET FIRMWARE VERSION",
        "< 02 88 00 ",
        "> 00 0b  GET BATTERY LEVEL",
        "< 02 0b 00 ",
    ];
    assert_eq!(lines.len(), expected.len(), "{trace}");
    for (line, want) in lines.iter().zip(expected) {
        let (time, rest) = line.split_once(' ').unwrap();
        assert!(time.parse::<f64>().is_ok(), "{line}");
        assert!(rest.starts_with(want), "{line} should start with {want}");
    }
    assert!(
        lines[5].ends_with("GET BATTERY LEVEL reply: success"),
        "{trace}"
    );
    // stdout is untouched by the trace.
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert!(stdout.starts_with("name "), "{stdout}");
}

#[test]
fn brick_ls_and_list_speak_json() {
    let out = nxtbal()
        .args(["brick", "ls", "--brick", "sim", "--json"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(v, serde_json::json!([]));
    let out = nxtbal()
        .args(["brick", "list", "--json"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert!(v["usb"].is_array(), "{v}");
}

#[test]
fn the_udev_rule_is_built_in_and_the_push_to_sim_warns() {
    nxtbal()
        .args(["brick", "udev-rule"])
        .assert()
        .success()
        .stdout(predicate::str::contains(r#"ATTR{idVendor}=="0694""#));
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a.txt");
    std::fs::write(&file, b"hello").unwrap();
    nxtbal()
        .args(["brick", "push", "--brick", "sim"])
        .arg(&file)
        .assert()
        .success()
        .stderr(predicate::str::contains("brick serve --sim"));
}

#[test]
fn a_run_on_a_brick_writes_its_plot_and_a_verdict() {
    let dir = tempfile::tempdir().unwrap();
    let out = nxtbal()
        .args(["run", "--brick", "sim", "--host-loop", "--gains", "3,0.3"])
        .args(["--set", "deploy.loop_period_ms=20"])
        .args(["--duration", "0.5", "--json", "--out"])
        .arg(dir.path())
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let j: serde_json::Value = serde_json::from_slice(&out).unwrap();
    // The host loop never ends by itself: the verdict says it ran the whole time.
    assert!(
        j["verdict"]
            .as_str()
            .unwrap()
            .starts_with("ran the whole 0.5"),
        "{j}"
    );
    // The period the loop runs at, as the config deploys it (issue 10: `run --json` reports it).
    assert_eq!(j["loop_period_ms"], 20, "{j}");
    assert!(dir.path().join("run.png").is_file());
    let svg = std::fs::read_to_string(dir.path().join("run.svg")).unwrap();
    assert!(svg.contains("raw gyro (counts)"), "{svg}");
}
