//! A transport that logs every telegram it carries (`--trace FILE|-`): one line each, with the
//! time since the link opened, the direction, the bytes in hex and the command decoded by the
//! protocol's own request decoder.
//!
//! A line reads `0.001234 > 00 0b  GET BATTERY LEVEL` for a request and
//! `0.001301 < 02 0b 00 10 20  GET BATTERY LEVEL reply: success` for its reply. Failures of the
//! link are logged too (`! ...`). A trace that cannot be written does not stop the link: a run
//! that moves motors must not end because a log file filled up.

use super::protocol::{BrickStatus, Command, TYPE_REPLY};
use super::transport::{Transport, TransportError};
use std::io::Write;
use std::time::{Duration, Instant};

/// Wraps a transport and writes one line per telegram to `out`.
pub struct Traced<W: Write + Send> {
    inner: Box<dyn Transport>,
    out: W,
    start: Instant,
    /// The name of the last request, for its reply (a reply carries only the opcode).
    last_request: Option<(u8, String)>,
}

impl<W: Write + Send> Traced<W> {
    /// Traces `inner` into `out`.
    pub fn new(inner: Box<dyn Transport>, out: W) -> Self {
        Traced {
            inner,
            out,
            start: Instant::now(),
            last_request: None,
        }
    }

    fn line(&mut self, text: &str) {
        let t = self.start.elapsed().as_secs_f64();
        // Ignored on purpose: see the module's notes.
        let _ = writeln!(self.out, "{t:.6} {text}");
        let _ = self.out.flush();
    }
}

/// The bytes as space-separated hex pairs.
pub fn hex(bytes: &[u8]) -> String {
    bytes
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// The name of a request's command, e.g. `GET BATTERY LEVEL`: the command table's name for what
/// the protocol's decoder reads, as the protocol reference writes it.
pub fn request_name(telegram: &[u8]) -> String {
    match Command::decode_request(telegram) {
        Ok((command, _)) => command.spec().name.to_string(),
        Err(e) => match telegram.get(1) {
            Some(op) => format!("opcode 0x{op:02x} (not decoded: {e})"),
            None => format!("(not decoded: {e})"),
        },
    }
}

impl<W: Write + Send> Transport for Traced<W> {
    fn send(&mut self, telegram: &[u8]) -> Result<(), TransportError> {
        let name = request_name(telegram);
        self.line(&format!("> {}  {name}", hex(telegram)));
        if let Some(&op) = telegram.get(1) {
            self.last_request = Some((op, name));
        }
        let result = self.inner.send(telegram);
        if let Err(e) = &result {
            self.line(&format!("! send failed: {e}"));
        }
        result
    }

    fn recv(&mut self, timeout: Duration) -> Result<Vec<u8>, TransportError> {
        let result = self.inner.recv(timeout);
        match &result {
            Ok(reply) => {
                let what = match (reply.first(), reply.get(1), reply.get(2)) {
                    (Some(&TYPE_REPLY), Some(&op), Some(&status)) => {
                        let name = match &self.last_request {
                            Some((last, name)) if *last == op => name.clone(),
                            _ => format!("opcode 0x{op:02x}"),
                        };
                        format!("{name} reply: {}", BrickStatus::from_byte(status).meaning())
                    }
                    _ => "not a reply telegram".to_string(),
                };
                self.line(&format!("< {}  {what}", hex(reply)));
            }
            Err(e) => self.line(&format!("! recv failed: {e}")),
        }
        result
    }

    fn max_telegram_len(&self) -> usize {
        self.inner.max_telegram_len()
    }

    fn describe(&self) -> String {
        self.inner.describe()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nxt::brick::Brick;
    use crate::nxt::transport::{Transport, TransportError};
    use std::sync::{Arc, Mutex};

    /// A brick that answers GET BATTERY LEVEL (0x00 0x0B) with 7654 mV, as the protocol says:
    /// 0x02 0x0B, status 0, the millivolts little-endian.
    struct Battery(bool);

    impl Transport for Battery {
        fn send(&mut self, telegram: &[u8]) -> Result<(), TransportError> {
            self.0 = telegram == [0x00, 0x0B];
            Ok(())
        }
        fn recv(&mut self, _: std::time::Duration) -> Result<Vec<u8>, TransportError> {
            assert!(self.0, "only GET BATTERY LEVEL is asked");
            Ok(vec![0x02, 0x0B, 0x00, 0xE6, 0x1D])
        }
        fn describe(&self) -> String {
            "a battery".into()
        }
    }

    /// A writer whose bytes the test can read back.
    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);

    impl Write for Shared {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn each_telegram_is_one_line_with_its_hex_and_name() {
        let log = Shared::default();
        let mut brick = Brick::new(Box::new(Traced::new(Box::new(Battery(false)), log.clone())));
        let mv = brick.get_battery_level_mv().unwrap();
        assert_eq!(mv, 7654);
        let text = String::from_utf8(log.0.lock().unwrap().clone()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2, "{text}");
        // The protocol reference: GET BATTERY LEVEL is 0x00 0x0B; its reply 0x02 0x0B status mV.
        assert!(lines[0].ends_with("> 00 0b  GET BATTERY LEVEL"), "{text}");
        let [lo, hi] = mv.to_le_bytes();
        assert!(
            lines[1].ends_with(&format!(
                "< 02 0b 00 {lo:02x} {hi:02x}  GET BATTERY LEVEL reply: success"
            )),
            "{text}"
        );
        // Each line starts with the seconds since the link opened.
        for l in lines {
            let t: f64 = l.split(' ').next().unwrap().parse().unwrap();
            assert!((0.0..10.0).contains(&t), "{l}");
        }
    }

    #[test]
    fn system_commands_and_undecodable_bytes_are_named() {
        // OPEN READ (0x01 0x80 + 20-byte name).
        let mut t = vec![0x01, 0x80];
        t.extend(b"a.rxe\0\0\0\0\0\0\0\0\0\0\0\0\0\0\0");
        assert_eq!(request_name(&t), "OPEN READ");
        assert!(request_name(&[0x00, 0x7e]).starts_with("opcode 0x7e"));
        // SET OUTPUT STATE (0x00 0x04, 12 bytes): port A coasting.
        let coast = [0x80, 0x04, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0];
        assert_eq!(request_name(&coast), "SET OUTPUT STATE");
    }
}
