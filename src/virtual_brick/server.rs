//! The virtual brick over TCP, speaking nxt-python's `nxt-server` protocol, in real time.
//!
//! A client connects, sends `0x98` and is told the link type (`usb`); then every telegram goes
//! raw, one per write, and a reply-wanted one gets one reply write. `0x99` ends the session.
//! Unlike `nxt-server`, several clients may be connected at once (they share the one brick).
//!
//! The reader splits coalesced telegrams by the firmware's request lengths, answers a telegram cut
//! short (no more bytes for [`TRUNCATED_AFTER`]) with "insane packet", and closes a session that
//! sends a byte no telegram starts with, or more than [`MAX_BUFFERED`] bytes at once. A client that
//! vanishes only ends its own session. Nothing here touches the host's file system.

use super::{status, Firmware};
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The handshake byte: "which link are you?".
pub const HANDSHAKE: u8 = 0x98;
/// The end-of-session byte.
pub const END_SESSION: u8 = 0x99;
/// The link type the server reports.
pub const LINK_TYPE: &[u8] = b"usb";
/// A partial telegram with no new bytes for this long is answered as truncated.
pub const TRUNCATED_AFTER: Duration = Duration::from_millis(500);
/// A session that piles up more unparsed bytes than this is closed.
pub const MAX_BUFFERED: usize = 4096;
const MAX_TELEGRAM: usize = 64;

/// How a session ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SessionEnd {
    /// The client sent 0x99.
    EndOfSession,
    /// The client closed the connection (or it broke).
    Disconnected,
    /// The client sent a byte no telegram starts with.
    BadProtocol(u8),
    /// The client sent too much without a telegram boundary.
    Oversize,
    /// The server was asked to stop.
    Stopped,
}

/// What the server tells its owner (the CLI prints these; the library never prints).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Event {
    /// A client connected.
    Connected(SocketAddr),
    /// A session ended.
    Ended(SocketAddr, SessionEnd),
}

/// How the next telegram in a buffer looks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Next {
    Handshake,
    End,
    Telegram(usize),
    Incomplete,
    Garbage(u8),
}

/// The length of the telegram at the start of `buf`, by the firmware's request layouts.
fn next_telegram(buf: &[u8]) -> Next {
    let Some(&ty) = buf.first() else {
        return Next::Incomplete;
    };
    match ty {
        HANDSHAKE => return Next::Handshake,
        END_SESSION => return Next::End,
        0x00 | 0x80 | 0x01 | 0x81 | 0x02 => {}
        other => return Next::Garbage(other),
    }
    if buf.len() < 2 {
        return Next::Incomplete;
    }
    let op = buf[1];
    let all = buf.len().min(MAX_TELEGRAM);
    let fixed = |n: usize| Some(n);
    let with_count = |at: usize, base: usize| buf.get(at).map(|n| base + *n as usize);
    let len = match (ty & 0x7F, op) {
        (0x00, 0x00) => fixed(22),
        (0x00, 0x01) | (0x00, 0x0B) | (0x00, 0x0C) | (0x00, 0x0D) | (0x00, 0x11) => fixed(2),
        (0x00, 0x02) => fixed(23),
        (0x00, 0x03) => fixed(6),
        (0x00, 0x04) => fixed(12),
        (0x00, 0x05) => fixed(5),
        (0x00, 0x06..=0x08) | (0x00, 0x0E) | (0x00, 0x10) => fixed(3),
        (0x00, 0x09) => with_count(3, 4),
        (0x00, 0x0A) => fixed(4),
        (0x00, 0x0F) => with_count(3, 5),
        (0x00, 0x13) => fixed(5),
        (0x01, 0x80) | (0x01, 0x85) | (0x01, 0x86) | (0x01, 0x8C) | (0x01, 0x90) => fixed(22),
        (0x01, 0x81) | (0x01, 0x89) | (0x01, 0x8B) => fixed(26),
        (0x01, 0x82) => fixed(5),
        (0x01, 0x84) | (0x01, 0x87) | (0x01, 0x8D) | (0x01, 0x91) | (0x01, 0x92) | (0x01, 0xA1) => {
            fixed(3)
        }
        (0x01, 0x88) | (0x01, 0x9A) | (0x01, 0x9B) | (0x01, 0xA0) | (0x01, 0xA4) => fixed(2),
        (0x01, 0x94) => fixed(10),
        (0x01, 0xA2) => fixed(4),
        // Implicit lengths (WRITE, SET BRICK NAME, BOOT, replies, unknown opcodes): a client
        // waits for their reply, so whatever arrived is the telegram.
        _ => fixed(all),
    };
    match len {
        // A declared length beyond a telegram's maximum is not one: let the firmware judge what
        // arrived.
        Some(n) if n > MAX_TELEGRAM => Next::Telegram(all),
        Some(n) if n <= buf.len() => Next::Telegram(n),
        _ => Next::Incomplete,
    }
}

