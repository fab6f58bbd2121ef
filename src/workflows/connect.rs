//! Opening a `--brick`: the link and the clock that goes with it, for every kind of brick the
//! [`BrickSpec`] names, the virtual brick included (which is why this sits above both `nxt` and
//! `virtual_brick`). When no USB brick is usable the error carries the USB [`Diagnosis`]; nothing
//! ever falls back to the virtual brick silently.

use crate::config::Config;
use crate::nxt::clock::{Clock, RealClock};
use crate::nxt::select::BrickSpec;
use crate::nxt::serial::SerialTransport;
use crate::nxt::tcp::TcpTransport;
use crate::nxt::transport::{Transport, TransportError};
use crate::nxt::usb::{self, Diagnosis};
use crate::virtual_brick::VirtualBrick;
use std::time::Duration;

/// An open link and the clock that goes with it (simulated for `sim`, the wall clock otherwise).
pub struct Connection {
    /// The link.
    pub transport: Box<dyn Transport>,
    /// Its clock.
    pub clock: Box<dyn Clock + Send>,
    /// The virtual brick, when `sim` (to stage files or inspect motors).
    pub virtual_brick: Option<std::sync::Arc<std::sync::Mutex<crate::virtual_brick::Firmware>>>,
}

/// Why no brick could be opened.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// USB was asked for (or was the default) and no usable brick is there.
    #[error("{}", .diagnosis.summary())]
    NoUsbBrick {
        /// What was found on USB, and what to do.
        diagnosis: Diagnosis,
    },
    /// The virtual brick's world does not fit the config.
    #[error(transparent)]
    World(#[from] super::world::WorldError),
    /// The link could not be opened.
    #[error("cannot open the brick at {spec}")]
    Transport {
        /// The brick asked for.
        spec: String,
        /// Why.
        #[source]
        source: TransportError,
    },
}

/// Opens the brick `spec` names. `config` describes the virtual brick.
pub fn open(spec: &BrickSpec, config: &Config) -> Result<Connection, OpenError> {
    let wall = || Box::new(RealClock::new()) as Box<dyn Clock + Send>;
    let transport_err = |source| OpenError::Transport {
        spec: spec.to_string(),
        source,
    };
    match spec {
        BrickSpec::Sim => {
            let vb = VirtualBrick::from_config(config);
            super::world::apply(&mut vb.firmware(), config, config.deploy.template, None)
                .map_err(OpenError::World)?;
            let clock = Box::new(vb.clock());
            let shared = vb.shared();
            Ok(Connection {
                transport: Box::new(vb),
                clock,
                virtual_brick: Some(shared),
            })
        }
        BrickSpec::Usb(serial) => {
            let listing = usb::list();
            let usable = match &listing {
                Ok(found) => usb::select(found, serial.as_deref()).is_some_and(|f| {
                    f.kind == usb::FoundKind::Nxt && f.access == usb::Access::Accessible
                }),
                Err(_) => false,
            };
            if !usable {
                let diagnosis = usb::diagnose_listing(&listing).unwrap_or(Diagnosis::NoNxt);
                // A listing that shows a usable brick but not the serial asked for: say "no NXT".
                let diagnosis = match diagnosis {
                    Diagnosis::Ready { .. } => Diagnosis::NoNxt,
                    d => d,
                };
                return Err(OpenError::NoUsbBrick { diagnosis });
            }
            let t = usb::open(serial.as_deref()).map_err(transport_err)?;
            Ok(Connection {
                transport: Box::new(t),
                clock: wall(),
                virtual_brick: None,
            })
        }
        BrickSpec::Bluetooth(path) => {
            let t = SerialTransport::open(path).map_err(transport_err)?;
            Ok(Connection {
                transport: Box::new(t),
                clock: wall(),
                virtual_brick: None,
            })
        }
        BrickSpec::Rfcomm(address) => {
            let t = crate::nxt::rfcomm::RfcommTransport::connect(address).map_err(transport_err)?;
            Ok(Connection {
                transport: Box::new(t),
                clock: wall(),
                virtual_brick: None,
            })
        }
        BrickSpec::Tcp(addr) => {
            let t = TcpTransport::connect(addr, Duration::from_secs(3)).map_err(transport_err)?;
            Ok(Connection {
                transport: Box::new(t),
                clock: wall(),
                virtual_brick: None,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_never_falls_back_to_the_simulator() {
        // Whatever this machine has on USB, the default must never hand out the virtual brick:
        // no usable NXT is a diagnosis, a busy one a transport error, a real one not "sim".
        match open(&BrickSpec::default(), &Config::seed()) {
            Err(OpenError::NoUsbBrick { diagnosis }) => {
                assert!(
                    !matches!(diagnosis, Diagnosis::Ready { .. }),
                    "{diagnosis:?}"
                )
            }
            Err(OpenError::Transport { spec, .. }) => assert_eq!(spec, "usb"),
            Err(e @ OpenError::World(_)) => panic!("a USB brick has no virtual world: {e}"),
            Ok(c) => {
                assert!(c.virtual_brick.is_none() && c.transport.describe().starts_with("usb"))
            }
        }
    }
}
