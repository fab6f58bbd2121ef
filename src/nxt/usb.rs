//! The USB link to a brick (LEGO firmware, 0694:0002) through libusb ([`rusb`]), and USB
//! discovery.
//!
//! [`list`] reports every NXT-family device with its [`Access`] as data; [`diagnose`] turns a
//! listing into a [`Diagnosis`], data from which the CLI words what the user should do. [`open`] gives a
//! [`UsbTransport`]. The pure parts (id classification, usbfs paths, serial matching, diagnosis)
//! are plain functions; the libusb calls (`usb/libusb.rs`, with the `usb` feature, default on)
//! are kept thin because they need a brick to test. Built without that feature, [`list`] and
//! [`open`] answer [`TransportError::NoUsbSubsystem`].
//!
//! Each telegram is one bulk OUT transfer on endpoint 0x01 and each reply one bulk IN transfer on
//! 0x82, both at most 64 bytes, with no framing.

use super::transport::TransportError;

/// LEGO's USB vendor id.
pub const LEGO_VID: u16 = 0x0694;
/// The NXT's product id under the LEGO firmware.
pub const NXT_PID: u16 = 0x0002;
/// The product id of NXTOS and other alternative firmwares.
pub const NXTOS_PID: u16 = 0xFF00;
/// Atmel's vendor id (the SAM-BA boot loader).
pub const ATMEL_VID: u16 = 0x03EB;
/// The SAM-BA boot loader's product id (firmware-update mode).
pub const SAMBA_PID: u16 = 0x6124;

/// The largest telegram (and reply) on USB, bytes: the firmware's USB buffer.
pub const MAX_TELEGRAM_LEN: usize = 64;
/// The root of Linux usbfs.
const USBFS_ROOT: &str = "/dev/bus/usb";

/// What kind of NXT-family device a USB id is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FoundKind {
    /// A brick running the LEGO firmware (0694:0002): the one nxtbal talks to.
    Nxt,
    /// A brick in SAM-BA firmware-update mode (03EB:6124); it "ticks" and needs reflashing.
    SamBa,
    /// A brick running NXTOS or another alternative firmware (0694:FF00).
    NxtOs,
}

/// Whether this user may open a found device.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// It can be opened for reading and writing.
    Accessible,
    /// It is there, but this user lacks read/write permission (usually a missing udev rule).
    PermissionDenied,
}

/// One NXT-family device found on USB.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Found {
    /// USB bus number.
    pub bus: u8,
    /// Device address on that bus.
    pub address: u8,
    /// Vendor id.
    pub vid: u16,
    /// Product id.
    pub pid: u16,
    /// What it is.
    pub kind: FoundKind,
    /// The serial-number string: on an NXT, its Bluetooth address as 12 hex digits
    /// (e.g. `00165301E2CB`); `None` when it could not be read (e.g. no permission).
    pub serial: Option<String>,
    /// Whether this user may open it.
    pub access: Access,
}

impl Found {
    /// The Linux usbfs node of this device, e.g. `/dev/bus/usb/001/004`.
    pub fn device_path(&self) -> String {
        usbfs_path(self.bus, self.address)
    }
}

/// What a USB listing means for the user: data, which the CLI turns into what to do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Diagnosis {
    /// At least one NXT can be opened.
    Ready {
        /// How many accessible NXTs there are.
        count: usize,
    },
    /// No NXT-family device is on USB.
    NoNxt,
    /// NXTs are there but this user may not open them.
    PermissionDenied {
        /// Their usbfs nodes, e.g. `/dev/bus/usb/001/004`.
        devices: Vec<String>,
    },
    /// A brick is in SAM-BA firmware-update mode and has no working firmware.
    SamBa,
    /// Only bricks running an alternative firmware (NXTOS, 0694:FF00) are there.
    AlternativeFirmware,
    /// This machine has no usable USB subsystem.
    NoUsbSubsystem {
        /// Why, e.g. libusb's error or a missing `/dev/bus/usb`.
        reason: String,
    },
}

impl Diagnosis {
    /// A one-line statement of what was found.
    pub fn summary(&self) -> String {
        match self {
            Diagnosis::Ready { count: 1 } => "one NXT found on USB".to_string(),
            Diagnosis::Ready { count } => format!("{count} NXTs found on USB"),
            Diagnosis::NoNxt => "no NXT found on USB".to_string(),
            Diagnosis::PermissionDenied { devices } => format!(
                "an NXT is on USB but this user may not open it ({})",
                devices.join(", ")
            ),
            Diagnosis::SamBa => {
                "an NXT is in SAM-BA firmware-update mode (03EB:6124, the brick ticks)".to_string()
            }
            Diagnosis::AlternativeFirmware => {
                "an NXT running an alternative firmware (NXTOS, 0694:FF00) is on USB".to_string()
            }
            Diagnosis::NoUsbSubsystem { reason } => {
                format!("this machine has no USB subsystem ({reason})")
            }
        }
    }
}

