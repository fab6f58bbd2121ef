//! The command table of `nxt::protocol` against two independent sources: the protocol reference
//! (`shared/docs/nxt-protocol.md`, §2 "Direct commands" and §3.2 "Command table", its request
//! offsets and "total reply" columns, taken from firmware 1.29's `c_cmd.c` and `c_comm.c`), and,
//! when it is installed, nxt-python 3.5.1's own `nxt.telegram.Opcode` table and the requests its
//! `nxt.brick.Brick` builds.

use nxtbal::nxt::protocol::{
    command_spec, expected_reply_len, Command, CommandSpec, Family, Handles, OutputSettings,
    ProtocolError, RequestLayout, SensorMode, SensorType, COMMANDS,
};

/// One opcode as the protocol reference writes it: the request's length (the last offset + 1;
/// for a counted or open layout, the length of [`sample`]'s telegram), the whole reply's length
/// (`None` where it depends on the data: READ 6 + n, IOMAP READ 9 + n, POLL COMMAND 5 + count),
/// and whether byte 2 of the request is a file handle or byte 3 of the reply a new one.
struct Documented {
    opcode: u8,
    family: Family,
    request_len: usize,
    reply_len: Option<usize>,
    takes_handle: bool,
    returns_handle: bool,
}

const fn doc(
    opcode: u8,
    family: Family,
    request_len: usize,
    reply_len: Option<usize>,
) -> Documented {
    Documented {
        opcode,
        family,
        request_len,
        reply_len,
        takes_handle: false,
        returns_handle: false,
    }
}

const fn takes(d: Documented) -> Documented {
    Documented {
        takes_handle: true,
        ..d
    }
}

const fn returns(d: Documented) -> Documented {
    Documented {
        returns_handle: true,
        ..d
    }
}

use Family::{Direct as D, System as S};

/// nxt-protocol.md §2 and §3.2, row by row.
const REFERENCE: &[Documented] = &[
    doc(0x00, D, 22, Some(3)),           // START PROGRAM: 2–21 filename
    doc(0x01, D, 2, Some(3)),            // STOP PROGRAM
    doc(0x02, D, 23, Some(3)),           // PLAY SOUND FILE: 2 loop, 3–22 filename
    doc(0x03, D, 6, Some(3)),            // PLAY TONE: 2–3 Hz, 4–5 ms
    doc(0x04, D, 12, Some(3)),           // SET OUTPUT STATE: … 8–11 tacho limit
    doc(0x05, D, 5, Some(3)),            // SET INPUT MODE: 2 port, 3 type, 4 mode
    doc(0x06, D, 3, Some(25)),           // GET OUTPUT STATE
    doc(0x07, D, 3, Some(16)),           // GET INPUT VALUES
    doc(0x08, D, 3, Some(3)),            // RESET INPUT SCALED VALUE
    doc(0x09, D, 7, Some(3)),            // MESSAGE WRITE: 4 + size ("hi" + NUL: 3)
    doc(0x0A, D, 4, Some(3)),            // RESET MOTOR POSITION
    doc(0x0B, D, 2, Some(5)),            // GET BATTERY LEVEL
    doc(0x0C, D, 2, Some(3)),            // STOP SOUND PLAYBACK
    doc(0x0D, D, 2, Some(7)),            // KEEP ALIVE
    doc(0x0E, D, 3, Some(4)),            // LS GET STATUS
    doc(0x0F, D, 7, Some(3)),            // LS WRITE: 5 + tx length (2)
    doc(0x10, D, 3, Some(20)),           // LS READ
    doc(0x11, D, 2, Some(23)),           // GET CURRENT PROGRAM NAME
    doc(0x13, D, 5, Some(64)),           // MESSAGE READ
    returns(doc(0x80, S, 22, Some(8))),  // OPEN READ
    returns(doc(0x81, S, 26, Some(4))),  // OPEN WRITE: 2–21 name, 22–25 size
    takes(doc(0x82, S, 5, None)),        // READ: 6 + n
    takes(doc(0x83, S, 5, Some(6))),     // WRITE: 3 + data (2 bytes)
    takes(doc(0x84, S, 3, Some(4))),     // CLOSE
    doc(0x85, S, 22, Some(23)),          // DELETE
    returns(doc(0x86, S, 22, Some(28))), // FIND FIRST
    takes(doc(0x87, S, 3, Some(28))),    // FIND NEXT
    doc(0x88, S, 2, Some(7)),            // GET FIRMWARE VERSION
    returns(doc(0x89, S, 26, Some(4))),  // OPEN WRITE LINEAR
    returns(doc(0x8B, S, 26, Some(4))),  // OPEN WRITE DATA
    returns(doc(0x8C, S, 22, Some(8))),  // OPEN APPEND DATA
    takes(doc(0x8D, S, 3, Some(4))),     // CROP DATA FILE
    doc(0x90, S, 22, Some(34)),          // FIND FIRST MODULE
    doc(0x91, S, 3, Some(34)),           // FIND NEXT MODULE
    doc(0x92, S, 3, Some(4)),            // CLOSE MODULE HANDLE
    doc(0x94, S, 10, None),              // IOMAP READ: 9 + n
    doc(0x97, S, 20, Some(7)),           // BOOT: 2.. "Let's dance: SAMBA" (18 bytes)
    doc(0x98, S, 18, Some(3)),           // SET BRICK NAME: 2–17 name
    doc(0x9A, S, 2, Some(10)),           // GET BT ADDRESS
    doc(0x9B, S, 2, Some(33)),           // GET DEVICE INFO
    doc(0xA0, S, 2, Some(3)),            // DELETE USER FLASH
    doc(0xA1, S, 3, Some(5)),            // POLL COMMAND LENGTH
    doc(0xA2, S, 4, None),               // POLL COMMAND: 5 + count
    doc(0xA4, S, 2, Some(3)),            // BLUETOOTH FACTORY RESET
];

