//! The libusb half of [`super`]: listing through a private libusb context, opening a brick,
//! and the bulk transfers of [`UsbTransport`]. Built with the `usb` feature (default on), which
//! brings in [`rusb`] and its vendored libusb.

use std::time::Duration;

use rusb::UsbContext;

use super::{classify, select, usbfs_path, Access, Found, MAX_TELEGRAM_LEN, USBFS_ROOT};
use crate::nxt::serial;
use crate::nxt::transport::{Transport, TransportError};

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
/// most [`serial::MAX_TIMEOUT`], so the milliseconds fit libusb's `unsigned int`.
fn usb_timeout(timeout: Duration) -> Duration {
    serial::clamp_timeout(timeout)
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

/// The USB link to one brick; see the [module docs](super).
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
        let after_ms = serial::duration_ms(timeout);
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
                let _ = crate::nxt::usb::diagnose(&found);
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
