//! Reply telegrams: every reply decoder and the TCP reply splitter, for any opcode.
#![no_main]

use libfuzzer_sys::fuzz_target;
use nxtbal::nxt::protocol::{self as p, *};

fuzz_target!(|data: &[u8]| {
    let Some((&op, r)) = data.split_first() else {
        return;
    };
    let _ = nxtbal::nxt::tcp::reply_len(r);
    let _ = check_reply(op, r);
    let _ = p::decode_handle(op, r);
    let _ = OpenReply::decode_reply(op, r);
    let _ = FindResult::decode_reply(op, r);
    let _ = OutputState::decode_reply(r);
    let _ = InputValues::decode_reply(r);
    let _ = FirmwareVersion::decode_reply(r);
    let _ = DeviceInfo::decode_reply(r);
    let _ = p::decode_bt_address(r);
    let _ = p::decode_battery_mv(r);
    let _ = p::decode_keep_alive_ms(r);
    let _ = p::decode_ls_status(r);
    let _ = p::decode_ls_read(r);
    let _ = p::decode_program_name(r);
    let _ = p::decode_delete(r);
    let _ = MessageReadReply::decode_reply(r);
    let _ = ReadReply::decode_reply(r);
    let _ = WriteReply::decode_reply(r);
    let _ = nxtbal::nxc::nbc::check_rxe(data);
    let _ = nxtbal::vm::rxe::Program::load(data);
});