/// A command of each opcode [`Command`] has, with the arguments the reference's lengths above
/// count (MESSAGE WRITE "hi", LS WRITE two bytes, WRITE two bytes).
fn sample(opcode: u8) -> Option<Command> {
    let name = || "a.rxe".to_string();
    Some(match opcode {
        0x00 => Command::StartProgram { name: name() },
        0x01 => Command::StopProgram,
        0x02 => Command::PlaySoundFile {
            looping: true,
            name: name(),
        },
        0x03 => Command::PlayTone {
            frequency_hz: 440,
            duration_ms: 100,
        },
        0x04 => Command::SetOutputState(OutputSettings::run(1, -40)),
        0x05 => Command::SetInputMode {
            port: 3,
            sensor_type: SensorType::LightInactive,
            sensor_mode: SensorMode::Raw,
            slope: 0,
        },
        0x06 => Command::GetOutputState { port: 2 },
        0x07 => Command::GetInputValues { port: 1 },
        0x08 => Command::ResetInputScaledValue { port: 0 },
        0x09 => Command::MessageWrite {
            inbox: 1,
            message: b"hi".to_vec(),
        },
        0x0A => Command::ResetMotorPosition {
            port: 0,
            relative: true,
        },
        0x0B => Command::GetBatteryLevel,
        0x0C => Command::StopSoundPlayback,
        0x0D => Command::KeepAlive,
        0x0E => Command::LsGetStatus { port: 0 },
        0x0F => Command::LsWrite {
            port: 0,
            tx: vec![0x02, 0x42],
            rx_len: 6,
        },
        0x10 => Command::LsRead { port: 0 },
        0x11 => Command::GetCurrentProgramName,
        0x13 => Command::MessageRead {
            remote_inbox: 10,
            local_inbox: 0,
            remove: true,
        },
        0x80 => Command::OpenRead { name: name() },
        0x81 => Command::OpenWrite {
            name: name(),
            size_bytes: 100,
        },
        0x82 => Command::Read {
            handle: 3,
            count: 58,
        },
        0x83 => Command::Write {
            handle: 3,
            data: vec![1, 2],
        },
        0x84 => Command::Close { handle: 3 },
        0x85 => Command::Delete { name: name() },
        0x86 => Command::FindFirst {
            pattern: "*.*".into(),
        },
        0x87 => Command::FindNext { handle: 3 },
        0x88 => Command::GetFirmwareVersion,
        0x89 => Command::OpenWriteLinear {
            name: name(),
            size_bytes: 100,
        },
        0x8B => Command::OpenWriteData {
            name: name(),
            size_bytes: 100,
        },
        0x8C => Command::OpenAppendData { name: name() },
        0x98 => Command::SetBrickName { name: "NXT".into() },
        0x9A => Command::GetBtAddress,
        0x9B => Command::GetDeviceInfo,
        0xA0 => Command::DeleteUserFlash,
        _ => return None,
    })
}

fn documented(spec: &CommandSpec) -> &'static Documented {
    REFERENCE
        .iter()
        .find(|d| d.opcode == spec.opcode && d.family == spec.family)
        .unwrap_or_else(|| {
            panic!(
                "0x{:02X} {} is not in the reference",
                spec.opcode, spec.name
            )
        })
}

