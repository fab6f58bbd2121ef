//! The USB link to a brick (LEGO firmware, 0694:0002) through libusb ([`rusb`]), and USB
//! discovery.
//!
//! [`list`] reports every NXT-family device with its [`Access`] as data; [`diagnose`] turns a
//! listing into a [`Diagnosis`] whose [`Diagnosis::hint`] the CLI can print. [`open`] gives a
//! [`UsbTransport`]. The pure parts (id classification, usbfs paths, serial matching, diagnosis)
//! are plain functions; the libusb calls are kept thin because they need a brick to test.
//!
//! Each telegram is one bulk OUT transfer on endpoint 0x01 and each reply one bulk IN transfer on
//! 0x82, both at most 64 bytes, with no framing.

use std::time::Duration;

use rusb::UsbContext;

use super::transport::{Transport, TransportError};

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
/// Bulk OUT endpoint (host → brick).
const EP_OUT: u8 = 0x01;
/// Bulk IN endpoint (brick → host).
const EP_IN: u8 = 0x82;
/// The brick's only interface.
const INTERFACE: u8 = 0;
/// The brick's only configuration.
const CONFIGURATION: u8 = 1;
/// Timeout of one bulk OUT transfer, ms.
const SEND_TIMEOUT_MS: u64 = 1000;
/// Timeout of the drain read after opening, ms; a stale reply is already queued, so it is short.
const DRAIN_TIMEOUT_MS: u64 = 50;
/// Timeout of the control transfers that read descriptors and strings, ms.
const DESCRIPTOR_TIMEOUT_MS: u64 = 500;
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

/// What a USB listing means for the user, with a hint on what to do.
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

