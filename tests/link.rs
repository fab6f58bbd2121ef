//! The typed Brick API end to end on the virtual brick, in process and over the TCP server, the
//! server's robustness, and the unmodified nxt-python client against it.

use nxtbal::config::Config;
use nxtbal::nxt::brick::{Brick, BrickError};
use nxtbal::nxt::protocol::{BrickStatus, OutputSettings, ProtocolError, SensorMode, SensorType};
use nxtbal::nxt::tcp::{TcpAddr, TcpTransport};
use nxtbal::nxt::transport::TransportError;
use nxtbal::virtual_brick::server::{self, SessionEnd};
use nxtbal::virtual_brick::{Firmware, VirtualBrick};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

struct Server {
    addr: SocketAddr,
    firmware: Arc<Mutex<Firmware>>,
    stop: Arc<AtomicBool>,
    ends: Arc<Mutex<Vec<SessionEnd>>>,
    thread: Option<JoinHandle<()>>,
}

impl Server {
    fn start() -> Server {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let firmware = Arc::new(Mutex::new(Firmware::new(&Config::seed().virtual_brick)));
        let stop = Arc::new(AtomicBool::new(false));
        let ends = Arc::new(Mutex::new(Vec::new()));
        let (fw, st, en) = (firmware.clone(), stop.clone(), ends.clone());
        let thread = std::thread::spawn(move || {
            server::serve(listener, fw, st, |e| {
                if let server::Event::Ended(_, end) = e {
                    en.lock().unwrap().push(end);
                }
            })
            .unwrap();
        });
        Server {
            addr,
            firmware,
            stop,
            ends,
            thread: Some(thread),
        }
    }

    fn brick(&self) -> Brick {
        let addr = TcpAddr {
            host: "127.0.0.1".into(),
            port: self.addr.port(),
        };
        Brick::new(Box::new(
            TcpTransport::connect(&addr, Duration::from_secs(2)).unwrap(),
        ))
    }

