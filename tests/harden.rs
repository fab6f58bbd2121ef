//! Issue 12's findings, each reproduced the way it was found: raw socket clients against the
//! served virtual brick, and hostile fake bricks written here against nxtbal's client.

use assert_cmd::Command;
use nxtbal::nxt::brick::{Brick, BrickError};
use nxtbal::nxt::tcp::{TcpAddr, TcpTransport};
use predicates::prelude::*;
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::time::{Duration, Instant};

mod common;

fn nxtbal() -> Command {
    Command::cargo_bin("nxtbal").unwrap()
}

/// A raw client session: connected, handshake done.
fn raw_session(addr: &str) -> TcpStream {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_nodelay(true).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    s.write_all(&[0x98]).unwrap();
    let mut kind = [0u8; 3];
    s.read_exact(&mut kind).unwrap();
    assert_eq!(&kind, b"usb");
    s
}

fn name20(name: &str) -> Vec<u8> {
    let mut v = name.as_bytes().to_vec();
    v.resize(20, 0);
    v
}

/// OPEN WRITE `name` of `size` bytes; `reply` picks 0x01 or 0x81.
fn open_write(name: &str, size: u32, reply: bool) -> Vec<u8> {
    let mut t = vec![if reply { 0x01 } else { 0x81 }, 0x81];
    t.extend(name20(name));
    t.extend(size.to_le_bytes());
    t
}

fn request(s: &mut TcpStream, telegram: &[u8], reply_len: usize) -> Vec<u8> {
    s.write_all(telegram).unwrap();
    let mut r = vec![0u8; reply_len];
    s.read_exact(&mut r).unwrap();
    r
}

#[test]
fn no_reply_opens_then_a_disconnect_leak_no_handles() {
    let (_server, addr) = common::serve_virtual_brick();
    let mut s = raw_session(&addr);
    for i in 0..16 {
        s.write_all(&open_write(&format!("leak{i}.txt"), 10, false))
            .unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    // The session's quota of 8 handles is taken (the 8 opens past it were refused with no reply
    // to say so): a 17th open is refused with "no more handles".
    let r = request(&mut s, &open_write("one_more.txt", 10, true), 4);
    assert_eq!(r[..3], [0x02, 0x81, 0x81]);
    drop(s);
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("hello.txt");
    std::fs::write(&file, b"hello brick").unwrap();
    let brick = format!("tcp:{addr}");
    // The server closes the session's handles when it sees the disconnect: give a loaded
    // machine up to 10 s for that, asking again until the push goes through.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        std::thread::sleep(Duration::from_millis(200));
        let out = nxtbal()
            .args(["brick", "push", "--brick", &brick])
            .arg(&file)
            .output()
            .unwrap();
        if out.status.success() {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "push still fails 10 s after the disconnect: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    nxtbal()
        .args(["brick", "ls", "--brick", &brick])
        .assert()
        .success()
        .stdout(predicate::str::contains("hello.txt"));
}

#[test]
fn a_session_cannot_touch_another_sessions_handle() {
    let (_server, addr) = common::serve_virtual_brick();
    let mut a = raw_session(&addr);
    let mut b = raw_session(&addr);
    let r = request(&mut a, &open_write("mine.txt", 3, true), 4);
    assert_eq!(r[..3], [0x02, 0x81, 0x00]);
    let h = r[3];
    // B's CLOSE of A's handle: "illegal handle", and A's handle stays open.
    let r = request(&mut b, &[0x01, 0x84, h], 4);
    assert_eq!(r, [0x02, 0x84, 0x93, 0x00]);
    let r = request(&mut a, &[0x01, 0x83, h, b'a', b'b', b'c'], 6);
    assert_eq!(r, [0x02, 0x83, 0x00, h, 3, 0]);
    let r = request(&mut a, &[0x01, 0x84, h], 4);
    assert_eq!(r, [0x02, 0x84, 0x00, h]);
}

#[test]
fn silent_sessions_fill_the_server_then_time_out() {
    // A timeout long enough that a loaded machine still starts `brick info` before it passes.
    let (_server, addr) =
        common::serve_virtual_brick_with(&["--set", "virtual.server.idle_timeout_s=4.0"]);
    let brick = format!("tcp:{addr}");
    let silent: Vec<TcpStream> = (0..8).map(|_| raw_session(&addr)).collect();
    let connected = Instant::now();
    let busy = nxtbal()
        .args(["brick", "info", "--brick", &brick])
        .output()
        .unwrap();
    assert!(
        connected.elapsed() < Duration::from_secs(4),
        "the machine was too slow to ask within the idle timeout"
    );
    assert_eq!(busy.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&busy.stderr);
    assert!(
        stderr.contains("the server is busy (8 sessions)"),
        "{stderr}"
    );
    // After the timeout the silent sessions are closed: ask until it answers (or 20 s pass).
    std::thread::sleep(Duration::from_secs(4).saturating_sub(connected.elapsed()));
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let out = nxtbal()
            .args(["brick", "info", "--brick", &brick])
            .output()
            .unwrap();
        if out.status.success() {
            assert!(String::from_utf8_lossy(&out.stdout).contains("free flash"));
            break;
        }
        assert!(
            Instant::now() < deadline,
            "still refused 20 s after the idle timeout: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    drop(silent);
}

fn rss_kib(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let line = status.lines().find(|l| l.starts_with("VmRSS:")).unwrap();
    line.split_whitespace().nth(1).unwrap().parse().unwrap()
}

#[test]
fn create_delete_churn_keeps_the_server_flat() {
    let (server, addr) = common::serve_virtual_brick();
    let pid = server.0.id();
    let mut s = raw_session(&addr);
    let mut delete = vec![0x01, 0x85];
    delete.extend(name20("churn.txt"));
    let cycle = |s: &mut TcpStream| {
        let r = request(s, &open_write("churn.txt", 0, true), 4);
        assert_eq!(r[2], 0);
        assert_eq!(request(s, &[0x01, 0x84, r[3]], 4)[2], 0);
        assert_eq!(request(s, &delete, 23)[2], 0);
    };
    for _ in 0..1000 {
        cycle(&mut s);
    }
    let before = rss_kib(pid);
    for _ in 0..20_000 {
        cycle(&mut s);
    }
    let after = rss_kib(pid);
    assert!(
        after < before + 2048,
        "RSS grew from {before} KiB to {after} KiB"
    );
}

/// A fake brick on 127.0.0.1: the handshake, then `answer` for every telegram (one per read;
/// nxtbal waits for each reply). Returns its `HOST:PORT`.
fn fake_brick(answer: fn(&[u8]) -> Option<Vec<u8>>) -> String {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut s) = stream else { return };
            std::thread::spawn(move || {
                let _ = s.set_nodelay(true);
                let mut buf = [0u8; 1024];
                loop {
                    let n = match s.read(&mut buf) {
                        Ok(0) | Err(_) => return,
                        Ok(n) => n,
                    };
                    let reply = match buf[0] {
                        0x98 => Some(b"usb".to_vec()),
                        0x99 => return,
                        _ => answer(&buf[..n]),
                    };
                    if let Some(r) = reply
                        && s.write_all(&r).is_err()
                    {
                        return;
                    }
                }
            });
        }
    });
    addr
}

