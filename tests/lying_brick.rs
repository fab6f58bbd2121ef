//! Issue 20 item 3: what a brick sends is checked before it is shown or stored. A lying brick
//! is either a fake one written here (a TCP server on 127.0.0.1 that speaks the nxt-server
//! protocol and answers with terminal escapes), a link wrapped around the virtual brick that
//! mangles one reply, or the virtual brick itself with hidden `[virtual]` values (`--set`)
//! that make its motor turn impossibly fast or its battery read 65,535 mV.

use assert_cmd::Command;
use nxtbal::config::Config;
use nxtbal::nxc::upload::{install, InstallError};
use nxtbal::nxt::brick::{Brick, BrickError};
use nxtbal::nxt::protocol::BrickStatus;
use nxtbal::nxt::tcp::{TcpAddr, TcpTransport};
use nxtbal::nxt::transport::{Transport, TransportError};
use nxtbal::virtual_brick::{Firmware, VirtualBrick};
use std::io::{Read, Write};
use std::net::TcpListener;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

mod common;

fn nxtbal() -> Command {
    Command::cargo_bin("nxtbal").unwrap()
}

/// What the fake brick puts in every name it reports: a screen clear, a window retitle, a BEL
/// and a right-to-left override.
const HOSTILE: &[u8] = b"\x1b[2J\x1b]0;x\x07\xe2\x80\xaeZ";

/// A fake brick on 127.0.0.1 that serves `sessions` clients one after the other: it answers the
/// handshake with `usb` and every reply-wanted request with its opcode's reply (zeros, status
/// OK), the device name, the file a listing finds and the running program being [`HOSTILE`].
fn hostile_brick(sessions: usize) -> (u16, std::thread::JoinHandle<()>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let t = std::thread::spawn(move || {
        for _ in 0..sessions {
            let Ok((mut s, _)) = listener.accept() else {
                return;
            };
            s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
            let mut b = [0u8; 1];
            if s.read_exact(&mut b).is_err() {
                continue;
            }
            s.write_all(b"usb").unwrap();
            let mut buf = [0u8; 64];
            loop {
                let n = match s.read(&mut buf) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => n,
                };
                let t = &buf[..n];
                if t.len() < 2 || t[0] & 0x80 != 0 {
                    continue;
                }
                let op = t[1];
                let len = nxtbal::nxt::protocol::expected_reply_len(op).unwrap_or(3);
                let mut r = vec![0u8; len];
                r[0] = 0x02;
                r[1] = op;
                let name_at = |r: &mut Vec<u8>, at: usize| {
                    r[at..at + HOSTILE.len()].copy_from_slice(HOSTILE);
                };
                match op {
                    // GET DEVICE INFO: the name at byte 3, then 131,072 bytes free.
                    0x9B => {
                        name_at(&mut r, 3);
                        r[29..33].copy_from_slice(&131_072u32.to_le_bytes());
                    }
                    0x88 => r[3..7].copy_from_slice(&[0x7C, 0x01, 0x1D, 0x01]),
                    0x0B => r[3..5].copy_from_slice(&8200u16.to_le_bytes()),
                    // FIND FIRST: handle 0, the name, 10 bytes.
                    0x86 => {
                        name_at(&mut r, 4);
                        r[24..28].copy_from_slice(&10u32.to_le_bytes());
                    }
                    // FIND NEXT: no more files.
                    0x87 => r[2] = 0x87,
                    _ => {}
                }
                if s.write_all(&r).is_err() {
                    break;
                }
            }
        }
    });
    (port, t)
}

#[test]
fn brick_info_and_ls_escape_what_the_brick_names() {
    let (port, server) = hostile_brick(2);
    let brick = format!("tcp:127.0.0.1:{port}");
    let dir = tempfile::tempdir().unwrap();
    for args in [["brick", "info"], ["brick", "ls"]] {
        let out = nxtbal()
            .current_dir(dir.path())
            .args(args)
            .args(["--brick", &brick])
            .timeout(Duration::from_secs(30))
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{args:?}: {out:?}");
        for bad in ['\u{1b}', '\u{7}', '\u{202e}'] {
            assert!(
                !stdout.contains(bad) && !String::from_utf8_lossy(&out.stderr).contains(bad),
                "{args:?} printed {bad:?} raw: {stdout}"
            );
        }
        // Escaped, not dropped: the user sees that the name is odd.
        assert!(
            stdout.contains(r"\u{1b}[2J\u{1b}]0;x\u{7}\u{202e}Z"),
            "{args:?}: {stdout}"
        );
    }
    server.join().unwrap();
}

