//! A client for nxt-python's `nxt-server`, which bridges TCP to a brick on another machine's USB
//! or Bluetooth (and for nxtbal's virtual brick, which speaks the same protocol).
//!
//! The session: connect (default port [`DEFAULT_PORT`]), send the byte 0x98, read back the
//! server's link type (`usb` or `bluetooth`). Then every telegram goes raw in one write, with no
//! framing, and the server writes back each reply in one write. Only reply-wanted telegrams
//! (type 0x00 or 0x01) get a reply: **never call [`Transport::recv`] after a 0x80/0x81
//! telegram**, or it waits for the timeout (or worse, takes the next command's reply). Dropping
//! the transport sends 0x99, which ends the session.

use std::fmt;
use std::io::{self, Read, Write};
use std::net::{Ipv6Addr, Shutdown, TcpStream, ToSocketAddrs};
use std::str::FromStr;
use std::time::{Duration, Instant};

use super::protocol::READ_REPLY_HEADER_LEN;
use super::serial::{clamp_timeout, duration_ms, map_io_error};
use super::transport::{Transport, TransportError};

/// nxt-server's default port.
pub const DEFAULT_PORT: u16 = 2727;
/// The byte that asks the server for its link type (the handshake).
pub const HANDSHAKE: u8 = 0x98;
/// The byte that ends the session.
pub const END_SESSION: u8 = 0x99;
/// What nxtbal's server sends instead of a link type when every session is in use, followed by
/// ` N\n` (N: its session limit); then it closes the connection.
pub const BUSY: &[u8] = b"busy";
/// The longest busy message read, bytes.
const BUSY_MAX_LEN: usize = 32;
/// How long a READ reply shorter than its count waits for more bytes.
const READ_GRACE: Duration = Duration::from_millis(50);
/// The largest reply read at once, bytes, as nxt-python's `recv(1024)`.
const RECV_BUF_LEN: usize = 1024;
/// Timeout for writing one telegram, ms.
const SEND_TIMEOUT_MS: u64 = 1000;
/// Timeout for writing the end-of-session byte on drop, ms.
const CLOSE_TIMEOUT_MS: u64 = 200;
/// The link types an nxt-server reports.
const LINK_KINDS: [&str; 2] = ["usb", "bluetooth"];

/// The address of an nxt-server: a host name or IP address and a port.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TcpAddr {
    /// Host name or IP address (an IPv6 address without brackets).
    pub host: String,
    /// TCP port.
    pub port: u16,
}

/// A malformed nxt-server address.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid nxt-server address {input:?}: {reason} (expected tcp:HOST[:PORT])")]
pub struct AddrParseError {
    /// The text given.
    pub input: String,
    /// What is wrong with it.
    pub reason: String,
}

impl FromStr for TcpAddr {
    type Err = AddrParseError;

    /// Parses `tcp:HOST:PORT`, `HOST:PORT`, `HOST`, `[IPV6]:PORT`, `[IPV6]` or a bare IPv6
    /// address; a missing port means [`DEFAULT_PORT`].
    fn from_str(input: &str) -> Result<Self, Self::Err> {
        let fail = |reason: &str| AddrParseError {
            input: input.to_string(),
            reason: reason.to_string(),
        };
        let s = input.trim();
        let s = match s.get(..4) {
            Some(p) if p.eq_ignore_ascii_case("tcp:") => &s[4..],
            _ => s,
        };
        let (host, port) = if let Some(rest) = s.strip_prefix('[') {
            let Some((host, after)) = rest.split_once(']') else {
                return Err(fail("missing ']'"));
            };
            if host.parse::<Ipv6Addr>().is_err() {
                return Err(fail("not an IPv6 address inside [...]"));
            }
            let port = match after {
                "" => None,
                p => match p.strip_prefix(':') {
                    Some(p) => Some(p),
                    None => return Err(fail("expected ':PORT' after ']'")),
                },
            };
            (host, port)
        } else {
            match s.matches(':').count() {
                0 => (s, None),
                1 => match s.split_once(':') {
                    Some((host, port)) => (host, Some(port)),
                    None => (s, None),
                },
                _ if s.parse::<Ipv6Addr>().is_ok() => (s, None),
                _ => return Err(fail("too many ':' (write IPv6 addresses as [ADDR]:PORT)")),
            }
        };
        if host.is_empty() {
            return Err(fail("no host"));
        }
        if host.chars().any(|c| c.is_whitespace() || c == '/') {
            return Err(fail("the host contains whitespace or '/'"));
        }
        let port = match port {
            None => DEFAULT_PORT,
            Some(p) => match p.parse::<u16>() {
                Ok(0) => return Err(fail("port 0")),
                Ok(p) => p,
                Err(_) => return Err(fail("the port is not a number in 1..=65535")),
            },
        };
        Ok(TcpAddr {
            host: host.to_string(),
            port,
        })
    }
}

