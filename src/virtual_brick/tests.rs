//! The virtual firmware against the protocol reference's byte layouts and behaviours.

use super::*;

fn brick_with(settings: &BrickSettings) -> Firmware {
    Firmware::from_settings(settings, settings.first_order_motors())
}

fn brick() -> Firmware {
    let mut settings = BrickSettings::default();
    settings.gyro.noise_std_counts = 0.0;
    settings.gyro.drift_counts_per_min = 0.0;
    brick_with(&settings)
}

fn name20(name: &str) -> Vec<u8> {
    let mut v = name.as_bytes().to_vec();
    v.resize(20, 0);
    v
}

fn cmd(fw: &mut Firmware, bytes: &[u8]) -> Vec<u8> {
    fw.handle(bytes).expect("a reply")
}

#[test]
fn firmware_version_and_device_info_layouts() {
    let mut fw = brick();
    assert_eq!(
        cmd(&mut fw, &[0x01, 0x88]),
        vec![0x02, 0x88, 0x00, 0x7C, 0x01, 0x1D, 0x01]
    );
    let info = cmd(&mut fw, &[0x01, 0x9B]);
    assert_eq!(info.len(), 33);
    assert_eq!(&info[3..6], b"NXT");
    assert_eq!(&info[18..21], &[0x00, 0x16, 0x53], "LEGO's OUI");
    assert_eq!(
        u32::from_le_bytes(info[29..33].try_into().unwrap()),
        131_072
    );
    let batt = cmd(&mut fw, &[0x00, 0x0B]);
    assert_eq!(batt, vec![0x02, 0x0B, 0x00, 0x08, 0x20]); // 8200 mV
    assert_eq!(
        cmd(&mut fw, &[0x00, 0x0D]),
        vec![0x02, 0x0D, 0x00, 0xC0, 0x27, 0x09, 0x00]
    );
}

#[test]
fn unknown_opcodes_bad_packets_and_no_reply_types() {
    let mut fw = brick();
    assert_eq!(cmd(&mut fw, &[0x00, 0x12]), vec![0x02, 0x12, 0xBE]);
    assert_eq!(
        cmd(&mut fw, &[0x00, 0x06]),
        [vec![0x02, 0x06, 0xBF], vec![0; 22]].concat()
    );
    assert_eq!(fw.handle(&[0x80, 0x03, 0x2C, 0x01, 0x32, 0x00]), None);
    assert_eq!(fw.tones(), &[(300, 50)]);
    assert_eq!(
        fw.handle(&[0x05, 0x88]),
        None,
        "unknown type: no reply at all"
    );
    assert_eq!(fw.handle(&[0x00]), None);
}

#[test]
fn motor_runs_at_its_first_order_speed_and_counts_degrees() {
    let mut fw = brick();
    // Port A, power 100, MOTORON|BRAKE, idle regulation, turn 0, RUNNING, no limit.
    let set = [0x00, 0x04, 0x00, 100, 0x03, 0x00, 0x00, 0x20, 0, 0, 0, 0];
    assert_eq!(cmd(&mut fw, &set), vec![0x02, 0x04, 0x00]);
    fw.advance_to(1.0);
    let st = cmd(&mut fw, &[0x00, 0x06, 0x00]);
    assert_eq!(st.len(), 25);
    assert_eq!(&st[3..9], &[0, 100, 0x03, 0, 0, 0x20]);
    let tacho = i32::from_le_bytes(st[13..17].try_into().unwrap());
    // theta(1 s) = 900 (1 - 0.1 (1 - e^-10)) deg
    let expected = 900.0 * (1.0 - 0.1 * (1.0 - (-10.0f64).exp()));
    assert_eq!(tacho, expected.floor() as i32);
    // Block reset zeroes the block count only; a new SET OUTPUT STATE restarts the tacho count.
    cmd(&mut fw, &[0x00, 0x0A, 0x00, 0x01]);
    let st = cmd(&mut fw, &[0x00, 0x06, 0x00]);
    assert_eq!(i32::from_le_bytes(st[17..21].try_into().unwrap()), 0);
    assert_eq!(i32::from_le_bytes(st[21..25].try_into().unwrap()), tacho);
    cmd(&mut fw, &set);
    let st = cmd(&mut fw, &[0x00, 0x06, 0x00]);
    assert_eq!(i32::from_le_bytes(st[13..17].try_into().unwrap()), 0);
    // Bad port.
    assert_eq!(cmd(&mut fw, &[0x00, 0x06, 0x05])[2], 0xC0);
}

