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
use super::{status, Firmware};
use crate::nxt::protocol::opcode::SET_OUTPUT_STATE;
use crate::nxt::protocol::BrickStatus;
use crate::nxt::protocol::{
    request_spec, Command, CommandSpec, Family, Handles, OutputSettings, RequestLayout,
    ALL_OUTPUTS, TYPE_REPLY,
};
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

/// The length of the telegram at the start of `buf`, by the command table's request layouts
/// ([`crate::nxt::protocol::COMMANDS`]): the server's splitter of coalesced telegrams (public
/// for the fuzz targets). Telegrams whose length is implicit (system WRITE, SET BRICK NAME,
/// BOOT, replies, unknown opcodes) take what arrived.
pub fn next_telegram(buf: &[u8]) -> Next {
    let Some(&ty) = buf.first() else {
        return Next::Incomplete;
    };
    match ty {
        HANDSHAKE => return Next::Handshake,
        END_SESSION => return Next::End,
        TYPE_REPLY => {}
        other if Family::of_type_byte(other).is_none() => return Next::Garbage(other),
        _ => {}
    }
    if buf.len() < 2 {
        return Next::Incomplete;
    }
    let all = buf.len().min(MAX_TELEGRAM);
    // Implicit lengths: a client waits for their reply, so whatever arrived is the telegram.
    let len = match request_spec(buf).map(|s| s.request) {
        Some(layout @ (RequestLayout::Fixed(_) | RequestLayout::Counted { .. })) => {
            layout.len_of(buf)
        }
        Some(RequestLayout::Open { .. }) | None => Some(all),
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
                // Power 0, MOTORON|BRAKE, idle regulation, running.
                let _ = fw.execute(&Command::SetOutputState(OutputSettings::brake_stop(
                    port as u8,
                )));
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

/// The file handle a telegram works on (byte 2), by its row's [`Handles`]: READ, WRITE, CLOSE,
/// FIND NEXT, CROP DATA FILE.
fn handle_operand(spec: &CommandSpec, telegram: &[u8]) -> Option<u8> {
    if spec.handles.takes_handle() {
        telegram.get(2).copied()
    } else {
        None
    }
}

/// A reply-less "no" to `spec`'s telegram: `status`, the payload zero-filled to its length.
fn refusal(spec: &CommandSpec, status: BrickStatus) -> Vec<u8> {
    let mut reply = vec![TYPE_REPLY, spec.opcode, status.code()];
    reply.resize(3 + spec.reply.min_payload(), 0);
    reply
}

/// Handles one telegram for session `id` under the brick's lock, keeping the handle owners in
/// step; returns the reply to send, if one was asked for.
fn answer(shared: &Shared, id: u64, telegram: &[u8]) -> Option<Vec<u8>> {
    catch_up(shared);
    let mut fw = lock(&shared.firmware);
    let mut owners = lock(&shared.owners);
    let wants_reply = telegram[0] & 0x80 == 0;
    let spec = request_spec(telegram);
    if let Some(spec) = spec {
        if let Some(h) = handle_operand(spec, telegram)
            && owners
                .get(usize::from(h))
                .is_some_and(|o| *o != id && *o != 0)
        {
            // Another session's handle: this one may not touch it.
            return wants_reply.then(|| refusal(spec, ILLEGAL_HANDLE));
        }
        if spec.handles == Handles::Returns
            && owners.iter().filter(|o| **o == id).count() >= shared.handles_per_session
        {
            // The session's quota is used up: the other handles are for the other sessions.
            return wants_reply.then(|| refusal(spec, NO_MORE_HANDLES));
        }
    }
    // Served over TCP the brick runs in real time.
    let reply = fw.respond(telegram)?;
    let took = reply.len() > 2 && reply[2] == status::OK;
    match spec {
        Some(spec) if took => match spec.handles {
            Handles::Returns if reply.len() > 3 => {
                if let Some(o) = owners.get_mut(usize::from(reply[3])) {
                    *o = id;
                }
            }
            Handles::Frees => {
                if let Some(o) =
                    handle_operand(spec, telegram).and_then(|h| owners.get_mut(usize::from(h)))
                {
                    *o = 0;
                }
            }
            Handles::FreesAll => *owners = [0; MAX_HANDLES],
            _ => {}
        },
        _ => {}
    }
    // SET OUTPUT STATE that the brick took: this session drives the port (or all three).
    if took && spec.is_some_and(|s| s.family == Family::Direct && s.opcode == SET_OUTPUT_STATE) {
        let mut drivers = lock(&shared.drivers);
        match telegram.get(2) {
            Some(&ALL_OUTPUTS) => *drivers = [id; 3],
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
                    if let Some(reply) = answer(shared, id, &telegram)
                        && let Err(end) = send(&mut stream, &reply, timeout, stop)
                    {
                        return end;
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
        let settings = super::super::BrickSettings::default();
        let fw = Firmware::from_settings(&settings, settings.first_order_motors());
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