#[test]
fn every_row_agrees_with_the_protocol_reference() {
    assert_eq!(
        COMMANDS.len(),
        REFERENCE.len(),
        "one row per documented opcode"
    );
    for spec in COMMANDS {
        let d = documented(spec);
        let at = format!("0x{:02X} {}", spec.opcode, spec.name);
        assert_eq!(command_spec(spec.family, spec.opcode), Some(spec), "{at}");
        // Opcodes tell the family (reference §1.1: direct < 0x80 ≤ system).
        assert_eq!(spec.family == Family::System, spec.opcode >= 0x80, "{at}");
        assert_eq!(expected_reply_len(spec.opcode), d.reply_len, "{at}: reply");
        assert_eq!(
            spec.handles.takes_handle(),
            d.takes_handle,
            "{at}: byte 2 a file handle"
        );
        assert_eq!(
            spec.handles == Handles::Returns,
            d.returns_handle,
            "{at}: reply byte 3 a new handle"
        );
        match sample(spec.opcode) {
            Some(cmd) => {
                assert!(spec.decoded, "{at}");
                assert_eq!(cmd.spec(), spec, "{at}");
                for reply_wanted in [true, false] {
                    let bytes = cmd.encode(reply_wanted).unwrap();
                    assert_eq!(bytes.len(), d.request_len, "{at}: {bytes:02X?}");
                    assert_eq!(bytes[0] & 0x7F, spec.family.type_byte(), "{at}");
                    assert_eq!(bytes[1], spec.opcode, "{at}");
                    match spec.request {
                        RequestLayout::Open { min } => assert!(bytes.len() >= min, "{at}"),
                        layout => assert_eq!(layout.len_of(&bytes), Some(bytes.len()), "{at}"),
                    }
                    assert_eq!(
                        Command::decode_request(&bytes),
                        Ok((cmd.clone(), reply_wanted)),
                        "{at}"
                    );
                    // One byte short of its layout is refused, naming the length needed.
                    if !matches!(spec.request, RequestLayout::Open { .. }) {
                        assert_eq!(
                            Command::decode_request(&bytes[..bytes.len() - 1]),
                            Err(ProtocolError::Malformed {
                                expected_len: bytes.len(),
                                got_len: bytes.len() - 1
                            }),
                            "{at}"
                        );
                    }
                }
            }
            None => {
                // Known by its layout only: nxtbal neither sends nor carries it out.
                assert!(!spec.decoded, "{at} has no sample");
                match spec.request {
                    RequestLayout::Fixed(n) => assert_eq!(n, d.request_len, "{at}"),
                    RequestLayout::Open { min } => assert!(d.request_len >= min, "{at}"),
                    RequestLayout::Counted { .. } => panic!("{at}: no counted layout expected"),
                }
                let mut t = vec![spec.family.type_byte(), spec.opcode];
                t.resize(d.request_len, 0);
                assert!(
                    matches!(
                        Command::decode_request(&t),
                        Err(ProtocolError::UnknownCommand { .. })
                    ),
                    "{at}"
                );
            }
        }
    }
}

/// The python3 that has nxt-python: `$NXTBAL_NXT_PYTHON_BIN/python3` when that is set (a venv's
/// `bin`), else `python3` on PATH.
fn python() -> std::path::PathBuf {
    match std::env::var_os("NXTBAL_NXT_PYTHON_BIN") {
        Some(bin) => std::path::PathBuf::from(bin).join("python3"),
        None => "python3".into(),
    }
}

/// Prints nxt-python's opcode table (`op NAME VALUE IS_SYSTEM`) and, for each `nxt.brick.Brick`
/// method that sends one request, the bytes it sends (`tx METHOD HEX`), talking to a fake socket
/// that answers every request with status 0 and zeros.
const NXT_PYTHON_SCRIPT: &str = r#"
import nxt.brick, nxt.motor, nxt.sensor, nxt.telegram
for op in nxt.telegram.Opcode:
    print("op", op.name, op.value, int(op.is_system()))
class Sock:
    bsize = 60
    type = "usb"
    def send(self, data):
        self.last = bytes(data)
        self.sent.append(self.last)
    def recv(self):
        return bytes([2, self.last[1], 0]) + bytes(61)
    def close(self):
        pass