/// A link that cuts the first OPEN READ reply (the verification's read-back: deploy opens
/// nothing else for reading) to its first `keep` bytes.
struct TruncatingLink {
    inner: Box<dyn Transport>,
    keep: usize,
    done: bool,
}

impl Transport for TruncatingLink {
    fn send(&mut self, telegram: &[u8]) -> Result<(), TransportError> {
        self.inner.send(telegram)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Vec<u8>, TransportError> {
        let mut r = self.inner.recv(timeout)?;
        if !self.done && r.len() == 8 && r[..3] == [0x02, 0x80, 0x00] {
            r.truncate(self.keep);
            self.done = true;
        }
        Ok(r)
    }
    fn max_telegram_len(&self) -> usize {
        self.inner.max_telegram_len()
    }
    fn describe(&self) -> String {
        "truncating".into()
    }
}

/// A program-shaped file (the RXE header, then filler) of `len` bytes.
fn test_rxe(len: usize) -> Vec<u8> {
    let mut b = b"MindstormsNXT\0\x00\x06".to_vec();
    b.extend((0..len - 16).map(|i| (i * 7 % 251) as u8));
    b
}

/// `run --brick` starts the program by START PROGRAM, which the brick refuses (0xC0, "data
/// contains out-of-range values", as the firmware answers a name it cannot find) once the copy
/// is gone.
fn can_start(link: Box<dyn Transport>, name: &str) -> Result<(), BrickError> {
    Brick::new(link).start_program(name)
}

#[test]
fn a_truncated_open_read_reply_closes_its_handle_and_the_copy_is_deleted() {
    let rxe = test_rxe(1200);
    let vb = VirtualBrick::new(&Config::seed().virtual_brick);
    let mut brick = Brick::new(Box::new(TruncatingLink {
        inner: Box::new(vb.another_link()),
        keep: 4,
        done: false,
    }));
    // No way to reconnect: the handle the cut reply carried is what frees the file.
    let e = install(&mut brick, "nxtbal.rxe", &rxe, &mut |_, _, _| {}).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, InstallError::Unverified { .. }), "{msg}");
    assert!(msg.contains("the unverified copy was deleted"), "{msg}");
    let fw = vb.firmware();
    assert_eq!(fw.flash().contents("nxtbal.rxe"), None);
    assert_eq!(
        fw.flash().open_handles(),
        0,
        "the cut reply's handle is closed"
    );
    drop(fw);
    let e = can_start(Box::new(vb.another_link()), "nxtbal.rxe").unwrap_err();
    assert_eq!(e.status(), Some(BrickStatus::IllegalValue), "{e}");
}

/// The served virtual brick on 127.0.0.1, for the tests that need a session to end.
struct Served {
    port: u16,
    firmware: Arc<Mutex<Firmware>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Served {
    fn start() -> Served {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let firmware = Arc::new(Mutex::new(Firmware::new(&Config::seed().virtual_brick)));
        let stop = Arc::new(AtomicBool::new(false));
        let (fw, st) = (firmware.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            nxtbal::virtual_brick::server::serve(listener, fw, st, |_| {}).unwrap();
        });
        Served {
            port,
            firmware,
            stop,
            thread: Some(thread),
        }
    }