fn reply(op: u8, status: u8, payload: &[u8]) -> Vec<u8> {
    let mut r = vec![0x02, op, status];
    r.extend_from_slice(payload);
    r
}

fn find_reply(op: u8, name: &[u8]) -> Vec<u8> {
    let mut p = vec![0u8];
    let mut field = name.to_vec();
    field.resize(20, 0);
    p.extend(field);
    p.extend(10u32.to_le_bytes());
    reply(op, 0, &p)
}

/// Answers what a download needs; OPEN READ claims 4 GiB.
fn huge_file(t: &[u8]) -> Option<Vec<u8>> {
    Some(match t[1] {
        0x80 => reply(0x80, 0, &[0, 0xFF, 0xFF, 0xFF, 0xFF]),
        0x82 => {
            let mut p = vec![0, 58, 0];
            p.extend([0xAA; 58]);
            reply(0x82, 0, &p)
        }
        0x84 => reply(0x84, 0, &[0]),
        op => reply(op, 0xBE, &[]),
    })
}

fn max_rss_of_children_kib() -> i64 {
    // SAFETY: getrusage fills the struct we pass.
    unsafe {
        let mut usage: libc::rusage = std::mem::zeroed();
        assert_eq!(libc::getrusage(libc::RUSAGE_CHILDREN, &mut usage), 0);
        usage.ru_maxrss
    }
}

#[test]
fn a_brick_claiming_4_gib_is_refused_at_once() {
    let addr = fake_brick(huge_file);
    let dir = tempfile::tempdir().unwrap();
    let started = Instant::now();
    nxtbal()
        .args([
            "brick",
            "pull",
            "big.bin",
            "--brick",
            &format!("tcp:{addr}"),
            "--to",
        ])
        .arg(dir.path())
        .assert()
        .code(1)
        .stderr(predicate::str::contains(
            "more than an NXT's 262144-byte flash",
        ));
    assert!(started.elapsed() < Duration::from_secs(5));
    assert!(max_rss_of_children_kib() < 100 * 1024);
    assert!(std::fs::read_dir(dir.path()).unwrap().next().is_none());
}

/// A listing that never ends, with a name full of terminal escapes.
fn endless_listing(t: &[u8]) -> Option<Vec<u8>> {
    Some(match t[1] {
        0x86 | 0x87 => find_reply(t[1], b"\x1b[2Jx\r\x07.txt"),
        0x84 => reply(0x84, 0, &[0]),
        op => reply(op, 0xBE, &[]),
    })
}

/// One file whose name is full of terminal escapes.
fn escaped_name(t: &[u8]) -> Option<Vec<u8>> {
    Some(match t[1] {
        0x86 => find_reply(0x86, b"\x1b[2Jx\r\x07.txt"),
        0x87 => reply(0x87, 0x87, &[0; 25]),
        0x84 => reply(0x84, 0, &[0]),
        op => reply(op, 0xBE, &[]),
    })
}