/// Classifies a USB id as an NXT-family device, or `None` for anything else.
pub fn classify(vid: u16, pid: u16) -> Option<FoundKind> {
    match (vid, pid) {
        (LEGO_VID, NXT_PID) => Some(FoundKind::Nxt),
        (LEGO_VID, NXTOS_PID) => Some(FoundKind::NxtOs),
        (ATMEL_VID, SAMBA_PID) => Some(FoundKind::SamBa),
        _ => None,
    }
}

/// The Linux usbfs node of a device, with the bus and address zero-padded to three digits,
/// e.g. `usbfs_path(1, 4)` is `/dev/bus/usb/001/004`.
pub fn usbfs_path(bus: u8, address: u8) -> String {
    format!("{USBFS_ROOT}/{bus:03}/{address:03}")
}

/// Whether a device's serial matches the wanted one: any serial when `wanted` is `None`,
/// otherwise equal ignoring ASCII case and surrounding whitespace.
pub fn serial_matches(serial: Option<&str>, wanted: Option<&str>) -> bool {
    match wanted {
        None => true,
        Some(w) => serial.is_some_and(|s| s.trim().eq_ignore_ascii_case(w.trim())),
    }
}

/// The NXT to open from a listing: the first [`FoundKind::Nxt`] whose serial matches `wanted`
/// (see [`serial_matches`]), accessible or not.
pub fn select<'a>(found: &'a [Found], wanted: Option<&str>) -> Option<&'a Found> {
    found
        .iter()
        .find(|f| f.kind == FoundKind::Nxt && serial_matches(f.serial.as_deref(), wanted))
}

/// What a listing means for the user; see [`Diagnosis`].
///
/// An accessible NXT wins, then inaccessible NXTs, then SAM-BA mode, then alternative firmware.
pub fn diagnose(found: &[Found]) -> Diagnosis {
    let nxts: Vec<&Found> = found.iter().filter(|f| f.kind == FoundKind::Nxt).collect();
    let ready = nxts
        .iter()
        .filter(|f| f.access == Access::Accessible)
        .count();
    if ready > 0 {
        Diagnosis::Ready { count: ready }
    } else if !nxts.is_empty() {
        Diagnosis::PermissionDenied {
            devices: nxts.iter().map(|f| f.device_path()).collect(),
        }
    } else if found.iter().any(|f| f.kind == FoundKind::SamBa) {
        Diagnosis::SamBa
    } else if found.iter().any(|f| f.kind == FoundKind::NxtOs) {
        Diagnosis::AlternativeFirmware
    } else {
        Diagnosis::NoNxt
    }
}

/// Like [`diagnose`], but for the whole result of [`list`], so that a missing USB subsystem is
/// diagnosed too. `None` for other listing errors, which the caller reports as they are.
pub fn diagnose_listing(listing: &Result<Vec<Found>, TransportError>) -> Option<Diagnosis> {
    match listing {
        Ok(found) => Some(diagnose(found)),
        Err(TransportError::NoUsbSubsystem { reason }) => Some(Diagnosis::NoUsbSubsystem {
            reason: reason.clone(),
        }),
        Err(_) => None,
    }
}

#[cfg(feature = "usb")]
mod libusb;
#[cfg(feature = "usb")]
pub use libusb::{list, map_usb_error, open, UsbTransport};
#[cfg(not(feature = "usb"))]
pub use without_libusb::{list, open, UsbTransport};

/// Built without the `usb` feature: no libusb, so there is no USB to list or open, which
/// [`diagnose_listing`] reports as [`Diagnosis::NoUsbSubsystem`].
#[cfg(not(feature = "usb"))]
mod without_libusb {
    use super::{Found, TransportError};
    use crate::nxt::transport::Transport;
    use std::time::Duration;

    fn not_built() -> TransportError {
        TransportError::NoUsbSubsystem {
            reason: "nxtbal was built without its `usb` feature (libusb)".to_string(),
        }
    }

    /// Fails with [`TransportError::NoUsbSubsystem`]: this build has no libusb.
    pub fn list() -> Result<Vec<Found>, TransportError> {
        Err(not_built())
    }

    /// Fails with [`TransportError::NoUsbSubsystem`]: this build has no libusb.
    pub fn open(_serial: Option<&str>) -> Result<UsbTransport, TransportError> {
        Err(not_built())
    }

    /// A USB link, of which this build can make none.
    #[derive(Debug)]
    pub enum UsbTransport {}

