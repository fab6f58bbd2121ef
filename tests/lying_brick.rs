//! Issue 20 item 3: what a brick sends is checked before it is shown or stored. A lying brick
//! is either a fake one written here (a TCP server on 127.0.0.1 that speaks the nxt-server
//! protocol and answers with terminal escapes), a link wrapped around the virtual brick that
//! mangles one reply, or the virtual brick itself with hidden `[virtual]` values (`--set`)
//! that make its motor turn impossibly fast or its battery read 65,535 mV.

use assert_cmd::Command;
use std::io::{Read, Write};
use std::net::TcpListener;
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