    fn link(&self) -> Box<dyn Transport> {
        let addr = TcpAddr {
            host: "127.0.0.1".into(),
            port: self.port,
        };
        Box::new(TcpTransport::connect(&addr, Duration::from_secs(5)).unwrap())
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[test]
fn a_reply_cut_before_its_handle_is_freed_by_reconnecting_then_deleted() {
    let rxe = test_rxe(1200);
    let served = Served::start();
    let mut brick = Brick::new(Box::new(TruncatingLink {
        inner: served.link(),
        keep: 3,
        done: false,
    }));
    // Without a way to reconnect the file stays busy, and the error says how to remove it.
    let e = install(&mut brick, "nxtbal.rxe", &rxe, &mut |_, _, _| {}).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("an unverified copy of nxtbal.rxe remains")
            && e.left_on_brick() == Some("nxtbal.rxe"),
        "{msg}"
    );
    drop(brick);

    let served = Served::start();
    let mut brick = Brick::new(Box::new(TruncatingLink {
        inner: served.link(),
        keep: 3,
        done: false,
    }));
    let e = nxtbal::nxc::upload::install_reconnecting(
        &mut brick,
        "nxtbal.rxe",
        &rxe,
        &mut |_, _, _| {},
        &mut || Some(Brick::new(served.link())),
    )
    .unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, InstallError::Unverified { .. }), "{msg}");
    assert!(msg.contains("was deleted after reconnecting"), "{msg}");
    assert_eq!(
        served
            .firmware
            .lock()
            .unwrap()
            .flash()
            .contents("nxtbal.rxe"),
        None
    );
    let e = can_start(served.link(), "nxtbal.rxe").unwrap_err();
    assert_eq!(e.status(), Some(BrickStatus::IllegalValue), "{e}");
}

/// Runs `args` in `dir` on the in-process virtual brick, `--write-config f.toml` on a file
/// `nxtbal init` wrote (`model`); returns the output, and checks that the file is untouched.
fn refused(dir: &std::path::Path, model: &str, args: &[&str]) -> std::process::Output {
    let file = dir.join("f.toml");
    nxtbal()
        .current_dir(dir)
        .args(["init", "f.toml", "--model", model])
        .assert()
        .success();
    let before = std::fs::read(&file).unwrap();
    let out = nxtbal()
        .current_dir(dir)
        .args(args)
        .args([
            "--brick",
            "sim",
            "--config",
            "f.toml",
            "--write-config",
            "f.toml",
        ])
        .timeout(Duration::from_secs(120))
        .output()
        .unwrap();
    assert_eq!(
        std::fs::read(&file).unwrap(),
        before,
        "{args:?} changed the file: {out:?}"
    );
    out
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Data rows of a CSV with a header line.
fn rows(path: &std::path::Path) -> usize {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .count()
        - 1
}

/// `motor-test --out out --set SET` on a fresh `model` file: refused (exit 1, nothing stored);
/// the folder and the message.
fn motor_test_refused(model: &str, set: &str) -> (tempfile::TempDir, String) {
    let dir = tempfile::tempdir().unwrap();
    let out = refused(
        dir.path(),
        model,
        &["motor-test", "--out", "out", "--set", set],
    );
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("nothing was stored in f.toml")
            && err.contains("the record is kept in out/motor_test.csv"),
        "{err}"
    );
    (dir, err)
}

#[test]
fn wild_encoders_are_not_stored_and_the_csv_is_kept() {
    // The hidden motor turns 100,000 deg/s: 1,000 deg per 10 ms sample, where an NXT motor
    // turns at most 92 (plausible::MAX_MOTOR_SPEED_DEG_S, 1,500 deg/s, over the sample and
    // the link's jitter).
    let (dir, err) = motor_test_refused("seed", "virtual.motor.no_load_speed_deg_s=100000");
    assert!(
        err.contains("the encoder moved") && err.contains("an NXT motor turns at most 1500 deg/s"),
        "{err}"
    );
    // The whole capture: 10 s at 10 ms.
    assert_eq!(rows(&dir.path().join("out/motor_test.csv")), 1001);

    // A robot file's DC motors with a hidden back-EMF a fiftieth of a real one: each 5 ms step
    // passes, the 0.5 s spans (2,700 deg/s) do not.
    let (dir, err) = motor_test_refused("nxtway", "virtual.robot.back_emf_v_s_rad=0.01");
    assert!(
        err.contains("the encoder moved") && err.contains(" ms at t = "),
        "{err}"
    );
    assert!(rows(&dir.path().join("out/motor_test.csv")) > 100);
}

