//! `deploy` end to end: generation, the real nbc, upload to the virtual brick, and the failure
//! paths (missing nbc, full flash, compile errors, link faults, bad read-back), plus the on-brick
//! capture pieces.
//!
//! Tests that need nbc are `#[ignore = "needs nbc (apt-get install nbc)"]`: a plain `cargo test`
//! lists them as ignored; `cargo test -- --include-ignored` runs them.

use assert_cmd::Command;
use nxtbal::config::{Config, TemplateKind};
use nxtbal::nxc::generate::{
    balance_program, gyro_idle_program, motor_test_program, GainSource, GyroIdleSpec, MotorTestSpec,
};
use nxtbal::nxc::nbc::{check_rxe, Nbc, NbcError};
use nxtbal::nxc::upload::{install, parse_gyro_idle_csv, run_capture, Capture, InstallError};
use nxtbal::nxt::brick::Brick;
use nxtbal::nxt::clock::Clock;
use nxtbal::nxt::transport::{Transport, TransportError};
use nxtbal::virtual_brick::{Firmware, VirtualBrick};
use predicates::prelude::*;

mod common;
use common::nbc;
use std::sync::{Arc, Mutex};
use std::time::Duration;

const NOW: &str = "2024-05-01T12:00:00Z";

fn nxtbal() -> Command {
    Command::cargo_bin("nxtbal").unwrap()
}