#[test]
fn names_are_escaped_and_an_endless_listing_is_an_error() {
    let brick = format!("tcp:{}", fake_brick(escaped_name));
    let out = nxtbal()
        .args(["brick", "ls", "--brick", &brick])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let out = String::from_utf8(out).unwrap();
    assert!(out.contains(r"\u{1b}[2Jx\r\u{7}.txt"), "{out:?}");
    assert!(!out.bytes().any(|b| b == 0x1b || b == b'\r' || b == 0x07));
    let brick = format!("tcp:{}", fake_brick(endless_listing));
    nxtbal()
        .args(["brick", "ls", "--brick", &brick])
        .assert()
        .code(1)
        .stderr(predicate::str::contains("did not end after 1024 files"));
}

/// A 2 KiB file served at one READ reply every 0.3 s.
fn slow_file(t: &[u8]) -> Option<Vec<u8>> {
    Some(match t[1] {
        0x80 => reply(0x80, 0, &[0, 0x00, 0x08, 0, 0]),
        0x82 => {
            std::thread::sleep(Duration::from_millis(300));
            let mut p = vec![0, 58, 0];
            p.extend([0x55; 58]);
            reply(0x82, 0, &p)
        }
        0x84 => reply(0x84, 0, &[0]),
        op => reply(op, 0xBE, &[]),
    })
}

#[test]
fn a_slow_brick_hits_the_transfer_deadline() {
    let addr: TcpAddr = fake_brick(slow_file).parse().unwrap();
    let t = TcpTransport::connect(&addr, Duration::from_secs(2)).unwrap();
    let mut brick = Brick::new(Box::new(t));
    // 1 s + 0.5 s per KiB: 2 s for 2 KiB, where the brick would take about 11 s.
    brick.set_transfer_base_deadline(Duration::from_secs(1));
    let started = Instant::now();
    let e = brick.download("slow.bin", &mut |_, _| {}).unwrap_err();
    assert!(
        matches!(
            e,
            BrickError::Deadline {
                total_bytes: 2048,
                ..
            }
        ),
        "{e}"
    );
    let took = started.elapsed();
    assert!(
        took >= Duration::from_secs(2) && took < Duration::from_secs(9),
        "{took:?}"
    );
}

#[test]
fn values_that_would_eat_the_machine_are_refused_with_their_limit() {
    let cases: &[(&[&str], &str)] = &[
        (
            &["tune", "--set", "tune.swarm_size=1000000000"],
            "tune.swarm_size",
        ),
        (
            &["tune", "--set", "tune.evaluations=1000000000000"],
            "must be in 1..=5000000",
        ),
        (
            &["gyro-idle", "--brick", "sim", "--samples", "1000000000"],
            "outside 3..=100000",
        ),
        (
            &["gyro-idle", "--brick", "sim", "--period-ms", "1e308"],
            "outside (0, 60000] ms",
        ),
        (
            &[
                "gyro-idle",
                "--brick",
                "sim",
                "--set",
                "virtual.command_latency_ms=1e8",
            ],
            "must be in 0..=1000 ms",
        ),
        (
            &["brick", "info", "--brick", "sim", "--config", "/dev/zero"],
            "not a regular file",
        ),
    ];
    for (args, says) in cases {
        let started = Instant::now();
        nxtbal()
            .args(*args)
            .timeout(Duration::from_secs(20))
            .assert()
            .failure()
            .stderr(predicate::str::contains(*says));
        assert!(started.elapsed() < Duration::from_secs(10), "{args:?}");
    }
    nxtbal()
        .args(["brick", "push", "--brick", "sim", "/dev/zero"])
        .timeout(Duration::from_secs(20))
        .assert()
        .failure()
        .stderr(predicate::str::contains("not a regular file"));
}

/// Issue 20: two processes updating different keys of one config many times lose no update.
/// The test re-runs this test binary as the second process (`update_loop_child`).
#[test]
fn two_processes_writing_one_config_lose_no_update() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("robot.toml");
    std::fs::write(&path, nxtbal::config::SEED_CONFIG_TOML).unwrap();
    let spawn = |key: &str| {
        std::process::Command::new(std::env::current_exe().unwrap())
            .args(["--exact", "update_loop_child", "--ignored", "--nocapture"])
            .env("NXTBAL_TEST_CONFIG", &path)
            .env("NXTBAL_TEST_KEY", key)
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap()
    };
    let mut a = spawn("max_velocity_deg_s");
    let mut b = spawn("max_accel_deg_s2");
    assert!(a.wait().unwrap().success());
    assert!(b.wait().unwrap().success());
    let c = nxtbal::config::Config::load(&path, &[]).unwrap();
    assert_eq!(c.actuator.max_velocity_deg_s, 100.0 + UPDATE_ROUNDS as f64);
    assert_eq!(c.actuator.max_accel_deg_s2, 100.0 + UPDATE_ROUNDS as f64);
}

const UPDATE_ROUNDS: usize = 200;

/// The second process of [`two_processes_writing_one_config_lose_no_update`]; nothing alone.
#[test]
#[ignore = "run by two_processes_writing_one_config_lose_no_update"]
fn update_loop_child() {
    let (Some(path), Some(key)) = (
        std::env::var_os("NXTBAL_TEST_CONFIG"),
        std::env::var("NXTBAL_TEST_KEY").ok(),
    ) else {
        return;
    };
    for k in 1..=UPDATE_ROUNDS {
        nxtbal::config::edit::update_config(
            std::path::Path::new(&path),
            &[nxtbal::config::edit::Setting {
                section: "actuator",
                key: &key,
                value: 100.0 + k as f64,
            }],
        )
        .unwrap();
    }
}