/// The command that installs nxtbal's udev rule (`nxtbal brick udev-rule` prints the rule built
/// into the binary, so it works after `cargo install` too).
pub const UDEV_INSTALL_COMMAND: &str =
    "nxtbal brick udev-rule | sudo tee /etc/udev/rules.d/70-nxtbal.rules \
&& sudo udevadm control --reload && sudo udevadm trigger";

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

    /// What the user should do about it, as text for the CLI to print; empty when
    /// [`Diagnosis::Ready`].
    pub fn hint(&self) -> String {
        match self {
            Diagnosis::Ready { .. } => String::new(),
            Diagnosis::NoNxt => "Plug the NXT in with a USB cable and switch it on; it takes a \
                second or two after power-on to appear."
                .to_string(),
            Diagnosis::PermissionDenied { .. } => format!(
                "Install nxtbal's udev rule, then unplug and re-plug the brick:\n    {UDEV_INSTALL_COMMAND}\n\
                 If you are not logged in at the machine's seat (e.g. over SSH), also join the \
                 plugdev group (`sudo usermod -aG plugdev $USER`) and log in again."
            ),
            Diagnosis::SamBa => "Reflash the firmware with the LEGO MINDSTORMS software's \
                firmware updater or libnxt's `fwflash`, then restart the brick."
                .to_string(),
            Diagnosis::AlternativeFirmware => "nxtbal needs the LEGO firmware: reflash it with the \
                LEGO MINDSTORMS software's firmware updater or libnxt's `fwflash`."
                .to_string(),
            Diagnosis::NoUsbSubsystem { .. } => "This machine has no USB: use `--brick sim` for \
                the virtual brick, or `--brick tcp:HOST:PORT` to reach a brick through an \
                nxt-server on another machine."
                .to_string(),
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

/// Maps a libusb error where it enters nxtbal: `device` names the device for permission errors,
/// `after_ms` is the timeout that was used.
pub fn map_usb_error(err: rusb::Error, device: &str, after_ms: u64) -> TransportError {
    match err {
        rusb::Error::Access => TransportError::PermissionDenied {
            device: device.to_string(),
        },
        rusb::Error::Timeout => TransportError::Timeout { after_ms },
        rusb::Error::NoDevice => TransportError::Disconnected,
        rusb::Error::NotFound => TransportError::NotFound {
            what: device.to_string(),
        },
        other => TransportError::Io(std::io::Error::other(other)),
    }
}

/// A libusb timeout for `timeout`: at least 1 ms, since libusb reads 0 as "wait forever", and at
/// most [`super::serial::MAX_TIMEOUT`], so the milliseconds fit libusb's `unsigned int`.
fn usb_timeout(timeout: Duration) -> Duration {
    super::serial::clamp_timeout(timeout)
}

/// Starts a private libusb context (never the global one), or explains why there is no USB.
fn new_context() -> Result<rusb::Context, TransportError> {
    if cfg!(target_os = "linux") && !std::path::Path::new(USBFS_ROOT).exists() {
        return Err(TransportError::NoUsbSubsystem {
            reason: format!("{USBFS_ROOT} does not exist"),
        });
    }
    rusb::Context::new().map_err(|e| TransportError::NoUsbSubsystem {
        reason: format!("libusb could not start: {e}"),
    })
}

/// Whether this user may open the usbfs node read/write (Linux). `None` when the check does not
/// apply (no such node, e.g. not Linux) or fails for another reason.
fn usbfs_access(path: &str) -> Option<Access> {
    if !cfg!(target_os = "linux") {
        return None;
    }
    match std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
    {
        Ok(_) => Some(Access::Accessible),
        Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => {
            Some(Access::PermissionDenied)
        }
        Err(_) => None,
    }
}

/// Reads a device's serial-number string, if it has one and it can be read.
fn read_serial(
    handle: &rusb::DeviceHandle<rusb::Context>,
    desc: &rusb::DeviceDescriptor,
) -> Option<String> {
    let timeout = Duration::from_millis(DESCRIPTOR_TIMEOUT_MS);
    let languages = handle.read_languages(timeout).ok()?;
    let language = languages.first()?;
    let serial = handle
        .read_serial_number_string(*language, desc, timeout)
        .ok()?;
    let serial = serial.trim().to_string();
    (!serial.is_empty()).then_some(serial)
}

/// A listed device together with its libusb handle, for [`open`].
struct Listed {
    found: Found,
    device: rusb::Device<rusb::Context>,
}

fn list_in(context: &rusb::Context) -> Result<Vec<Listed>, TransportError> {
    let devices = context
        .devices()
        .map_err(|e| map_usb_error(e, USBFS_ROOT, DESCRIPTOR_TIMEOUT_MS))?;
    let mut listed = Vec::new();
    for device in devices.iter() {
        // A device that vanished or lacks a readable descriptor is simply not listed.
        let Ok(desc) = device.device_descriptor() else {
            continue;
        };
        let (vid, pid) = (desc.vendor_id(), desc.product_id());
        let Some(kind) = classify(vid, pid) else {
            continue;
        };
        let (bus, address) = (device.bus_number(), device.address());
        let mut access = usbfs_access(&usbfs_path(bus, address));
        let mut serial = None;
        if access != Some(Access::PermissionDenied) {
            match device.open() {
                Ok(handle) => {
                    access = Some(Access::Accessible);
                    serial = read_serial(&handle, &desc);
                }
                Err(rusb::Error::Access) => access = Some(Access::PermissionDenied),
                Err(_) => {}
            }
        }
        listed.push(Listed {
            found: Found {
                bus,
                address,
                vid,
                pid,
                kind,
                serial,
                access: access.unwrap_or(Access::Accessible),
            },
            device,
        });
    }
    Ok(listed)
}

/// Lists the NXT-family devices on USB (NXTs, SAM-BA boot loaders, NXTOS bricks), each with its
/// serial and whether this user may open it.
///
/// Fails with [`TransportError::NoUsbSubsystem`] when the machine has no usable USB.
pub fn list() -> Result<Vec<Found>, TransportError> {
    let context = new_context()?;
    Ok(list_in(&context)?.into_iter().map(|l| l.found).collect())
}

/// Opens the first NXT on USB, or the one whose serial (Bluetooth address, 12 hex digits)
/// matches `serial`, ignoring case.
///
/// Fails with [`TransportError::NotFound`] when there is no such NXT,
/// [`TransportError::PermissionDenied`] when it cannot be opened, and
/// [`TransportError::NoUsbSubsystem`] when the machine has no USB.
pub fn open(serial: Option<&str>) -> Result<UsbTransport, TransportError> {
    let context = new_context()?;
    let listed = list_in(&context)?;
    let founds: Vec<Found> = listed.iter().map(|l| l.found.clone()).collect();
    let Some(chosen) = select(&founds, serial) else {
        let what = match serial {
            Some(s) => format!("no NXT with serial {s} on USB"),
            None => "no NXT (0694:0002) on USB".to_string(),
        };
        return Err(TransportError::NotFound { what });
    };
    let Some(entry) = listed.into_iter().find(|l| l.found == *chosen) else {
        return Err(TransportError::NotFound {
            what: chosen.device_path(),
        });
    };
    UsbTransport::open_device(&entry.device, entry.found)
}

/// The USB link to one brick; see the [module docs](self).
pub struct UsbTransport {
    handle: rusb::DeviceHandle<rusb::Context>,
    found: Found,
}

impl std::fmt::Debug for UsbTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("UsbTransport")
            .field("found", &self.found)
            .finish_non_exhaustive()
    }
}