    fn raw(&self) -> TcpStream {
        let s = TcpStream::connect(self.addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
        s
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn exercise(brick: &mut Brick) {
    let info = brick.device_info().unwrap();
    assert_eq!(info.name, "NXT");
    assert_eq!(info.bluetooth_address_string(), "00:16:53:00:00:01");
    let fw = brick.firmware_version().unwrap();
    assert_eq!(
        (
            fw.protocol_major,
            fw.protocol_minor,
            fw.firmware_major,
            fw.firmware_minor
        ),
        (1, 124, 1, 29)
    );
    assert_eq!(brick.get_battery_level_mv().unwrap(), 8200);

    // Files: a multi-chunk upload, a listing that closes its handle, a download, a delete.
    let data: Vec<u8> = (0..1000u32).map(|i| (i * 7 % 251) as u8).collect();
    let mut calls = 0;
    brick
        .upload("data.bin", &data, &mut |_, _| calls += 1)
        .unwrap();
    assert!(calls > 10, "progress reported per chunk");
    brick.upload("b.txt", b"bee", &mut |_, _| {}).unwrap();
    let files = brick.list_files("*.*").unwrap();
    let names: Vec<(&str, u32)> = files
        .iter()
        .map(|f| (f.name.as_str(), f.size_bytes))
        .collect();
    assert_eq!(names, vec![("data.bin", 1000), ("b.txt", 3)]);
    assert_eq!(brick.download("data.bin", &mut |_, _| {}).unwrap(), data);
    brick.delete("b.txt").unwrap();
    let err = brick.delete("b.txt").unwrap_err();
    assert_eq!(err.status(), Some(BrickStatus::FileNotFound));
    assert!(brick.list_files("*.txt").unwrap().is_empty());

    // A motor and the gyro.
    brick.set_output_state(&OutputSettings::run(0, 75)).unwrap();
    std::thread::sleep(Duration::from_millis(20));
    brick
        .set_input_mode(3, SensorType::LightInactive, SensorMode::Raw)
        .unwrap();
    let mut gyro = brick.get_input_values(3).unwrap();
    for _ in 0..50 {
        if gyro.valid {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
        gyro = brick.get_input_values(3).unwrap();
    }
    assert!(gyro.valid);
    assert!((595..=605).contains(&gyro.raw_adc), "{}", gyro.raw_adc);
    let out = brick.get_output_state(0).unwrap();
    assert_eq!(out.power_pct, 75);
    assert!(
        out.tacho_count_deg > 0,
        "the motor turned: {}",
        out.tacho_count_deg
    );
    brick.set_output_state(&OutputSettings::coast(0)).unwrap();

    // The accelerometer on S1 over I2C.
    brick
        .set_input_mode(0, SensorType::LowSpeed9V, SensorMode::Raw)
        .unwrap();
    std::thread::sleep(Duration::from_millis(30));
    let mut id = Err(BrickError::Protocol(ProtocolError::Status(
        BrickStatus::ChannelNotReady,
    )));
    for _ in 0..50 {
        id = brick.i2c_read(0, 0x02, 0x08, 8, 50);
        if id.is_ok() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(id.unwrap(), b"HITECHNC");

    // Programs and mailboxes.
    assert_eq!(brick.current_program_name().unwrap(), None);
    brick
        .upload(
            "prog.rxe",
            include_bytes!("vm/fixtures/echo.rxe"),
            &mut |_, _| {},
        )
        .unwrap();
    brick.start_program("prog.rxe").unwrap();
    assert_eq!(
        brick.current_program_name().unwrap().as_deref(),
        Some("prog.rxe")
    );
    brick.message_write(2, b"go").unwrap();
    assert_eq!(brick.message_read(2, 0, true).unwrap().message, b"go");
    let empty = brick.message_read(2, 0, true).unwrap_err();
    assert_eq!(empty.status(), Some(BrickStatus::EmptyMailbox));
    // The program (tests/vm/echo.nxc) answers mailbox 1 on mailbox 11.
    brick.message_write(1, b"ping").unwrap();
    let mut reply = Err(empty);
    for _ in 0..100 {
        reply = brick.message_read(11, 0, true);
        if reply.is_ok() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(reply.unwrap().message, b"re:ping");
    let empty = brick.message_read(2, 0, true).unwrap_err();
    assert_eq!(empty.status(), Some(BrickStatus::EmptyMailbox));
    brick.stop_program().unwrap();
}

#[test]
fn brick_api_end_to_end_in_process() {
    let vb = VirtualBrick::new(&Config::seed().virtual_brick);
    let fw = vb.shared();
    let mut brick = Brick::new(Box::new(vb));
    exercise(&mut brick);
    assert_eq!(
        fw.lock().unwrap().flash().open_handles(),
        0,
        "no handle left open"
    );
}

#[test]
fn brick_api_end_to_end_over_tcp() {
    let server = Server::start();
    let mut brick = server.brick();
    exercise(&mut brick);
    drop(brick);
    // STOP PROGRAM ends the program at the brick's next frame (c_cmd.c: DeactivateFlag, then
    // cCmdCtrl), which closes its file; served, the brick's clock follows real time.
    let mut handles = 1;
    for _ in 0..100 {
        handles = server.firmware.lock().unwrap().flash().open_handles();
        if handles == 0 {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(handles, 0);
}

#[test]
fn server_survives_coalescing_garbage_truncation_oversize_and_disconnects() {
    let server = Server::start();
    // Coalesced: two no-reply tones and a battery request in one write get exactly one reply.
    let mut s = server.raw();
    s.write_all(&[0x98]).unwrap();
    let mut kind = [0u8; 3];
    s.read_exact(&mut kind).unwrap();
    assert_eq!(&kind, b"usb");
    s.write_all(&[
        0x80, 0x03, 0x2C, 0x01, 0x32, 0x00, 0x80, 0x03, 0x90, 0x01, 0x32, 0x00, 0x00, 0x0B,
    ])
    .unwrap();
    let mut reply = [0u8; 5];
    s.read_exact(&mut reply).unwrap();
    assert_eq!(reply, [0x02, 0x0B, 0x00, 0x08, 0x20]);
    assert_eq!(
        server.firmware.lock().unwrap().tones(),
        &[(300, 50), (400, 50)]
    );

    // Truncated: half a GET OUTPUT STATE, then silence, is answered as an insane packet.
    s.write_all(&[0x00, 0x06]).unwrap();
    let mut reply = [0u8; 3];
    s.read_exact(&mut reply).unwrap();
    assert_eq!(reply, [0x02, 0x06, 0xBF]);

    // Garbage: the session is closed, the server lives on.
    s.write_all(&[0x55, 0x01]).unwrap();
    let mut buf = [0u8; 8];
    assert_eq!(s.read(&mut buf).unwrap_or(0), 0, "closed");
    drop(s);

    // Oversize: more than the server buffers without a telegram boundary.
    let mut s = server.raw();
    let big = vec![0x01u8; 8192];
    let _ = s.write_all(&[0x01, 0x83]);
    let _ = s.write_all(&big);
    std::thread::sleep(Duration::from_millis(300));
    // This client stays connected and silent: it must not lock the next one out.
    let _idle = s;

    // An abrupt disconnect mid-telegram.
    let mut s = server.raw();
    s.write_all(&[0x01, 0x81, b'x']).unwrap();
    drop(s);

    // And a fresh client is still served.
    let mut brick = server.brick();
    assert_eq!(brick.get_battery_level_mv().unwrap(), 8200);
    drop(brick);
    std::thread::sleep(Duration::from_millis(200));
    let ends = server.ends.lock().unwrap().clone();
    assert!(ends.contains(&SessionEnd::BadProtocol(0x55)), "{ends:?}");
    assert!(ends.contains(&SessionEnd::Disconnected), "{ends:?}");
    assert!(ends.contains(&SessionEnd::EndOfSession), "{ends:?}");
}

#[test]
fn faults_are_typed_errors() {
    // A server that accepts, handshakes, and then never answers: a timeout.
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let t = std::thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        let mut b = [0u8; 1];
        s.read_exact(&mut b).unwrap();
        s.write_all(b"usb").unwrap();
        let mut sink = [0u8; 64];
        let _ = s.read(&mut sink);
        std::thread::sleep(Duration::from_millis(400));
        // Then a reply with the wrong opcode echo, then hang up.
        let _ = s.read(&mut sink);
        let _ = s.write_all(&[0x02, 0x99, 0x00, 0x00, 0x00]);
        std::thread::sleep(Duration::from_millis(100));
    });
    let addr = TcpAddr {
        host: "127.0.0.1".into(),
        port,
    };
    let mut brick = Brick::new(Box::new(
        TcpTransport::connect(&addr, Duration::from_secs(2)).unwrap(),
    ))
    .with_reply_timeout(Duration::from_millis(100));
    assert!(matches!(
        brick.get_battery_level_mv(),
        Err(BrickError::Transport(TransportError::Timeout { .. }))
    ));
    std::thread::sleep(Duration::from_millis(400));
    brick.set_reply_timeout(Duration::from_millis(1000));
    let e = brick.get_battery_level_mv().unwrap_err();
    assert!(
        matches!(
            e,
            BrickError::Protocol(ProtocolError::WrongOpcode { .. }) | BrickError::Transport(_)
        ),
        "{e:?}"
    );
    t.join().unwrap();
    let e = brick.get_battery_level_mv().unwrap_err();
    assert!(
        matches!(e, BrickError::Transport(_)),
        "after the hang-up: {e:?}"
    );
}

/// Finds a tool of nxt-python (or the python3 it runs on): in `$NXTBAL_NXT_PYTHON_BIN` (a
/// venv's `bin`, e.g. /opt/nxtbal-venv/bin) when that is set, else on PATH. The test that calls
/// this is `#[ignore]`d, so it fails, naming the package, if the tool is missing when it is asked
/// to run.
fn nxt_python_tool(name: &str) -> std::path::PathBuf {
    let venv = std::env::var_os("NXTBAL_NXT_PYTHON_BIN").map(std::path::PathBuf::from);
    venv.iter()
        .cloned()
        .chain(
            std::env::var_os("PATH")
                .into_iter()
                .flat_map(|paths| std::env::split_paths(&paths).collect::<Vec<_>>()),
        )
        .map(|p| p.join(name))
        .find(|p| p.is_file())
        .unwrap_or_else(|| {
            panic!(
                "{name} is not in $NXTBAL_NXT_PYTHON_BIN or on PATH (python3 -m venv \
                 /opt/nxtbal-venv && /opt/nxtbal-venv/bin/pip install nxt-python, then put \
                 /opt/nxtbal-venv/bin on PATH or in NXTBAL_NXT_PYTHON_BIN)"
            )
        })
}

#[test]
#[ignore = "needs nxt-python (in a venv: see README, On a fresh machine)"]
fn unmodified_nxt_python_talks_to_the_server() {
    let nxt_test = nxt_python_tool("nxt-test");
    let nxt_push = nxt_python_tool("nxt-push");
    let server = Server::start();
    let port = server.addr.port().to_string();
    let args = [
        "--backend",
        "socket",
        "--server-host",
        "127.0.0.1",
        "--server-port",
        &port,
    ];
    let home = tempfile::tempdir().unwrap();
    let dir = tempfile::tempdir().unwrap();
    // Runs an nxt-python tool (or python3) in `dir` with its own HOME; its stdout, once it
    // succeeded.
    let run_ok = |cmd: &mut std::process::Command| -> String {
        let out = cmd
            .current_dir(dir.path())
            .env("HOME", home.path())
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(
            out.status.success(),
            "{cmd:?} failed: {text}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        text
    };
    let text = run_ok(std::process::Command::new(nxt_test).args(args));
    assert!(text.contains("NXT brick name: NXT"), "{text}");
    assert!(text.contains("Protocol version 1.124"), "{text}");
    assert!(text.contains("Firmware version 1.29"), "{text}");
    assert!(text.contains("Battery level 8200 mV"), "{text}");
    assert_eq!(
        server.firmware.lock().unwrap().tones().len(),
        4,
        "nxt-test's four tones"
    );

    let payload: Vec<u8> = (0..300u32).map(|i| (i % 256) as u8).collect();
    std::fs::write(dir.path().join("pushed.bin"), &payload).unwrap();
    run_ok(
        std::process::Command::new(&nxt_push)
            .args(args)
            .arg("pushed.bin"),
    );
    // Read it back with our own TCP client.
    let mut brick = server.brick();
    assert_eq!(
        brick.download("pushed.bin", &mut |_, _| {}).unwrap(),
        payload
    );

    // A program: nxt-push uploads tests/vm/echo.nxc's .rxe, nxt-python starts it, writes to
    // its mailbox 1 and reads the reply that the program (running on the VM) sends to 11.
    std::fs::write(
        dir.path().join("echo.rxe"),
        include_bytes!("vm/fixtures/echo.rxe"),
    )
    .unwrap();
    run_ok(
        std::process::Command::new(&nxt_push)
            .args(args)
            .arg("echo.rxe"),
    );
    let script = format!(
        r#"
import time, nxt.locator
from nxt.error import EmptyMailboxError
b = nxt.locator.find(backends=["socket"], server_host="127.0.0.1", server_port={port})
b.start_program("echo.rxe")
time.sleep(0.1)
print("running", b.get_current_program_name())
b.message_write(1, b"ping")
for _ in range(100):
    try:
        print("reply", b.message_read(11, 0, True)[1].decode())
        break
    except EmptyMailboxError:
        time.sleep(0.02)
b.message_write(1, b"quit")
time.sleep(0.2)
try:
    print("after quit", b.get_current_program_name())
except Exception as e:
    print("after quit:", type(e).__name__)
"#
    );
    let text = run_ok(
        std::process::Command::new(nxt_python_tool("python3"))
            .arg("-c")
            .arg(&script),
    );
    assert!(text.contains("running echo.rxe"), "{text}");
    assert!(text.contains("reply re:ping"), "{text}");
    assert!(text.contains("after quit: NoActiveProgramError"), "{text}");
}

#[test]
fn a_client_that_vanishes_does_not_leak_file_handles() {
    let server = Server::start();
    server
        .firmware
        .lock()
        .unwrap()
        .flash_mut()
        .put("x.txt", b"data")
        .unwrap();
    for _ in 0..20 {
        let mut s = server.raw();
        s.write_all(&[0x98]).unwrap();
        let mut kind = [0u8; 3];
        s.read_exact(&mut kind).unwrap();
        let mut open = vec![0x01, 0x80];
        let mut name = b"x.txt".to_vec();
        name.resize(20, 0);
        open.extend(name);
        s.write_all(&open).unwrap();
        let mut reply = [0u8; 8];
        s.read_exact(&mut reply).unwrap();
        assert_eq!(reply[2], 0x00, "OPEN READ succeeds: handles do not run out");
        drop(s); // gone without CLOSE
        std::thread::sleep(Duration::from_millis(30));
    }
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(server.firmware.lock().unwrap().flash().open_handles(), 0);
}