/// Issue 20: every file argument is a regular file of bounded size; `/dev/zero` is refused at
/// once (it used to be read until memory ran out).
#[test]
fn every_file_argument_refuses_dev_zero() {
    let rxe = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/vm/fixtures/arith.rxe");
    let robot = concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml");
    let readme = concat!(env!("CARGO_MANIFEST_DIR"), "/README.md");
    let dir = tempfile::tempdir().unwrap();
    let cases: &[&[&str]] = &[
        &["simulate", "--gains", "1,2", "--config", "/dev/zero"],
        &["vm", "run", "/dev/zero"],
        &["vm", "disasm", "/dev/zero"],
        &["vm", "disasm", rxe, "--symbols", "/dev/zero"],
        &["vm", "run", rxe, "--costs", "/dev/zero"],
        &["vm", "fit-timing", "/dev/zero"],
        &["vm", "fit-timing", readme, "--base", "/dev/zero"],
        &["deploy", "--result", "/dev/zero"],
        &["run", "--brick", "sim", "--result", "/dev/zero"],
        &[
            "brick",
            "serve",
            "--sim",
            "--listen",
            "127.0.0.1:0",
            "--result",
            "/dev/zero",
        ],
        &["brick", "push", "--brick", "sim", "/dev/zero"],
        &[
            "motor-test",
            "--brick",
            "sim",
            "--quiet",
            "--config",
            robot,
            "--added-inertia-kg-m2",
            "1e-5",
            "--baseline",
            "/dev/zero",
        ],
    ];
    for args in cases {
        let started = Instant::now();
        nxtbal()
            .current_dir(dir.path())
            .args(*args)
            .timeout(Duration::from_secs(30))
            .assert()
            .failure()
            .stderr(predicate::str::contains("/dev/zero is not a regular file"));
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "{args:?} took {:?}",
            started.elapsed()
        );
    }
}

/// Issue 20: a regular file above its cap is refused with the limit named: an .rxe above the
/// 64 KiB an NXT has free, a result file above 1 MiB (as a config).
#[test]
fn oversized_inputs_name_their_limit() {
    let dir = tempfile::tempdir().unwrap();
    let rxe = dir.path().join("big.rxe");
    std::fs::write(&rxe, vec![0u8; 64 * 1024 + 1]).unwrap();
    for sub in ["run", "disasm"] {
        nxtbal()
            .args(["vm", sub])
            .arg(&rxe)
            .assert()
            .failure()
            .stderr(predicate::str::contains("above the limit of 65536 bytes"));
    }
    let result = dir.path().join("big.toml");
    std::fs::write(&result, vec![b'#'; (1 << 20) + 1]).unwrap();
    nxtbal()
        .args(["deploy", "--result"])
        .arg(&result)
        .assert()
        .failure()
        .stderr(predicate::str::contains("above the limit of 1048576 bytes"));
    // In memory too: the loader refuses a program no brick could hold.
    let mut bytes = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/vm/fixtures/arith.rxe"
    ))
    .unwrap();
    bytes.resize(nxtbal::vm::rxe::MAX_RXE_BYTES + 1, 0);
    let e = nxtbal::vm::rxe::Program::load(&bytes).unwrap_err();
    assert!(e.to_string().contains("above the limit of 65536"), "{e}");
}

/// Issue 20: `simulate`'s logged samples are bounded like its steps (a 1e6 s run logged every
/// millisecond asked for 48 GB).
#[test]
fn simulate_bounds_its_logged_samples() {
    let started = Instant::now();
    nxtbal()
        .args([
            "simulate",
            "--gains",
            "19800,630",
            "--set",
            "sim.step_s=0.001",
            "--set",
            "sim.log_period_s=0.001",
            "--set",
            "sim.duration_s=1000000.0",
        ])
        .timeout(Duration::from_secs(30))
        .assert()
        .failure()
        .stderr(
            predicate::str::contains("sim.log_period_s")
                .and(predicate::str::contains("more than 1e6 logged samples")),
        );
    assert!(started.elapsed() < Duration::from_secs(20));
}

/// `nxtbal brick serve --sim` on a free loopback port with its stderr a pipe the caller holds
/// (and may never read, or close).
fn serve_with_stderr(extra: &[&str]) -> (common::KillOnDrop, String, std::process::ChildStderr) {
    let served = common::serve_virtual_brick_piped(std::path::Path::new("."), extra, false, true);
    (served.server, served.addr, served.stderr.unwrap())
}

/// GET DEVICE INFO: a 2-byte request with a 33-byte reply.
const DEVICE_INFO: [u8; 2] = [0x01, 0x9B];

/// Whether the served brick answers a new session's GET DEVICE INFO.
fn answers(addr: &str) -> bool {
    let Ok(mut s) = TcpStream::connect(addr) else {
        return false;
    };
    let _ = s.set_read_timeout(Some(Duration::from_secs(3)));
    let mut kind = [0u8; 3];
    let mut reply = [0u8; 33];
    s.write_all(&[0x98]).is_ok()
        && s.read_exact(&mut kind).is_ok()
        && &kind == b"usb"
        && s.write_all(&DEVICE_INFO).is_ok()
        && s.read_exact(&mut reply).is_ok()
        && reply[..3] == [0x02, 0x9B, 0x00]
}

