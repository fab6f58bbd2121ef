//! The NXT link: telegram encoding and decoding, status codes, the [`transport::Transport`] trait
//! and its USB, Bluetooth-serial and TCP implementations, and the typed `Brick` API.

pub mod brick;
pub mod protocol;
pub mod transport;
