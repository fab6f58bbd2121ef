//! The Bluetooth link to a brick through a serial device node (`/dev/rfcomm0` after
//! `rfcomm bind`, `/dev/tty.*-DevB` on macOS, `COMn` on Windows), and its length-prefix framing.
//!
//! On Bluetooth every telegram goes on the wire behind a 2-byte little-endian length that counts
//! the telegram bytes; replies come back the same way. [`Framed`] does this framing over any
//! byte stream, so it is tested here without a brick; [`SerialTransport`] is [`Framed`] over a
//! [`serialport`] port.

use std::io::{self, Read, Write};
use std::time::{Duration, Instant};

use super::transport::{Transport, TransportError};

/// The largest telegram sent over Bluetooth, bytes (without the 2-byte prefix).
///
/// The firmware's Bluetooth buffer is 128 bytes; 126 keeps telegram and prefix inside it. That
/// covers nxt-python's 118-byte file chunks (a 121-byte WRITE telegram).
pub const MAX_TELEGRAM_LEN: usize = 126;
/// The largest reply accepted, bytes (without the prefix): the firmware's 128-byte buffer. A
/// bigger length prefix means the stream is out of step.
pub const MAX_REPLY_LEN: usize = 128;
/// The baud rate the port is opened at; irrelevant on a virtual RFCOMM tty, but NBC uses it.
pub const BAUD_RATE: u32 = 460_800;
/// Timeout for writing one telegram, ms.
const SEND_TIMEOUT_MS: u64 = 1000;

/// A byte stream whose blocking operations can be given a timeout, as serial ports and sockets
/// can.
pub trait SetTimeout {
    /// Makes later reads (and, where the stream ties them together, writes) give up after
    /// `timeout` with [`io::ErrorKind::TimedOut`] or [`io::ErrorKind::WouldBlock`].
    fn set_timeout(&mut self, timeout: Duration) -> io::Result<()>;
}

impl SetTimeout for Box<dyn serialport::SerialPort> {
    fn set_timeout(&mut self, timeout: Duration) -> io::Result<()> {
        serialport::SerialPort::set_timeout(self.as_mut(), timeout).map_err(io::Error::from)
    }
}

/// Maps an I/O error where it enters nxtbal: `device` names the device for permission errors,
/// `after_ms` is the timeout that was used.
pub(crate) fn map_io_error(err: io::Error, device: &str, after_ms: u64) -> TransportError {
    use io::ErrorKind as K;
    match err.kind() {
        K::PermissionDenied => TransportError::PermissionDenied {
            device: device.to_string(),
        },
        K::TimedOut | K::WouldBlock => TransportError::Timeout { after_ms },
        K::UnexpectedEof
        | K::BrokenPipe
        | K::ConnectionReset
        | K::ConnectionAborted
        | K::NotConnected => TransportError::Disconnected,
        K::NotFound => TransportError::NotFound {
            what: device.to_string(),
        },
        _ => TransportError::Io(err),
    }
}

/// The longest wait any transport accepts: one day. Longer timeouts are cut to it, so deadlines
/// never overflow and no driver mistakes a huge value for "forever".
pub const MAX_TIMEOUT: Duration = Duration::from_secs(24 * 3600);

/// A timeout every stream accepts: between 1 ms (zero means "block forever" to some) and
/// [`MAX_TIMEOUT`].
pub(crate) fn clamp_timeout(timeout: Duration) -> Duration {
    timeout.clamp(Duration::from_millis(1), MAX_TIMEOUT)
}

/// Milliseconds in a duration, saturating.
pub(crate) fn duration_ms(d: Duration) -> u64 {
    u64::try_from(d.as_millis()).unwrap_or(u64::MAX)
}

/// Bluetooth framing (2-byte little-endian length prefix) over a byte stream `S`.
///
/// A reply may arrive split over any number of reads. If [`Framed::recv`] times out part-way
/// through a reply, the bytes so far are kept and the next `recv` carries on with the same reply,
/// so the link stays in step.
#[derive(Debug)]
pub struct Framed<S> {
    stream: S,
    /// The reply received so far: prefix first, then telegram bytes.
    rx: Vec<u8>,
    name: String,
}

impl<S: Read + Write + SetTimeout> Framed<S> {
    /// Wraps a stream; `name` names it in permission errors (e.g. the device path).
    pub fn new(stream: S, name: impl Into<String>) -> Self {
        Framed {
            stream,
            rx: Vec::with_capacity(2 + MAX_REPLY_LEN),
            name: name.into(),
        }
    }

    /// The underlying stream.
    pub fn get_ref(&self) -> &S {
        &self.stream
    }

    /// The underlying stream, e.g. to inspect what a test stream received.
    pub fn get_mut(&mut self) -> &mut S {
        &mut self.stream
    }