/// Issue 20: 8 slowloris sessions (an OPEN WRITE a byte every 300 ms, quicker than a telegram
/// is taken as cut short, so 7.8 s a telegram) used to hold
/// every session for as long as they liked; the idle clock now counts from the last complete
/// telegram, so each is closed after `idle_timeout_s`.
#[test]
fn slowloris_sessions_are_closed_after_the_idle_timeout() {
    let (_server, addr) =
        common::serve_virtual_brick_with(&["--set", "virtual.server.idle_timeout_s=2.0"]);
    let attackers: Vec<_> = (0..8)
        .map(|_| {
            let mut s = raw_session(&addr);
            std::thread::spawn(move || {
                s.set_read_timeout(Some(Duration::from_millis(300)))
                    .unwrap();
                let started = Instant::now();
                let mut sink = [0u8; 16];
                let telegram = open_write("slow.txt", 10, true);
                // Bounded: 40 s at most.
                for k in 0.. {
                    if started.elapsed() > Duration::from_secs(40) {
                        break;
                    }
                    if s.write_all(&telegram[k % telegram.len()..][..1]).is_err() {
                        return Some(started.elapsed());
                    }
                    match s.read(&mut sink) {
                        Ok(0) => return Some(started.elapsed()),
                        Ok(_) => {}
                        Err(e)
                            if matches!(
                                e.kind(),
                                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                            ) => {}
                        Err(_) => return Some(started.elapsed()),
                    }
                }
                None
            })
        })
        .collect();
    for a in attackers {
        let held = a
            .join()
            .unwrap()
            .expect("a slowloris session was never closed");
        // 2 s of idle timeout, with room for a loaded machine.
        assert!(held < Duration::from_secs(12), "held for {held:?}");
    }
    assert!(answers(&addr));
}

/// Issue 20: 8 sessions that send requests and never read the replies used to block their
/// session threads in `write_all` forever; a write that makes no progress for
/// `idle_timeout_s` now closes the session.
#[test]
fn sessions_that_never_read_are_closed_after_the_idle_timeout() {
    let (_server, addr) =
        common::serve_virtual_brick_with(&["--set", "virtual.server.idle_timeout_s=2.0"]);
    let batch: Vec<u8> = DEVICE_INFO.repeat(1024);
    let attackers: Vec<_> = (0..8)
        .map(|_| {
            let mut s = raw_session(&addr);
            let batch = batch.clone();
            std::thread::spawn(move || {
                s.set_write_timeout(Some(Duration::from_millis(200)))
                    .unwrap();
                let started = Instant::now();
                let mut blocked_since: Option<Instant> = None;
                // Bounded: 60 s at most.
                while started.elapsed() < Duration::from_secs(60) {
                    match s.write(&batch) {
                        Ok(_) => {}
                        Err(e)
                            if matches!(
                                e.kind(),
                                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                            ) =>
                        {
                            // The server has stopped reading: its replies fill the buffers.
                            blocked_since.get_or_insert_with(Instant::now);
                        }
                        Err(_) => {
                            return Some(blocked_since.map_or(Duration::ZERO, |t| t.elapsed()))
                        }
                    }
                }
                None
            })
        })
        .collect();
    // Every attacker is closed within the loop's 60 s bound; when depends on the machine: the
    // attacker blocks as soon as the server reads slower than it writes, and the server stalls
    // only once its own send buffer (megabytes on loopback) is full of unread replies, so the
    // time from blocking to closing was 2-4 s on an idle machine and 31-45 s with two builds
    // running beside it. Once they are closed the brick answers again.
    for a in attackers {
        let held = a
            .join()
            .unwrap()
            .expect("a session that never reads was never closed");
        eprintln!("a session that never read was closed {held:?} after it blocked");
    }
    assert!(answers(&addr));
}

/// Issue 20: one session could take all 16 file handles ("no more handles" for everyone
/// else); each session now has a quota (`virtual.server.handles_per_session`, default 8).
#[test]
fn one_session_cannot_take_every_handle() {
    let (_server, addr) = common::serve_virtual_brick();
    let mut hog = raw_session(&addr);
    let mut granted = 0;
    for i in 0..16 {
        let r = request(&mut hog, &open_write(&format!("hog{i}.txt"), 10, true), 4);
        match r[2] {
            0x00 => granted += 1,
            status => assert_eq!(status, 0x81, "open {i}: {r:?}"),
        }
    }
    assert_eq!(granted, 8);
    // Another session still gets its own handles, and nxtbal's push works beside the hog.
    let mut other = raw_session(&addr);
    let r = request(&mut other, &open_write("mine.txt", 3, true), 4);
    assert_eq!(r[..3], [0x02, 0x81, 0x00]);
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("hello.txt");
    std::fs::write(&file, b"hello brick").unwrap();
    nxtbal()
        .args(["brick", "push", "--brick", &format!("tcp:{addr}")])
        .arg(&file)
        .assert()
        .success();
    drop(hog);
    // The quota is validated, its key named.
    for bad in ["0", "17"] {
        nxtbal()
            .args([
                "brick",
                "serve",
                "--sim",
                "--listen",
                "127.0.0.1:0",
                "--set",
                &format!("virtual.server.handles_per_session={bad}"),
            ])
            .timeout(Duration::from_secs(20))
            .assert()
            .failure()
            .stderr(predicate::str::contains(
                "virtual.server.handles_per_session",
            ));
    }
}

