//! Bluetooth straight to a brick's RFCOMM channel (`--brick bt:AA:BB:CC:DD:EE:FF`), with no
//! `rfcomm bind` and no serial device node. Linux only: a BlueZ `AF_BLUETOOTH` stream socket
//! through libc, carrying the same length-prefixed telegrams as the serial link ([`Framed`]).
//!
//! The brick must be paired with this machine (e.g. `bluetoothctl pair AA:BB:CC:DD:EE:FF`, PIN
//! 1234 by default). The NXT offers its serial port profile on RFCOMM channel 1.

use super::serial::{Framed, SetTimeout, MAX_TELEGRAM_LEN};
use super::transport::{Transport, TransportError};
use std::time::Duration;

/// The RFCOMM channel of the NXT's serial port profile.
pub const NXT_CHANNEL: u8 = 1;

/// Parses a Bluetooth address written `AA:BB:CC:DD:EE:FF` (hex, either case) into its six bytes
/// in the written order; `None` for anything else.
pub fn parse_address(text: &str) -> Option<[u8; 6]> {
    let mut out = [0u8; 6];
    let mut parts = text.split(':');
    for byte in &mut out {
        let part = parts.next()?;
        if part.len() != 2 || !part.chars().all(|c| c.is_ascii_hexdigit()) {
            return None;
        }
        *byte = u8::from_str_radix(part, 16).ok()?;
    }
    parts.next().is_none().then_some(out)
}

/// BlueZ's `AF_BLUETOOTH`.
pub const AF_BLUETOOTH: u16 = 31;
/// BlueZ's `BTPROTO_RFCOMM`.
pub const BTPROTO_RFCOMM: i32 = 3;

/// The bytes of BlueZ's `struct sockaddr_rc { sa_family_t rc_family; bdaddr_t rc_bdaddr;
/// uint8_t rc_channel; }` for `address` (as written) and `channel`: the family in the host's
/// byte order, the address with its bytes reversed (bdaddr_t is little-endian), the channel,
/// and one byte of padding to the struct's 2-byte alignment (10 bytes in all).
pub fn sockaddr_rc(address: &[u8; 6], channel: u8) -> [u8; 10] {
    let mut b = [0u8; 10];
    b[..2].copy_from_slice(&AF_BLUETOOTH.to_ne_bytes());
    for (i, byte) in address.iter().rev().enumerate() {
        b[2 + i] = *byte;
    }
    b[8] = channel;
    b
}

/// The link to one brick over an RFCOMM socket; see the [module docs](self).
pub struct RfcommTransport {
    framed: Framed<socket::RfcommSocket>,
    address: String,
}

impl RfcommTransport {
    /// Connects to the brick at `address` on the NXT's channel.
    pub fn connect(address: &[u8; 6]) -> Result<RfcommTransport, TransportError> {
        let name = crate::nxt::protocol::format_bt_address(address);
        let socket = socket::RfcommSocket::connect(address, NXT_CHANNEL).map_err(|e| {
            TransportError::NotFound {
                what: format!(
                    "Bluetooth {name} (RFCOMM channel {NXT_CHANNEL}): {e}; is the brick on, \
                     paired (bluetoothctl pair {name}) and in range?"
                ),
            }
        })?;
        Ok(RfcommTransport {
            framed: Framed::new(socket, format!("bt:{name}")),
            address: name,
        })
    }
}

impl Transport for RfcommTransport {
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
        format!("bt:{}", self.address)
    }
}

#[cfg(target_os = "linux")]
mod socket {
    use super::{sockaddr_rc, SetTimeout, BTPROTO_RFCOMM};
    use std::io;
    use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
    use std::time::Duration;

    /// A connected RFCOMM stream socket, closed on drop.
    pub struct RfcommSocket(OwnedFd);

    impl RfcommSocket {
        pub fn connect(address: &[u8; 6], channel: u8) -> io::Result<RfcommSocket> {
            // SAFETY: plain socket(2); the result is checked before it is owned.
            let fd = unsafe {
                libc::socket(
                    i32::from(super::AF_BLUETOOTH),
                    libc::SOCK_STREAM | libc::SOCK_CLOEXEC,
                    BTPROTO_RFCOMM,
                )
            };
            if fd < 0 {
                return Err(io::Error::last_os_error());
            }
            // SAFETY: fd is a fresh, valid descriptor that nothing else owns.
            let owned = unsafe { OwnedFd::from_raw_fd(fd) };
            let addr = sockaddr_rc(address, channel);
            // SAFETY: addr is a valid sockaddr_rc of addr.len() bytes for the call's duration.
            let rc = unsafe {
                libc::connect(
                    owned.as_raw_fd(),
                    addr.as_ptr().cast::<libc::sockaddr>(),
                    addr.len() as libc::socklen_t,
                )
            };
            if rc < 0 {
                return Err(io::Error::last_os_error());
            }
            Ok(RfcommSocket(owned))
        }