#[test]
fn tacho_limit_stops_the_motor() {
    let mut fw = brick();
    let mut set = vec![0x00, 0x04, 0x01, 50, 0x03, 0x00, 0x00, 0x20];
    set.extend_from_slice(&360u32.to_le_bytes());
    cmd(&mut fw, &set);
    fw.advance_to(3.0);
    let st = cmd(&mut fw, &[0x00, 0x06, 0x01]);
    assert_eq!(st[8], 0x00, "idle after the limit");
    let tacho = i32::from_le_bytes(st[13..17].try_into().unwrap());
    // Braking from 450 deg/s with tau = 0.1 s runs on 450 * 0.1 = 45 deg past the limit.
    assert!((tacho - 405).abs() <= 2, "{tacho}");
    assert!(fw.motor_speed_deg_s(1).abs() < 1.0, "braked");
}

#[test]
fn gyro_reads_its_offset_after_the_settle_time() {
    let mut fw = brick();
    // S4 as LIGHT_INACTIVE + RAW, as NXC's SetSensorHTGyro does.
    assert_eq!(
        cmd(&mut fw, &[0x00, 0x05, 0x03, 0x06, 0x00]),
        vec![0x02, 0x05, 0x00]
    );
    let r = cmd(&mut fw, &[0x00, 0x07, 0x03]);
    assert_eq!(r.len(), 16);
    assert_eq!(r[4], 0, "not valid straight after SET INPUT MODE");
    fw.advance_to(0.05);
    let r = cmd(&mut fw, &[0x00, 0x07, 0x03]);
    assert_eq!((r[4], r[6], r[7]), (1, 0x06, 0x00));
    assert_eq!(u16::from_le_bytes([r[8], r[9]]), 600);
    // Normalized on a light type is inverted, as the firmware does: (600 - 200) * 100 / 68 = 588.
    assert_eq!(u16::from_le_bytes([r[10], r[11]]), 1023 - 588);
}

#[test]
fn sensor_scaling_matches_the_reference_vectors() {
    assert_eq!(normalize(0x05, 726), 250);
    assert_eq!(normalize(0x05, 823), 107);
    assert_eq!(normalize(0x07, 999), 15);
    assert_eq!(scale(0x20, normalize(0x01, 1023)), 0);
    assert_eq!(scale(0x20, normalize(0x01, 183)), 1);
}

#[test]
fn accelerometer_over_i2c() {
    let mut fw = brick();
    // LS on an unconfigured port: not ready.
    assert_eq!(
        cmd(&mut fw, &[0x00, 0x0E, 0x00]),
        vec![0x02, 0x0E, 0xE0, 0x00]
    );
    cmd(&mut fw, &[0x00, 0x05, 0x00, 0x0B, 0x00]);
    fw.advance_to(0.1);
    assert_eq!(
        cmd(&mut fw, &[0x00, 0x0F, 0x00, 0x02, 0x06, 0x02, 0x42]),
        vec![0x02, 0x0F, 0x00]
    );
    assert_eq!(cmd(&mut fw, &[0x00, 0x0E, 0x00])[2], 0x20, "pending");
    fw.advance_to(0.2);
    assert_eq!(
        cmd(&mut fw, &[0x00, 0x0E, 0x00]),
        vec![0x02, 0x0E, 0x00, 0x06]
    );
    let r = cmd(&mut fw, &[0x00, 0x10, 0x00]);
    assert_eq!(r.len(), 20);
    // x = 200 counts: upper 200 >> 2 = 50, lower 0.
    assert_eq!(&r[3..10], &[6, 50, 0, 0, 0, 0, 0]);
    // Identification registers.
    cmd(&mut fw, &[0x00, 0x0F, 0x00, 0x02, 0x08, 0x02, 0x08]);
    fw.advance_to(0.3);
    assert_eq!(&cmd(&mut fw, &[0x00, 0x10, 0x00])[4..12], b"HITECHNC");
    // Wrong device address: bus error.
    cmd(&mut fw, &[0x00, 0x0F, 0x00, 0x02, 0x01, 0x04, 0x42]);
    fw.advance_to(0.4);
    assert_eq!(cmd(&mut fw, &[0x00, 0x0E, 0x00])[2], 0xDD);
    assert_eq!(cmd(&mut fw, &[0x00, 0x0F, 0x00, 17, 0x01])[2], 0xED);
}