/// Issue 20: with its stderr a pipe nobody reads, the served brick used to freeze after some
/// 760 sessions (every log line blocked the accept loop), and it exited 141 once the reader
/// went away. Its log is now bounded and non-blocking, and a closed stderr is survived.
#[test]
fn an_unread_or_closed_stderr_never_stops_the_server() {
    let (mut server, addr, stderr) = serve_with_stderr(&[]);
    // Each session logs two lines of some 50 bytes: 1,500 overfill a 64 KiB pipe.
    let started = Instant::now();
    for i in 0..1500 {
        let mut s = raw_session(&addr);
        if i % 100 == 0 {
            let r = request(&mut s, &DEVICE_INFO, 33);
            assert_eq!(r[..3], [0x02, 0x9B, 0x00], "session {i}");
        }
        let _ = s.write_all(&[0x99]);
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "1,500 sessions took over 2 minutes"
        );
    }
    assert!(answers(&addr));
    // The reader goes away: the server goes on, and does not exit (141 was SIGPIPE's code).
    drop(stderr);
    for _ in 0..200 {
        let mut s = raw_session(&addr);
        let _ = s.write_all(&[0x99]);
    }
    assert!(answers(&addr));
    std::thread::sleep(Duration::from_millis(300));
    assert!(
        server.0.try_wait().unwrap().is_none(),
        "the server exited after its stderr closed"
    );
}

/// Issue 20 item 6: a flag value outside its range is a usage error, as clap's own: exit 2.
#[test]
fn range_checked_flags_exit_2_as_usage_errors() {
    let cases: &[(&[&str], &str)] = &[
        (&["run", "--sim", "--duration", "1e12"], "--duration"),
        (&["run", "--sim"], "--gains"),
        (
            &["run", "--brick", "sim", "--duration", "1e12"],
            "--duration",
        ),
        (
            &["gyro-idle", "--brick", "sim", "--samples", "0"],
            "--samples",
        ),
        (
            &["gyro-idle", "--brick", "sim", "--period-ms", "0"],
            "--period-ms",
        ),
        (
            &["calibrate", "--brick", "sim", "--max-attempts", "1e12"],
            "--max-attempts",
        ),
        (
            &[
                "calibrate",
                "--brick",
                "sim",
                "--max-attempts",
                "1000000000000",
            ],
            "--max-attempts",
        ),
        (
            &["vm", "run", "--duration", "1e12", "/dev/null"],
            "--duration",
        ),
    ];
    for (args, says) in cases {
        nxtbal()
            .args(*args)
            .timeout(Duration::from_secs(20))
            .assert()
            .code(2)
            .stderr(predicate::str::contains(*says));
    }
}

/// A link that freezes in both directions after `alive` requests: what is sent is lost and
/// nothing comes back, while the brick's clock runs on.
struct Freezes {
    inner: nxtbal::virtual_brick::VirtualBrick,
    clock: nxtbal::virtual_brick::SimClock,
    alive: usize,
}

impl nxtbal::nxt::transport::Transport for Freezes {
    fn send(&mut self, telegram: &[u8]) -> Result<(), nxtbal::nxt::transport::TransportError> {
        if self.alive == 0 {
            return Ok(());
        }
        self.alive -= 1;
        self.inner.send(telegram)
    }
    fn recv(
        &mut self,
        timeout: Duration,
    ) -> Result<Vec<u8>, nxtbal::nxt::transport::TransportError> {
        if self.alive == 0 {
            use nxtbal::nxt::clock::Clock;
            self.clock
                .sleep_until_s(self.clock.now_s() + timeout.as_secs_f64());
            return Err(nxtbal::nxt::transport::TransportError::Timeout {
                after_ms: timeout.as_millis() as u64,
            });
        }
        self.inner.recv(timeout)
    }
    fn describe(&self) -> String {
        "freezes".into()
    }
}

/// Issue 20 item 1: a link that dies mid-segment leaves a motor the brick itself stops, within
/// the segment's tacho limit; the guard says it could not confirm the stop.
#[test]
fn a_frozen_link_mid_capture_stops_the_motor_within_the_segment() {
    use nxtbal::workflows::motor_test::{self, IdentifyOptions};
    let config = nxtbal::config::Config::seed();
    let vb = nxtbal::virtual_brick::VirtualBrick::new(&config.virtual_brick);
    let clock = vb.clock();
    let watch = vb.another_link();
    let mut brick = Brick::new(Box::new(Freezes {
        inner: vb,
        clock: clock.clone(),
        // The battery, the reset, the first segment's command, then 40 readings (0.2 s at
        // full power).
        alive: 43,
    }));
    let options = IdentifyOptions::default();
    let mut last_rotation = 0.0;
    let err = motor_test::capture_identify(
        &mut brick,
        &clock,
        &options,
        &std::sync::atomic::AtomicBool::new(false),
        &mut |r| {
            last_rotation = r.rotation_deg;
            Ok(())
        },
    )
    .unwrap_err();
    assert!(
        matches!(err, nxtbal::workflows::CaptureError::Link { .. }),
        "{err}"
    );
    assert!(
        matches!(brick.last_motor_stop(), Some(Err(_))),
        "{:?}",
        brick.last_motor_stop()
    );
    assert!(last_rotation > 50.0, "it was running: {last_rotation}");
    // Long after: the brick stopped the motor itself at the segment's tacho limit.
    {
        use nxtbal::nxt::clock::Clock;
        clock.sleep_until_s(clock.now_s() + 10.0);
    }
    let mut watch = Brick::new(Box::new(watch));
    let state = watch.get_output_state(options.port).unwrap();
    let limit = motor_test::segment_tacho_limit_deg(100, options.drive_s);
    assert_eq!(state.tacho_limit_deg, limit);
    assert_eq!(state.run_state, nxtbal::nxt::protocol::RunState::Idle);
    assert!(
        f64::from(state.rotation_count_deg) < f64::from(limit) + 150.0,
        "{} deg after the link froze (limit {limit})",
        state.rotation_count_deg
    );
    let speed = watch
        .get_output_state(options.port)
        .unwrap()
        .rotation_count_deg;
    assert_eq!(speed, state.rotation_count_deg, "standing still");
}

