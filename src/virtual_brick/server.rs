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
//!
//! No client can break the brick for the others:
//! - every file handle a session opens is its own, whether or not the OPEN asked for a reply;
//!   READ, WRITE, CLOSE and FIND NEXT on a handle another session owns are answered "illegal
//!   handle", and whatever a session left open is closed when it ends;
//! - a session that completes no telegram for [`ServeOptions::idle_timeout`]
//!   (`virtual.server.idle_timeout_s`) is closed: the clock counts from the last complete
//!   telegram, so a client dribbling a byte at a time (slowloris) is closed as a silent one is;
//! - a reply the client does not take (it never reads, so the socket's buffers fill) is given up
//!   after the idle timeout too, and the session closed;
//! - a session holds at most [`ServeOptions::handles_per_session`]
//!   (`virtual.server.handles_per_session`) of the brick's 16 file handles; an OPEN past that is
//!   answered "no more handles", so one session cannot take them all;
//! - when [`ServeOptions::max_sessions`] clients are connected, a new one is sent
//!   [`BUSY`]` N\n` (N: the session limit) and closed, which nxtbal's client reports as "the server
//!   is busy (N sessions)";
//! - the simulation keeps up with real time (the accept loop advances it every 10 ms, so a
//!   started program runs with no client talking), in steps of at most [`CATCH_UP_STEP_S`] simulated
//!   seconds, releasing the lock between steps, so a long idle never stalls the other sessions.

use super::fs::{ILLEGAL_HANDLE, MAX_HANDLES, NO_MORE_HANDLES};
use super::{reply_payload_len, status, Firmware};
pub use crate::nxt::tcp::BUSY;
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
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
/// The longest telegram a client sends (the USB packet size).
pub const MAX_TELEGRAM: usize = 64;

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
    /// The client completed no telegram for the idle timeout.
    IdleTimeout,
    /// The client took no reply bytes for the idle timeout (it does not read).
    NotReading,
}

/// What the server tells its owner (the CLI prints these; the library never prints).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Event {
    /// A client connected.
    Connected(SocketAddr),
    /// A session ended.
    Ended(SocketAddr, SessionEnd),
    /// A client was turned away because every session was in use.
    Refused(SocketAddr),
    /// A session that did not end with 0x99 (it dropped, timed out, was closed for what it sent)
    /// had driven these motor ports (0..=2): the server braked them. A real brick cannot do
    /// this: its motors run on after the host goes (only a tacho limit stops them).
    MotorsStopped(SocketAddr, Vec<u8>),
}

/// How the next telegram in a session's buffer looks ([`next_telegram`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// The nxt-server handshake byte ([`HANDSHAKE`]).
    Handshake,
    /// The end-of-session byte (0x99).
    End,
    /// A telegram of this many bytes (at least 2, at most [`MAX_TELEGRAM`]).
    Telegram(usize),
    /// Not enough bytes yet to tell.
    Incomplete,
    /// A first byte no telegram starts with.
    Garbage(u8),
}

/// The length of the telegram at the start of `buf`, by the firmware's request layouts: the
/// server's splitter of coalesced telegrams (public for the fuzz targets). Telegrams whose
/// length is implicit (system WRITE, SET BRICK NAME, unknown opcodes) take what arrived.
pub fn next_telegram(buf: &[u8]) -> Next {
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

/// Most clients served at once by default; more are told [`BUSY`] and closed until one leaves.
pub const MAX_SESSIONS: usize = 8;
/// The default idle timeout (`virtual.server.idle_timeout_s`).
pub const DEFAULT_IDLE_TIMEOUT: Duration = Duration::from_secs(30);
/// The default handle quota of a session (`virtual.server.handles_per_session`): half the
/// brick's [`MAX_HANDLES`].
pub const DEFAULT_HANDLES_PER_SESSION: usize = 8;
/// How often a session blocked on a write looks at the stop flag and its deadline.
const WRITE_POLL: Duration = Duration::from_millis(100);
/// The most simulated time one lock hold advances the brick by, s.
pub const CATCH_UP_STEP_S: f64 = 0.25;
/// At most this many refusals are being written at once; beyond, a client is just closed.
const MAX_REFUSING: usize = 16;

/// How the server treats its clients.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServeOptions {
    /// Most clients served at once.
    pub max_sessions: usize,
    /// A session that completes no telegram (or takes no reply) for this long is closed.
    pub idle_timeout: Duration,
    /// Most file handles one session may hold open at once.
    pub handles_per_session: usize,
}