#[test]
fn files_over_system_commands() {
    let mut fw = brick();
    let mut open = vec![0x01, 0x81];
    open.extend(name20("hello.txt"));
    open.extend_from_slice(&5u32.to_le_bytes());
    assert_eq!(cmd(&mut fw, &open), vec![0x02, 0x81, 0x00, 0x00]);
    assert_eq!(
        cmd(&mut fw, &[0x01, 0x83, 0x00, b'h', b'e', b'l', b'l', b'o']),
        vec![0x02, 0x83, 0x00, 0x00, 0x05, 0x00]
    );
    assert_eq!(
        cmd(&mut fw, &[0x01, 0x84, 0x00]),
        vec![0x02, 0x84, 0x00, 0x00]
    );
    assert_eq!(
        cmd(&mut fw, &[0x01, 0x84, 0x00]),
        vec![0x02, 0x84, 0x88, 0x00]
    );
    assert_eq!(cmd(&mut fw, &open)[2], 0x8F, "exists");

    let mut find = vec![0x01, 0x86];
    find.extend(name20("*.*"));
    let r = cmd(&mut fw, &find);
    assert_eq!(r.len(), 28);
    assert_eq!(&r[4..13], b"hello.txt");
    assert_eq!(u32::from_le_bytes(r[24..28].try_into().unwrap()), 5);
    let h = r[3];
    assert_eq!(cmd(&mut fw, &[0x01, 0x87, h])[2], 0x87);
    assert_eq!(fw.flash().open_handles(), 1);
    cmd(&mut fw, &[0x01, 0x84, h]);

    let mut read = vec![0x01, 0x80];
    read.extend(name20("HELLO.TXT"));
    let r = cmd(&mut fw, &read);
    assert_eq!(r, vec![0x02, 0x80, 0x00, 0x00, 0x05, 0x00, 0x00, 0x00]);
    // READ past the end: status 0x85, the requested count echoed, data zero-padded.
    let r = cmd(&mut fw, &[0x01, 0x82, 0x00, 0x08, 0x00]);
    assert_eq!(
        r,
        vec![0x02, 0x82, 0x85, 0x00, 0x08, 0x00, b'h', b'e', b'l', b'l', b'o', 0, 0, 0]
    );
    cmd(&mut fw, &[0x01, 0x84, 0x00]);

    let mut del = vec![0x01, 0x85];
    del.extend(name20("hello.txt"));
    assert_eq!(
        cmd(&mut fw, &del),
        [vec![0x02, 0x85, 0x00], name20("hello.txt")].concat()
    );
    assert_eq!(cmd(&mut fw, &del)[2], 0x87);
    let mut bad = vec![0x01, 0x80];
    bad.extend(name20("../etc"));
    assert_eq!(cmd(&mut fw, &bad)[2], 0x92);
}