impl fmt::Display for TcpAddr {
    /// Writes `HOST:PORT`, with brackets around an IPv6 host.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.host.contains(':') {
            write!(f, "[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{}:{}", self.host, self.port)
        }
    }
}

/// The length of the reply at the start of `bytes`, when it can be known: `Some(n)` once the
/// opcode (and for READ the count) has arrived, `None` for bytes that do not start a reply
/// telegram of a known opcode. With fewer than the bytes that decide it, a length past them.
pub fn reply_len(bytes: &[u8]) -> Option<usize> {
    use super::protocol::{expected_reply_len, opcode};
    match bytes {
        [] | [0x02] => Some(usize::MAX),
        [0x02, op, ..] if *op == opcode::READ => match bytes.get(4..6) {
            Some(c) => Some(READ_REPLY_HEADER_LEN + usize::from(u16::from_le_bytes([c[0], c[1]]))),
            None => Some(READ_REPLY_HEADER_LEN),
        },
        [0x02, op, ..] => expected_reply_len(*op),
        _ => None,
    }
}

/// The error for a busy message `busy N\n` (N unreadable: 0).
fn busy_error(got: &[u8]) -> TransportError {
    let sessions = String::from_utf8_lossy(&got[BUSY.len()..])
        .trim()
        .parse()
        .unwrap_or(0);
    TransportError::Busy { sessions }
}

/// Whether nxt-server forwards a telegram with this command-type byte; anything else ends the
/// session ("Bad protocol") or, for 0x98/0x99, means something to the server itself.
fn forwarded_type(type_byte: u8) -> bool {
    matches!(type_byte, 0x00 | 0x01 | 0x02 | 0x80 | 0x81)
}

/// A client session with an nxt-server; see the [module docs](self).
#[derive(Debug)]
pub struct TcpTransport {
    stream: TcpStream,
    addr: TcpAddr,
    link_kind: String,
    /// Bytes read past the end of the last reply (the start of the next one).
    pending: Vec<u8>,
}

impl TcpTransport {
    /// Connects to an nxt-server and does the handshake, each step within `timeout`.
    ///
    /// Fails with [`TransportError::NotFound`] when the host does not resolve or nothing listens
    /// there, [`TransportError::Timeout`] when the connection or the handshake reply does not
    /// come in time, and [`TransportError::Framing`] when the reply is not a known link type.
    pub fn connect(addr: &TcpAddr, timeout: Duration) -> Result<TcpTransport, TransportError> {
        let timeout = clamp_timeout(timeout);
        let timeout_ms = duration_ms(timeout);
        let sockets = (addr.host.as_str(), addr.port)
            .to_socket_addrs()
            .map_err(|e| TransportError::NotFound {
                what: format!("nxt-server host {}: {e}", addr.host),
            })?;
        let mut last_err = None;
        let mut stream = None;
        for socket in sockets {
            match TcpStream::connect_timeout(&socket, timeout) {
                Ok(s) => {
                    stream = Some(s);
                    break;
                }
                Err(e) => last_err = Some(e),
            }
        }
        let Some(stream) = stream else {
            return Err(match last_err {
                Some(e) if e.kind() == io::ErrorKind::ConnectionRefused => {
                    TransportError::NotFound {
                        what: format!(
                            "no nxt-server at {addr}: nothing listens there (connection refused)"
                        ),
                    }
                }
                Some(e) => map_io_error(e, &addr.to_string(), timeout_ms),
                None => TransportError::NotFound {
                    what: format!("nxt-server host {} has no address", addr.host),
                },
            });
        };
        let name = addr.to_string();
        let io_err = |e| map_io_error(e, &name, timeout_ms);
        // Telegrams are small and each waits for its reply: Nagle would only add latency.
        stream.set_nodelay(true).map_err(io_err)?;
        let mut transport = TcpTransport {
            stream,
            addr: addr.clone(),
            link_kind: String::new(),
            pending: Vec::new(),
        };
        transport.link_kind = transport.handshake(timeout)?;
        Ok(transport)
    }