/// Most clients served at once; more are turned away (closed) until one leaves.
pub const MAX_SESSIONS: usize = 8;

/// Serves `firmware` on `listener` until `stop` is set. Each client gets its own thread, so a
/// client that stays connected and silent does not lock the others out; they share one brick.
pub fn serve(
    listener: TcpListener,
    firmware: Arc<Mutex<Firmware>>,
    stop: Arc<AtomicBool>,
    mut on_event: impl FnMut(Event),
) -> std::io::Result<()> {
    listener.set_nonblocking(true)?;
    let start = Instant::now();
    let t0 = lock(&firmware).now_s();
    let (tx, rx) = std::sync::mpsc::channel::<Event>();
    let mut sessions: Vec<std::thread::JoinHandle<()>> = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        while let Ok(e) = rx.try_recv() {
            on_event(e);
        }
        sessions.retain(|h| !h.is_finished());
        match listener.accept() {
            Ok((stream, peer)) => {
                if sessions.len() >= MAX_SESSIONS {
                    drop(stream);
                    continue;
                }
                on_event(Event::Connected(peer));
                let (fw, st, tx) = (firmware.clone(), stop.clone(), tx.clone());
                sessions.push(std::thread::spawn(move || {
                    let end = session(stream, &fw, &st, start, t0);
                    let _ = tx.send(Event::Ended(peer, end));
                }));
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(10));
            }
            // A failed accept (e.g. the client gave up) does not stop the server.
            Err(_) => std::thread::sleep(Duration::from_millis(10)),
        }
    }
    for h in sessions {
        let _ = h.join();
    }
    while let Ok(e) = rx.try_recv() {
        on_event(e);
    }
    Ok(())
}

fn lock(m: &Mutex<Firmware>) -> std::sync::MutexGuard<'_, Firmware> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Serves one client; when it leaves, the file handles it left open are closed, as the firmware
/// closes a USB host's handles when the cable is pulled.
fn session(
    stream: TcpStream,
    firmware: &Mutex<Firmware>,
    stop: &AtomicBool,
    start: Instant,
    t0: f64,
) -> SessionEnd {
    let mut handles = Vec::new();
    let end = serve_client(stream, firmware, stop, start, t0, &mut handles);
    let mut fw = lock(firmware);
    for h in handles {
        let _ = fw.flash.close(h);
    }
    end
}

/// Notes the handles a system command opened or closed.
fn track_handles(telegram: &[u8], reply: Option<&[u8]>, handles: &mut Vec<u8>) {
    if telegram.len() < 3 || telegram[0] & 0x7F != 0x01 {
        return;
    }
    match (telegram[1], reply) {
        (0x80 | 0x81 | 0x86 | 0x89 | 0x8B | 0x8C, Some(r)) if r.len() > 3 && r[2] == 0 => {
            handles.push(r[3]);
        }
        (0x84, _) => handles.retain(|h| *h != telegram[2]),
        _ => {}
    }
}