#[test]
fn programs_and_mailboxes() {
    let mut fw = brick();
    let mut start = vec![0x00, 0x00];
    start.extend(name20("balance.rxe"));
    assert_eq!(cmd(&mut fw, &start)[2], 0xC0, "missing file");
    assert_eq!(cmd(&mut fw, &[0x00, 0x01])[2], 0xEC);
    assert_eq!(
        cmd(&mut fw, &[0x00, 0x09, 0, 2, b'a', 0])[2],
        0xEC,
        "needs a program"
    );
    // A file that is not a program: START answers OK (the file exists), nothing runs.
    fw.flash_mut().put("balance.rxe", b"MindstormsNXT").unwrap();
    assert_eq!(cmd(&mut fw, &start), vec![0x02, 0x00, 0x00]);
    assert_eq!(
        cmd(&mut fw, &[0x00, 0x11])[2],
        0xEC,
        "File error!: no program"
    );
    assert!(matches!(
        fw.last_outcome().map(|o| &o.end),
        Some(ProgramEnd::NotLoaded(_))
    ));
    // A real one (tests/vm/echo.nxc, compiled by nbc): it runs until it reads "quit".
    let mut start = vec![0x00, 0x00];
    start.extend(name20("echo.rxe"));
    fw.flash_mut().put("echo.rxe", ECHO_RXE).unwrap();
    assert_eq!(cmd(&mut fw, &start), vec![0x02, 0x00, 0x00]);
    fw.advance_to(0.05);
    let name = cmd(&mut fw, &[0x00, 0x11]);
    assert_eq!(&name[3..11], b"echo.rxe");
    // Functions.inl, the UI's EXECUTE_FILE: strcpy(pMapCmd->FileName, ...), FileName at 32 of
    // IOMAPCMD (c_cmd.iom).
    let command = fw.hw().iomaps.map(crate::vm::iomap::module::COMMAND);
    assert_eq!(&command[32..41], b"echo.rxe\0", "Command.mod's FileName");
    // c_cmd.c RC_START_PROGRAM: strncpy into Ui.mod's LMSfilename (c_ui.iom, at 6), NUL-padded
    // to 20 bytes.
    let ui = fw.hw().iomaps.map(crate::vm::iomap::module::UI);
    assert_eq!(&ui[6..26], b"echo.rxe\0\0\0\0\0\0\0\0\0\0\0\0");
    assert_eq!(fw.screen()[0], "echo", "the program drew its text");
    // Mailbox 2 is not read by the program: a sixth message drops the oldest.
    for i in 0..6u8 {
        assert_eq!(cmd(&mut fw, &[0x00, 0x09, 2, 2, b'0' + i, 0])[2], 0x00);
    }
    assert_eq!(cmd(&mut fw, &[0x00, 0x09, 20, 2, b'a', 0])[2], 0xEE);
    assert_eq!(
        cmd(&mut fw, &[0x00, 0x09, 1, 2, b'a', 1])[2],
        0xC0,
        "not NUL-terminated"
    );
    // RC_MESSAGE_READ without a reply (0x80) does nothing (c_cmd.c: its work is inside
    // `if (SendResponse == TRUE)`): the oldest stays.
    assert_eq!(fw.handle(&[0x80, 0x13, 2, 1, 1]), None);
    let r = cmd(&mut fw, &[0x00, 0x13, 2, 1, 1]);
    assert_eq!(r.len(), 64);
    assert_eq!(&r[3..7], &[1, 2, b'1', 0], "the oldest of six was dropped");
    assert_eq!(cmd(&mut fw, &[0x00, 0x13, 3, 0, 1])[2], 0x40);
    // The program echoes mailbox 1 to mailbox 11 within its 10 ms loop.
    assert_eq!(cmd(&mut fw, &[0x00, 0x09, 1, 3, b'h', b'i', 0])[2], 0x00);
    let now = fw.now_s();
    fw.advance_to(now + 0.03);
    let r = cmd(&mut fw, &[0x00, 0x13, 11, 0, 1]);
    assert_eq!(&r[2..10], &[0x00, 0, 6, b'r', b'e', b':', b'h', b'i']);
    // STOP PROGRAM (c_cmd.c RC_STOP_PROGRAM) answers OK and sets DeactivateFlag; the program
    // is still the current one (ActiveProgHandle) until cCmdCtrl aborts it at the next frame.
    // A new start runs it afresh, and "quit" ends it by itself.
    assert_eq!(cmd(&mut fw, &[0x00, 0x01]), vec![0x02, 0x01, 0x00]);
    let name = cmd(&mut fw, &[0x00, 0x11]);
    assert_eq!((name[2], &name[3..11]), (0x00, &b"echo.rxe"[..]));
    let now = fw.now_s();
    fw.advance_to(now + 0.001);
    assert_eq!(
        cmd(&mut fw, &[0x00, 0x11])[2],
        0xEC,
        "aborted at the next frame"
    );
    assert_eq!(fw.last_outcome().unwrap().end, ProgramEnd::Stopped);
    assert_eq!(
        cmd(&mut fw, &[0x00, 0x01])[2],
        0xEC,
        "nothing runs: ERR_NO_PROG"
    );
    assert_eq!(cmd(&mut fw, &start), vec![0x02, 0x00, 0x00]);
    let mut quit = vec![0x00, 0x09, 1, 5];
    quit.extend(b"quit\0");
    assert_eq!(cmd(&mut fw, &quit)[2], 0x00);
    let now = fw.now_s();
    fw.advance_to(now + 0.05);
    assert_eq!(cmd(&mut fw, &[0x00, 0x11])[2], 0xEC, "it ended");
    assert_eq!(fw.last_outcome().unwrap().end, ProgramEnd::Finished);
    assert!(
        fw.screen()[0].starts_with("bye"),
        "TextOut draws over the line"
    );
}