    /// Sends 0x98 and reads the link type, which may arrive split over reads.
    fn handshake(&mut self, timeout: Duration) -> Result<String, TransportError> {
        let after_ms = duration_ms(timeout);
        let name = self.addr.to_string();
        self.stream
            .set_write_timeout(Some(timeout))
            .and_then(|()| self.stream.write_all(&[HANDSHAKE]))
            .map_err(|e| map_io_error(e, &name, after_ms))?;
        let deadline = Instant::now() + timeout;
        let mut got: Vec<u8> = Vec::new();
        loop {
            if let Some(kind) = LINK_KINDS.iter().find(|k| k.as_bytes() == got.as_slice()) {
                return Ok((*kind).to_string());
            }
            let busy = got.starts_with(BUSY);
            if busy && (got.ends_with(b"\n") || got.len() >= BUSY_MAX_LEN) {
                return Err(busy_error(&got));
            }
            if !busy
                && !BUSY.starts_with(&got)
                && !LINK_KINDS.iter().any(|k| k.as_bytes().starts_with(&got))
            {
                let bytes: Vec<String> = got.iter().map(|b| format!("0x{b:02X}")).collect();
                return Err(TransportError::Framing(format!(
                    "what answers at {} does not speak the NXT protocol: it answered the \
                     nxt-server handshake 0x98 with {} (\"{}\"), neither \"usb\" nor \"bluetooth\"",
                    self.addr,
                    bytes.join(" "),
                    super::brick::printable(&String::from_utf8_lossy(&got))
                )));
            }
            let remaining = deadline.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                return Err(TransportError::Timeout { after_ms });
            }
            let mut buf = [0u8; 16];
            self.stream
                .set_read_timeout(Some(clamp_timeout(remaining)))
                .map_err(|e| map_io_error(e, &name, after_ms))?;
            match self.stream.read(&mut buf) {
                Ok(0) if busy => return Err(busy_error(&got)),
                Ok(0) => return Err(TransportError::Disconnected),
                Ok(n) => got.extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(map_io_error(e, &name, after_ms)),
            }
        }
    }

    /// The server's link to the brick, as it reported it: `usb` or `bluetooth`.
    pub fn link_kind(&self) -> &str {
        &self.link_kind
    }

    /// The server's address.
    pub fn addr(&self) -> &TcpAddr {
        &self.addr
    }
}

impl Transport for TcpTransport {
    /// Sends one telegram raw, in one write.
    ///
    /// Fails with [`TransportError::Framing`] for an empty telegram or a command type nxt-server
    /// does not forward (only 0x00, 0x01, 0x02, 0x80 and 0x81 are).
    fn send(&mut self, telegram: &[u8]) -> Result<(), TransportError> {
        let Some(&type_byte) = telegram.first() else {
            return Err(TransportError::Framing("empty telegram".to_string()));
        };
        let max = self.max_telegram_len();
        if telegram.len() > max {
            return Err(TransportError::TooLong {
                len: telegram.len(),
                max,
            });
        }
        if !forwarded_type(type_byte) {
            return Err(TransportError::Framing(format!(
                "nxt-server does not forward command type 0x{type_byte:02X}"
            )));
        }
        let name = self.addr.to_string();
        self.stream
            .set_write_timeout(Some(Duration::from_millis(SEND_TIMEOUT_MS)))
            .and_then(|()| self.stream.write_all(telegram))
            .map_err(|e| map_io_error(e, &name, SEND_TIMEOUT_MS))
    }