/// Issue 20 item 1: the served brick brakes the motors of a session that dropped (no 0x99, as
/// after `kill -9`) or timed out, and says so in its log.
#[test]
fn the_served_brick_brakes_the_motors_of_a_session_that_dropped_or_timed_out() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("serve.log");
    let mut server = std::process::Command::new(assert_cmd::cargo::cargo_bin("nxtbal"))
        .args(["brick", "serve", "--sim", "--listen", "127.0.0.1:0"])
        .args(["--set", "virtual.server.idle_timeout_s=1"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let stdout = server.stdout.take().unwrap();
    let _server = common::KillOnDrop(server);
    let mut line = String::new();
    std::io::BufRead::read_line(&mut std::io::BufReader::new(stdout), &mut line).unwrap();
    let addr = line
        .split_whitespace()
        .find(|w| w.starts_with("127.0.0.1:"))
        .unwrap()
        .to_string();
    let run = |port: u8| {
        let mut t = vec![0x80, 0x04, port, 100, 0x03, 0x00, 0x00, 0x20];
        t.extend(0u32.to_le_bytes());
        t
    };
    let power = |s: &mut TcpStream, port: u8| request(s, &[0x00, 0x06, port], 25)[4] as i8;
    let mut watch = raw_session(&addr);
    // A drives A at full power, then drops without ending its session.
    let mut a = raw_session(&addr);
    a.write_all(&run(0)).unwrap();
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(power(&mut watch, 0), 100);
    drop(a);
    // B drives B and goes silent past the idle timeout.
    let mut b = raw_session(&addr);
    b.write_all(&run(1)).unwrap();
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(power(&mut watch, 1), 100);
    let deadline = Instant::now() + Duration::from_secs(5);
    while power(&mut watch, 0) != 0 || power(&mut watch, 1) != 0 {
        assert!(Instant::now() < deadline, "the motors still run");
        std::thread::sleep(Duration::from_millis(50));
    }
    drop(b);
    // The watching session, which drove nothing, leaves the brick as it is.
    let deadline = Instant::now() + Duration::from_secs(3);
    let mut text = std::fs::read_to_string(&log).unwrap();
    while !text.contains("drove (B)") && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
        text = std::fs::read_to_string(&log).unwrap();
    }
    assert!(text.contains("braked the motors it drove (A)"), "{text}");
    assert!(text.contains("braked the motors it drove (B)"), "{text}");
}