impl Default for ServeOptions {
    fn default() -> Self {
        ServeOptions {
            max_sessions: MAX_SESSIONS,
            idle_timeout: DEFAULT_IDLE_TIMEOUT,
            handles_per_session: DEFAULT_HANDLES_PER_SESSION,
        }
    }
}

/// What the sessions share: the brick, which session owns each file handle (0: none), and the
/// real time the brick's clock follows.
struct Shared {
    firmware: Arc<Mutex<Firmware>>,
    owners: Mutex<[u64; MAX_HANDLES]>,
    /// Which session last set each motor port's output state (0: none).
    drivers: Mutex<[u64; 3]>,
    start: Instant,
    t0: f64,
    idle_timeout: Duration,
    handles_per_session: usize,
}

/// Serves `firmware` on `listener` until `stop` is set, with the default [`ServeOptions`].
pub fn serve(
    listener: TcpListener,
    firmware: Arc<Mutex<Firmware>>,
    stop: Arc<AtomicBool>,
    on_event: impl FnMut(Event),
) -> std::io::Result<()> {
    serve_with(listener, firmware, stop, &ServeOptions::default(), on_event)
}

/// Serves `firmware` on `listener` until `stop` is set. Each client gets its own thread, so a
/// client that stays connected and silent does not lock the others out; they share one brick.
pub fn serve_with(
    listener: TcpListener,
    firmware: Arc<Mutex<Firmware>>,
    stop: Arc<AtomicBool>,
    options: &ServeOptions,
    mut on_event: impl FnMut(Event),
) -> std::io::Result<()> {
    listener.set_nonblocking(true)?;
    let t0 = lock(&firmware).now_s();
    let shared = Arc::new(Shared {
        firmware,
        owners: Mutex::new([0; MAX_HANDLES]),
        drivers: Mutex::new([0; 3]),
        start: Instant::now(),
        t0,
        idle_timeout: options.idle_timeout,
        handles_per_session: options.handles_per_session,
    });
    let next_id = AtomicU64::new(1);
    let refusing = Arc::new(AtomicUsize::new(0));
    let (tx, rx) = std::sync::mpsc::channel::<Event>();
    let mut sessions: Vec<std::thread::JoinHandle<()>> = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        while let Ok(e) = rx.try_recv() {
            on_event(e);
        }
        // The brick runs in real time whether or not a client talks to it (a started program
        // goes on running): the accept loop keeps its clock up, every 10 ms.
        catch_up(&shared);
        sessions.retain(|h| !h.is_finished());
        match listener.accept() {
            Ok((stream, peer)) => {
                if sessions.len() >= options.max_sessions {
                    on_event(Event::Refused(peer));
                    refuse(stream, options.max_sessions, &refusing);
                    continue;
                }
                on_event(Event::Connected(peer));
                let (sh, st, tx) = (shared.clone(), stop.clone(), tx.clone());
                let id = next_id.fetch_add(1, Ordering::Relaxed);
                sessions.push(std::thread::spawn(move || {
                    let (end, stopped) = session(stream, &sh, &st, id);
                    if !stopped.is_empty() {
                        let _ = tx.send(Event::MotorsStopped(peer, stopped));
                    }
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

/// Tells a client that every session is in use, then closes, on a short-lived thread: the
/// client's handshake byte is read before closing so the kernel does not reset the connection
/// and throw the message away.
fn refuse(stream: TcpStream, sessions: usize, refusing: &Arc<AtomicUsize>) {
    if refusing.fetch_add(1, Ordering::SeqCst) >= MAX_REFUSING {
        refusing.fetch_sub(1, Ordering::SeqCst);
        return;
    }
    let refusing = refusing.clone();
    std::thread::spawn(move || {
        let mut stream = stream;
        let message = format!("{} {sessions}\n", String::from_utf8_lossy(BUSY));
        if stream.set_nonblocking(false).is_ok()
            && stream
                .set_write_timeout(Some(Duration::from_millis(500)))
                .is_ok()
            && stream.write_all(message.as_bytes()).is_ok()
        {
            let _ = stream.shutdown(Shutdown::Write);
            let _ = stream.set_read_timeout(Some(Duration::from_millis(200)));
            let mut sink = [0u8; 64];
            for _ in 0..5 {
                match stream.read(&mut sink) {
                    Ok(n) if n > 0 => {}
                    _ => break,
                }
            }
        }
        refusing.fetch_sub(1, Ordering::SeqCst);
    });
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Serves one client; when it leaves, the file handles it owns are closed, as the firmware
/// closes a USB host's handles when the cable is pulled. When it leaves without saying so (no
/// 0x99: it dropped, timed out or was closed), the motors it was the last to drive are braked
/// (power 0, brake on); returns how it ended and those ports.
fn session(
    stream: TcpStream,
    shared: &Shared,
    stop: &AtomicBool,
    id: u64,
) -> (SessionEnd, Vec<u8>) {
    let end = serve_client(stream, shared, stop, id);
    let mut fw = lock(&shared.firmware);
    let mut owners = lock(&shared.owners);
    for (h, owner) in owners.iter_mut().enumerate() {
        if *owner == id {
            let _ = fw.flash_mut().close(h as u8);
            *owner = 0;
        }
    }
    let mut drivers = lock(&shared.drivers);
    let mut stopped = Vec::new();
    for (port, driver) in drivers.iter_mut().enumerate() {
        if *driver == id {
            *driver = 0;
            if end != SessionEnd::EndOfSession {
                // SET OUTPUT STATE, no reply: power 0, MOTORON|BRAKE, idle regulation, running.
                let brake = [0x80, 0x04, port as u8, 0, 0x03, 0, 0, 0x20, 0, 0, 0, 0];
                let _ = fw.respond(&brake);
                stopped.push(port as u8);
            }
        }
    }
    (end, stopped)
}

/// Brings the brick's clock up to real time in bounded steps, releasing the lock in between;
/// returns how many steps (lock holds that advanced the clock) it took.
fn catch_up(shared: &Shared) -> usize {
    let target = shared.t0 + shared.start.elapsed().as_secs_f64();
    let mut steps = 0;
    loop {
        let mut fw = lock(&shared.firmware);
        let now = fw.now_s();
        if now >= target {
            return steps;
        }
        fw.advance_to(target.min(now + CATCH_UP_STEP_S));
        steps += 1;
        drop(fw);
        // The lock is not fair: give a waiting session the chance to take it.
        std::thread::yield_now();
    }
}

/// Whether a telegram is a system command on a file handle (byte 2): READ, WRITE, CLOSE or
/// FIND NEXT.
fn handle_operand(telegram: &[u8]) -> Option<u8> {
    if telegram.len() >= 3 && telegram[0] & 0x7F == 0x01 {
        if let 0x82 | 0x83 | 0x84 | 0x87 = telegram[1] {
            return Some(telegram[2]);
        }
    }
    None
}

/// Whether a telegram is a system command that opens a handle: OPEN READ, OPEN WRITE, FIND
/// FIRST, OPEN WRITE LINEAR, OPEN WRITE DATA, OPEN APPEND DATA.
fn opens_handle(telegram: &[u8]) -> bool {
    telegram.len() >= 2
        && telegram[0] & 0x7F == 0x01
        && matches!(telegram[1], 0x80 | 0x81 | 0x86 | 0x89 | 0x8B | 0x8C)
}

/// Handles one telegram for session `id` under the brick's lock, keeping the handle owners in
/// step; returns the reply to send, if one was asked for.
fn answer(shared: &Shared, id: u64, telegram: &[u8]) -> Option<Vec<u8>> {
    catch_up(shared);
    let mut fw = lock(&shared.firmware);
    let mut owners = lock(&shared.owners);
    let wants_reply = telegram[0] & 0x80 == 0;
    if let Some(h) = handle_operand(telegram) {
        if owners
            .get(usize::from(h))
            .is_some_and(|o| *o != id && *o != 0)
        {
            // Another session's handle: this one may not touch it.
            let op = telegram[1];
            let mut reply = vec![0x02, op, ILLEGAL_HANDLE.code()];
            reply.resize(3 + reply_payload_len(true, op), 0);
            return wants_reply.then_some(reply);
        }
    }
    if opens_handle(telegram)
        && owners.iter().filter(|o| **o == id).count() >= shared.handles_per_session
    {
        // The session's quota is used up: the other handles are for the other sessions.
        let op = telegram[1];
        let mut reply = vec![0x02, op, NO_MORE_HANDLES.code()];
        reply.resize(3 + reply_payload_len(true, op), 0);
        return wants_reply.then_some(reply);
    }
    // Served over TCP the brick runs in real time.
    let reply = fw.respond(telegram)?;
    if telegram[0] & 0x7F == 0x01 && reply.len() > 3 && reply[2] == status::OK {
        match telegram[1] {
            0x80 | 0x81 | 0x86 | 0x89 | 0x8B | 0x8C => {
                if let Some(o) = owners.get_mut(usize::from(reply[3])) {
                    *o = id;
                }
            }
            0x84 => {
                if let Some(o) = owners.get_mut(usize::from(telegram[2])) {
                    *o = 0;
                }
            }
            // DELETE USER FLASH closes every handle.
            0xA0 => *owners = [0; MAX_HANDLES],
            _ => {}
        }
    }
    // SET OUTPUT STATE that the brick took: this session drives the port (or all three).
    if telegram[0] & 0x7F == 0x00
        && telegram[1] == 0x04
        && reply.len() > 2
        && reply[2] == status::OK
    {
        let mut drivers = lock(&shared.drivers);
        match telegram.get(2) {
            Some(0xFF) => *drivers = [id; 3],
            Some(&p) if usize::from(p) < 3 => drivers[usize::from(p)] = id,
            _ => {}
        }
    }
    wants_reply.then_some(reply)
}

/// Writes all of `bytes`, giving up (the client does not read) when no byte has gone for
/// `timeout`, and when the server is asked to stop.
fn send(
    stream: &mut TcpStream,
    bytes: &[u8],
    timeout: Duration,
    stop: &AtomicBool,
) -> Result<(), SessionEnd> {
    let mut rest = bytes;
    let mut progress = Instant::now();
    while !rest.is_empty() {
        match stream.write(rest) {
            Ok(0) => return Err(SessionEnd::Disconnected),
            Ok(n) => {
                rest = &rest[n..];
                progress = Instant::now();
            }
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) =>
            {
                if stop.load(Ordering::Relaxed) {
                    return Err(SessionEnd::Stopped);
                }
                if progress.elapsed() >= timeout {
                    return Err(SessionEnd::NotReading);
                }
            }
            Err(_) => return Err(SessionEnd::Disconnected),
        }
    }
    Ok(())
}

fn serve_client(mut stream: TcpStream, shared: &Shared, stop: &AtomicBool, id: u64) -> SessionEnd {
    if stream.set_nonblocking(false).is_err()
        || stream.set_nodelay(true).is_err()
        || stream
            .set_read_timeout(Some(Duration::from_millis(100)))
            .is_err()
        || stream.set_write_timeout(Some(WRITE_POLL)).is_err()
    {
        return SessionEnd::Disconnected;
    }
    let timeout = shared.idle_timeout;
    let mut buf: Vec<u8> = Vec::new();
    // The idle clock: the last complete telegram (or the connection). Bytes alone do not reset
    // it, so a client dribbling bytes cannot hold the session.
    let mut last_telegram = Instant::now();
    // When the last bytes came, for answering a telegram cut short.
    let mut last_data = Instant::now();
    let mut chunk = [0u8; 1024];
    loop {
        // Answer every complete telegram in the buffer.
        loop {
            match next_telegram(&buf) {
                Next::Handshake => {
                    buf.remove(0);
                    if let Err(end) = send(&mut stream, LINK_TYPE, timeout, stop) {
                        return end;
                    }
                }
                Next::End => return SessionEnd::EndOfSession,
                Next::Garbage(b) => return SessionEnd::BadProtocol(b),
                Next::Telegram(n) => {
                    let telegram: Vec<u8> = buf.drain(..n).collect();
                    last_telegram = Instant::now();
                    if let Some(reply) = answer(shared, id, &telegram) {
                        if let Err(end) = send(&mut stream, &reply, timeout, stop) {
                            return end;
                        }
                    }
                }
                Next::Incomplete => break,
            }
        }
        if stop.load(Ordering::Relaxed) {
            return SessionEnd::Stopped;
        }
        if last_telegram.elapsed() >= timeout {
            return SessionEnd::IdleTimeout;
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
                        if let Err(end) = send(&mut stream, &reply, timeout, stop) {
                            return end;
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
    fn the_splitter_never_panics_or_overruns() {
        use rand_xoshiro::rand_core::{Rng, SeedableRng};
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(12);
        for _ in 0..100_000 {
            let len = (rng.next_u64() % 80) as usize;
            let mut buf: Vec<u8> = (0..len).map(|_| rng.next_u64() as u8).collect();
            if let Some(b) = buf.first_mut() {
                *b = [0x00, 0x01, 0x80, 0x81, 0x02, *b][(rng.next_u64() % 6) as usize];
            }
            match next_telegram(&buf) {
                Next::Telegram(n) => assert!(n >= 2 && n <= buf.len().min(MAX_TELEGRAM)),
                Next::Incomplete => assert!(buf.len() < MAX_TELEGRAM + 1 || buf.is_empty()),
                Next::Handshake | Next::End | Next::Garbage(_) => assert!(!buf.is_empty()),
            }
        }
    }

    #[test]
    fn a_long_idle_is_caught_up_in_short_lock_holds() {
        // Two minutes behind: 480 steps of CATCH_UP_STEP_S. Every machine has been up that long.
        let behind = Duration::from_secs(120);
        let start = Instant::now()
            .checked_sub(behind)
            .expect("the machine has been up for two minutes");
        let fw = Firmware::new(&crate::config::Config::seed().virtual_brick);
        let t0 = fw.now_s();
        let shared = Arc::new(Shared {
            t0,
            firmware: Arc::new(Mutex::new(fw)),
            owners: Mutex::new([0; MAX_HANDLES]),
            drivers: Mutex::new([0; 3]),
            start,
            idle_timeout: DEFAULT_IDLE_TIMEOUT,
            handles_per_session: DEFAULT_HANDLES_PER_SESSION,
        });
        let steps = catch_up(&shared);
        let end = lock(&shared.firmware).now_s();
        assert!(end >= t0 + behind.as_secs_f64());
        // Each lock hold advanced the clock by at most CATCH_UP_STEP_S (a count, not a timing:
        // the machine may be loaded), so two minutes took at least 480 holds.
        let least = (behind.as_secs_f64() / CATCH_UP_STEP_S).floor() as usize;
        assert!(steps >= least, "{steps} lock holds for {behind:?}");
        assert!((end - t0) / steps as f64 <= CATCH_UP_STEP_S + 1e-9);
    }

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