    impl Transport for UsbTransport {
        fn send(&mut self, _: &[u8]) -> Result<(), TransportError> {
            match *self {}
        }
        fn recv(&mut self, _: Duration) -> Result<Vec<u8>, TransportError> {
            match *self {}
        }
        fn describe(&self) -> String {
            match *self {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn found(kind: FoundKind, serial: Option<&str>, access: Access) -> Found {
        let (vid, pid) = match kind {
            FoundKind::Nxt => (LEGO_VID, NXT_PID),
            FoundKind::SamBa => (ATMEL_VID, SAMBA_PID),
            FoundKind::NxtOs => (LEGO_VID, NXTOS_PID),
        };
        Found {
            bus: 1,
            address: 4,
            vid,
            pid,
            kind,
            serial: serial.map(str::to_string),
            access,
        }
    }

    #[cfg(not(feature = "usb"))]
    #[test]
    fn without_libusb_usb_is_absent_and_says_why() {
        let listing = list();
        match diagnose_listing(&listing) {
            Some(Diagnosis::NoUsbSubsystem { reason }) => assert!(reason.contains("`usb` feature")),
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            open(None),
            Err(TransportError::NoUsbSubsystem { .. })
        ));
    }

    #[test]
    fn classify_ids() {
        assert_eq!(classify(0x0694, 0x0002), Some(FoundKind::Nxt));
        assert_eq!(classify(0x03EB, 0x6124), Some(FoundKind::SamBa));
        assert_eq!(classify(0x0694, 0xFF00), Some(FoundKind::NxtOs));
        assert_eq!(classify(0x0694, 0x0005), None);
        assert_eq!(classify(0x03EB, 0x0002), None);
        assert_eq!(classify(0x1d6b, 0x0002), None);
    }

    #[test]
    fn usbfs_path_is_zero_padded() {
        assert_eq!(usbfs_path(1, 4), "/dev/bus/usb/001/004");
        assert_eq!(usbfs_path(12, 127), "/dev/bus/usb/012/127");
        assert_eq!(usbfs_path(255, 0), "/dev/bus/usb/255/000");
        let f = found(FoundKind::Nxt, None, Access::Accessible);
        assert_eq!(f.device_path(), "/dev/bus/usb/001/004");
    }

    #[test]
    fn serial_matching() {
        assert!(serial_matches(None, None));
        assert!(serial_matches(Some("00165301E2CB"), None));
        assert!(serial_matches(Some("00165301E2CB"), Some("00165301e2cb")));
        assert!(serial_matches(Some("00165301e2cb "), Some("00165301E2CB")));
        assert!(!serial_matches(Some("00165301E2CC"), Some("00165301E2CB")));
        assert!(!serial_matches(None, Some("00165301E2CB")));
        assert!(!serial_matches(Some(""), Some("00165301E2CB")));
    }

    #[test]
    fn select_first_nxt_or_by_serial() {
        let list = vec![
            found(FoundKind::SamBa, None, Access::Accessible),
            found(FoundKind::Nxt, Some("001653000001"), Access::Accessible),
            found(FoundKind::Nxt, Some("001653000002"), Access::Accessible),
        ];
        assert_eq!(
            select(&list, None).and_then(|f| f.serial.as_deref()),
            Some("001653000001")
        );
        assert_eq!(
            select(&list, Some("001653000002")).and_then(|f| f.serial.as_deref()),
            Some("001653000002")
        );
        assert!(select(&list, Some("001653000003")).is_none());
        assert!(select(&list[..1], None).is_none());
        assert!(select(&[], None).is_none());
    }

    #[test]
    fn diagnosis_selection() {
        use Access::*;
        use FoundKind::*;
        assert_eq!(diagnose(&[]), Diagnosis::NoNxt);
        assert_eq!(
            diagnose(&[found(Nxt, None, Accessible)]),
            Diagnosis::Ready { count: 1 }
        );
        assert_eq!(
            diagnose(&[found(Nxt, None, PermissionDenied)]),
            Diagnosis::PermissionDenied {
                devices: vec!["/dev/bus/usb/001/004".to_string()]
            }
        );
        // One usable NXT is enough, even next to one this user cannot open.
        assert_eq!(
            diagnose(&[
                found(Nxt, None, PermissionDenied),
                found(Nxt, None, Accessible),
                found(SamBa, None, Accessible),
            ]),
            Diagnosis::Ready { count: 1 }
        );
        assert_eq!(
            diagnose(&[found(SamBa, None, PermissionDenied)]),
            Diagnosis::SamBa
        );
        assert_eq!(
            diagnose(&[
                found(NxtOs, None, Accessible),
                found(SamBa, None, Accessible)
            ]),
            Diagnosis::SamBa
        );
        assert_eq!(
            diagnose(&[found(NxtOs, None, Accessible)]),
            Diagnosis::AlternativeFirmware
        );
    }

    #[test]
    fn diagnosis_of_listing_errors() {
        let no_usb = Err(TransportError::NoUsbSubsystem {
            reason: "/dev/bus/usb does not exist".to_string(),
        });
        let d = diagnose_listing(&no_usb).expect("diagnosed");
        assert!(matches!(d, Diagnosis::NoUsbSubsystem { .. }));
        assert!(diagnose_listing(&Err(TransportError::Disconnected)).is_none());
        assert_eq!(diagnose_listing(&Ok(vec![])), Some(Diagnosis::NoNxt));
    }

    #[test]
    fn summaries_say_what_was_found() {
        let denied = Diagnosis::PermissionDenied {
            devices: vec!["/dev/bus/usb/001/004".to_string()],
        };
        assert!(denied.summary().contains("/dev/bus/usb/001/004"));
        assert_eq!(
            Diagnosis::Ready { count: 2 }.summary(),
            "2 NXTs found on USB"
        );
    }
}
