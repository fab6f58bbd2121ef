//! The NXT link: telegram encoding and decoding, status codes, the [`transport::Transport`] trait
//! and its USB, Bluetooth-serial and TCP implementations, and the typed `Brick` API.

pub mod clock;
pub mod select;
pub mod serial;
pub mod tcp;
pub mod transport;
pub mod usb;