    /// Encodes one telegram with its length prefix, e.g. `01 02 03 04` as `04 00 01 02 03 04`.
    ///
    /// Fails with [`TransportError::TooLong`] beyond [`MAX_TELEGRAM_LEN`] and
    /// [`TransportError::Framing`] when empty.
    pub fn encode(telegram: &[u8]) -> Result<Vec<u8>, TransportError> {
        if telegram.is_empty() {
            return Err(TransportError::Framing("empty telegram".to_string()));
        }
        if telegram.len() > MAX_TELEGRAM_LEN {
            return Err(TransportError::TooLong {
                len: telegram.len(),
                max: MAX_TELEGRAM_LEN,
            });
        }
        let len = u16::try_from(telegram.len()).map_err(|_| TransportError::TooLong {
            len: telegram.len(),
            max: MAX_TELEGRAM_LEN,
        })?;
        let mut frame = Vec::with_capacity(2 + telegram.len());
        frame.extend_from_slice(&len.to_le_bytes());
        frame.extend_from_slice(telegram);
        Ok(frame)
    }

    /// Sends one telegram behind its length prefix, in one write.
    pub fn send(&mut self, telegram: &[u8]) -> Result<(), TransportError> {
        let frame = Self::encode(telegram)?;
        let timeout = Duration::from_millis(SEND_TIMEOUT_MS);
        self.stream
            .set_timeout(timeout)
            .map_err(|e| map_io_error(e, &self.name, SEND_TIMEOUT_MS))?;
        let written = self
            .stream
            .write_all(&frame)
            .and_then(|()| self.stream.flush());
        written.map_err(|e| map_io_error(e, &self.name, SEND_TIMEOUT_MS))
    }

    /// Waits up to `timeout` for one reply; returns the telegram without its prefix.
    ///
    /// Fails with [`TransportError::Timeout`] when it is not complete in time,
    /// [`TransportError::Disconnected`] on end of stream, and [`TransportError::Framing`] on a
    /// zero or oversize length prefix (the partial reply is then dropped).
    pub fn recv(&mut self, timeout: Duration) -> Result<Vec<u8>, TransportError> {
        let timeout = clamp_timeout(timeout);
        let after_ms = duration_ms(timeout);
        let deadline = Instant::now() + timeout;
        loop {
            let need = match self.rx.get(..2) {
                None => 2,
                Some(prefix) => {
                    let len = usize::from(u16::from_le_bytes([prefix[0], prefix[1]]));
                    if len == 0 || len > MAX_REPLY_LEN {
                        self.rx.clear();
                        return Err(TransportError::Framing(format!(
                            "reply length prefix {len} outside 1..={MAX_REPLY_LEN}"
                        )));
                    }
                    2 + len
                }
            };
            if self.rx.len() >= need {
                let telegram = self.rx[2..need].to_vec();
                self.rx.clear();
                return Ok(telegram);
            }
            let remaining = deadline.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                return Err(TransportError::Timeout { after_ms });
            }
            self.stream
                .set_timeout(clamp_timeout(remaining))
                .map_err(|e| map_io_error(e, &self.name, after_ms))?;
            // Read no further than this reply, so a following one stays in the stream.
            let mut buf = [0u8; 2 + MAX_REPLY_LEN];
            let want = need - self.rx.len();
            match self.stream.read(&mut buf[..want]) {
                Ok(0) => {
                    self.rx.clear();
                    return Err(TransportError::Disconnected);
                }
                Ok(n) => self.rx.extend_from_slice(&buf[..n]),
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::Interrupted
                            | io::ErrorKind::TimedOut
                            | io::ErrorKind::WouldBlock
                    ) =>
                {
                    // Loop: the deadline check decides whether this is a timeout.
                }
                Err(e) => return Err(map_io_error(e, &self.name, after_ms)),
            }
        }
    }
}

/// The Bluetooth link to one brick through a serial device node; see the [module docs](self).
pub struct SerialTransport {
    framed: Framed<Box<dyn serialport::SerialPort>>,
    path: String,
}

impl std::fmt::Debug for SerialTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialTransport")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

/// Maps an error from opening a serial port.
fn map_open_error(err: serialport::Error, path: &str) -> TransportError {
    match err.kind() {
        serialport::ErrorKind::NoDevice => TransportError::Io(io::Error::other(format!(
            "{path} is busy or unavailable: {}",
            err.description
        ))),
        serialport::ErrorKind::Io(io::ErrorKind::NotFound) => TransportError::NotFound {
            what: format!("no serial device {path}"),
        },
        _ => map_io_error(io::Error::from(err), path, SEND_TIMEOUT_MS),
    }
}