/// Issue 20 item 1: every host-loop command carries a tacho limit the brick enforces; a run of a
/// deployed program stops every port, not only the wheel ports (here the program's motor A).
#[test]
fn host_loop_commands_carry_a_tacho_limit_and_a_program_run_stops_every_port() {
    use nxtbal::workflows::run::brick::{run_on_brick, BrickRunOptions, Mode};
    let config = nxtbal::config::Config::seed();
    let options = |mode| BrickRunOptions {
        mode,
        duration_s: 0.5,
        period_s: f64::from(config.deploy.loop_period_ms) / 1000.0,
        gyro_port: 3,
        motor_ports: [1, 2],
        wheel_diameter_mm: config.physical.wheel_diameter_mm,
        program: config.deploy.clone(),
    };
    let vb = nxtbal::virtual_brick::VirtualBrick::new(&config.virtual_brick);
    let clock = vb.clock();
    let mut watch = Brick::new(Box::new(vb.another_link()));
    let mut brick = Brick::new(Box::new(vb));
    let mut limits = Vec::new();
    run_on_brick(
        &mut brick,
        &clock,
        &options(Mode::HostLoop(nxtbal::model::Gains::state_feedback(
            3.0, 0.3,
        ))),
        &std::sync::atomic::AtomicBool::new(false),
        &mut |s| {
            if s.t_s > 0.0 {
                let st = watch.get_output_state(1).unwrap();
                limits.push((st.tacho_limit_deg, st.power_pct));
            }
            Ok(())
        },
    )
    .unwrap();
    assert!(limits.len() > 10);
    for (limit, power) in limits {
        let period = f64::from(config.deploy.loop_period_ms) / 1000.0;
        assert_eq!(
            limit,
            nxtbal::workflows::motor_test::segment_tacho_limit_deg(power, period)
        );
        assert!(limit > 0, "never 'run forever'");
    }
    assert!(matches!(brick.last_motor_stop(), Some(Ok(()))));

    let vb = nxtbal::virtual_brick::VirtualBrick::new(&config.virtual_brick);
    let (clock, fw) = (vb.clock(), vb.shared());
    fw.lock()
        .unwrap()
        .flash_mut()
        .put("nxtbal.rxe", include_bytes!("vm/fixtures/echo.rxe"))
        .unwrap();
    let mut program = Brick::new(Box::new(vb.another_link()));
    let mut brick = Brick::new(Box::new(vb));
    let mut driven = false;
    run_on_brick(
        &mut brick,
        &clock,
        &options(Mode::Program("nxtbal.rxe".into())),
        &std::sync::atomic::AtomicBool::new(false),
        &mut |_| {
            // What the program does, through another link: motor A at full power.
            if !driven {
                program
                    .set_output_state(&nxtbal::nxt::protocol::OutputSettings::run(0, 100))
                    .unwrap();
                driven = true;
            }
            Ok(())
        },
    )
    .unwrap();
    assert!(driven);
    assert!(matches!(brick.last_motor_stop(), Some(Ok(()))));
    let fw = fw.lock().unwrap();
    // Braked until it stood still (the program's end only lets it coast down).
    assert_eq!(
        fw.motor_power(0),
        0,
        "motor A, which the program drove, stopped"
    );
    assert!(
        fw.motor_speed_deg_s(0).abs() < 50.0,
        "motor A still turns at {} deg/s",
        fw.motor_speed_deg_s(0)
    );
}

/// Issue 20 item 1: when the link dies mid-capture the CLI does not claim the motors were
/// stopped; it says it could not confirm it and names `brick stop` with the brick given.
#[test]
fn a_dead_link_mid_capture_is_not_reported_as_stopped_motors() {
    let (server, addr) = common::serve_virtual_brick();
    let dir = tempfile::tempdir().unwrap();
    let mut test = std::process::Command::new(assert_cmd::cargo::cargo_bin("nxtbal"))
        .args(["motor-test", "--brick", &format!("tcp:{addr}"), "--out"])
        .arg(dir.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let csv_path = dir.path().join("motor_test.csv");
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::fs::read_to_string(&csv_path).map_or(0, |t| t.lines().count()) <= 30 {
        assert!(Instant::now() < deadline, "no records after 20 s");
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(server);
    let status = test.wait().unwrap();
    let mut stderr = String::new();
    std::io::Read::read_to_string(test.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(!stderr.contains("motors were stopped"), "{stderr}");
    assert!(
        stderr.contains(&format!(
            "could not confirm the motors stopped: run `nxtbal brick stop --brick tcp:{addr}`"
        )),
        "{stderr}"
    );
    assert!(stderr.contains("records are kept"), "{stderr}");
}

/// The gyro's on-brick logger drives no motor: when its link dies, the error says what failed
/// and nothing about motors (it once said "could not confirm the motors stopped").
#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn a_dead_link_during_the_gyro_logger_says_nothing_of_motors() {
    let (server, addr) = common::serve_virtual_brick();
    let dir = tempfile::tempdir().unwrap();
    let mut test = std::process::Command::new(assert_cmd::cargo::cargo_bin("nxtbal"))
        .args(["gyro-idle", "--on-brick", "--samples", "3000", "--brick"])
        .arg(format!("tcp:{addr}"))
        .arg("--out")
        .arg(dir.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(3));
    drop(server);
    let status = test.wait().unwrap();
    let mut stderr = String::new();
    std::io::Read::read_to_string(test.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("running nxtbal_gyro.rxe on the brick"),
        "{stderr}"
    );
    assert!(!stderr.contains("motors"), "{stderr}");
}

/// Issue 20 item 6: a signal while the plot is drawn (after the capture) still exits 128 + n.
#[test]
fn a_signal_while_plotting_exits_128_plus_n() {
    let mut judged = 0;
    for _ in 0..20 {
        let dir = tempfile::tempdir().unwrap();
        let mut test = std::process::Command::new(assert_cmd::cargo::cargo_bin("nxtbal"))
            .args(["motor-test", "--brick", "sim", "--out"])
            .arg(dir.path())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let (svg, png) = (
            dir.path().join("motor_test.svg"),
            dir.path().join("motor_test.png"),
        );
        let deadline = Instant::now() + Duration::from_secs(20);
        while !svg.exists() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_micros(200));
        }
        // Only a signal sent while the PNG is still being drawn is judged.
        let plotting = !png.exists();
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(test.id() as libc::pid_t, libc::SIGTERM) };
        let status = test.wait().unwrap();
        let mut stderr = String::new();
        std::io::Read::read_to_string(test.stderr.as_mut().unwrap(), &mut stderr).unwrap();
        if plotting {
            assert_eq!(status.code(), Some(128 + libc::SIGTERM), "{stderr}");
            assert!(stderr.contains("SIGTERM"), "{stderr}");
            judged += 1;
            if judged >= 3 {
                break;
            }
        }
    }
    assert!(judged > 0, "never caught the plot being drawn");
}