fn serve_client(
    mut stream: TcpStream,
    firmware: &Mutex<Firmware>,
    stop: &AtomicBool,
    start: Instant,
    t0: f64,
    handles: &mut Vec<u8>,
) -> SessionEnd {
    if stream.set_nonblocking(false).is_err()
        || stream.set_nodelay(true).is_err()
        || stream
            .set_read_timeout(Some(Duration::from_millis(100)))
            .is_err()
    {
        return SessionEnd::Disconnected;
    }
    let mut buf: Vec<u8> = Vec::new();
    let mut last_data = Instant::now();
    let mut chunk = [0u8; 1024];
    loop {
        // Answer every complete telegram in the buffer.
        loop {
            match next_telegram(&buf) {
                Next::Handshake => {
                    buf.remove(0);
                    if stream.write_all(LINK_TYPE).is_err() {
                        return SessionEnd::Disconnected;
                    }
                }
                Next::End => return SessionEnd::EndOfSession,
                Next::Garbage(b) => return SessionEnd::BadProtocol(b),
                Next::Telegram(n) => {
                    let telegram: Vec<u8> = buf.drain(..n).collect();
                    let reply = {
                        let mut fw = lock(firmware);
                        // Served over TCP the brick runs in real time.
                        fw.advance_to(t0 + start.elapsed().as_secs_f64());
                        fw.handle(&telegram)
                    };
                    track_handles(&telegram, reply.as_deref(), handles);
                    if let Some(reply) = reply {
                        if stream.write_all(&reply).is_err() {
                            return SessionEnd::Disconnected;
                        }
                    }
                }
                Next::Incomplete => break,
            }
        }
        if stop.load(Ordering::Relaxed) {
            return SessionEnd::Stopped;
        }
        match stream.read(&mut chunk) {
            Ok(0) => return SessionEnd::Disconnected,
            Ok(n) => {
                buf.extend_from_slice(&chunk[..n]);
                last_data = Instant::now();
                if buf.len() > MAX_BUFFERED {
                    return SessionEnd::Oversize;
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) =>
            {
                if !buf.is_empty() && last_data.elapsed() >= TRUNCATED_AFTER {
                    // A telegram cut short: answer it as an insane packet if it wanted a reply.
                    if buf.len() >= 2 && buf[0] & 0x80 == 0 && buf[0] != 0x02 {
                        let reply = [0x02, buf[1], status::BAD_PACKET];
                        if stream.write_all(&reply).is_err() {
                            return SessionEnd::Disconnected;
                        }
                    }
                    buf.clear();
                }
            }
            Err(_) => return SessionEnd::Disconnected,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coalesced_no_reply_telegrams_split_by_length() {
        // Four PLAY TONEs as nxt-test sends them, merged by Nagle.
        let mut buf = Vec::new();
        for f in [300u16, 400, 500, 600] {
            buf.extend_from_slice(&[0x80, 0x03]);
            buf.extend_from_slice(&f.to_le_bytes());
            buf.extend_from_slice(&50u16.to_le_bytes());
        }
        assert_eq!(next_telegram(&buf), Next::Telegram(6));
        assert_eq!(next_telegram(&buf[..5]), Next::Incomplete);
        // MESSAGE WRITE and LS WRITE carry their own length.
        assert_eq!(
            next_telegram(&[0x00, 0x09, 0, 3, b'h', b'i', 0, 0x00]),
            Next::Telegram(7)
        );
        assert_eq!(
            next_telegram(&[0x00, 0x0F, 3, 2, 6, 0x02, 0x42, 0x00]),
            Next::Telegram(7)
        );
        assert_eq!(next_telegram(&[0x00, 0x0F, 3, 2]), Next::Incomplete);
        assert_eq!(next_telegram(&[HANDSHAKE, 0x00]), Next::Handshake);
        assert_eq!(next_telegram(&[0x55]), Next::Garbage(0x55));
        // An absurd declared size does not wait forever.
        assert_eq!(
            next_telegram(&[0x00, 0x09, 0, 200, 1, 2]),
            Next::Telegram(6)
        );
    }
}
