//! Which brick to talk to: `--brick usb | usb:SERIAL | bt:ADDRESS | bt:PATH | tcp:HOST:PORT | sim`.
//!
//! This parses and names the brick; `workflows::connect::open` opens it. The default looks for a
//! brick on USB, and nothing ever falls back to the virtual brick silently.

use super::tcp::TcpAddr;
use std::fmt;
use std::str::FromStr;

/// A brick to connect to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BrickSpec {
    /// The first NXT on USB, or the one with this serial number (its Bluetooth address).
    Usb(Option<String>),
    /// A Bluetooth serial device node (e.g. `/dev/rfcomm0`).
    Bluetooth(String),
    /// A brick's Bluetooth address, reached over an RFCOMM socket (Linux).
    Rfcomm([u8; 6]),
    /// An `nxt-server` (or `nxtbal brick serve`) over TCP.
    Tcp(TcpAddr),
    /// The in-process virtual brick.
    Sim,
}

impl Default for BrickSpec {
    fn default() -> Self {
        BrickSpec::Usb(None)
    }
}

/// A `--brick` value that is not one of the forms.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{input}` is not a brick: {reason}; use usb, usb:SERIAL, bt:AA:BB:CC:DD:EE:FF, bt:PATH, tcp:HOST:PORT or sim")]
pub struct BrickSpecError {
    input: String,
    reason: String,
}

impl FromStr for BrickSpec {
    type Err = BrickSpecError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let fail = |reason: &str| BrickSpecError {
            input: s.to_string(),
            reason: reason.to_string(),
        };
        let (kind, rest) = match s.split_once(':') {
            Some((k, r)) => (k, Some(r)),
            None => (s, None),
        };
        match (kind, rest) {
            ("usb", None) => Ok(BrickSpec::Usb(None)),
            ("usb", Some(serial))
                if !serial.is_empty() && serial.chars().all(|c| c.is_ascii_hexdigit()) =>
            {
                Ok(BrickSpec::Usb(Some(serial.to_ascii_uppercase())))
            }
            ("usb", Some(_)) => Err(fail(
                "a USB serial is the brick's Bluetooth address in hex, e.g. usb:00165301E2CB",
            )),
            ("bt", Some(rest)) if crate::nxt::rfcomm::parse_address(rest).is_some() => Ok(
                BrickSpec::Rfcomm(crate::nxt::rfcomm::parse_address(rest).unwrap_or_default()),
            ),
            ("bt", Some(path)) if !path.is_empty() => Ok(BrickSpec::Bluetooth(path.to_string())),
            ("bt", _) => Err(fail(
                "give the brick's address or its serial device, e.g. bt:00:16:53:0A:BC:FF or bt:/dev/rfcomm0",
            )),
            ("tcp", Some(_)) => s
                .parse::<TcpAddr>()
                .map(BrickSpec::Tcp)
                .map_err(|e| fail(&e.to_string())),
            ("tcp", None) => Err(fail("give the server, e.g. tcp:127.0.0.1:2727")),
            ("sim", None) => Ok(BrickSpec::Sim),
            _ => Err(fail("unknown kind")),
        }
    }
}

impl fmt::Display for BrickSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BrickSpec::Usb(None) => write!(f, "usb"),
            BrickSpec::Usb(Some(s)) => write!(f, "usb:{s}"),
            BrickSpec::Bluetooth(p) => write!(f, "bt:{p}"),
            BrickSpec::Rfcomm(a) => write!(f, "bt:{}", crate::nxt::protocol::format_bt_address(a)),
            BrickSpec::Tcp(a) => write!(f, "tcp:{a}"),
            BrickSpec::Sim => write!(f, "sim"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_form() {
        assert_eq!("usb".parse::<BrickSpec>().unwrap(), BrickSpec::Usb(None));
        assert_eq!(
            "usb:00165301e2cb".parse::<BrickSpec>().unwrap(),
            BrickSpec::Usb(Some("00165301E2CB".into()))
        );
        assert_eq!(
            "bt:/dev/rfcomm0".parse::<BrickSpec>().unwrap(),
            BrickSpec::Bluetooth("/dev/rfcomm0".into())
        );
        let bt: BrickSpec = "bt:00:16:53:0a:bc:ff".parse().unwrap();
        assert_eq!(bt, BrickSpec::Rfcomm([0x00, 0x16, 0x53, 0x0A, 0xBC, 0xFF]));
        assert_eq!(bt.to_string(), "bt:00:16:53:0A:BC:FF");
        let tcp: BrickSpec = "tcp:127.0.0.1:2727".parse().unwrap();
        assert_eq!(tcp.to_string(), "tcp:127.0.0.1:2727");
        assert_eq!("sim".parse::<BrickSpec>().unwrap(), BrickSpec::Sim);
        for bad in ["", "usb:xyz!", "bt:", "tcp", "serial:/dev/x", "sim:1"] {
            let e = bad.parse::<BrickSpec>().unwrap_err();
            assert!(e.to_string().contains("use usb, usb:SERIAL"), "{bad}: {e}");
        }
    }
}