fn compile_balance(nbc: &Nbc, kind: TemplateKind, gains: &[f64]) -> Vec<u8> {
    let p = balance_program(
        kind,
        gains,
        &GainSource::CommandLine,
        &nxtbal::nxc::generate::ProgramSpec::from_config(&Config::seed()),
        NOW,
    )
    .unwrap_or_else(|e| panic!("{kind:?} {gains:?}: {e}"));
    let c = nbc
        .compile(&p.source, "test.nxc")
        .unwrap_or_else(|e| panic!("{kind:?} {gains:?}: {e}\n{}", p.source));
    check_rxe(&c.rxe).unwrap();
    c.rxe
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn both_templates_compile_for_several_gain_sets() {
    let nbc = nbc();
    for gains in [
        [19800.0, 630.0],
        [-1e20, 1e-20],
        [300.25, -20.125],
        [0.1, 1.0 / 3.0],
        [1234567.891, 0.000123],
    ] {
        compile_balance(&nbc, TemplateKind::Seed, &gains);
    }
    for gains in [
        [7.5, 1.15, 0.07, 0.1],
        [15.0, 0.8, 0.12, 0.08],
        [-1e20, 1e-30, -0.5, 3.0e38],
    ] {
        compile_balance(&nbc, TemplateKind::Htway, &gains);
    }
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn the_logging_programs_compile() {
    let nbc = nbc();
    let g = gyro_idle_program(&GyroIdleSpec::default(), NOW).unwrap();
    check_rxe(&nbc.compile(&g.source, "gyro_idle.nxc").unwrap().rxe).unwrap();
    let m = motor_test_program(&MotorTestSpec::default(), NOW).unwrap();
    check_rxe(&nbc.compile(&m.source, "motor_test.nxc").unwrap().rxe).unwrap();
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn compile_errors_come_back_with_their_line() {
    let nbc = nbc();
    let broken = "task main() {\n  int x = 1;\n  x = y + 2;\n  Wait(10);\n  foo(;\n}\n";
    let e = nbc.compile(broken, "broken.nxc").unwrap_err();
    let errors = e.diagnostics();
    assert!(matches!(e, NbcError::Compile { .. }), "{e}");
    assert_eq!(errors[0].line, Some(3), "{errors:?}");
    assert!(
        errors[0].message.contains("Undefined Identifier y"),
        "{errors:?}"
    );
    assert_eq!(errors[0].file, "broken.nxc");
    assert!(errors.iter().any(|d| d.line == Some(5)), "{errors:?}");
    let msg = e.to_string();
    assert!(msg.contains("broken.nxc line 3"), "{msg}");
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn upload_to_the_virtual_brick_reads_back_identical() {
    let nbc = nbc();
    let rxe = compile_balance(&nbc, TemplateKind::Seed, &[19800.0, 630.0]);
    let vb = VirtualBrick::new(&Config::seed().virtual_brick);
    let fw = vb.shared();
    let mut brick = Brick::new(Box::new(vb));
    let done = install(&mut brick, "nxtbal.rxe", &rxe, &mut |_, _, _| {}).unwrap();
    assert!(done.verified);
    assert_eq!(done.bytes, rxe.len());
    assert_eq!(
        fw.lock().unwrap().flash().contents("nxtbal.rxe").unwrap(),
        &rxe[..]
    );
    let back = brick.download("nxtbal.rxe", &mut |_, _| {}).unwrap();
    assert_eq!(back, rxe);
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn cli_deploys_to_the_virtual_brick_and_keeps_its_files() {
    let dir = tempfile::tempdir().unwrap();
    let out = nxtbal()
        .args([
            "deploy",
            "--gains",
            "19800,630",
            "--brick",
            "sim",
            "--json",
            "--run",
        ])
        .arg("--out")
        .arg(dir.path())
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let j: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(j["program"], "nxtbal.rxe");
    assert_eq!(j["verified"], true);
    assert_eq!(j["started"], true);
    let rxe = std::fs::read(dir.path().join("nxtbal.rxe")).unwrap();
    assert_eq!(j["bytes"].as_u64().unwrap() as usize, rxe.len());
    let nxc = std::fs::read_to_string(dir.path().join("nxtbal.nxc")).unwrap();
    assert!(nxc.contains("K1 = 19800.0;") && nxc.contains("Gains from --gains"));
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn cli_deploys_a_tune_result_with_its_hash() {
    let dir = tempfile::tempdir().unwrap();
    nxtbal()
        .args(["tune", "--quiet", "--set", "tune.evaluations=200", "--out"])
        .arg(dir.path())
        .assert()
        .success();
    let result = dir.path().join("result.toml");
    nxtbal()
        .args(["deploy", "--dry-run", "--name", "bal.rxe", "--result"])
        .arg(&result)
        .arg("--out")
        .arg(dir.path())
        .assert()
        .success();
    let nxc = std::fs::read_to_string(dir.path().join("bal.nxc")).unwrap();
    assert!(
        nxc.contains("Gains from result") && nxc.contains("sha256"),
        "{nxc}"
    );
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn a_dry_run_keeps_the_source_and_the_program_and_says_where() {
    let dir = tempfile::tempdir().unwrap();
    let out = nxtbal()
        .current_dir(dir.path())
        .args(["deploy", "--dry-run", "--gains", "19800,630"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let text = String::from_utf8(out).unwrap();
    let kept = text
        .lines()
        .find_map(|l| l.strip_prefix("kept "))
        .unwrap_or_else(|| panic!("no 'kept' line in {text}"));
    let (nxc, rxe) = kept.split_once(" and ").unwrap();
    assert!(
        nxc.starts_with("nxtbal-out/deploy-") && nxc.ends_with("nxtbal.nxc"),
        "{kept}"
    );
    let source = std::fs::read_to_string(dir.path().join(nxc)).unwrap();
    assert!(source.contains("K1 = 19800.0;"), "{source}");
    check_rxe(&std::fs::read(dir.path().join(rxe)).unwrap()).unwrap();
}

#[test]
fn a_missing_nbc_names_the_package() {
    nxtbal()
        .args(["deploy", "--gains", "19800,630", "--dry-run", "--set"])
        .arg("deploy.nbc_path=\"/nonexistent/bin/nbc\"")
        .assert()
        .failure()
        .stderr(predicate::str::contains("apt-get install nbc"))
        .stderr(predicate::str::contains("/nonexistent/bin/nbc"));
}

#[test]
fn cli_rejects_bad_names_and_gain_counts() {
    nxtbal()
        .args([
            "deploy",
            "--gains",
            "1,2",
            "--dry-run",
            "--name",
            "far_too_long_name.rxe",
        ])
        .assert()
        .failure()
        .stderr(predicate::str::contains("19 characters"));
    nxtbal()
        .args([
            "deploy",
            "--gains",
            "1,2",
            "--template",
            "htway",
            "--dry-run",
        ])
        .assert()
        .failure()
        .stderr(predicate::str::contains("takes 4 gains"));
    nxtbal()
        .args(["deploy", "--dry-run"])
        .assert()
        .failure()
        .stderr(predicate::str::contains("--gains K1,K2"));
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn cli_full_flash_says_bytes_needed_and_free() {
    nxtbal()
        .args(["deploy", "--gains", "19800,630", "--brick", "sim"])
        .args(["--set", "virtual.flash_bytes=1000"])
        .assert()
        .failure()
        .stderr(
            predicate::str::is_match(r"needs \d+ bytes but the brick has only 1000 bytes").unwrap(),
        );
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn full_flash_leaves_nothing_half_written() {
    let nbc = nbc();
    let rxe = compile_balance(&nbc, TemplateKind::Seed, &[19800.0, 630.0]);
    let mut config = Config::seed().virtual_brick;
    config.flash_bytes = (rxe.len() + 100) as u32;
    let vb = VirtualBrick::new(&config);
    let fw = vb.shared();
    // An older, smaller program under the same name and a file that fills the flash.
    fw.lock()
        .unwrap()
        .flash_mut()
        .put("nxtbal.rxe", b"old")
        .unwrap();
    fw.lock()
        .unwrap()
        .flash_mut()
        .put("data.csv", &[0u8; 600])
        .unwrap();
    let mut brick = Brick::new(Box::new(vb));
    let e = install(&mut brick, "nxtbal.rxe", &rxe, &mut |_, _, _| {}).unwrap_err();
    assert!(matches!(e, InstallError::NoSpace { .. }), "{e}");
    assert!(
        e.to_string()
            .contains(&format!("needs {} bytes", rxe.len())),
        "{e}"
    );
    // Nothing was touched: the old copy is still whole.
    assert_eq!(
        fw.lock().unwrap().flash().contents("nxtbal.rxe").unwrap(),
        b"old"
    );
}

/// Passes telegrams to the virtual brick; from telegram `fail_from` on, the link is dead.
struct DroppingLink {
    inner: VirtualBrick,
    sent: usize,
    fail_from: usize,
}

impl Transport for DroppingLink {
    fn send(&mut self, telegram: &[u8]) -> Result<(), TransportError> {
        self.sent += 1;
        if self.sent > self.fail_from {
            return Err(TransportError::Disconnected);
        }
        self.inner.send(telegram)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Vec<u8>, TransportError> {
        if self.sent > self.fail_from {
            return Err(TransportError::Disconnected);
        }
        self.inner.recv(timeout)
    }
    fn describe(&self) -> String {
        "dropping".into()
    }
}

/// Flips one data byte in the first READ reply.
struct CorruptingLink {
    inner: VirtualBrick,
    corrupted: bool,
}

impl Transport for CorruptingLink {
    fn send(&mut self, telegram: &[u8]) -> Result<(), TransportError> {
        self.inner.send(telegram)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Vec<u8>, TransportError> {
        let mut r = self.inner.recv(timeout)?;
        // READ reply: 0x02 0x82 status handle len_lo len_hi data...
        if !self.corrupted && r.len() > 10 && r[0] == 0x02 && r[1] == 0x82 && r[2] == 0 {
            r[10] ^= 0xFF;
            self.corrupted = true;
        }
        Ok(r)
    }
    fn describe(&self) -> String {
        "corrupting".into()
    }
}

/// A real program that runs until it is stopped (tests/vm/echo.nxc, compiled by nbc): the
/// captures below start it and stage what an on-brick program would leave.
const ECHO_RXE: &[u8] = include_bytes!("vm/fixtures/echo.rxe");

fn test_rxe(len: usize) -> Vec<u8> {
    let mut b = b"MindstormsNXT\0\x00\x06".to_vec();
    b.extend((0..len - 16).map(|i| (i * 13 % 256) as u8));
    b
}

#[test]
fn a_link_that_drops_mid_upload_gives_a_clear_error() {
    let rxe = test_rxe(2000);
    // GET DEVICE INFO, FIND FIRST, DELETE, OPEN WRITE, then ten 61-byte WRITEs.
    let vb = VirtualBrick::new(&Config::seed().virtual_brick);
    let mut brick = Brick::new(Box::new(DroppingLink {
        inner: vb,
        sent: 0,
        fail_from: 14,
    }));
    let e = install(&mut brick, "nxtbal.rxe", &rxe, &mut |_, _, _| {}).unwrap_err();
    match &e {
        InstallError::Upload {
            done_bytes,
            total_bytes,
            ..
        } => {
            assert_eq!(*total_bytes, 2000);
            assert!(*done_bytes > 0 && *done_bytes < 2000, "{done_bytes}");
        }
        other => panic!("unexpected {other}"),
    }
    let msg = e.to_string();
    assert!(
        msg.contains("of 2000 bytes") && msg.contains("deploy again"),
        "{msg}"
    );
    // Every fault point gives an error, never a panic or a false success.
    for n in 0..20 {
        let vb = VirtualBrick::new(&Config::seed().virtual_brick);
        let mut brick = Brick::new(Box::new(DroppingLink {
            inner: vb,
            sent: 0,
            fail_from: n,
        }));
        assert!(install(&mut brick, "nxtbal.rxe", &rxe, &mut |_, _, _| {}).is_err());
    }
}

#[test]
fn a_link_that_drops_before_verification_never_leaves_an_unverified_copy_silently() {
    let rxe = test_rxe(2000);
    // GET DEVICE INFO, FIND FIRST, DELETE, OPEN WRITE, 33 WRITEs, CLOSE: the 39th telegram is
    // the verification's OPEN READ.
    let link = |vb: &VirtualBrick| DroppingLink {
        inner: vb.another_link(),
        sent: 0,
        fail_from: 38,
    };
    let vb = VirtualBrick::new(&Config::seed().virtual_brick);
    let mut brick = Brick::new(Box::new(link(&vb)));
    let e = install(&mut brick, "nxtbal.rxe", &rxe, &mut |_, _, _| {}).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, InstallError::Unverified { .. }), "{msg}");
    assert!(
        msg.contains("an unverified copy of nxtbal.rxe remains")
            && e.left_on_brick() == Some("nxtbal.rxe"),
        "{msg}"
    );
    assert_eq!(vb.firmware().flash().contents("nxtbal.rxe"), Some(&rxe[..]));

    // With a way to reconnect, the copy is deleted.
    let vb = VirtualBrick::new(&Config::seed().virtual_brick);
    let mut brick = Brick::new(Box::new(link(&vb)));
    let e = nxtbal::nxc::upload::install_reconnecting(
        &mut brick,
        "nxtbal.rxe",
        &rxe,
        &mut |_, _, _| {},
        &mut || Some(Brick::new(Box::new(vb.another_link()))),
    )
    .unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("was deleted after reconnecting"), "{msg}");
    assert_eq!(vb.firmware().flash().contents("nxtbal.rxe"), None);
}

#[test]
fn a_failed_verification_deletes_the_bad_copy() {
    let rxe = test_rxe(1500);
    let vb = VirtualBrick::new(&Config::seed().virtual_brick);
    let fw = vb.shared();
    let mut brick = Brick::new(Box::new(CorruptingLink {
        inner: vb,
        corrupted: false,
    }));
    let e = install(&mut brick, "nxtbal.rxe", &rxe, &mut |_, _, _| {}).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, InstallError::Mismatch { .. }), "{msg}");
    assert!(
        msg.contains("at byte 4") && msg.contains("was deleted"),
        "{msg}"
    );
    assert!(fw.lock().unwrap().flash().contents("nxtbal.rxe").is_none());
}

/// A clock on the virtual brick that plays the part of the NXC program: after `polls` waits it
/// writes the CSV and ends the program, as the real program would.
struct ProgramEnds {
    firmware: Arc<Mutex<Firmware>>,
    inner: nxtbal::virtual_brick::SimClock,
    waits: Mutex<u32>,
    polls: u32,
    csv: &'static [u8],
}

impl Clock for ProgramEnds {
    fn now_s(&self) -> f64 {
        self.inner.now_s()
    }
    fn sleep_until_s(&self, t_s: f64) {
        self.inner.sleep_until_s(t_s);
        let mut w = self.waits.lock().unwrap();
        *w += 1;
        if *w == self.polls {
            let mut fw = self.firmware.lock().unwrap();
            fw.flash_mut().put("gyro_idle.csv", self.csv).unwrap();
            // STOP PROGRAM, no reply.
            fw.handle(&[0x80, 0x01]);
        }
    }
}

#[test]
fn a_capture_runs_waits_downloads_and_cleans_up() {
    let vb = VirtualBrick::new(&Config::seed().virtual_brick);
    let fw = vb.shared();
    let clock = ProgramEnds {
        firmware: fw.clone(),
        inner: vb.clock(),
        waits: Mutex::new(0),
        polls: 3,
        csv: b"0,600\r\n20,601\r\n40,599\r\n",
    };
    let mut brick = Brick::new(Box::new(vb));
    let rxe = ECHO_RXE.to_vec();
    let capture = Capture {
        program: "nxtbal_gyro.rxe",
        rxe: &rxe,
        csv_name: "gyro_idle.csv",
        timeout_s: 30.0,
        poll_period_s: 0.5,
        stop: None,
    };
    let csv = run_capture(&mut brick, &clock, &capture, &mut |_, _, _| {}).unwrap();
    let rows = parse_gyro_idle_csv(&csv).unwrap();
    assert_eq!(rows.len(), 3);
    assert_eq!(rows[1].tick_ms, 20);
    assert_eq!(rows[1].raw_counts, 601);
    let fw = fw.lock().unwrap();
    assert!(fw.flash().contents("nxtbal_gyro.rxe").is_none());
    assert!(fw.flash().contents("gyro_idle.csv").is_none());
    assert!(fw.program().is_none());
}

/// A clock on the virtual brick during whose first wait the program logs a record and a signal
/// arrives (the handler sets the stop flag).
struct SignalDuringRun<'a> {
    firmware: Arc<Mutex<Firmware>>,
    inner: nxtbal::virtual_brick::SimClock,
    stop: &'a std::sync::atomic::AtomicBool,
}

impl Clock for SignalDuringRun<'_> {
    fn now_s(&self) -> f64 {
        self.inner.now_s()
    }
    fn sleep_until_s(&self, t_s: f64) {
        self.inner.sleep_until_s(t_s);
        let mut fw = self.firmware.lock().unwrap();
        if fw.flash().contents("gyro_idle.csv").is_none() {
            fw.flash_mut().put("gyro_idle.csv", b"0,600\r\n").unwrap();
        }
        self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
    }
}

#[test]
fn a_stopped_capture_stops_the_program_and_keeps_its_records_on_the_brick() {
    let vb = VirtualBrick::new(&Config::seed().virtual_brick);
    let fw = vb.shared();
    let stop = std::sync::atomic::AtomicBool::new(false);
    let clock = SignalDuringRun {
        firmware: fw.clone(),
        inner: vb.clock(),
        stop: &stop,
    };
    let mut brick = Brick::new(Box::new(vb));
    let rxe = ECHO_RXE.to_vec();
    let capture = Capture {
        program: "nxtbal_gyro.rxe",
        rxe: &rxe,
        csv_name: "gyro_idle.csv",
        timeout_s: 30.0,
        poll_period_s: 0.5,
        stop: Some(&stop),
    };
    let started = clock.now_s();
    let e = run_capture(&mut brick, &clock, &capture, &mut |_, _, _| {}).unwrap_err();
    assert!(matches!(e, InstallError::Interrupted { .. }), "{e}");
    assert!(e.to_string().contains("gyro_idle.csv on the brick"), "{e}");
    assert_eq!(e.left_on_brick(), Some("gyro_idle.csv"));
    // At the poll after the signal, not after the 30 s timeout.
    assert!(clock.now_s() - started < 2.0, "{}", clock.now_s() - started);
    let fw = fw.lock().unwrap();
    assert!(fw.program().is_none(), "the program was stopped");
    assert!(fw.flash().contents("nxtbal_gyro.rxe").is_none());
    assert_eq!(
        fw.flash().contents("gyro_idle.csv"),
        Some(&b"0,600\r\n"[..])
    );
}

#[test]
fn a_capture_that_never_ends_times_out_and_is_stopped() {
    let vb = VirtualBrick::new(&Config::seed().virtual_brick);
    let fw = vb.shared();
    let clock = vb.clock();
    let mut brick = Brick::new(Box::new(vb));
    let rxe = ECHO_RXE.to_vec();
    let capture = Capture {
        program: "nxtbal_gyro.rxe",
        rxe: &rxe,
        csv_name: "gyro_idle.csv",
        timeout_s: 5.0,
        poll_period_s: 0.5,
        stop: None,
    };
    let e = run_capture(&mut brick, &clock, &capture, &mut |_, _, _| {}).unwrap_err();
    assert!(matches!(e, InstallError::Timeout { .. }), "{e}");
    assert!(e.to_string().contains("still running"), "{e}");
    let fw = fw.lock().unwrap();
    assert!(fw.program().is_none());
    assert!(fw.flash().contents("nxtbal_gyro.rxe").is_none());
}

/// The library's deploy workflow, as `deploy` and `run --brick sim --result R` call it: a
/// servo program built with nbc, installed with room for its flight record, read back.
#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn the_deploy_workflow_builds_and_installs_with_room_for_the_flight_record() {
    use nxtbal::workflows::deploy;
    let _ = nbc();
    let config = Config::nxtway();
    let gains = [-0.8, -40.1, -1.1, -3.3, -0.45];
    let program = balance_program(
        TemplateKind::Servo,
        &gains,
        &GainSource::CommandLine,
        &nxtbal::nxc::generate::ProgramSpec::from_config(&config),
        NOW,
    )
    .unwrap();
    let built = deploy::build(&program, "nxtbal.nxc", "").unwrap();
    check_rxe(&built.rxe).unwrap();
    assert_eq!(built.nxc, program.source);
    // The gains as the brick holds them: each the nearest 32-bit float.
    for (name, g) in ["K_THETA", "K_PSI", "K_THETA_DOT", "K_PSI_DOT", "K_I"]
        .iter()
        .zip(gains)
    {
        let c = built
            .constants
            .iter()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("{name} in {:?}", built.constants));
        assert_eq!(f64::from(c.1.on_brick), f64::from(g as f32), "{name}");
    }
    let flight = config
        .deploy
        .flight_file()
        .expect("the recorder is on by default");
    // A flash that holds the program but not its record beside it: refused before any upload.
    let mut small = config.virtual_brick.clone();
    small.flash_bytes = built.rxe.len() as u32 + flight.1 / 2;
    let vb = VirtualBrick::new(&small);
    let fw = vb.shared();
    let mut brick = Brick::new(Box::new(vb));
    let err = deploy::install(
        &mut brick,
        "nxtbal.rxe",
        &built,
        Some(flight),
        &mut |_, _, _| {},
        &mut || None,
    )
    .unwrap_err();
    assert!(
        matches!(err, InstallError::NoSpaceForFile { file_bytes, .. } if file_bytes == flight.1),
        "{err}"
    );
    assert!(fw.lock().unwrap().flash().contents("nxtbal.rxe").is_none());
    // Room for both: installed, verified, and on the brick byte for byte.
    let vb = VirtualBrick::new(&config.virtual_brick);
    let fw = vb.shared();
    let mut brick = Brick::new(Box::new(vb));
    let mut phases = Vec::new();
    let done = deploy::install(
        &mut brick,
        "nxtbal.rxe",
        &built,
        Some(flight),
        &mut |phase, _, _| {
            if phases.last() != Some(&phase) {
                phases.push(phase);
            }
        },
        &mut || None,
    )
    .unwrap();
    assert!(done.verified);
    assert_eq!(done.bytes, built.rxe.len());
    assert_eq!(
        phases,
        [
            nxtbal::nxc::upload::Phase::Upload,
            nxtbal::nxc::upload::Phase::Verify
        ]
    );
    assert_eq!(
        fw.lock().unwrap().flash().contents("nxtbal.rxe").unwrap(),
        &built.rxe[..]
    );
}

#[test]
fn the_deploy_workflow_names_a_missing_compiler() {
    let program = balance_program(
        TemplateKind::Seed,
        &[19800.0, 630.0],
        &GainSource::CommandLine,
        &nxtbal::nxc::generate::ProgramSpec::from_config(&Config::seed()),
        NOW,
    )
    .unwrap();
    let err =
        nxtbal::workflows::deploy::build(&program, "nxtbal.nxc", "/nonexistent/nbc").unwrap_err();
    assert!(matches!(err, NbcError::NoSuchFile { .. }), "{err}");
    assert!(err.to_string().contains("/nonexistent/nbc"), "{err}");
}