        fn set_option(&self, option: libc::c_int, timeout: Duration) -> io::Result<()> {
            let tv = libc::timeval {
                tv_sec: timeout.as_secs() as libc::time_t,
                tv_usec: libc::suseconds_t::from(timeout.subsec_micros() as i32),
            };
            // SAFETY: tv is a valid timeval for the call's duration.
            let rc = unsafe {
                libc::setsockopt(
                    self.0.as_raw_fd(),
                    libc::SOL_SOCKET,
                    option,
                    (&tv as *const libc::timeval).cast(),
                    std::mem::size_of::<libc::timeval>() as libc::socklen_t,
                )
            };
            if rc < 0 {
                return Err(io::Error::last_os_error());
            }
            Ok(())
        }
    }

    impl io::Read for RfcommSocket {
        fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
            // SAFETY: buf is valid for buf.len() bytes of writing.
            let n =
                unsafe { libc::recv(self.0.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len(), 0) };
            if n < 0 {
                return Err(io::Error::last_os_error());
            }
            Ok(n as usize)
        }
    }

    impl io::Write for RfcommSocket {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            // MSG_NOSIGNAL: a dropped link is an error here, not a SIGPIPE.
            // SAFETY: buf is valid for buf.len() bytes of reading.
            let n = unsafe {
                libc::send(
                    self.0.as_raw_fd(),
                    buf.as_ptr().cast(),
                    buf.len(),
                    libc::MSG_NOSIGNAL,
                )
            };
            if n < 0 {
                return Err(io::Error::last_os_error());
            }
            Ok(n as usize)
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    impl SetTimeout for RfcommSocket {
        fn set_timeout(&mut self, timeout: Duration) -> io::Result<()> {
            // A zero timeval means "block forever"; the framing never asks for zero, but be sure.
            let timeout = timeout.max(Duration::from_millis(1));
            self.set_option(libc::SO_RCVTIMEO, timeout)?;
            self.set_option(libc::SO_SNDTIMEO, timeout)
        }
    }
}

#[cfg(not(target_os = "linux"))]
mod socket {
    use super::SetTimeout;
    use std::io;
    use std::time::Duration;

    /// No RFCOMM sockets off Linux: use the Bluetooth serial port (`bt:COM5`,
    /// `bt:/dev/tty.NXT-DevB`).
    pub enum RfcommSocket {}

    impl RfcommSocket {
        pub fn connect(_address: &[u8; 6], _channel: u8) -> io::Result<RfcommSocket> {
            Err(io::Error::new(
                io::ErrorKind::Unsupported,
                "direct RFCOMM is Linux only; give the brick's Bluetooth serial port instead \
                 (bt:COM5 on Windows, bt:/dev/tty.NXT-DevB on macOS)",
            ))
        }
    }

    impl io::Read for RfcommSocket {
        fn read(&mut self, _buf: &mut [u8]) -> io::Result<usize> {
            match *self {}
        }
    }

    impl io::Write for RfcommSocket {
        fn write(&mut self, _buf: &[u8]) -> io::Result<usize> {
            match *self {}
        }
        fn flush(&mut self) -> io::Result<()> {
            match *self {}
        }
    }

    impl SetTimeout for RfcommSocket {
        fn set_timeout(&mut self, _timeout: Duration) -> io::Result<()> {
            match *self {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_parse_in_the_written_order() {
        assert_eq!(
            parse_address("00:16:53:0a:Bc:FF"),
            Some([0x00, 0x16, 0x53, 0x0A, 0xBC, 0xFF])
        );
        for bad in [
            "",
            "00:16:53:0A:BC",
            "00:16:53:0A:BC:FF:01",
            "00:16:53:0A:BC:F",
            "00-16-53-0A-BC-FF",
            "/dev/rfcomm0",
            "00:16:53:0A:BC:GG",
            "00:16:53:0A:BC:+F",
        ] {
            assert_eq!(parse_address(bad), None, "{bad}");
        }
    }

    #[test]
    fn the_socket_address_is_bluez_sockaddr_rc() {
        // BlueZ: AF_BLUETOOTH = 31, bdaddr_t holds the address least significant byte first
        // (str2ba("00:16:53:0A:BC:FF") gives ff bc 0a 53 16 00), then the channel and padding.
        let b = sockaddr_rc(&[0x00, 0x16, 0x53, 0x0A, 0xBC, 0xFF], 1);
        let family = 31u16.to_ne_bytes();
        assert_eq!(
            b,
            [family[0], family[1], 0xFF, 0xBC, 0x0A, 0x53, 0x16, 0x00, 0x01, 0x00]
        );
        #[cfg(target_os = "linux")]
        {
            // The same family value as libc's, and the size BlueZ's struct has.
            assert_eq!(i32::from(AF_BLUETOOTH), libc::AF_BLUETOOTH);
            assert_eq!(b.len(), 10);
        }
    }
}