#[test]
fn a_65535_mv_battery_is_not_stored() {
    let (dir, err) = motor_test_refused("seed", "virtual.battery_mv=65535");
    assert!(
        err.contains("a battery of 65535 mV") && err.contains("3000..=10500 mV"),
        "{err}"
    );
    assert_eq!(rows(&dir.path().join("out/motor_test.csv")), 1001);
}

#[test]
fn a_gyro_on_the_adc_rail_is_not_stored() {
    // A port that reads 1023 every time is refused before the record (gyro-idle's own check
    // for a port with nothing plugged in); a hidden gyro whose offset sits by the rail reads
    // 1022 and 1023 at random, passes that check, but not the limit.
    let on_the_rail = [
        "--set",
        "virtual.gyro.offset_counts=1022.6",
        "--set",
        "virtual.gyro.noise_std_counts=0.3",
    ];
    let dir = tempfile::tempdir().unwrap();
    let out = refused(
        dir.path(),
        "seed",
        &[
            &["gyro-idle", "--out", "out", "--samples", "40"][..],
            &on_the_rail,
        ]
        .concat(),
    );
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("nothing was stored in f.toml")
            && err.contains(" is 1023 counts: a gyro at rest reads 1..=1022")
            && err.contains("the record is kept in out/gyro_idle.csv"),
        "{err}"
    );
    assert_eq!(rows(&dir.path().join("out/gyro_idle.csv")), 40);

    // calibrate: HTWay's rule accepts readings one count apart, whose mean is on the rail.
    let dir = tempfile::tempdir().unwrap();
    let out = refused(
        dir.path(),
        "seed",
        &[&["calibrate"][..], &on_the_rail].concat(),
    );
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("nothing was stored in f.toml")
            && err.contains("the gyro offset is 1022.")
            && err.contains("a gyro at rest reads 1..=1022"),
        "{err}"
    );
}

/// Passes telegrams to the virtual brick, but the running program's name it reports (GET
/// CURRENT PROGRAM NAME) is [`HOSTILE`].
struct HostileNameLink(VirtualBrick);

impl Transport for HostileNameLink {
    fn send(&mut self, telegram: &[u8]) -> Result<(), TransportError> {
        self.0.send(telegram)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Vec<u8>, TransportError> {
        let mut r = self.0.recv(timeout)?;
        if r.len() == 23 && r[..3] == [0x02, 0x11, 0x00] {
            r[3..23].fill(0);
            r[3..3 + HOSTILE.len()].copy_from_slice(HOSTILE);
        }
        Ok(r)
    }
    fn describe(&self) -> String {
        "hostile name".into()
    }
}

#[test]
fn run_on_a_brick_escapes_the_program_name_it_reports() {
    use nxtbal::workflows::run::brick::{run_on_brick, BrickRunOptions, Mode};
    let config = Config::seed();
    let vb = VirtualBrick::new(&config.virtual_brick);
    // A real program that runs until it is stopped (tests/vm/echo.nxc, compiled by nbc).
    vb.firmware()
        .flash_mut()
        .put("echo.rxe", include_bytes!("vm/fixtures/echo.rxe"))
        .unwrap();
    let clock = vb.clock();
    let mut brick = Brick::new(Box::new(HostileNameLink(vb)));
    let mut states = Vec::new();
    run_on_brick(
        &mut brick,
        &clock,
        &BrickRunOptions {
            mode: Mode::Program("echo.rxe".into()),
            duration_s: 0.3,
            period_s: 0.05,
            gyro_port: 3,
            motor_ports: [1, 2],
            wheel_diameter_mm: config.physical.wheel_diameter_mm,
            program: config.deploy.clone(),
        },
        &AtomicBool::new(false),
        &mut |s| {
            states.push(s.program_state.clone());
            Ok(())
        },
    )
    .unwrap();
    assert!(states.len() > 3, "{states:?}");
    for s in &states {
        // What the status line shows and run.csv stores: escaped, never raw.
        assert_eq!(s, r"\u{1b}[2J\u{1b}]0;x\u{7}\u{202e}Z");
    }
}
