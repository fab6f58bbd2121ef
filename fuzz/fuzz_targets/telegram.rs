//! Request telegrams: the firmware (what the served brick runs on every client telegram) and the
//! request decoder must answer anything without panicking.
#![no_main]

use libfuzzer_sys::fuzz_target;
use nxtbal::config::Config;
use nxtbal::nxt::protocol::Command;
use nxtbal::virtual_brick::Firmware;

fuzz_target!(|data: &[u8]| {
    let mut fw = Firmware::new(&Config::seed().virtual_brick);
    // Several telegrams per input, split at 0xFE bytes, so state carries between them.
    for t in data.split(|b| *b == 0xFE) {
        let _ = Command::decode_request(t);
        let _ = fw.handle(t);
    }
});