#[test]
fn a_program_that_faults_is_stopped_and_reported_and_starts_and_stops_reset_the_motors() {
    let mut fw = brick();
    // Motor A runs from a direct command...
    let set = [0x00, 0x04, 0x00, 100, 0x03, 0x00, 0x00, 0x20, 0, 0, 0, 0];
    cmd(&mut fw, &set);
    fw.advance_to(0.1);
    assert_eq!(fw.motor_power(0), 100);
    // ... until a program starts: the firmware resets the outputs.
    fw.flash_mut().put("echo.rxe", ECHO_RXE).unwrap();
    let mut start = vec![0x00, 0x00];
    start.extend(name20("echo.rxe"));
    assert_eq!(cmd(&mut fw, &start)[2], 0x00);
    fw.advance_to(0.11);
    assert_eq!(fw.motor_power(0), 0, "START PROGRAM stops the motors");
    // A direct command may drive a motor while the program runs; STOP PROGRAM stops it.
    cmd(&mut fw, &set);
    fw.advance_to(0.12);
    assert_eq!(fw.motor_power(0), 100);
    assert_eq!(cmd(&mut fw, &[0x00, 0x01])[2], 0x00);
    // The next frame aborts the program and resets the outputs' fields (c_cmd.c
    // cCmdResetDevices); the output module applies them in the frame after (c_output.c, the
    // next cOutputCtrl). The firmware takes a pass more: it resets in VM_RESET1, the pass
    // after the abort.
    fw.advance_to(0.121);
    assert_eq!(fw.motor_power(0), 100, "the abort frame");
    fw.advance_to(0.122);
    assert_eq!(
        fw.motor_power(0),
        0,
        "STOP PROGRAM stops the motors 2 ms later"
    );
    // tests/vm/memory.nxc asks for 40 000 bytes of the 32 KB pool: ERR_MEM ends it.
    fw.flash_mut().put("memory.rxe", MEMORY_RXE).unwrap();
    let mut start = vec![0x00, 0x00];
    start.extend(name20("memory.rxe"));
    assert_eq!(cmd(&mut fw, &start)[2], 0x00);
    fw.advance_to(0.5);
    assert_eq!(cmd(&mut fw, &[0x00, 0x11])[2], 0xEC, "the program is gone");
    let outcome = fw.last_outcome().unwrap();
    assert_eq!(outcome.name, "memory.rxe");
    match &outcome.end {
        ProgramEnd::Faulted(f) => assert_eq!(f.kind, crate::vm::FaultKind::Memory, "{f}"),
        other => panic!("expected ERR_MEM, got {other:?}"),
    }
    assert_eq!(fw.screen()[0], "small ok");
}

