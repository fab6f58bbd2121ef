//! The served brick's telegram splitter (`virtual_brick::server::next_telegram`), on what a
//! client's socket delivers: every telegram it finds is 2..=64 bytes and inside the buffer, and
//! splitting the buffer telegram by telegram always advances to its end or to a tail it cannot
//! tell yet.
#![no_main]

use libfuzzer_sys::fuzz_target;
use nxtbal::virtual_brick::server::{next_telegram, Next, MAX_TELEGRAM};

fuzz_target!(|data: &[u8]| {
    let mut rest = data;
    while !rest.is_empty() {
        match next_telegram(rest) {
            Next::Telegram(n) => {
                assert!((2..=MAX_TELEGRAM.min(rest.len())).contains(&n));
                rest = &rest[n..];
            }
            // The server skips these bytes one at a time.
            Next::Handshake | Next::End | Next::Garbage(_) => rest = &rest[1..],
            Next::Incomplete => {
                assert!(rest.len() < MAX_TELEGRAM);
                break;
            }
        }
    }
});