impl UsbTransport {
    /// Opens the first NXT on USB, or the one with this serial; same as [`open`].
    pub fn open(serial: Option<&str>) -> Result<UsbTransport, TransportError> {
        open(serial)
    }

    /// The device this link is open on.
    pub fn found(&self) -> &Found {
        &self.found
    }

    fn open_device(
        device: &rusb::Device<rusb::Context>,
        found: Found,
    ) -> Result<UsbTransport, TransportError> {
        let path = found.device_path();
        let setup_ms = DESCRIPTOR_TIMEOUT_MS;
        let handle = device
            .open()
            .map_err(|e| map_usb_error(e, &path, setup_ms))?;
        // Normally no kernel driver binds to the NXT; where one does, it must let go. Failures
        // here surface as a claim error below if they matter.
        if handle.kernel_driver_active(INTERFACE).unwrap_or(false) {
            let _ = handle.detach_kernel_driver(INTERFACE);
        }
        match handle.set_active_configuration(CONFIGURATION) {
            // Busy: another handle has it configured already, which is the configuration we want.
            Ok(()) | Err(rusb::Error::Busy) => {}
            Err(e) => return Err(map_usb_error(e, &path, setup_ms)),
        }
        handle
            .claim_interface(INTERFACE)
            .map_err(|e| map_usb_error(e, &path, setup_ms))?;
        // A reply left unread by an earlier session would put every later reply out of step.
        let mut stale = [0u8; MAX_TELEGRAM_LEN];
        let _ = handle.read_bulk(EP_IN, &mut stale, Duration::from_millis(DRAIN_TIMEOUT_MS));
        Ok(UsbTransport { handle, found })
    }
}