sock = Sock()
brick = nxt.brick.Brick(sock)
A, S1 = nxt.motor.Port.A, nxt.sensor.Port.S1
calls = [
    ("start_program", ("a.rxe",)), ("stop_program", ()), ("play_sound_file", (False, "s.rso")),
    ("play_tone", (440, 100)),
    ("set_output_state", (A, 50, nxt.motor.Mode.ON, nxt.motor.RegulationMode.IDLE, 0,
                          nxt.motor.RunState.RUNNING, 0)),
    ("set_input_mode", (S1, nxt.sensor.Type.SWITCH, nxt.sensor.Mode.RAW)),
    ("get_output_state", (A,)), ("get_input_values", (S1,)), ("reset_input_scaled_value", (S1,)),
    ("message_write", (1, b"hi")), ("reset_motor_position", (A, True)),
    ("get_battery_level", ()), ("stop_sound_playback", ()), ("keep_alive", ()),
    ("ls_get_status", (S1,)), ("ls_write", (S1, b"\x02\x42", 6)), ("ls_read", (S1,)),
    ("get_current_program_name", ()), ("message_read", (10, 0, True)),
    ("file_open_read", ("a.txt",)), ("file_open_write", ("a.txt", 5)), ("file_read", (0, 10)),
    ("file_write", (0, b"hello")), ("file_close", (0,)), ("file_delete", ("a.txt",)),
    ("file_find_first", ("*.*",)), ("file_find_next", (0,)), ("get_firmware_version", ()),
    ("file_open_write_linear", ("a.rxe", 5)), ("file_open_write_data", ("a.dat", 5)),
    ("file_open_append_data", ("a.dat",)), ("module_find_first", ("*.*",)),
    ("module_find_next", (0,)), ("module_close", (0,)), ("read_io_map", (0x000A0001, 119, 32)),
    ("set_brick_name", ("NXT",)), ("get_device_info", ()), ("delete_user_flash", ()),
    ("poll_command_length", (0,)), ("poll_command", (0, 10)), ("bluetooth_factory_reset", ()),
]
for name, args in calls:
    sock.sent = []
    try:
        getattr(brick, name)(*args)
    except Exception as e:
        print("err", name, repr(e))
    for data in sock.sent:
        print("tx", name, data.hex())
"#;

#[test]
#[ignore = "needs nxt-python 3.5 (python3 -c 'import nxt'; $NXTBAL_NXT_PYTHON_BIN for a venv)"]
fn every_row_agrees_with_nxt_python() {
    let out = std::process::Command::new(python())
        .args(["-c", NXT_PYTHON_SCRIPT])
        .output()
        .expect("python3 runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "nxt-python is not importable: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // nxt-python's Opcode enum: every row of ours is in it, in the same family.
    let mut theirs = Vec::new();
    for line in text.lines() {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words[..] {
            ["op", name, value, system] => {
                let value: u8 = value.parse().unwrap();
                theirs.push((value, system == "1", name.to_string()));
            }
            ["err", ..] => panic!("nxt-python failed: {line}"),
            _ => {}
        }
    }
    for spec in COMMANDS {
        let found = theirs.iter().find(|t| t.0 == spec.opcode);
        let Some((_, system, name)) = found else {
            panic!("0x{:02X} {} is not in nxt-python", spec.opcode, spec.name)
        };
        assert_eq!(*system, spec.family == Family::System, "{name}");
    }
    // The requests nxt-python's Brick sends: each is a row of ours, as long as its layout says,
    // and what nxtbal decodes re-encodes to the same bytes (but SET BRICK NAME, whose field
    // nxt-python sends one byte shorter).
    let mut requests = 0;
    for line in text.lines().filter(|l| l.starts_with("tx ")) {
        let words: Vec<&str> = line.split_whitespace().collect();
        let hex = words[2];
        let bytes: Vec<u8> = (0..hex.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
            .collect();
        let family = Family::of_type_byte(bytes[0]).unwrap_or_else(|| panic!("{line}"));
        let spec = command_spec(family, bytes[1]).unwrap_or_else(|| panic!("no row: {line}"));
        match spec.request {
            RequestLayout::Open { min } => assert!(bytes.len() >= min, "{line}"),
            layout => assert_eq!(layout.len_of(&bytes), Some(bytes.len()), "{line}"),
        }
        if spec.decoded {
            let (cmd, reply_wanted) =
                Command::decode_request(&bytes).unwrap_or_else(|e| panic!("{line}: {e}"));
            if cmd.spec().opcode != nxtbal::nxt::protocol::opcode::SET_BRICK_NAME {
                assert_eq!(cmd.encode(reply_wanted).unwrap(), bytes, "{line}");
            }
        }
        requests += 1;
    }
    assert_eq!(requests, 41, "one request per Brick method called:\n{text}");
}