#[test]
fn a_program_reads_the_accelerometer_over_the_low_speed_syscalls() {
    // tests/vm/accel.nxc: NXC's ReadSensorHTAccel on S1 (the brick's accel_port), held still
    // and upright: 1 g along x is 200 counts.
    let mut fw = brick();
    fw.flash_mut().put("accel.rxe", ACCEL_RXE).unwrap();
    let mut start = vec![0x00, 0x00];
    start.extend(name20("accel.rxe"));
    assert_eq!(cmd(&mut fw, &start)[2], 0x00);
    fw.advance_to(1.0);
    assert_eq!(fw.last_outcome().unwrap().end, ProgramEnd::Finished);
    assert_eq!(fw.screen()[0], "accel");
    assert_eq!(&fw.screen()[1..4], &["200", "0", "0"]);
}

/// tests/vm/accel.nxc as nbc 1.2.1.r4 compiled it.
const ACCEL_RXE: &[u8] = include_bytes!("../../tests/vm/fixtures/accel.rxe");

/// tests/vm/memory.nxc as nbc 1.2.1.r4 compiled it.
const MEMORY_RXE: &[u8] = include_bytes!("../../tests/vm/fixtures/memory.rxe");

/// tests/vm/echo.nxc as nbc 1.2.1.r4 compiled it (tests/vm/make_expected.sh).
const ECHO_RXE: &[u8] = include_bytes!("../../tests/vm/fixtures/echo.rxe");

#[test]
fn in_process_transport_runs_on_simulated_time() {
    let settings = BrickSettings::default();
    let mut vb = VirtualBrick::from_settings(&settings, settings.first_order_motors());
    vb.send(&[0x00, 0x0B]).unwrap();
    assert_eq!(
        vb.recv(Duration::from_millis(100)).unwrap(),
        vec![0x02, 0x0B, 0x00, 0x08, 0x20]
    );
    assert!(
        (vb.clock().now_s() - 0.002).abs() < 1e-9,
        "one round trip = 2 ms of simulated time"
    );
    vb.send(&[0x80, 0x03, 0x2C, 0x01, 0x32, 0x00]).unwrap();
    assert!(matches!(
        vb.recv(Duration::from_millis(5)),
        Err(TransportError::Timeout { after_ms: 5 })
    ));
    let clock = vb.clock();
    clock.sleep_until_s(10.0);
    assert!((vb.firmware().now_s() - 10.0).abs() < 1e-9);
    assert!(matches!(
        vb.send(&[0u8; 65]),
        Err(TransportError::TooLong { .. })
    ));
}

#[test]
fn random_telegrams_never_panic_and_replies_are_well_formed() {
    // Deterministic pseudo-random telegrams of every length, biased to real type bytes/opcodes.
    let mut fw = brick();
    fw.flash_mut().put("a.rxe", b"x").unwrap();
    let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    for i in 0..200_000u32 {
        let len = (next() % 70) as usize;
        let mut t: Vec<u8> = (0..len).map(|_| next() as u8).collect();
        if len > 0 {
            t[0] = [0x00, 0x01, 0x80, 0x81, 0x02, (next() as u8)][(next() % 6) as usize];
        }
        if len > 1 && i % 2 == 0 {
            t[1] = if t[0] & 0x01 == 0 {
                (next() % 0x14) as u8
            } else {
                0x80 + (next() % 0x25) as u8
            };
        }
        if let Some(reply) = fw.handle(&t) {
            assert!(
                reply.len() >= 3 && reply.len() <= 64,
                "{t:02x?} -> {reply:02x?}"
            );
            assert_eq!((reply[0], reply[1]), (0x02, t[1]));
        }
        if i % 1000 == 0 {
            fw.advance_to(fw.now_s() + 0.01);
        }
    }
}