impl Transport for UsbTransport {
    fn send(&mut self, telegram: &[u8]) -> Result<(), TransportError> {
        if telegram.len() > MAX_TELEGRAM_LEN {
            return Err(TransportError::TooLong {
                len: telegram.len(),
                max: MAX_TELEGRAM_LEN,
            });
        }
        if telegram.is_empty() {
            return Err(TransportError::Framing("empty telegram".to_string()));
        }
        let written = self
            .handle
            .write_bulk(EP_OUT, telegram, Duration::from_millis(SEND_TIMEOUT_MS))
            .map_err(|e| map_usb_error(e, &self.found.device_path(), SEND_TIMEOUT_MS))?;
        if written != telegram.len() {
            return Err(TransportError::Io(std::io::Error::new(
                std::io::ErrorKind::WriteZero,
                format!("USB wrote {written} of {} bytes", telegram.len()),
            )));
        }
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Vec<u8>, TransportError> {
        let timeout = usb_timeout(timeout);
        let after_ms = super::serial::duration_ms(timeout);
        let mut buf = [0u8; MAX_TELEGRAM_LEN];
        let n = self
            .handle
            .read_bulk(EP_IN, &mut buf, timeout)
            .map_err(|e| map_usb_error(e, &self.found.device_path(), after_ms))?;
        Ok(buf[..n].to_vec())
    }

    fn max_telegram_len(&self) -> usize {
        MAX_TELEGRAM_LEN
    }

    fn describe(&self) -> String {
        match &self.found.serial {
            Some(serial) => format!("usb:{serial}"),
            None => format!("usb:{:03}:{:03}", self.found.bus, self.found.address),
        }
    }
}

impl Drop for UsbTransport {
    fn drop(&mut self) {
        let _ = self.handle.release_interface(INTERFACE);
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
        assert!(d.hint().contains("--brick sim"));
        assert!(d.hint().contains("--brick tcp:HOST:PORT"));
        assert!(diagnose_listing(&Err(TransportError::Disconnected)).is_none());
        assert_eq!(diagnose_listing(&Ok(vec![])), Some(Diagnosis::NoNxt));
    }

    #[test]
    fn hints_say_what_to_do() {
        let denied = Diagnosis::PermissionDenied {
            devices: vec!["/dev/bus/usb/001/004".to_string()],
        };
        assert!(denied.hint().contains(
            "nxtbal brick udev-rule | sudo tee /etc/udev/rules.d/70-nxtbal.rules && sudo udevadm \
             control --reload && sudo udevadm trigger"
        ));
        assert!(denied.hint().contains("plugdev"));
        assert!(denied.summary().contains("/dev/bus/usb/001/004"));
        assert!(Diagnosis::NoNxt.hint().contains("switch it on"));
        assert!(Diagnosis::SamBa.hint().contains("fwflash"));
        assert!(Diagnosis::Ready { count: 2 }.hint().is_empty());
        assert_eq!(
            Diagnosis::Ready { count: 2 }.summary(),
            "2 NXTs found on USB"
        );
    }

    #[test]
    fn usb_errors_map_to_transport_errors() {
        let dev = "/dev/bus/usb/001/004";
        assert!(matches!(
            map_usb_error(rusb::Error::Access, dev, 5),
            TransportError::PermissionDenied { device } if device == dev
        ));
        assert!(matches!(
            map_usb_error(rusb::Error::Timeout, dev, 250),
            TransportError::Timeout { after_ms: 250 }
        ));
        assert!(matches!(
            map_usb_error(rusb::Error::NoDevice, dev, 5),
            TransportError::Disconnected
        ));
        assert!(matches!(
            map_usb_error(rusb::Error::NotFound, dev, 5),
            TransportError::NotFound { .. }
        ));
        assert!(matches!(
            map_usb_error(rusb::Error::Pipe, dev, 5),
            TransportError::Io(_)
        ));
    }

    #[test]
    fn zero_timeout_is_not_infinite() {
        assert_eq!(usb_timeout(Duration::ZERO), Duration::from_millis(1));
        assert_eq!(
            usb_timeout(Duration::from_millis(300)),
            Duration::from_millis(300)
        );
        assert!(usb_timeout(Duration::MAX).as_millis() < u128::from(u32::MAX));
    }

    #[test]
    fn list_does_not_panic_here() {
        // There is usually no USB in a sandbox or CI container; either answer is fine.
        match list() {
            Ok(found) => {
                let _ = diagnose(&found);
            }
            Err(TransportError::NoUsbSubsystem { reason }) => assert!(!reason.is_empty()),
            Err(e) => panic!("unexpected listing error: {e}"),
        }
    }

    #[test]
    fn open_without_brick_fails_cleanly() {
        match open(Some("000000000000")) {
            Err(TransportError::NotFound { .. }) | Err(TransportError::NoUsbSubsystem { .. }) => {}
            Err(e) => panic!("unexpected open error: {e}"),
            Ok(t) => panic!("opened an unexpected brick: {}", t.describe()),
        }
    }
}