impl SerialTransport {
    /// Opens a serial device node (e.g. `/dev/rfcomm0`) at 460800 8N1, no flow control.
    ///
    /// Fails with [`TransportError::NotFound`] when there is no such node and
    /// [`TransportError::PermissionDenied`] when this user may not open it (on Linux, join the
    /// `dialout` group).
    pub fn open(path: &str) -> Result<SerialTransport, TransportError> {
        let port = serialport::new(path, BAUD_RATE)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            .timeout(Duration::from_millis(SEND_TIMEOUT_MS))
            .open()
            .map_err(|e| map_open_error(e, path))?;
        Ok(SerialTransport {
            framed: Framed::new(port, path),
            path: path.to_string(),
        })
    }

    /// The device node this link is open on.
    pub fn path(&self) -> &str {
        &self.path
    }
}

impl Transport for SerialTransport {
    fn send(&mut self, telegram: &[u8]) -> Result<(), TransportError> {
        self.framed.send(telegram)
    }

    fn recv(&mut self, timeout: Duration) -> Result<Vec<u8>, TransportError> {
        self.framed.recv(timeout)
    }

    fn max_telegram_len(&self) -> usize {
        MAX_TELEGRAM_LEN
    }

    fn describe(&self) -> String {
        format!("serial:{}", self.path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::VecDeque;

    /// What the test stream does on one read.
    enum Step {
        Data(Vec<u8>),
        /// Waits out the timeout, then reports it.
        TimedOut,
        Fail(io::ErrorKind),
    }

    /// An in-memory duplex: scripted reads, recorded writes; end of stream after the script.
    #[derive(Default)]
    struct Duplex {
        script: VecDeque<Step>,
        written: Vec<u8>,
        write_calls: usize,
        timeout: Duration,
    }

    impl Duplex {
        fn new(script: Vec<Step>) -> Self {
            Duplex {
                script: script.into(),
                ..Default::default()
            }
        }
    }

    impl Read for Duplex {
        fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
            match self.script.pop_front() {
                None => Ok(0),
                Some(Step::Data(mut data)) => {
                    let n = data.len().min(buf.len());
                    buf[..n].copy_from_slice(&data[..n]);
                    if n < data.len() {
                        self.script.push_front(Step::Data(data.split_off(n)));
                    }
                    Ok(n)
                }
                Some(Step::TimedOut) => {
                    std::thread::sleep(self.timeout.min(Duration::from_millis(200)));
                    Err(io::ErrorKind::TimedOut.into())
                }
                Some(Step::Fail(kind)) => Err(kind.into()),
            }
        }
    }

    impl Write for Duplex {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            self.write_calls += 1;
            self.written.extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    impl SetTimeout for Duplex {
        fn set_timeout(&mut self, timeout: Duration) -> io::Result<()> {
            self.timeout = timeout;
            Ok(())
        }
    }

    fn framed(script: Vec<Step>) -> Framed<Duplex> {
        Framed::new(Duplex::new(script), "test")
    }

    const T: Duration = Duration::from_millis(500);

    #[test]
    fn send_prefixes_the_length() {
        let mut f = framed(vec![]);
        f.send(&[0x01, 0x02, 0x03, 0x04]).unwrap();
        assert_eq!(f.get_ref().written, [0x04, 0x00, 0x01, 0x02, 0x03, 0x04]);
        assert_eq!(f.get_ref().write_calls, 1);
    }

    #[test]
    fn send_long_telegram_little_endian() {
        let mut f = framed(vec![]);
        let telegram = vec![0xAB; MAX_TELEGRAM_LEN];
        f.send(&telegram).unwrap();
        let w = &f.get_ref().written;
        assert_eq!(w[..2], [126, 0]);
        assert_eq!(w[2..], telegram[..]);
    }

    #[test]
    fn send_rejects_too_long_and_empty() {
        let mut f = framed(vec![]);
        assert!(matches!(
            f.send(&[0u8; MAX_TELEGRAM_LEN + 1]),
            Err(TransportError::TooLong { len: 127, max: 126 })
        ));
        assert!(matches!(f.send(&[]), Err(TransportError::Framing(_))));
        assert!(f.get_ref().written.is_empty());
    }

    #[test]
    fn recv_one_reply() {
        let mut f = framed(vec![Step::Data(vec![0x03, 0x00, 0x02, 0x0B, 0x00])]);
        assert_eq!(f.recv(T).unwrap(), [0x02, 0x0B, 0x00]);
    }

    #[test]
    fn recv_reply_split_over_reads() {
        let mut f = framed(vec![
            Step::Data(vec![0x05]),
            Step::Data(vec![0x00, 0x02]),
            Step::Data(vec![0x0B]),
            Step::Data(vec![0x00, 0x1E]),
            Step::Data(vec![0x1F]),
        ]);
        assert_eq!(f.recv(T).unwrap(), [0x02, 0x0B, 0x00, 0x1E, 0x1F]);
    }

    #[test]
    fn recv_back_to_back_replies_in_one_read() {
        let mut f = framed(vec![Step::Data(vec![
            0x03, 0x00, 0x02, 0x0B, 0x00, 0x03, 0x00, 0x02, 0x0C, 0x00,
        ])]);
        assert_eq!(f.recv(T).unwrap(), [0x02, 0x0B, 0x00]);
        assert_eq!(f.recv(T).unwrap(), [0x02, 0x0C, 0x00]);
    }

    #[test]
    fn recv_max_reply() {
        let mut wire = vec![128, 0];
        wire.extend(std::iter::repeat_n(0x55, 128));
        let mut f = framed(vec![Step::Data(wire)]);
        assert_eq!(f.recv(T).unwrap().len(), 128);
    }

    #[test]
    fn zero_length_prefix_is_a_framing_error() {
        let mut f = framed(vec![Step::Data(vec![0x00, 0x00, 0x02])]);
        assert!(matches!(f.recv(T), Err(TransportError::Framing(_))));
    }

    #[test]
    fn oversize_length_prefix_is_a_framing_error() {
        let mut f = framed(vec![Step::Data(vec![0x81, 0x00, 0x02])]);
        assert!(matches!(f.recv(T), Err(TransportError::Framing(_))));
        let mut f = framed(vec![Step::Data(vec![0xFF, 0xFF])]);
        assert!(matches!(f.recv(T), Err(TransportError::Framing(_))));
    }

    #[test]
    fn eof_mid_telegram_is_disconnected() {
        let mut f = framed(vec![Step::Data(vec![0x05, 0x00, 0x02, 0x0B])]);
        assert!(matches!(f.recv(T), Err(TransportError::Disconnected)));
        let mut f = framed(vec![Step::Data(vec![0x05])]);
        assert!(matches!(f.recv(T), Err(TransportError::Disconnected)));
        let mut f = framed(vec![]);
        assert!(matches!(f.recv(T), Err(TransportError::Disconnected)));
    }

    #[test]
    fn timeout_reports_the_timeout() {
        let mut f = framed(vec![Step::TimedOut, Step::TimedOut, Step::TimedOut]);
        let started = Instant::now();
        assert!(matches!(
            f.recv(Duration::from_millis(30)),
            Err(TransportError::Timeout { after_ms: 30 })
        ));
        assert!(started.elapsed() < Duration::from_secs(2));
    }

    #[test]
    fn timeout_mid_reply_keeps_step() {
        let mut f = framed(vec![
            Step::Data(vec![0x03, 0x00, 0x02]),
            Step::TimedOut,
            Step::TimedOut,
            Step::TimedOut,
            Step::Data(vec![0x0B, 0x00]),
        ]);
        assert!(matches!(
            f.recv(Duration::from_millis(20)),
            Err(TransportError::Timeout { .. })
        ));
        // The rest of the same reply arrives later and completes it.
        let mut got = f.recv(Duration::from_millis(20));
        for _ in 0..5 {
            if got.is_ok() {
                break;
            }
            got = f.recv(Duration::from_millis(20));
        }
        assert_eq!(got.unwrap(), [0x02, 0x0B, 0x00]);
    }

    #[test]
    fn huge_timeout_does_not_overflow() {
        let mut f = framed(vec![Step::Data(vec![0x01, 0x00, 0x02])]);
        assert_eq!(f.recv(Duration::MAX).unwrap(), [0x02]);
        assert_eq!(clamp_timeout(Duration::ZERO), Duration::from_millis(1));
        assert_eq!(clamp_timeout(Duration::MAX), MAX_TIMEOUT);
    }

    #[test]
    fn interrupted_reads_are_retried() {
        let mut f = framed(vec![
            Step::Fail(io::ErrorKind::Interrupted),
            Step::Data(vec![0x01, 0x00, 0x02]),
        ]);
        assert_eq!(f.recv(T).unwrap(), [0x02]);
    }

    #[test]
    fn io_errors_map() {
        let mut f = framed(vec![Step::Fail(io::ErrorKind::BrokenPipe)]);
        assert!(matches!(f.recv(T), Err(TransportError::Disconnected)));
        let mut f = framed(vec![Step::Fail(io::ErrorKind::PermissionDenied)]);
        assert!(matches!(
            f.recv(T),
            Err(TransportError::PermissionDenied { device }) if device == "test"
        ));
        let mut f = framed(vec![Step::Fail(io::ErrorKind::InvalidData)]);
        assert!(matches!(f.recv(T), Err(TransportError::Io(_))));
    }

    #[test]
    fn open_missing_node_fails_cleanly() {
        match SerialTransport::open("/dev/nxtbal-no-such-rfcomm") {
            Err(TransportError::NotFound { .. }) | Err(TransportError::Io(_)) => {}
            Err(e) => panic!("unexpected error: {e}"),
            Ok(t) => panic!("opened {}", t.describe()),
        }
    }
}