    /// Waits up to `timeout` for one reply. A reply may arrive split over TCP segments or glued
    /// to the next: bytes are gathered until the length its opcode implies
    /// ([`reply_len`]), and what follows is kept for the next call. A reply whose length cannot
    /// be known (not a reply telegram, an unknown opcode) is whatever one read returned, as
    /// nxt-python takes it.
    fn recv(&mut self, timeout: Duration) -> Result<Vec<u8>, TransportError> {
        let timeout = clamp_timeout(timeout);
        let after_ms = duration_ms(timeout);
        let name = self.addr.to_string();
        let deadline = Instant::now() + timeout;
        let mut buf = [0u8; RECV_BUF_LEN];
        loop {
            match reply_len(&self.pending) {
                Some(n) if n <= self.pending.len() => {
                    let rest = self.pending.split_off(n);
                    return Ok(std::mem::replace(&mut self.pending, rest));
                }
                None if !self.pending.is_empty() => return Ok(std::mem::take(&mut self.pending)),
                _ => {}
            }
            let remaining = deadline.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                // A partial reply is dropped: the next request starts in step.
                self.pending.clear();
                return Err(TransportError::Timeout { after_ms });
            }
            // The firmware echoes READ's requested count, so a READ at the end of a file
            // carries fewer bytes than its count says: once its header is in, a short pause
            // with nothing more ends it.
            // A server that does not zero-fill an error reply to its full length (the firmware
            // does) sends only the 3-byte header with its status: the same pause ends it.
            let short_read = (self.pending.len() >= READ_REPLY_HEADER_LEN
                && self.pending[..2] == [0x02, super::protocol::opcode::READ])
                || (self.pending.len() >= 3 && self.pending[0] == 0x02 && self.pending[2] != 0);
            let wait = if short_read {
                remaining.min(READ_GRACE)
            } else {
                remaining
            };
            self.stream
                .set_read_timeout(Some(clamp_timeout(wait)))
                .map_err(|e| map_io_error(e, &name, after_ms))?;
            match self.stream.read(&mut buf) {
                Ok(0) => return Err(TransportError::Disconnected),
                Ok(n) => self.pending.extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e)
                    if short_read
                        && matches!(
                            e.kind(),
                            io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                        ) =>
                {
                    return Ok(std::mem::take(&mut self.pending));
                }
                Err(e) => {
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                    ) {
                        self.pending.clear();
                    }
                    return Err(map_io_error(e, &name, after_ms));
                }
            }
        }
    }

    /// 64 bytes behind a USB server, [`super::serial::MAX_TELEGRAM_LEN`] behind a Bluetooth one.
    fn max_telegram_len(&self) -> usize {
        if self.link_kind == "bluetooth" {
            super::serial::MAX_TELEGRAM_LEN
        } else {
            super::usb::MAX_TELEGRAM_LEN
        }
    }

    fn describe(&self) -> String {
        // The link kind is the server's own link to its brick, as it says (nxt-server, or `nxtbal brick serve`, which says USB as nxt-server does with a USB brick), in words.
        let link = match self.link_kind.as_str() {
            "usb" => "USB",
            "bluetooth" => "Bluetooth",
            other => other,
        };
        format!(
            "tcp:{} (an nxt-server; it says its brick is on {link})",
            self.addr
        )
    }
}