#[test]
fn open_write_past_the_firmwares_file_table_is_no_more_files() {
    // 127 files (lego-1.29 d_loader.c MAX_FILES), then OPEN WRITE answers 0x83 with the handle
    // byte zero (the loader's NOMOREFILES, 0x8300 in modules.h), as a client sees it.
    let mut fw = brick();
    for i in 0..fs::MAX_FILES {
        fw.flash_mut().put(&format!("f{i}.txt"), b"x").unwrap();
    }
    let open = [&[0x01, 0x81][..], &name20("more.txt"), &4u32.to_le_bytes()].concat();
    assert_eq!(cmd(&mut fw, &open), vec![0x02, 0x81, 0x83, 0x00]);
    let linear = [&[0x01, 0x89][..], &name20("more.rxe"), &4u32.to_le_bytes()].concat();
    assert_eq!(cmd(&mut fw, &linear), vec![0x02, 0x89, 0x83, 0x00]);
    // DELETE frees a slot.
    let delete = [&[0x01, 0x85][..], &name20("f3.txt")].concat();
    assert_eq!(cmd(&mut fw, &delete)[2], 0x00);
    assert_eq!(cmd(&mut fw, &open)[2], 0x00);
}

#[test]
fn the_sound_direct_commands_drive_the_sound_module() {
    use crate::vm::sound::{offset, BUSY, FREQ, IDLE, RUNNING};
    let mut fw = brick();
    // c_cmd.c RC_PLAY_TONE: Freq, Duration, Mode TONE, SOUND_UPDATE; c_sound.c cSoundCtrl
    // plays it (SOUND_FREQ) until d_sound.c reports it ready, about 2 ms before its 500 ms.
    assert_eq!(fw.handle(&[0x80, 0x03, 0xB8, 0x01, 0xF4, 0x01]), None);
    fw.advance_to(0.1);
    let map = fw.hw().sound.map;
    assert_eq!((map[offset::STATE], map[offset::FLAGS]), (FREQ, RUNNING));
    // RC_STOP_SOUND: State = SOUND_STOP, which cSoundCtrl turns into SOUND_IDLE.
    assert_eq!(cmd(&mut fw, &[0x00, 0x0C]), vec![0x02, 0x0C, 0x00]);
    fw.advance_to(0.102);
    assert_eq!(fw.hw().sound.map[offset::STATE], IDLE);
    // RC_PLAY_SOUND_FILE of a file on the flash with a FILEFORMAT_SOUND header: SOUND_BUSY.
    let mut rso = vec![0x01, 0x00, 0x03, 0x20, 0x1F, 0x40, 0, 0];
    rso.extend([0x80; 800]);
    fw.flash_mut().put("t.rso", &rso).unwrap();
    let mut play = vec![0x00, 0x02, 0x00];
    play.extend(name20("t.rso"));
    assert_eq!(cmd(&mut fw, &play), vec![0x02, 0x02, 0x00]);
    fw.advance_to(0.12);
    assert_eq!(fw.hw().sound.map[offset::STATE], BUSY);
    fw.advance_to(0.3);
    assert_eq!(fw.hw().sound.map[offset::STATE], IDLE, "100 ms of samples");
    // RC_KEEP_ALIVE: the UI's SleepTimeout in ms (10 min on a fresh brick).
    let ui = crate::vm::iomap::module::UI;
    fw.hw_mut().iomaps.map_mut(ui)[crate::vm::iomap::ui::SLEEP_TIMEOUT] = 2;
    assert_eq!(
        cmd(&mut fw, &[0x00, 0x0D]),
        vec![0x02, 0x0D, 0x00, 0xC0, 0xD4, 0x01, 0x00]
    );
}
