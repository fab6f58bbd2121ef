//! The byte link to one brick: one trait, one error type.

use std::time::Duration;

/// A byte link to one brick; each call carries one whole telegram (the bytes from the
/// command-type byte on, without any transport framing).
pub trait Transport: Send {
    /// Sends one telegram. Framing (Bluetooth's 2-byte length prefix) is the implementation's job.
    fn send(&mut self, telegram: &[u8]) -> Result<(), TransportError>;
    /// Waits up to `timeout` for one reply telegram.
    fn recv(&mut self, timeout: Duration) -> Result<Vec<u8>, TransportError>;
    /// The largest telegram this link carries (64 on USB, more on Bluetooth), which sets file
    /// chunk sizes.
    fn max_telegram_len(&self) -> usize {
        64
    }
    /// A short description for messages, e.g. `usb:00165301E2CB` or `sim`.
    fn describe(&self) -> String;
}

/// A link that is gone: every call fails as a dropped link does
/// ([`TransportError::Disconnected`]). It stands in where a transport was handed on or closed;
/// the string is what [`Transport::describe`] says.
#[derive(Debug, Clone)]
pub struct Unplugged(pub String);

impl Transport for Unplugged {
    fn send(&mut self, _: &[u8]) -> Result<(), TransportError> {
        Err(TransportError::Disconnected)
    }
    fn recv(&mut self, _: Duration) -> Result<Vec<u8>, TransportError> {
        Err(TransportError::Disconnected)
    }
    fn describe(&self) -> String {
        self.0.clone()
    }
}

/// What went wrong on the link.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// No brick was found where one was looked for.
    #[error("no NXT found: {what}")]
    NotFound {
        /// Where it was looked for.
        what: String,
    },
    /// A brick is there but this user may not open it.
    #[error("permission denied opening {device}")]
    PermissionDenied {
        /// The device (e.g. `/dev/bus/usb/001/004`).
        device: String,
    },
    /// No reply within the timeout.
    #[error("no reply within {after_ms} ms")]
    Timeout {
        /// The timeout, ms.
        after_ms: u64,
    },
    /// The link was closed by the other end.
    #[error("the link was closed")]
    Disconnected,
    /// An nxt-server (nxtbal's) refused the connection because all its sessions are in use.
    #[error("the server is busy ({sessions} sessions); try again when a client disconnects")]
    Busy {
        /// How many sessions the server serves at once.
        sessions: usize,
    },
    /// A telegram too long for this link.
    #[error("telegram of {len} bytes exceeds this link's limit of {max}")]
    TooLong {
        /// Its length.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// A framing error on the wire (e.g. a bad length prefix).
    #[error("framing error: {0}")]
    Framing(String),
    /// This machine has no usable USB subsystem (libusb cannot start, or there is no
    /// `/dev/bus/usb`), as in many containers and sandboxes.
    #[error("no USB subsystem on this machine: {reason}")]
    NoUsbSubsystem {
        /// Why USB is unavailable.
        reason: String,
    },
    /// Any other I/O error.
    #[error("I/O error on the link")]
    Io(#[source] std::io::Error),
}