impl Drop for TcpTransport {
    fn drop(&mut self) {
        let _ = self
            .stream
            .set_write_timeout(Some(Duration::from_millis(CLOSE_TIMEOUT_MS)));
        let _ = self.stream.write_all(&[END_SESSION]);
        let _ = self.stream.shutdown(Shutdown::Both);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::TcpListener;
    use std::thread::{self, JoinHandle};

    fn addr(s: &str) -> Result<TcpAddr, AddrParseError> {
        s.parse()
    }

    fn ok(host: &str, port: u16) -> Result<TcpAddr, AddrParseError> {
        Ok(TcpAddr {
            host: host.to_string(),
            port,
        })
    }

    #[test]
    fn parse_addresses() {
        assert_eq!(addr("tcp:192.168.1.5:2728"), ok("192.168.1.5", 2728));
        assert_eq!(addr("192.168.1.5:2728"), ok("192.168.1.5", 2728));
        assert_eq!(addr("tcp:192.168.1.5"), ok("192.168.1.5", 2727));
        assert_eq!(
            addr("tcp:raspberrypi.local:9000"),
            ok("raspberrypi.local", 9000)
        );
        assert_eq!(addr("TCP:localhost"), ok("localhost", 2727));
        assert_eq!(addr("tcp:[::1]:2727"), ok("::1", 2727));
        assert_eq!(addr("[fe80::1]:3000"), ok("fe80::1", 3000));
        assert_eq!(addr("tcp:[::1]"), ok("::1", 2727));
        assert_eq!(addr("::1"), ok("::1", 2727));
        assert_eq!(addr(" tcp:host:1 "), ok("host", 1));
    }

    #[test]
    fn reject_bad_addresses() {
        for bad in [
            "",
            "tcp:",
            "tcp::2727",
            "tcp:host:",
            "tcp:host:0",
            "tcp:host:65536",
            "tcp:host:port",
            "tcp:host:-1",
            "tcp:a:b:c",
            "tcp:[::1",
            "tcp:[::1]2727",
            "tcp:[nothex]:1",
            "tcp:[::1]:x",
            "tcp:ho st:1",
            "tcp:héllo:ü",
        ] {
            assert!(addr(bad).is_err(), "{bad:?} should not parse");
        }
        let err = addr("tcp:host:x").unwrap_err();
        assert!(err.to_string().contains("tcp:HOST[:PORT]"));
    }

    #[test]
    fn display_round_trips() {
        for s in ["localhost:2727", "[::1]:2727", "10.0.0.1:1"] {
            assert_eq!(addr(s).unwrap().to_string(), s);
            assert_eq!(addr(&addr(s).unwrap().to_string()), addr(s));
        }
    }

    #[derive(Clone, Copy, PartialEq)]
    enum Mode {
        /// Answers reply-wanted telegrams with REPLY.
        Echo,
        /// Never answers telegrams.
        Silent,
        /// Closes the connection right after the handshake.
        CloseAfterHandshake,
        /// Answers with REPLY split over two writes 30 ms apart.
        Split,
        /// Answers the first telegram with REPLY twice in one write, then nothing.
        Glued,
        /// Answers with only the 3-byte header of an error (0xEC, no active program).
        ShortError,
    }

    const REPLY: &[u8] = &[0x02, 0x9A, 0x00, 1, 2, 3, 4, 5, 6, 0];

    /// A one-client nxt-server on 127.0.0.1 that records every byte it receives.
    fn spawn_server(mode: Mode, kind: &'static [u8]) -> (TcpAddr, JoinHandle<Vec<u8>>) {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let handle = thread::spawn(move || {
            let mut log = Vec::new();
            listener.set_nonblocking(true).unwrap();
            let deadline = Instant::now() + Duration::from_secs(5);
            let mut stream = loop {
                match listener.accept() {
                    Ok((s, _)) => break s,
                    Err(e)
                        if e.kind() == io::ErrorKind::WouldBlock && Instant::now() < deadline =>
                    {
                        thread::sleep(Duration::from_millis(5));
                    }
                    Err(_) => return log,
                }
            };
            stream.set_nonblocking(false).unwrap();
            stream
                .set_read_timeout(Some(Duration::from_secs(3)))
                .unwrap();
            for _ in 0..50 {
                let mut buf = [0u8; 1024];
                let n = match stream.read(&mut buf) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => n,
                };
                log.extend_from_slice(&buf[..n]);
                match buf[0] {
                    HANDSHAKE => {
                        let _ = stream.write_all(kind);
                        if mode == Mode::CloseAfterHandshake {
                            break;
                        }
                    }
                    0x00 | 0x01 if mode == Mode::Echo => {
                        let _ = stream.write_all(REPLY);
                    }
                    0x00 | 0x01 if mode == Mode::ShortError => {
                        let _ = stream.write_all(&[0x02, buf[1], 0xEC]);
                    }
                    0x00 | 0x01 if mode == Mode::Split => {
                        let _ = stream.write_all(&REPLY[..4]);
                        thread::sleep(Duration::from_millis(30));
                        let _ = stream.write_all(&REPLY[4..]);
                    }
                    0x00 | 0x01 if mode == Mode::Glued => {
                        let _ = stream.write_all(&[REPLY, REPLY].concat());
                    }
                    END_SESSION => break,
                    _ => {}
                }
            }
            log
        });
        let addr = TcpAddr {
            host: "127.0.0.1".to_string(),
            port,
        };
        (addr, handle)
    }

    const T: Duration = Duration::from_secs(2);

    #[test]
    fn session_bytes_are_exact() {
        let (addr, server) = spawn_server(Mode::Echo, b"usb");
        let mut t = TcpTransport::connect(&addr, T).unwrap();
        assert_eq!(t.link_kind(), "usb");
        assert_eq!(t.max_telegram_len(), 64);
        assert!(t.describe().starts_with("tcp:127.0.0.1:"));
        t.send(&[0x01, 0x9A]).unwrap();
        assert_eq!(t.recv(T).unwrap(), REPLY);
        drop(t);
        let log = server.join().unwrap();
        assert_eq!(log, [HANDSHAKE, 0x01, 0x9A, END_SESSION]);
    }

    #[test]
    fn split_replies_are_reassembled_and_glued_ones_split() {
        let (addr, server) = spawn_server(Mode::Split, b"usb");
        let mut t = TcpTransport::connect(&addr, T).unwrap();
        t.send(&[0x01, 0x9A]).unwrap();
        assert_eq!(t.recv(T).unwrap(), REPLY);
        drop(t);
        server.join().unwrap();
        let (addr, server) = spawn_server(Mode::Glued, b"usb");
        let mut t = TcpTransport::connect(&addr, T).unwrap();
        t.send(&[0x01, 0x9A]).unwrap();
        assert_eq!(t.recv(T).unwrap(), REPLY);
        assert_eq!(t.recv(T).unwrap(), REPLY);
        drop(t);
        server.join().unwrap();
    }

    #[test]
    fn a_short_error_reply_is_returned_not_timed_out() {
        let (addr, server) = spawn_server(Mode::ShortError, b"usb");
        let mut t = TcpTransport::connect(&addr, T).unwrap();
        // GET CURRENT PROGRAM NAME: a full reply is 23 bytes; this server sends 3.
        t.send(&[0x00, 0x11]).unwrap();
        let started = Instant::now();
        assert_eq!(t.recv(Duration::from_secs(3)).unwrap(), [0x02, 0x11, 0xEC]);
        assert!(
            started.elapsed() < Duration::from_secs(2),
            "it waited for the rest"
        );
        drop(t);
        server.join().unwrap();
    }

    #[test]
    fn reply_lengths_come_from_the_opcode() {
        assert_eq!(reply_len(&[0x02, 0x9A, 0x00]), Some(10));
        // READ: 6 + the count at bytes 4..6.
        assert_eq!(reply_len(&[0x02, 0x82, 0x00, 1, 3, 0]), Some(9));
        assert_eq!(reply_len(&[0x02, 0x82, 0x00]), Some(6));
        assert_eq!(reply_len(&[0x02, 0x42]), None);
        assert_eq!(reply_len(&[0x55, 0x00]), None);
    }

    #[test]
    fn no_reply_telegram_goes_raw() {
        let (addr, server) = spawn_server(Mode::Echo, b"bluetooth");
        let mut t = TcpTransport::connect(&addr, T).unwrap();
        assert_eq!(t.link_kind(), "bluetooth");
        assert_eq!(t.max_telegram_len(), super::super::serial::MAX_TELEGRAM_LEN);
        // PLAY TONE 440 Hz, 50 ms, no reply.
        let tone = [0x80, 0x03, 0xB8, 0x01, 0x32, 0x00];
        t.send(&tone).unwrap();
        drop(t);
        let log = server.join().unwrap();
        let mut expected = vec![HANDSHAKE];
        expected.extend_from_slice(&tone);
        expected.push(END_SESSION);
        assert_eq!(log, expected);
    }

    #[test]
    fn silent_server_times_out() {
        let (addr, server) = spawn_server(Mode::Silent, b"usb");
        let mut t = TcpTransport::connect(&addr, T).unwrap();
        t.send(&[0x00, 0x0B]).unwrap();
        let started = Instant::now();
        assert!(matches!(
            t.recv(Duration::from_millis(50)),
            Err(TransportError::Timeout { after_ms: 50 })
        ));
        assert!(started.elapsed() < Duration::from_secs(2));
        drop(t);
        assert_eq!(server.join().unwrap(), [HANDSHAKE, 0x00, 0x0B, END_SESSION]);
    }

    #[test]
    fn huge_timeout_does_not_panic() {
        let (addr, server) = spawn_server(Mode::Echo, b"usb");
        let mut t = TcpTransport::connect(&addr, Duration::MAX).unwrap();
        t.send(&[0x01, 0x9A]).unwrap();
        assert_eq!(t.recv(Duration::MAX).unwrap(), REPLY);
        drop(t);
        server.join().unwrap();
    }

    #[test]
    fn closed_connection_is_disconnected() {
        let (addr, server) = spawn_server(Mode::CloseAfterHandshake, b"usb");
        let mut t = TcpTransport::connect(&addr, T).unwrap();
        server.join().unwrap();
        let result = t.send(&[0x01, 0x9A]).and_then(|()| t.recv(T));
        assert!(
            matches!(result, Err(TransportError::Disconnected)),
            "{result:?}"
        );
    }

    #[test]
    fn bad_handshake_is_a_framing_error() {
        let (addr, server) = spawn_server(Mode::Echo, b"serial");
        let result = TcpTransport::connect(&addr, T);
        assert!(
            matches!(result, Err(TransportError::Framing(_))),
            "{result:?}"
        );
        server.join().unwrap();
    }

    #[test]
    fn refused_connection_is_not_found() {
        let port = {
            let listener = TcpListener::bind("127.0.0.1:0").unwrap();
            listener.local_addr().unwrap().port()
        };
        let addr = TcpAddr {
            host: "127.0.0.1".to_string(),
            port,
        };
        let result = TcpTransport::connect(&addr, Duration::from_millis(500));
        assert!(
            matches!(result, Err(TransportError::NotFound { .. })),
            "{result:?}"
        );
    }

    #[test]
    fn bad_telegrams_are_refused_before_sending() {
        let (addr, server) = spawn_server(Mode::Echo, b"usb");
        let mut t = TcpTransport::connect(&addr, T).unwrap();
        assert!(matches!(t.send(&[]), Err(TransportError::Framing(_))));
        assert!(matches!(
            t.send(&[END_SESSION]),
            Err(TransportError::Framing(_))
        ));
        assert!(matches!(
            t.send(&[0x42, 0x00]),
            Err(TransportError::Framing(_))
        ));
        assert!(matches!(
            t.send(&[0x01; 65]),
            Err(TransportError::TooLong { len: 65, max: 64 })
        ));
        drop(t);
        assert_eq!(server.join().unwrap(), [HANDSHAKE, END_SESSION]);
    }
}
