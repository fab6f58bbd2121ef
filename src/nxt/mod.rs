//! The NXT link: telegram encoding and decoding, status codes, the [`transport::Transport`] trait
//! and its USB, Bluetooth-serial and TCP implementations, and the typed [`brick::Brick`] API.

pub mod brick;
pub mod clock;
pub mod protocol;
pub mod rfcomm;
pub mod select;
pub mod serial;
pub mod tcp;
pub mod trace;
pub mod transport;
pub mod usb;
