//! NXT telegrams, bytes in and bytes out: the command table ([`COMMANDS`]: each opcode's family,
//! request layout, reply length and handle use), request encoding and decoding for the direct and
//! system commands, typed reply decoding, the status-code table and [`ProtocolError`].
//!
//! No I/O happens here; [`crate::nxt::brick::Brick`] moves the bytes over a transport. A request
//! telegram is built with [`Command::encode`]; a reply telegram is checked with [`check_reply`]
//! (type byte 0x02, opcode echo, status, length) and decoded by the reply type's
//! `decode_reply`. Everything is little-endian; offsets are in the whole telegram (byte 0 = the
//! command-type byte), as in the protocol reference.

use std::fmt;

/// Command-type byte of a direct command that wants a reply.
pub const TYPE_DIRECT: u8 = 0x00;
/// Command-type byte of a system command that wants a reply.
pub const TYPE_SYSTEM: u8 = 0x01;
/// Command-type byte of a reply telegram.
pub const TYPE_REPLY: u8 = 0x02;
/// The "no reply wanted" bit of the command-type byte (0x80 direct, 0x81 system).
pub const NO_REPLY_FLAG: u8 = 0x80;

/// Width of a filename field in a telegram: 19 characters plus a NUL, NUL-padded.
pub const FILENAME_FIELD_LEN: usize = 20;
/// Width of the brick-name field of SET BRICK NAME: 15 characters plus a NUL.
pub const BRICK_NAME_FIELD_LEN: usize = 16;
/// Largest MESSAGE WRITE message, in bytes, without its terminating NUL (59 with it).
pub const MAX_MESSAGE_LEN: usize = 58;
/// Largest low-speed (I2C) transmit or receive length, in bytes.
pub const MAX_LS_LEN: usize = 16;
/// Number of mailboxes (inboxes 0..=19).
pub const MAILBOX_COUNT: u8 = 20;
/// Output-port value of SET OUTPUT STATE that addresses all three motors.
pub const ALL_OUTPUTS: u8 = 0xFF;

// ------------------------------------------------------------------------------------------------
// Status codes and errors

macro_rules! brick_status {
    ($( $code:literal => $variant:ident, $text:literal; )*) => {
        /// The status byte of a reply (section 4 of the protocol reference); `Success` is 0x00.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum BrickStatus {
            $(
                #[doc = concat!(stringify!($code), ": ", $text, ".")]
                $variant,
            )*
            /// A status byte this table does not know.
            Unknown(u8),
        }

        impl BrickStatus {
            /// The status for a status byte (never fails; unknown values become `Unknown`).
            pub fn from_byte(code: u8) -> BrickStatus {
                match code {
                    $( $code => BrickStatus::$variant, )*
                    other => BrickStatus::Unknown(other),
                }
            }

            /// The status byte.
            pub const fn code(self) -> u8 {
                match self {
                    $( BrickStatus::$variant => $code, )*
                    BrickStatus::Unknown(other) => other,
                }
            }

            /// What the firmware means by this status, e.g. "file not found" for 0x87.
            pub fn meaning(self) -> &'static str {
                match self {
                    $( BrickStatus::$variant => $text, )*
                    BrickStatus::Unknown(_) => "unknown status",
                }
            }
        }
    };
}

brick_status! {
    0x00 => Success, "success";
    0x10 => BufferWrap, "datalog buffer wrapped";
    0x20 => Pending, "pending communication transaction in progress";
    0x40 => EmptyMailbox, "specified mailbox queue is empty";
    0x81 => NoMoreHandles, "no more handles";
    0x82 => NoSpace, "no space";
    0x83 => NoMoreFiles, "no more files";
    0x84 => EndOfFileExpected, "end of file expected";
    0x85 => EndOfFile, "end of file";
    0x86 => NotLinearFile, "not a linear file";
    0x87 => FileNotFound, "file not found";
    0x88 => HandleAlreadyClosed, "handle already closed";
    0x89 => NoLinearSpace, "no linear space";
    0x8A => UndefinedError, "undefined error";
    0x8B => FileBusy, "file is busy";
    0x8C => NoWriteBuffers, "no write buffers";
    0x8D => AppendNotPossible, "append not possible";
    0x8E => FileFull, "file is full";
    0x8F => FileExists, "file exists";
    0x90 => ModuleNotFound, "module not found";
    0x91 => OutOfBoundary, "out of boundary";
    0x92 => IllegalFileName, "illegal file name";
    0x93 => IllegalHandle, "illegal handle";
    0x94 => BtBusy, "Bluetooth busy";
    0x95 => BtConnectFail, "Bluetooth connect failed";
    0x96 => BtTimeout, "Bluetooth timeout";
    0x97 => FileTransferTimeout, "file-transfer timeout";
    0x98 => FileTransferDestinationExists, "file-transfer destination exists";
    0x99 => FileTransferSourceMissing, "file-transfer source missing";
    0x9A => FileTransferStreamError, "file-transfer stream error";
    0x9B => FileTransferCloseError, "file-transfer close error";
    0xBD => RequestFailed, "request failed (e.g. specified file not found)";
    0xBE => UnknownCommand, "unknown command opcode";
    0xBF => InsanePacket, "insane packet";
    0xC0 => IllegalValue, "data contains out-of-range values";
    0xDD => CommBusError, "communication bus error";
    0xDE => CommBufferFull, "no free memory in communication buffer";
    0xDF => ChannelInvalid, "specified channel/connection is not valid";
    0xE0 => ChannelNotReady, "specified channel/connection not configured or busy";
    0xEC => NoActiveProgram, "no active program";
    0xED => IllegalSize, "illegal size specified";
    0xEE => IllegalMailbox, "illegal mailbox queue ID specified";
    0xEF => InvalidField, "attempted to access invalid field of a structure";
    0xF0 => BadPort, "bad input or output specified";
    0xFA => BadPointer, "bad pointer";
    0xFB => OutOfMemory, "insufficient memory available";
    0xFC => VersionMismatch, "version mismatch between firmware and compiler";
    0xFD => MalformedFile, "malformed file contents";
    0xFE => IllegalInstruction, "illegal bytecode instruction";
    0xFF => BadArguments, "bad arguments";
}

impl From<u8> for BrickStatus {
    fn from(code: u8) -> BrickStatus {
        BrickStatus::from_byte(code)
    }
}

impl fmt::Display for BrickStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} (0x{:02X})", self.meaning(), self.code())
    }
}

/// What is wrong with a telegram: a bad argument for a request, or a reply that is not what the
/// request asked for, or a non-zero status from the brick.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProtocolError {
    /// The brick answered with a non-zero status.
    #[error("the brick reported: {0}")]
    Status(BrickStatus),
    /// A reply of the wrong length for its opcode.
    #[error("malformed reply: expected {expected_len} bytes, got {got_len}")]
    Malformed {
        /// The length this opcode's reply needs (the minimum for variable-length replies).
        expected_len: usize,
        /// The length received.
        got_len: usize,
    },
    /// Byte 0 of a reply was not 0x02.
    #[error("not a reply telegram: type byte 0x{got:02X} instead of 0x02")]
    WrongReplyType {
        /// The type byte received.
        got: u8,
    },
    /// Byte 1 of a reply did not echo the request's opcode.
    #[error("reply to opcode 0x{got:02X} when 0x{expected:02X} was sent")]
    WrongOpcode {
        /// The opcode sent.
        expected: u8,
        /// The opcode echoed.
        got: u8,
    },
    /// A request argument out of range.
    #[error("bad argument {field} = {value}: {rule}")]
    BadArgument {
        /// The argument's name.
        field: &'static str,
        /// The value given.
        value: String,
        /// What it has to satisfy.
        rule: &'static str,
    },
    /// A reply field with a value that cannot be right (e.g. an LS READ count above 16).
    #[error("bad reply field {field} = {value}: {rule}")]
    BadReplyField {
        /// The field's name.
        field: &'static str,
        /// The value received.
        value: String,
        /// What it has to satisfy.
        rule: &'static str,
    },
    /// A request telegram with a type byte or opcode this module does not know (a virtual brick
    /// answers 0xBE, or nothing for a bad type byte).
    #[error("unknown request: type 0x{command_type:02X}, opcode 0x{opcode:02X}")]
    UnknownCommand {
        /// The type byte.
        command_type: u8,
        /// The opcode.
        opcode: u8,
    },
}

fn bad_arg(field: &'static str, value: impl fmt::Display, rule: &'static str) -> ProtocolError {
    ProtocolError::BadArgument {
        field,
        value: value.to_string(),
        rule,
    }
}

// ------------------------------------------------------------------------------------------------
// Enumerations

/// The mode bits of SET OUTPUT STATE (byte 4): a bit set of [`OutputMode::MOTOR_ON`],
/// [`OutputMode::BRAKE`] and [`OutputMode::REGULATED`]; other bits are kept as given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct OutputMode(pub u8);

impl OutputMode {
    /// No bits: the motor coasts.
    pub const COAST: OutputMode = OutputMode(0x00);
    /// The motor is powered.
    pub const MOTOR_ON: OutputMode = OutputMode(0x01);
    /// Brake instead of coasting between PWM pulses.
    pub const BRAKE: OutputMode = OutputMode(0x02);
    /// Regulation on (needs `MOTOR_ON`).
    pub const REGULATED: OutputMode = OutputMode(0x04);

    /// Whether every bit of `other` is set.
    pub fn contains(self, other: OutputMode) -> bool {
        self.0 & other.0 == other.0
    }
}

impl std::ops::BitOr for OutputMode {
    type Output = OutputMode;
    fn bitor(self, rhs: OutputMode) -> OutputMode {
        OutputMode(self.0 | rhs.0)
    }
}

macro_rules! byte_enum {
    ($(#[$doc:meta])* $name:ident { $( $(#[$vdoc:meta])* $variant:ident = $value:literal, )* }) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum $name {
            $( $(#[$vdoc])* $variant, )*
            /// A value this table does not know, kept as sent.
            Unknown(u8),
        }

        impl $name {
            /// The enum for a byte (unknown values become `Unknown`).
            pub fn from_byte(value: u8) -> $name {
                match value {
                    $( $value => $name::$variant, )*
                    other => $name::Unknown(other),
                }
            }

            /// The byte on the wire.
            pub fn to_byte(self) -> u8 {
                match self {
                    $( $name::$variant => $value, )*
                    $name::Unknown(other) => other,
                }
            }
        }
    };
}

byte_enum! {
    /// The regulation mode of an output (SET OUTPUT STATE byte 5).
    RegulationMode {
        /// No regulation.
        Idle = 0x00,
        /// Speed regulation.
        MotorSpeed = 0x01,
        /// Two motors synchronised; the turn ratio applies.
        MotorSync = 0x02,
        /// Position regulation (newer/enhanced firmware only).
        MotorPos = 0x04,
    }
}

byte_enum! {
    /// The run state of an output (SET OUTPUT STATE byte 7).
    RunState {
        /// Not running.
        Idle = 0x00,
        /// Ramping up to the set power.
        RampUp = 0x10,
        /// Running.
        Running = 0x20,
        /// Ramping down.
        RampDown = 0x40,
    }
}

byte_enum! {
    /// The sensor type of an input (SET INPUT MODE byte 3).
    SensorType {
        /// No sensor.
        NoSensor = 0x00,
        /// Touch switch.
        Switch = 0x01,
        /// RCX temperature.
        Temperature = 0x02,
        /// RCX light (active).
        Reflection = 0x03,
        /// RCX rotation (active pin mode).
        Angle = 0x04,
        /// Light sensor with its LED on.
        LightActive = 0x05,
        /// Light sensor with its LED off (passive; good for the HiTechnic gyro).
        LightInactive = 0x06,
        /// Sound sensor, dB.
        SoundDb = 0x07,
        /// Sound sensor, dBA.
        SoundDba = 0x08,
        /// Custom passive analog sensor.
        Custom = 0x09,
        /// I2C without 9 V.
        LowSpeed = 0x0A,
        /// I2C with 9 V on pin 1.
        LowSpeed9V = 0x0B,
        /// RS-485 (port 4).
        HighSpeed = 0x0C,
        /// Color sensor, full color.
        ColorFull = 0x0D,
        /// Color sensor, red lamp.
        ColorRed = 0x0E,
        /// Color sensor, green lamp.
        ColorGreen = 0x0F,
        /// Color sensor, blue lamp.
        ColorBlue = 0x10,
        /// Color sensor, no lamp.
        ColorNone = 0x11,
        /// Color sensor exit (internal).
        ColorExit = 0x12,
    }
}

/// The sensor mode of an input: the top 3 bits of SET INPUT MODE byte 4 (the low 5 bits are a
/// slope, kept separately).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SensorMode {
    /// Raw value (scaled = normalized).
    Raw,
    /// Boolean.
    Boolean,
    /// Counts transitions.
    TransitionCount,
    /// Counts periods.
    PeriodCounter,
    /// Percent of full scale.
    PctFullScale,
    /// Celsius, tenths of a degree.
    Celsius,
    /// Fahrenheit, tenths of a degree.
    Fahrenheit,
    /// Angle steps.
    AngleStep,
}

impl SensorMode {
    /// The mode from a mode byte (the low 5 slope bits are ignored).
    pub fn from_byte(value: u8) -> SensorMode {
        match value & 0xE0 {
            0x00 => SensorMode::Raw,
            0x20 => SensorMode::Boolean,
            0x40 => SensorMode::TransitionCount,
            0x60 => SensorMode::PeriodCounter,
            0x80 => SensorMode::PctFullScale,
            0xA0 => SensorMode::Celsius,
            0xC0 => SensorMode::Fahrenheit,
            _ => SensorMode::AngleStep,
        }
    }

    /// The mode bits (top 3 bits of the mode byte).
    pub fn to_byte(self) -> u8 {
        match self {
            SensorMode::Raw => 0x00,
            SensorMode::Boolean => 0x20,
            SensorMode::TransitionCount => 0x40,
            SensorMode::PeriodCounter => 0x60,
            SensorMode::PctFullScale => 0x80,
            SensorMode::Celsius => 0xA0,
            SensorMode::Fahrenheit => 0xC0,
            SensorMode::AngleStep => 0xE0,
        }
    }
}

// ------------------------------------------------------------------------------------------------
// Requests

/// The arguments of SET OUTPUT STATE.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutputSettings {
    /// Output port 0..=2 (A..C), or [`ALL_OUTPUTS`] (0xFF).
    pub port: u8,
    /// Power, −100..=100 percent.
    pub power_pct: i8,
    /// Mode bits.
    pub mode: OutputMode,
    /// Regulation mode.
    pub regulation_mode: RegulationMode,
    /// Turn ratio for synchronised motors, −100..=100 percent.
    pub turn_ratio_pct: i8,
    /// Run state.
    pub run_state: RunState,
    /// Degrees to turn before stopping; 0 = run forever.
    pub tacho_limit_deg: u32,
}

impl OutputSettings {
    /// Run `port` unregulated at `power_pct` (MOTORON|BRAKE, running, no limit).
    pub fn run(port: u8, power_pct: i8) -> OutputSettings {
        OutputSettings {
            port,
            power_pct,
            mode: OutputMode::MOTOR_ON | OutputMode::BRAKE,
            regulation_mode: RegulationMode::Idle,
            turn_ratio_pct: 0,
            run_state: RunState::Running,
            tacho_limit_deg: 0,
        }
    }

    /// Let `port` coast (power 0, no mode bits, idle).
    pub fn coast(port: u8) -> OutputSettings {
        OutputSettings {
            port,
            power_pct: 0,
            mode: OutputMode::COAST,
            regulation_mode: RegulationMode::Idle,
            turn_ratio_pct: 0,
            run_state: RunState::Idle,
            tacho_limit_deg: 0,
        }
    }

    /// Stop `port` hard: power 0 with the brake on (MOTORON|BRAKE, regulation idle, running), so
    /// the firmware shorts the windings instead of letting the wheel run down. Follow it with
    /// [`OutputSettings::coast`] once the shaft has stopped.
    pub fn brake_stop(port: u8) -> OutputSettings {
        OutputSettings {
            port,
            power_pct: 0,
            mode: OutputMode::MOTOR_ON | OutputMode::BRAKE,
            regulation_mode: RegulationMode::Idle,
            turn_ratio_pct: 0,
            run_state: RunState::Running,
            tacho_limit_deg: 0,
        }
    }

    /// Hold `port` with the brake (power 0, MOTORON|BRAKE|REGULATED, speed regulation, running).
    pub fn brake(port: u8) -> OutputSettings {
        OutputSettings {
            port,
            power_pct: 0,
            mode: OutputMode::MOTOR_ON | OutputMode::BRAKE | OutputMode::REGULATED,
            regulation_mode: RegulationMode::MotorSpeed,
            turn_ratio_pct: 0,
            run_state: RunState::Running,
            tacho_limit_deg: 0,
        }
    }
}

/// One request telegram: every direct command of section 2 (but GET BUTTON STATE, which the
/// firmware does not implement) and the system commands nxtbal uses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Command {
    /// START PROGRAM (0x00): run the program file `name` (e.g. `balance.rxe`).
    StartProgram {
        /// Program file name (≤ 19 ASCII characters).
        name: String,
    },
    /// STOP PROGRAM (0x01).
    StopProgram,
    /// PLAY SOUND FILE (0x02).
    PlaySoundFile {
        /// Play it again and again.
        looping: bool,
        /// Sound file name (≤ 19 ASCII characters).
        name: String,
    },
    /// PLAY TONE (0x03).
    PlayTone {
        /// Frequency, Hz.
        frequency_hz: u16,
        /// Duration, ms.
        duration_ms: u16,
    },
    /// SET OUTPUT STATE (0x04).
    SetOutputState(OutputSettings),
    /// SET INPUT MODE (0x05).
    SetInputMode {
        /// Input port 0..=3 (S1..S4).
        port: u8,
        /// Sensor type.
        sensor_type: SensorType,
        /// Sensor mode.
        sensor_mode: SensorMode,
        /// Slope for the dynamic boolean threshold, 0..=31 (0 for a fixed threshold).
        slope: u8,
    },
    /// GET OUTPUT STATE (0x06).
    GetOutputState {
        /// Output port 0..=2.
        port: u8,
    },
    /// GET INPUT VALUES (0x07).
    GetInputValues {
        /// Input port 0..=3.
        port: u8,
    },
    /// RESET INPUT SCALED VALUE (0x08).
    ResetInputScaledValue {
        /// Input port 0..=3.
        port: u8,
    },
    /// MESSAGE WRITE (0x09): `message` goes to mailbox `inbox` of the running program.
    MessageWrite {
        /// Mailbox 0..=19.
        inbox: u8,
        /// The message without its terminating NUL (0..=58 bytes; the NUL is added).
        message: Vec<u8>,
    },
    /// RESET MOTOR POSITION (0x0A).
    ResetMotorPosition {
        /// Output port 0..=2.
        port: u8,
        /// `true` resets the block count, `false` the rotation (program) count.
        relative: bool,
    },
    /// GET BATTERY LEVEL (0x0B).
    GetBatteryLevel,
    /// STOP SOUND PLAYBACK (0x0C).
    StopSoundPlayback,
    /// KEEP ALIVE (0x0D).
    KeepAlive,
    /// LS GET STATUS (0x0E).
    LsGetStatus {
        /// Input port 0..=3.
        port: u8,
    },
    /// LS WRITE (0x0F): an I2C transaction.
    LsWrite {
        /// Input port 0..=3.
        port: u8,
        /// Bytes to send (1..=16; the first is the device address).
        tx: Vec<u8>,
        /// Bytes to read back, 0..=16.
        rx_len: u8,
    },
    /// LS READ (0x10).
    LsRead {
        /// Input port 0..=3.
        port: u8,
    },
    /// GET CURRENT PROGRAM NAME (0x11).
    GetCurrentProgramName,
    /// MESSAGE READ (0x13).
    MessageRead {
        /// Mailbox to read, 0..=19.
        remote_inbox: u8,
        /// Mailbox number echoed in the reply, 0..=19.
        local_inbox: u8,
        /// Remove the message from the mailbox.
        remove: bool,
    },
    /// OPEN READ (0x80).
    OpenRead {
        /// File name.
        name: String,
    },
    /// OPEN WRITE (0x81): a new file of exactly `size_bytes`.
    OpenWrite {
        /// File name.
        name: String,
        /// Total size, bytes.
        size_bytes: u32,
    },
    /// READ (0x82).
    Read {
        /// Handle from OPEN READ.
        handle: u8,
        /// Bytes wanted.
        count: u16,
    },
    /// WRITE (0x83).
    Write {
        /// Handle from an OPEN WRITE variant.
        handle: u8,
        /// The bytes (the telegram length carries their count).
        data: Vec<u8>,
    },
    /// CLOSE (0x84).
    Close {
        /// Any open handle.
        handle: u8,
    },
    /// DELETE (0x85).
    Delete {
        /// File name.
        name: String,
    },
    /// FIND FIRST (0x86).
    FindFirst {
        /// Pattern: `*.*`, `name.*`, `*.ext` or a full name.
        pattern: String,
    },
    /// FIND NEXT (0x87).
    FindNext {
        /// Handle from FIND FIRST.
        handle: u8,
    },
    /// GET FIRMWARE VERSION (0x88).
    GetFirmwareVersion,
    /// OPEN WRITE LINEAR (0x89): a contiguous file (programs).
    OpenWriteLinear {
        /// File name.
        name: String,
        /// Total size, bytes.
        size_bytes: u32,
    },
    /// OPEN WRITE DATA (0x8B): a data file that keeps what was written.
    OpenWriteData {
        /// File name.
        name: String,
        /// Maximum size, bytes.
        size_bytes: u32,
    },
    /// OPEN APPEND DATA (0x8C).
    OpenAppendData {
        /// File name.
        name: String,
    },
    /// SET BRICK NAME (0x98).
    SetBrickName {
        /// New name, ≤ 15 ASCII characters.
        name: String,
    },
    /// GET BT ADDRESS (0x9A).
    GetBtAddress,
    /// GET DEVICE INFO (0x9B).
    GetDeviceInfo,
    /// DELETE USER FLASH (0xA0): erases every file (slow).
    DeleteUserFlash,
}

fn check_output_port(port: u8, allow_all: bool) -> Result<(), ProtocolError> {
    if port <= 2 || (allow_all && port == ALL_OUTPUTS) {
        Ok(())
    } else if allow_all {
        Err(bad_arg(
            "port",
            port,
            "output port must be 0..=2 (A..C) or 0xFF (all)",
        ))
    } else {
        Err(bad_arg("port", port, "output port must be 0..=2 (A..C)"))
    }
}

fn check_input_port(port: u8) -> Result<(), ProtocolError> {
    if port <= 3 {
        Ok(())
    } else {
        Err(bad_arg("port", port, "input port must be 0..=3 (S1..S4)"))
    }
}

fn check_mailbox(field: &'static str, inbox: u8) -> Result<(), ProtocolError> {
    if inbox < MAILBOX_COUNT {
        Ok(())
    } else {
        Err(bad_arg(field, inbox, "mailbox must be 0..=19"))
    }
}

fn check_pct(field: &'static str, value: i8) -> Result<(), ProtocolError> {
    if (-100..=100).contains(&value) {
        Ok(())
    } else {
        Err(bad_arg(field, value, "must be -100..=100"))
    }
}

/// Appends `name` as a NUL-padded ASCII field of `field_len` bytes (at most `field_len − 1`
/// characters, so a NUL always ends it).
fn put_name(
    out: &mut Vec<u8>,
    field: &'static str,
    name: &str,
    field_len: usize,
) -> Result<(), ProtocolError> {
    if name.is_empty() {
        return Err(bad_arg(field, "\"\"", "must not be empty"));
    }
    if !name.bytes().all(|b| b.is_ascii() && b != 0) {
        return Err(bad_arg(
            field,
            format!("{name:?}"),
            "must be ASCII without NUL bytes",
        ));
    }
    if name.len() > field_len - 1 {
        return Err(bad_arg(
            field,
            format!("{name:?}"),
            if field_len == FILENAME_FIELD_LEN {
                "must be at most 19 characters"
            } else {
                "must be at most 15 characters"
            },
        ));
    }
    out.extend_from_slice(name.as_bytes());
    out.resize(out.len() + field_len - name.len(), 0);
    Ok(())
}

// ------------------------------------------------------------------------------------------------
// The command table

/// Which family a command belongs to: its type byte (0x00/0x80 direct, 0x01/0x81 system).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Family {
    /// A direct command (type byte 0x00, or 0x80 without a reply).
    Direct,
    /// A system command (type byte 0x01, or 0x81 without a reply).
    System,
}

impl Family {
    /// The type byte of a request in this family that wants a reply (0x00 or 0x01).
    pub const fn type_byte(self) -> u8 {
        match self {
            Family::Direct => TYPE_DIRECT,
            Family::System => TYPE_SYSTEM,
        }
    }

    /// The family a request's type byte names (the no-reply bit ignored); `None` for any other
    /// type byte (a reply telegram, garbage), which the firmware does not answer.
    pub const fn of_type_byte(ty: u8) -> Option<Family> {
        match ty & !NO_REPLY_FLAG {
            TYPE_DIRECT => Some(Family::Direct),
            TYPE_SYSTEM => Some(Family::System),
            _ => None,
        }
    }
}

/// How long a request telegram is (type byte and opcode included).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RequestLayout {
    /// This many bytes. The firmware reads its fields and ignores bytes after them.
    Fixed(usize),
    /// `base` bytes plus the count in byte `at` (MESSAGE WRITE's size, LS WRITE's tx length).
    Counted {
        /// The offset of the count byte.
        at: usize,
        /// The length with a count of zero.
        base: usize,
    },
    /// At least `min` bytes; the rest is as long as the telegram (WRITE's data, SET BRICK NAME's
    /// field, BOOT's text), so only the telegram's end tells where it ends.
    Open {
        /// The shortest telegram.
        min: usize,
    },
}

impl RequestLayout {
    /// The shortest telegram this layout allows before any count is read.
    pub const fn min_len(self) -> usize {
        match self {
            RequestLayout::Fixed(n) => n,
            RequestLayout::Counted { base, .. } => base,
            RequestLayout::Open { min } => min,
        }
    }

    /// The length of the telegram at the start of `bytes`: `Some(n)` for a fixed or counted
    /// layout once its count byte is there, `None` when the count byte has not arrived or the
    /// layout is open (only the telegram's end says).
    pub fn len_of(self, bytes: &[u8]) -> Option<usize> {
        match self {
            RequestLayout::Fixed(n) => Some(n),
            RequestLayout::Counted { at, base } => bytes.get(at).map(|n| base + usize::from(*n)),
            RequestLayout::Open { .. } => None,
        }
    }

    /// Checks that `telegram` holds every byte its layout says it has (more are allowed, as the
    /// firmware ignores them); the error names the length needed.
    pub fn check(self, telegram: &[u8]) -> Result<(), ProtocolError> {
        let need = match self {
            RequestLayout::Counted { at, base } => {
                base + usize::from(telegram.get(at).copied().unwrap_or(0))
            }
            other => other.min_len(),
        };
        if telegram.len() >= need {
            Ok(())
        } else {
            Err(ProtocolError::Malformed {
                expected_len: need,
                got_len: telegram.len(),
            })
        }
    }
}

/// How long a reply's payload is (the bytes after `02 <opcode> <status>`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ReplyLayout {
    /// Always this many bytes, also on an error (the firmware zero-fills them).
    Fixed(usize),
    /// At least this many (READ's handle and count, then the data).
    AtLeast(usize),
}

impl ReplyLayout {
    /// The payload's fixed or least length: what an error reply is zero-filled to.
    pub const fn min_payload(self) -> usize {
        match self {
            ReplyLayout::Fixed(n) | ReplyLayout::AtLeast(n) => n,
        }
    }
}

/// What a command does with a file handle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Handles {
    /// Nothing.
    NoHandle,
    /// Byte 2 of the request is an open file handle (READ, WRITE, FIND NEXT, CROP DATA FILE).
    Takes,
    /// Byte 3 of a successful reply is a newly opened file handle (the OPENs, FIND FIRST).
    Returns,
    /// Byte 2 of the request is a handle, which a successful reply has closed (CLOSE).
    Frees,
    /// A successful reply has closed every handle (DELETE USER FLASH).
    FreesAll,
}

impl Handles {
    /// Whether byte 2 of the request is a file handle.
    pub const fn takes_handle(self) -> bool {
        matches!(self, Handles::Takes | Handles::Frees)
    }
}

/// One row of the command table: what the protocol reference (sections 2 and 3.2) says of an
/// opcode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CommandSpec {
    /// The opcode (byte 1).
    pub opcode: u8,
    /// Its name as the reference writes it, e.g. `GET BATTERY LEVEL`.
    pub name: &'static str,
    /// Direct or system.
    pub family: Family,
    /// The request's length.
    pub request: RequestLayout,
    /// The reply payload's length.
    pub reply: ReplyLayout,
    /// What it does with a file handle.
    pub handles: Handles,
    /// Whether [`Command`] has a variant for it (the others are known only by their layout:
    /// a virtual brick answers them "unknown command").
    pub decoded: bool,
}

impl CommandSpec {
    /// The whole reply's length when fixed (3 + payload).
    pub const fn reply_len(&self) -> Option<usize> {
        match self.reply {
            ReplyLayout::Fixed(n) => Some(3 + n),
            ReplyLayout::AtLeast(_) => None,
        }
    }
}

macro_rules! nxt_commands {
    ($( $code:literal => $konst:ident, $text:literal, $family:ident,
        request $request:expr_2021, reply $reply:expr_2021, $handles:ident $(, $variant:ident)?; )*) => {
        /// Opcodes of the direct (< 0x80) and system (≥ 0x80) commands, from [`COMMANDS`].
        pub mod opcode {
            $(
                #[doc = concat!($text, " (", stringify!($code), ").")]
                pub const $konst: u8 = $code;
            )*
        }

        /// The command table: one row per opcode nxtbal knows, in opcode order. The opcodes,
        /// the encoder's and decoder's framing, the request and reply lengths, the trace's names,
        /// the server's framing and its handle bookkeeping all read it.
        pub const COMMANDS: &[CommandSpec] = &[
            $( nxt_commands!(@row $code, $text, $family, $request, $reply, $handles $(, $variant)?), )*
        ];

        impl Command {
            /// The table's row for this command.
            pub fn spec(&self) -> &'static CommandSpec {
                match self {
                    $( $( Command::$variant { .. } => {
                        const ROW: CommandSpec =
                            nxt_commands!(@row $code, $text, $family, $request, $reply, $handles, $variant);
                        &ROW
                    } )? )*
                }
            }
        }
    };
    (@row $code:literal, $text:literal, $family:ident, $request:expr_2021, $reply:expr_2021, $handles:ident
        $(, $variant:ident)?) => {
        CommandSpec {
            opcode: $code,
            name: $text,
            family: Family::$family,
            request: {
                #[allow(unused_imports)]
                use RequestLayout::*;
                $request
            },
            reply: {
                #[allow(unused_imports)]
                use ReplyLayout::*;
                $reply
            },
            handles: Handles::$handles,
            decoded: nxt_commands!(@decoded $($variant)?),
        }
    };
    (@decoded $variant:ident) => { true };
    (@decoded) => { false };
}

nxt_commands! {
    // Direct commands: the protocol reference §2.
    0x00 => START_PROGRAM, "START PROGRAM", Direct,
        request Fixed(22), reply Fixed(0), NoHandle, StartProgram;
    0x01 => STOP_PROGRAM, "STOP PROGRAM", Direct,
        request Fixed(2), reply Fixed(0), NoHandle, StopProgram;
    0x02 => PLAY_SOUND_FILE, "PLAY SOUND FILE", Direct,
        request Fixed(23), reply Fixed(0), NoHandle, PlaySoundFile;
    0x03 => PLAY_TONE, "PLAY TONE", Direct,
        request Fixed(6), reply Fixed(0), NoHandle, PlayTone;
    0x04 => SET_OUTPUT_STATE, "SET OUTPUT STATE", Direct,
        request Fixed(12), reply Fixed(0), NoHandle, SetOutputState;
    0x05 => SET_INPUT_MODE, "SET INPUT MODE", Direct,
        request Fixed(5), reply Fixed(0), NoHandle, SetInputMode;
    0x06 => GET_OUTPUT_STATE, "GET OUTPUT STATE", Direct,
        request Fixed(3), reply Fixed(22), NoHandle, GetOutputState;
    0x07 => GET_INPUT_VALUES, "GET INPUT VALUES", Direct,
        request Fixed(3), reply Fixed(13), NoHandle, GetInputValues;
    0x08 => RESET_INPUT_SCALED_VALUE, "RESET INPUT SCALED VALUE", Direct,
        request Fixed(3), reply Fixed(0), NoHandle, ResetInputScaledValue;
    0x09 => MESSAGE_WRITE, "MESSAGE WRITE", Direct,
        request Counted { at: 3, base: 4 }, reply Fixed(0), NoHandle, MessageWrite;
    0x0A => RESET_MOTOR_POSITION, "RESET MOTOR POSITION", Direct,
        request Fixed(4), reply Fixed(0), NoHandle, ResetMotorPosition;
    0x0B => GET_BATTERY_LEVEL, "GET BATTERY LEVEL", Direct,
        request Fixed(2), reply Fixed(2), NoHandle, GetBatteryLevel;
    0x0C => STOP_SOUND_PLAYBACK, "STOP SOUND PLAYBACK", Direct,
        request Fixed(2), reply Fixed(0), NoHandle, StopSoundPlayback;
    0x0D => KEEP_ALIVE, "KEEP ALIVE", Direct,
        request Fixed(2), reply Fixed(4), NoHandle, KeepAlive;
    0x0E => LS_GET_STATUS, "LS GET STATUS", Direct,
        request Fixed(3), reply Fixed(1), NoHandle, LsGetStatus;
    0x0F => LS_WRITE, "LS WRITE", Direct,
        request Counted { at: 3, base: 5 }, reply Fixed(0), NoHandle, LsWrite;
    0x10 => LS_READ, "LS READ", Direct,
        request Fixed(3), reply Fixed(17), NoHandle, LsRead;
    0x11 => GET_CURRENT_PROGRAM_NAME, "GET CURRENT PROGRAM NAME", Direct,
        request Fixed(2), reply Fixed(20), NoHandle, GetCurrentProgramName;
    0x13 => MESSAGE_READ, "MESSAGE READ", Direct,
        request Fixed(5), reply Fixed(61), NoHandle, MessageRead;
    // System commands: the protocol reference §3.2.
    0x80 => OPEN_READ, "OPEN READ", System,
        request Fixed(22), reply Fixed(5), Returns, OpenRead;
    0x81 => OPEN_WRITE, "OPEN WRITE", System,
        request Fixed(26), reply Fixed(1), Returns, OpenWrite;
    0x82 => READ, "READ", System,
        request Fixed(5), reply AtLeast(3), Takes, Read;
    0x83 => WRITE, "WRITE", System,
        request Open { min: 3 }, reply Fixed(3), Takes, Write;
    0x84 => CLOSE, "CLOSE", System,
        request Fixed(3), reply Fixed(1), Frees, Close;
    0x85 => DELETE, "DELETE", System,
        request Fixed(22), reply Fixed(20), NoHandle, Delete;
    0x86 => FIND_FIRST, "FIND FIRST", System,
        request Fixed(22), reply Fixed(25), Returns, FindFirst;
    0x87 => FIND_NEXT, "FIND NEXT", System,
        request Fixed(3), reply Fixed(25), Takes, FindNext;
    0x88 => GET_FIRMWARE_VERSION, "GET FIRMWARE VERSION", System,
        request Fixed(2), reply Fixed(4), NoHandle, GetFirmwareVersion;
    0x89 => OPEN_WRITE_LINEAR, "OPEN WRITE LINEAR", System,
        request Fixed(26), reply Fixed(1), Returns, OpenWriteLinear;
    0x8B => OPEN_WRITE_DATA, "OPEN WRITE DATA", System,
        request Fixed(26), reply Fixed(1), Returns, OpenWriteData;
    0x8C => OPEN_APPEND_DATA, "OPEN APPEND DATA", System,
        request Fixed(22), reply Fixed(5), Returns, OpenAppendData;
    0x8D => CROP_DATA_FILE, "CROP DATA FILE", System,
        request Fixed(3), reply Fixed(1), Takes;
    0x90 => FIND_FIRST_MODULE, "FIND FIRST MODULE", System,
        request Fixed(22), reply Fixed(31), NoHandle;
    0x91 => FIND_NEXT_MODULE, "FIND NEXT MODULE", System,
        request Fixed(3), reply Fixed(31), NoHandle;
    0x92 => CLOSE_MODULE_HANDLE, "CLOSE MODULE HANDLE", System,
        request Fixed(3), reply Fixed(1), NoHandle;
    0x94 => IOMAP_READ, "IOMAP READ", System,
        request Fixed(10), reply AtLeast(6), NoHandle;
    0x97 => BOOT, "BOOT", System,
        request Open { min: 2 }, reply Fixed(4), NoHandle;
    0x98 => SET_BRICK_NAME, "SET BRICK NAME", System,
        request Open { min: 3 }, reply Fixed(0), NoHandle, SetBrickName;
    0x9A => GET_BT_ADDRESS, "GET BT ADDRESS", System,
        request Fixed(2), reply Fixed(7), NoHandle, GetBtAddress;
    0x9B => GET_DEVICE_INFO, "GET DEVICE INFO", System,
        request Fixed(2), reply Fixed(30), NoHandle, GetDeviceInfo;
    0xA0 => DELETE_USER_FLASH, "DELETE USER FLASH", System,
        request Fixed(2), reply Fixed(0), FreesAll, DeleteUserFlash;
    0xA1 => POLL_COMMAND_LENGTH, "POLL COMMAND LENGTH", System,
        request Fixed(3), reply Fixed(2), NoHandle;
    0xA2 => POLL_COMMAND, "POLL COMMAND", System,
        request Fixed(4), reply AtLeast(2), NoHandle;
    0xA4 => BLUETOOTH_FACTORY_RESET, "BLUETOOTH FACTORY RESET", System,
        request Fixed(2), reply Fixed(0), NoHandle;
}

/// The table's row for `opcode` in `family`; `None` for an opcode the table does not know there
/// (a direct opcode sent as a system command, say).
pub fn command_spec(family: Family, opcode: u8) -> Option<&'static CommandSpec> {
    COMMANDS
        .iter()
        .find(|c| c.opcode == opcode && c.family == family)
}

/// The row for a request telegram's type byte and opcode, if the table has one.
pub fn request_spec(telegram: &[u8]) -> Option<&'static CommandSpec> {
    let family = Family::of_type_byte(*telegram.first()?)?;
    command_spec(family, *telegram.get(1)?)
}

impl Command {
    /// The opcode (byte 1).
    pub fn opcode(&self) -> u8 {
        self.spec().opcode
    }

    /// Whether this is a system command (opcode ≥ 0x80, type byte 0x01/0x81).
    pub fn is_system(&self) -> bool {
        self.spec().family == Family::System
    }

    /// The request telegram: type byte 0x00/0x80 (direct) or 0x01/0x81 (system), the opcode,
    /// then the parameters. Fails with [`ProtocolError::BadArgument`] naming the field when an
    /// argument is out of range.
    ///
    /// ```
    /// use nxtbal::nxt::protocol::Command;
    ///
    /// let tone = Command::PlayTone { frequency_hz: 440, duration_ms: 100 };
    /// assert_eq!(tone.encode(false).unwrap(), [0x80, 0x03, 0xB8, 0x01, 0x64, 0x00]);
    /// ```
    pub fn encode(&self, reply_wanted: bool) -> Result<Vec<u8>, ProtocolError> {
        let mut ty = self.spec().family.type_byte();
        if !reply_wanted {
            ty |= NO_REPLY_FLAG;
        }
        let mut out = vec![ty, self.opcode()];
        match self {
            Command::StopProgram
            | Command::GetBatteryLevel
            | Command::StopSoundPlayback
            | Command::KeepAlive
            | Command::GetCurrentProgramName
            | Command::GetFirmwareVersion
            | Command::GetBtAddress
            | Command::GetDeviceInfo
            | Command::DeleteUserFlash => {}
            Command::StartProgram { name }
            | Command::OpenRead { name }
            | Command::Delete { name }
            | Command::OpenAppendData { name } => {
                put_name(&mut out, "name", name, FILENAME_FIELD_LEN)?;
            }
            Command::FindFirst { pattern } => {
                put_name(&mut out, "pattern", pattern, FILENAME_FIELD_LEN)?;
            }
            Command::PlaySoundFile { looping, name } => {
                out.push(u8::from(*looping));
                put_name(&mut out, "name", name, FILENAME_FIELD_LEN)?;
            }
            Command::PlayTone {
                frequency_hz,
                duration_ms,
            } => {
                out.extend_from_slice(&frequency_hz.to_le_bytes());
                out.extend_from_slice(&duration_ms.to_le_bytes());
            }
            Command::SetOutputState(s) => {
                check_output_port(s.port, true)?;
                check_pct("power_pct", s.power_pct)?;
                check_pct("turn_ratio_pct", s.turn_ratio_pct)?;
                out.push(s.port);
                out.push(s.power_pct as u8);
                out.push(s.mode.0);
                out.push(s.regulation_mode.to_byte());
                out.push(s.turn_ratio_pct as u8);
                out.push(s.run_state.to_byte());
                out.extend_from_slice(&s.tacho_limit_deg.to_le_bytes());
            }
            Command::SetInputMode {
                port,
                sensor_type,
                sensor_mode,
                slope,
            } => {
                check_input_port(*port)?;
                if *slope > 0x1F {
                    return Err(bad_arg("slope", slope, "must be 0..=31"));
                }
                out.push(*port);
                out.push(sensor_type.to_byte());
                out.push(sensor_mode.to_byte() | slope);
            }
            Command::GetOutputState { port } => {
                check_output_port(*port, false)?;
                out.push(*port);
            }
            Command::ResetMotorPosition { port, relative } => {
                check_output_port(*port, false)?;
                out.push(*port);
                out.push(u8::from(*relative));
            }
            Command::GetInputValues { port }
            | Command::ResetInputScaledValue { port }
            | Command::LsGetStatus { port }
            | Command::LsRead { port } => {
                check_input_port(*port)?;
                out.push(*port);
            }
            Command::MessageWrite { inbox, message } => {
                check_mailbox("inbox", *inbox)?;
                if message.len() > MAX_MESSAGE_LEN {
                    return Err(bad_arg(
                        "message",
                        format!("{} bytes", message.len()),
                        "must be at most 58 bytes (59 with the NUL)",
                    ));
                }
                out.push(*inbox);
                out.push(message.len() as u8 + 1);
                out.extend_from_slice(message);
                out.push(0);
            }
            Command::LsWrite { port, tx, rx_len } => {
                check_input_port(*port)?;
                if tx.is_empty() || tx.len() > MAX_LS_LEN {
                    return Err(bad_arg(
                        "tx",
                        format!("{} bytes", tx.len()),
                        "must be 1..=16 bytes",
                    ));
                }
                if usize::from(*rx_len) > MAX_LS_LEN {
                    return Err(bad_arg("rx_len", rx_len, "must be 0..=16"));
                }
                out.push(*port);
                out.push(tx.len() as u8);
                out.push(*rx_len);
                out.extend_from_slice(tx);
            }
            Command::MessageRead {
                remote_inbox,
                local_inbox,
                remove,
            } => {
                check_mailbox("remote_inbox", *remote_inbox)?;
                check_mailbox("local_inbox", *local_inbox)?;
                out.push(*remote_inbox);
                out.push(*local_inbox);
                out.push(u8::from(*remove));
            }
            Command::OpenWrite { name, size_bytes }
            | Command::OpenWriteLinear { name, size_bytes }
            | Command::OpenWriteData { name, size_bytes } => {
                put_name(&mut out, "name", name, FILENAME_FIELD_LEN)?;
                out.extend_from_slice(&size_bytes.to_le_bytes());
            }
            Command::Read { handle, count } => {
                out.push(*handle);
                out.extend_from_slice(&count.to_le_bytes());
            }
            Command::Write { handle, data } => {
                if data.is_empty() {
                    return Err(bad_arg("data", "0 bytes", "must not be empty"));
                }
                out.push(*handle);
                out.extend_from_slice(data);
            }
            Command::Close { handle } | Command::FindNext { handle } => out.push(*handle),
            Command::SetBrickName { name } => {
                put_name(&mut out, "name", name, BRICK_NAME_FIELD_LEN)?;
            }
        }
        Ok(out)
    }
}

impl Command {
    /// Parses a request telegram (the brick side, for virtual bricks): returns the command and
    /// whether a reply is wanted. The telegram must hold every byte its row of [`COMMANDS`] says
    /// (bytes after them are ignored, as the firmware ignores them; a WRITE's data is the rest
    /// of the telegram), the type byte must fit the opcode's family, and the arguments are
    /// checked like [`Command::encode`] checks them, so `decode_request(encode(c)) == c`.
    pub fn decode_request(telegram: &[u8]) -> Result<(Command, bool), ProtocolError> {
        let (cmd, reply_wanted) = Command::decode_fields(telegram)?;
        // The same argument rules as for sending (ports, ranges, names).
        cmd.encode(reply_wanted)?;
        Ok((cmd, reply_wanted))
    }

    /// Reads a request telegram's fields as the firmware reads them, without
    /// [`Command::decode_request`]'s argument rules: a port, mailbox, power or name out of range
    /// comes through as sent, for the brick to answer in its own order. Fails on a type byte or
    /// opcode the table does not decode ([`ProtocolError::UnknownCommand`]), a telegram shorter
    /// than its layout ([`ProtocolError::Malformed`], naming the length needed), and a MESSAGE
    /// WRITE whose size is 0, above 59 or whose last byte is not NUL
    /// ([`ProtocolError::BadArgument`] `message`).
    pub fn decode_fields(telegram: &[u8]) -> Result<(Command, bool), ProtocolError> {
        use crate::nxt::protocol::opcode as op;
        let b = telegram;
        if b.len() < 2 {
            return Err(ProtocolError::Malformed {
                expected_len: 2,
                got_len: b.len(),
            });
        }
        let (ty, code) = (b[0], b[1]);
        let unknown = || ProtocolError::UnknownCommand {
            command_type: ty,
            opcode: code,
        };
        let spec = request_spec(b).filter(|s| s.decoded).ok_or_else(unknown)?;
        spec.request.check(b)?;
        let reply_wanted = ty & NO_REPLY_FLAG == 0;
        let name = |from: usize| name_at(&b[from..from + FILENAME_FIELD_LEN]);
        let cmd = match code {
            op::START_PROGRAM => Command::StartProgram { name: name(2) },
            op::STOP_PROGRAM => Command::StopProgram,
            op::PLAY_SOUND_FILE => Command::PlaySoundFile {
                looping: b[2] != 0,
                name: name(3),
            },
            op::PLAY_TONE => Command::PlayTone {
                frequency_hz: u16_at(b, 2),
                duration_ms: u16_at(b, 4),
            },
            op::SET_OUTPUT_STATE => Command::SetOutputState(OutputSettings {
                port: b[2],
                power_pct: b[3] as i8,
                mode: OutputMode(b[4]),
                regulation_mode: RegulationMode::from_byte(b[5]),
                turn_ratio_pct: b[6] as i8,
                run_state: RunState::from_byte(b[7]),
                tacho_limit_deg: u32_at(b, 8),
            }),
            op::SET_INPUT_MODE => Command::SetInputMode {
                port: b[2],
                sensor_type: SensorType::from_byte(b[3]),
                sensor_mode: SensorMode::from_byte(b[4]),
                slope: b[4] & 0x1F,
            },
            op::GET_OUTPUT_STATE => Command::GetOutputState { port: b[2] },
            op::GET_INPUT_VALUES => Command::GetInputValues { port: b[2] },
            op::RESET_INPUT_SCALED_VALUE => Command::ResetInputScaledValue { port: b[2] },
            op::MESSAGE_WRITE => {
                let size = usize::from(b[3]);
                if size == 0 || size > MAX_MESSAGE_LEN + 1 || b[3 + size] != 0 {
                    return Err(bad_arg(
                        "message",
                        format!("{size} bytes"),
                        "must be 1..=59 bytes ending with a NUL byte counted in its size",
                    ));
                }
                Command::MessageWrite {
                    inbox: b[2],
                    message: b[4..3 + size].to_vec(),
                }
            }
            op::RESET_MOTOR_POSITION => Command::ResetMotorPosition {
                port: b[2],
                relative: b[3] != 0,
            },
            op::GET_BATTERY_LEVEL => Command::GetBatteryLevel,
            op::STOP_SOUND_PLAYBACK => Command::StopSoundPlayback,
            op::KEEP_ALIVE => Command::KeepAlive,
            op::LS_GET_STATUS => Command::LsGetStatus { port: b[2] },
            op::LS_WRITE => Command::LsWrite {
                port: b[2],
                tx: b[5..5 + usize::from(b[3])].to_vec(),
                rx_len: b[4],
            },
            op::LS_READ => Command::LsRead { port: b[2] },
            op::GET_CURRENT_PROGRAM_NAME => Command::GetCurrentProgramName,
            op::MESSAGE_READ => Command::MessageRead {
                remote_inbox: b[2],
                local_inbox: b[3],
                remove: b[4] != 0,
            },
            op::OPEN_READ => Command::OpenRead { name: name(2) },
            op::OPEN_WRITE => Command::OpenWrite {
                name: name(2),
                size_bytes: u32_at(b, 22),
            },
            op::READ => Command::Read {
                handle: b[2],
                count: u16_at(b, 3),
            },
            op::WRITE => Command::Write {
                handle: b[2],
                data: b[3..].to_vec(),
            },
            op::CLOSE => Command::Close { handle: b[2] },
            op::DELETE => Command::Delete { name: name(2) },
            op::FIND_FIRST => Command::FindFirst { pattern: name(2) },
            op::FIND_NEXT => Command::FindNext { handle: b[2] },
            op::GET_FIRMWARE_VERSION => Command::GetFirmwareVersion,
            op::OPEN_WRITE_LINEAR => Command::OpenWriteLinear {
                name: name(2),
                size_bytes: u32_at(b, 22),
            },
            op::OPEN_WRITE_DATA => Command::OpenWriteData {
                name: name(2),
                size_bytes: u32_at(b, 22),
            },
            op::OPEN_APPEND_DATA => Command::OpenAppendData { name: name(2) },
            // nxtbal sends a 16-byte field, nxt-python 15 bytes; the firmware reads up to 16.
            op::SET_BRICK_NAME => Command::SetBrickName {
                name: name_at(&b[2..b.len().min(2 + BRICK_NAME_FIELD_LEN)]),
            },
            op::GET_BT_ADDRESS => Command::GetBtAddress,
            op::GET_DEVICE_INFO => Command::GetDeviceInfo,
            op::DELETE_USER_FLASH => Command::DeleteUserFlash,
            _ => return Err(unknown()),
        };
        Ok((cmd, reply_wanted))
    }
}

/// Whether a request telegram wants a reply: type byte 0x00 or 0x01 (0x80/0x81 do not, and the
/// firmware answers nothing for other type bytes either).
pub fn wants_reply(telegram: &[u8]) -> bool {
    matches!(telegram.first(), Some(&TYPE_DIRECT) | Some(&TYPE_SYSTEM))
}

/// The full length in bytes of the direct-command request that starts `bytes` (type byte
/// 0x00/0x80 first), so a TCP server can split coalesced telegrams. `None` if the buffer is not a
/// direct command, the opcode is unknown, or too few bytes are there to tell (MESSAGE WRITE and LS
/// WRITE carry their length in byte 3).
pub fn direct_request_len(bytes: &[u8]) -> Option<usize> {
    let spec = request_spec(bytes)?;
    if spec.family != Family::Direct {
        return None;
    }
    spec.request.len_of(bytes)
}

// ------------------------------------------------------------------------------------------------
// Replies

/// The total reply length for an opcode, from [`COMMANDS`]; `None` for the variable-length
/// replies (READ: 6 + n) and unknown opcodes.
pub fn expected_reply_len(opcode: u8) -> Option<usize> {
    reply_spec(opcode)?.reply_len()
}

/// The row of the command a reply answers: opcodes are unique across the two families.
fn reply_spec(opcode: u8) -> Option<&'static CommandSpec> {
    COMMANDS.iter().find(|c| c.opcode == opcode)
}

/// Minimum length of a READ reply (its header: type, opcode, status, handle, count).
pub const READ_REPLY_HEADER_LEN: usize = 6;

/// Checks a reply telegram to a request with `opcode`: byte 0 is 0x02, byte 1 echoes `opcode`,
/// the status is 0x00 and the length is what the opcode's reply needs (at least 6 for READ).
/// Returns the telegram on success. The status is checked before the length, so an error reply
/// that the firmware sent short still reports its status.
///
/// ```
/// use nxtbal::nxt::protocol::{check_reply, BrickStatus, ProtocolError};
///
/// assert!(check_reply(0x0B, &[0x02, 0x0B, 0x00, 0x2C, 0x1F]).is_ok());
/// assert_eq!(
///     check_reply(0x80, &[0x02, 0x80, 0x87, 0, 0, 0, 0, 0]),
///     Err(ProtocolError::Status(BrickStatus::FileNotFound))
/// );
/// ```
pub fn check_reply(opcode: u8, reply: &[u8]) -> Result<&[u8], ProtocolError> {
    // An opcode the table does not know is held to READ's header, the shortest open reply.
    let layout =
        reply_spec(opcode).map_or(ReplyLayout::AtLeast(READ_REPLY_HEADER_LEN - 3), |s| s.reply);
    let expected = 3 + layout.min_payload();
    if reply.len() < 3 {
        return Err(ProtocolError::Malformed {
            expected_len: expected,
            got_len: reply.len(),
        });
    }
    if reply[0] != TYPE_REPLY {
        return Err(ProtocolError::WrongReplyType { got: reply[0] });
    }
    if reply[1] != opcode {
        return Err(ProtocolError::WrongOpcode {
            expected: opcode,
            got: reply[1],
        });
    }
    if reply[2] != 0 {
        return Err(ProtocolError::Status(BrickStatus::from_byte(reply[2])));
    }
    let length_ok = match layout {
        ReplyLayout::Fixed(_) => reply.len() == expected,
        ReplyLayout::AtLeast(_) => reply.len() >= expected,
    };
    if !length_ok {
        return Err(ProtocolError::Malformed {
            expected_len: expected,
            got_len: reply.len(),
        });
    }
    Ok(reply)
}

/// A reply: the opcode it answers, the status and the payload after them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Reply {
    /// The opcode of the request it answers.
    pub opcode: u8,
    /// The status.
    pub status: BrickStatus,
    /// The bytes after the status.
    pub payload: Vec<u8>,
}

impl Reply {
    /// The reply telegram, `02 <opcode> <status> <payload…>`.
    pub fn to_telegram(&self) -> Vec<u8> {
        reply_telegram(self.opcode, self.status, &self.payload)
    }
}

/// Builds a reply telegram `02 <opcode> <status> <payload…>` (for virtual bricks and tests).
pub fn reply_telegram(opcode: u8, status: BrickStatus, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(3 + payload.len());
    out.push(TYPE_REPLY);
    out.push(opcode);
    out.push(status.code());
    out.extend_from_slice(payload);
    out
}

fn u16_at(b: &[u8], i: usize) -> u16 {
    u16::from_le_bytes([b[i], b[i + 1]])
}

fn i16_at(b: &[u8], i: usize) -> i16 {
    i16::from_le_bytes([b[i], b[i + 1]])
}

fn u32_at(b: &[u8], i: usize) -> u32 {
    u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]])
}

fn i32_at(b: &[u8], i: usize) -> i32 {
    i32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]])
}

/// Decodes a NUL-terminated (or field-filling) name; non-UTF-8 bytes become U+FFFD.
fn name_at(field: &[u8]) -> String {
    let end = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    String::from_utf8_lossy(&field[..end]).into_owned()
}

/// Checks a reply that carries no payload (status only), e.g. to PLAY TONE or CLOSE's peers.
pub fn decode_empty_reply(opcode: u8, reply: &[u8]) -> Result<(), ProtocolError> {
    check_reply(opcode, reply).map(|_| ())
}

/// The reply to GET OUTPUT STATE.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutputState {
    /// Output port 0..=2.
    pub port: u8,
    /// Power as set, percent.
    pub power_pct: i8,
    /// Mode bits as set.
    pub mode: OutputMode,
    /// Regulation mode.
    pub regulation_mode: RegulationMode,
    /// Turn ratio, percent.
    pub turn_ratio_pct: i8,
    /// Run state.
    pub run_state: RunState,
    /// Tacho limit, degrees (0 = none).
    pub tacho_limit_deg: u32,
    /// Internal count that drives tacho-limit moves, degrees.
    pub tacho_count_deg: i32,
    /// Position since the last block reset, degrees.
    pub block_tacho_count_deg: i32,
    /// Position since the last program reset, degrees.
    pub rotation_count_deg: i32,
}

impl OutputState {
    /// Decodes a GET OUTPUT STATE reply (25 bytes).
    pub fn decode_reply(reply: &[u8]) -> Result<OutputState, ProtocolError> {
        let b = check_reply(opcode::GET_OUTPUT_STATE, reply)?;
        Ok(OutputState {
            port: b[3],
            power_pct: b[4] as i8,
            mode: OutputMode(b[5]),
            regulation_mode: RegulationMode::from_byte(b[6]),
            turn_ratio_pct: b[7] as i8,
            run_state: RunState::from_byte(b[8]),
            tacho_limit_deg: u32_at(b, 9),
            tacho_count_deg: i32_at(b, 13),
            block_tacho_count_deg: i32_at(b, 17),
            rotation_count_deg: i32_at(b, 21),
        })
    }

    /// The 22-byte payload after `02 06 status` (for virtual bricks and tests).
    pub fn to_payload(&self) -> Vec<u8> {
        let mut p = vec![
            self.port,
            self.power_pct as u8,
            self.mode.0,
            self.regulation_mode.to_byte(),
            self.turn_ratio_pct as u8,
            self.run_state.to_byte(),
        ];
        p.extend_from_slice(&self.tacho_limit_deg.to_le_bytes());
        p.extend_from_slice(&self.tacho_count_deg.to_le_bytes());
        p.extend_from_slice(&self.block_tacho_count_deg.to_le_bytes());
        p.extend_from_slice(&self.rotation_count_deg.to_le_bytes());
        p
    }
}

/// The reply to GET INPUT VALUES.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputValues {
    /// Input port 0..=3.
    pub port: u8,
    /// Whether the values are valid (false for a while after SET INPUT MODE).
    pub valid: bool,
    /// Calibrated flag (the firmware always sends false).
    pub calibrated: bool,
    /// Sensor type.
    pub sensor_type: SensorType,
    /// Sensor mode.
    pub sensor_mode: SensorMode,
    /// Slope bits of the mode byte, 0..=31.
    pub slope: u8,
    /// Raw 10-bit ADC value, 0..=1023 (the gyro reading).
    pub raw_adc: u16,
    /// Normalized value, 0..=1023.
    pub normalized: u16,
    /// Scaled value (depends on the mode).
    pub scaled: i16,
    /// Calibrated value (the firmware copies the normalized value).
    pub calibrated_value: i16,
}

impl InputValues {
    /// Decodes a GET INPUT VALUES reply (16 bytes).
    pub fn decode_reply(reply: &[u8]) -> Result<InputValues, ProtocolError> {
        let b = check_reply(opcode::GET_INPUT_VALUES, reply)?;
        Ok(InputValues {
            port: b[3],
            valid: b[4] != 0,
            calibrated: b[5] != 0,
            sensor_type: SensorType::from_byte(b[6]),
            sensor_mode: SensorMode::from_byte(b[7]),
            slope: b[7] & 0x1F,
            raw_adc: u16_at(b, 8),
            normalized: u16_at(b, 10),
            scaled: i16_at(b, 12),
            calibrated_value: i16_at(b, 14),
        })
    }

    /// The 13-byte payload after `02 07 status` (for virtual bricks and tests).
    pub fn to_payload(&self) -> Vec<u8> {
        let mut p = vec![
            self.port,
            u8::from(self.valid),
            u8::from(self.calibrated),
            self.sensor_type.to_byte(),
            self.sensor_mode.to_byte() | (self.slope & 0x1F),
        ];
        p.extend_from_slice(&self.raw_adc.to_le_bytes());
        p.extend_from_slice(&self.normalized.to_le_bytes());
        p.extend_from_slice(&self.scaled.to_le_bytes());
        p.extend_from_slice(&self.calibrated_value.to_le_bytes());
        p
    }
}

/// A MAJOR.MINOR version number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Version {
    /// Major number.
    pub major: u8,
    /// Minor number.
    pub minor: u8,
}

impl fmt::Display for Version {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}.{}", self.major, self.minor)
    }
}

/// The reply to GET FIRMWARE VERSION. Stock 1.29 firmware reports protocol 1.124, firmware 1.29.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FirmwareVersion {
    /// Protocol major version (byte 4).
    pub protocol_major: u8,
    /// Protocol minor version (byte 3).
    pub protocol_minor: u8,
    /// Firmware major version (byte 6).
    pub firmware_major: u8,
    /// Firmware minor version (byte 5).
    pub firmware_minor: u8,
}

impl FirmwareVersion {
    /// Decodes a GET FIRMWARE VERSION reply (7 bytes; minor before major).
    pub fn decode_reply(reply: &[u8]) -> Result<FirmwareVersion, ProtocolError> {
        let b = check_reply(opcode::GET_FIRMWARE_VERSION, reply)?;
        Ok(FirmwareVersion {
            protocol_minor: b[3],
            protocol_major: b[4],
            firmware_minor: b[5],
            firmware_major: b[6],
        })
    }

    /// The protocol version; displays as "MAJOR.MINOR", e.g. "1.124".
    pub fn protocol(&self) -> Version {
        Version {
            major: self.protocol_major,
            minor: self.protocol_minor,
        }
    }

    /// The firmware version; displays as "MAJOR.MINOR", e.g. "1.29".
    pub fn firmware(&self) -> Version {
        Version {
            major: self.firmware_major,
            minor: self.firmware_minor,
        }
    }

    /// The 4-byte payload after `02 88 status`.
    pub fn to_payload(&self) -> Vec<u8> {
        vec![
            self.protocol_minor,
            self.protocol_major,
            self.firmware_minor,
            self.firmware_major,
        ]
    }
}

impl fmt::Display for FirmwareVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "firmware {}, protocol {}",
            self.firmware(),
            self.protocol()
        )
    }
}

/// Formats a Bluetooth address as `01:02:03:04:05:06`.
pub fn format_bt_address(address: &[u8; 6]) -> String {
    address
        .iter()
        .map(|b| format!("{b:02X}"))
        .collect::<Vec<_>>()
        .join(":")
}

/// The reply to GET DEVICE INFO.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceInfo {
    /// The brick's name (≤ 15 characters).
    pub name: String,
    /// The Bluetooth address, most significant byte first as the brick sends it.
    pub bluetooth_address: [u8; 6],
    /// Bluetooth link quality (4 bytes, little-endian; LEGO calls it a u32).
    pub signal_strength: u32,
    /// Free user flash, bytes.
    pub free_flash_bytes: u32,
}

impl DeviceInfo {
    /// Decodes a GET DEVICE INFO reply (33 bytes).
    pub fn decode_reply(reply: &[u8]) -> Result<DeviceInfo, ProtocolError> {
        let b = check_reply(opcode::GET_DEVICE_INFO, reply)?;
        let mut bluetooth_address = [0u8; 6];
        bluetooth_address.copy_from_slice(&b[18..24]);
        Ok(DeviceInfo {
            name: name_at(&b[3..18]),
            bluetooth_address,
            signal_strength: u32_at(b, 25),
            free_flash_bytes: u32_at(b, 29),
        })
    }

    /// The address as `01:02:03:04:05:06`.
    pub fn bluetooth_address_string(&self) -> String {
        format_bt_address(&self.bluetooth_address)
    }

    /// The 30-byte payload after `02 9B status` (the name is cut to 14 characters + NUL).
    pub fn to_payload(&self) -> Vec<u8> {
        let mut p = vec![0u8; 30];
        let name = self.name.as_bytes();
        let n = name.len().min(14);
        p[..n].copy_from_slice(&name[..n]);
        p[15..21].copy_from_slice(&self.bluetooth_address);
        p[22..26].copy_from_slice(&self.signal_strength.to_le_bytes());
        p[26..30].copy_from_slice(&self.free_flash_bytes.to_le_bytes());
        p
    }
}

/// Decodes a GET BT ADDRESS reply (10 bytes) into the 6 address bytes.
pub fn decode_bt_address(reply: &[u8]) -> Result<[u8; 6], ProtocolError> {
    let b = check_reply(opcode::GET_BT_ADDRESS, reply)?;
    let mut a = [0u8; 6];
    a.copy_from_slice(&b[3..9]);
    Ok(a)
}

/// Decodes a GET BATTERY LEVEL reply (5 bytes) into millivolts.
pub fn decode_battery_mv(reply: &[u8]) -> Result<u16, ProtocolError> {
    let b = check_reply(opcode::GET_BATTERY_LEVEL, reply)?;
    Ok(u16_at(b, 3))
}

/// Decodes a KEEP ALIVE reply (7 bytes) into the sleep timeout, ms.
pub fn decode_keep_alive_ms(reply: &[u8]) -> Result<u32, ProtocolError> {
    let b = check_reply(opcode::KEEP_ALIVE, reply)?;
    Ok(u32_at(b, 3))
}

/// Decodes an LS GET STATUS reply (4 bytes) into the number of bytes ready.
pub fn decode_ls_status(reply: &[u8]) -> Result<u8, ProtocolError> {
    let b = check_reply(opcode::LS_GET_STATUS, reply)?;
    Ok(b[3])
}

/// Decodes an LS READ reply (20 bytes) into the bytes read (the count in byte 3, ≤ 16).
pub fn decode_ls_read(reply: &[u8]) -> Result<Vec<u8>, ProtocolError> {
    let b = check_reply(opcode::LS_READ, reply)?;
    let count = usize::from(b[3]);
    if count > MAX_LS_LEN {
        return Err(ProtocolError::BadReplyField {
            field: "count",
            value: count.to_string(),
            rule: "LS READ returns at most 16 bytes",
        });
    }
    Ok(b[4..4 + count].to_vec())
}

/// Decodes a GET CURRENT PROGRAM NAME reply (23 bytes).
pub fn decode_program_name(reply: &[u8]) -> Result<String, ProtocolError> {
    let b = check_reply(opcode::GET_CURRENT_PROGRAM_NAME, reply)?;
    Ok(name_at(&b[3..23]))
}

/// Decodes a DELETE reply (23 bytes) into the echoed file name.
pub fn decode_delete(reply: &[u8]) -> Result<String, ProtocolError> {
    let b = check_reply(opcode::DELETE, reply)?;
    Ok(name_at(&b[3..23]))
}

/// The reply to MESSAGE READ.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MessageReadReply {
    /// The local inbox echoed from the request.
    pub local_inbox: u8,
    /// The message without its terminating NUL.
    pub message: Vec<u8>,
}

impl MessageReadReply {
    /// Decodes a MESSAGE READ reply (64 bytes; size in byte 4 counts the NUL, ≤ 59).
    pub fn decode_reply(reply: &[u8]) -> Result<MessageReadReply, ProtocolError> {
        let b = check_reply(opcode::MESSAGE_READ, reply)?;
        let size = usize::from(b[4]);
        if size > MAX_MESSAGE_LEN + 1 {
            return Err(ProtocolError::BadReplyField {
                field: "size",
                value: size.to_string(),
                rule: "a message is at most 59 bytes with its NUL",
            });
        }
        let mut message = b[5..5 + size].to_vec();
        if message.last() == Some(&0) {
            message.pop();
        }
        Ok(MessageReadReply {
            local_inbox: b[3],
            message,
        })
    }
}

/// A handle reply: OPEN WRITE, OPEN WRITE LINEAR, OPEN WRITE DATA or CLOSE (4 bytes).
pub fn decode_handle(opcode: u8, reply: &[u8]) -> Result<u8, ProtocolError> {
    use crate::nxt::protocol::opcode as op;
    only_opcodes(
        opcode,
        &[
            op::OPEN_WRITE,
            op::OPEN_WRITE_LINEAR,
            op::OPEN_WRITE_DATA,
            op::CLOSE,
        ],
        "OPEN WRITE, OPEN WRITE LINEAR, OPEN WRITE DATA or CLOSE (0x81, 0x89, 0x8B, 0x84)",
    )?;
    let b = check_reply(opcode, reply)?;
    Ok(b[3])
}

/// Refuses a decoder's `opcode` outside the ones whose reply layout it knows, so no input can
/// make it index past a reply of another length.
fn only_opcodes(opcode: u8, allowed: &[u8], rule: &'static str) -> Result<(), ProtocolError> {
    if allowed.contains(&opcode) {
        Ok(())
    } else {
        Err(bad_arg("opcode", format!("0x{opcode:02X}"), rule))
    }
}

/// The reply to OPEN READ, or (with `size_bytes` = space left) OPEN APPEND DATA.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OpenReply {
    /// The file handle.
    pub handle: u8,
    /// File size (OPEN READ) or space still available (OPEN APPEND DATA), bytes.
    pub size_bytes: u32,
}

impl OpenReply {
    /// Decodes an OPEN READ or OPEN APPEND DATA reply (8 bytes).
    pub fn decode_reply(opcode: u8, reply: &[u8]) -> Result<OpenReply, ProtocolError> {
        only_opcodes(
            opcode,
            &[opcode::OPEN_READ, opcode::OPEN_APPEND_DATA],
            "OPEN READ or OPEN APPEND DATA (0x80, 0x8C)",
        )?;
        let b = check_reply(opcode, reply)?;
        Ok(OpenReply {
            handle: b[3],
            size_bytes: u32_at(b, 4),
        })
    }
}

/// The reply to READ.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReadReply {
    /// The file handle.
    pub handle: u8,
    /// The count field: the firmware echoes the *requested* count here.
    pub requested_count: u16,
    /// The data actually in the reply (its length is the real count).
    pub data: Vec<u8>,
}

impl ReadReply {
    /// Decodes a READ reply (6 + n bytes). The data is what the telegram carries, never more
    /// than the echoed count.
    pub fn decode_reply(reply: &[u8]) -> Result<ReadReply, ProtocolError> {
        let b = check_reply(opcode::READ, reply)?;
        let requested_count = u16_at(b, 4);
        let data = &b[READ_REPLY_HEADER_LEN..];
        let n = data.len().min(usize::from(requested_count));
        Ok(ReadReply {
            handle: b[3],
            requested_count,
            data: data[..n].to_vec(),
        })
    }
}

/// The reply to WRITE.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriteReply {
    /// The file handle.
    pub handle: u8,
    /// Bytes written.
    pub written_bytes: u16,
}

impl WriteReply {
    /// Decodes a WRITE reply (6 bytes).
    pub fn decode_reply(reply: &[u8]) -> Result<WriteReply, ProtocolError> {
        let b = check_reply(opcode::WRITE, reply)?;
        Ok(WriteReply {
            handle: b[3],
            written_bytes: u16_at(b, 4),
        })
    }
}

/// The reply to FIND FIRST or FIND NEXT: one file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FindResult {
    /// The search handle (CLOSE it when done).
    pub handle: u8,
    /// The file name.
    pub name: String,
    /// The file size, bytes.
    pub size_bytes: u32,
}

impl FindResult {
    /// Decodes a FIND FIRST or FIND NEXT reply (28 bytes).
    pub fn decode_reply(opcode: u8, reply: &[u8]) -> Result<FindResult, ProtocolError> {
        only_opcodes(
            opcode,
            &[opcode::FIND_FIRST, opcode::FIND_NEXT],
            "FIND FIRST or FIND NEXT (0x86, 0x87)",
        )?;
        let b = check_reply(opcode, reply)?;
        Ok(FindResult {
            handle: b[3],
            name: name_at(&b[4..24]),
            size_bytes: u32_at(b, 24),
        })
    }

    /// The 25-byte payload after `02 86/87 status` (the name is cut to 19 characters).
    pub fn to_payload(&self) -> Vec<u8> {
        let mut p = vec![0u8; 25];
        p[0] = self.handle;
        let name = self.name.as_bytes();
        let n = name.len().min(FILENAME_FIELD_LEN - 1);
        p[1..1 + n].copy_from_slice(&name[..n]);
        p[21..25].copy_from_slice(&self.size_bytes.to_le_bytes());
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn name20(name: &str) -> Vec<u8> {
        let mut v = name.as_bytes().to_vec();
        v.resize(20, 0);
        v
    }

    #[test]
    fn set_output_state_layout() {
        let cmd = Command::SetOutputState(OutputSettings {
            port: 2,
            power_pct: -75,
            mode: OutputMode::MOTOR_ON | OutputMode::REGULATED,
            regulation_mode: RegulationMode::MotorSpeed,
            turn_ratio_pct: 50,
            run_state: RunState::Running,
            tacho_limit_deg: 360,
        });
        assert_eq!(
            cmd.encode(true).unwrap(),
            vec![0x00, 0x04, 0x02, 0xB5, 0x05, 0x01, 0x32, 0x20, 0x68, 0x01, 0x00, 0x00]
        );
        assert_eq!(cmd.encode(false).unwrap()[0], 0x80);
        let all = Command::SetOutputState(OutputSettings::coast(ALL_OUTPUTS));
        assert_eq!(
            all.encode(false).unwrap(),
            vec![0x80, 0x04, 0xFF, 0, 0, 0, 0, 0, 0, 0, 0, 0]
        );
    }

    #[test]
    fn small_direct_layouts() {
        let cases: Vec<(Command, Vec<u8>)> = vec![
            (
                Command::PlayTone {
                    frequency_hz: 440,
                    duration_ms: 1000,
                },
                vec![0x00, 0x03, 0xB8, 0x01, 0xE8, 0x03],
            ),
            (
                Command::SetInputMode {
                    port: 1,
                    sensor_type: SensorType::LowSpeed9V,
                    sensor_mode: SensorMode::Boolean,
                    slope: 3,
                },
                vec![0x00, 0x05, 0x01, 0x0B, 0x23],
            ),
            (Command::GetOutputState { port: 0 }, vec![0x00, 0x06, 0x00]),
            (Command::GetInputValues { port: 3 }, vec![0x00, 0x07, 0x03]),
            (
                Command::ResetInputScaledValue { port: 2 },
                vec![0x00, 0x08, 0x02],
            ),
            (
                Command::ResetMotorPosition {
                    port: 1,
                    relative: true,
                },
                vec![0x00, 0x0A, 0x01, 0x01],
            ),
            (Command::GetBatteryLevel, vec![0x00, 0x0B]),
            (Command::StopSoundPlayback, vec![0x00, 0x0C]),
            (Command::KeepAlive, vec![0x00, 0x0D]),
            (Command::LsGetStatus { port: 0 }, vec![0x00, 0x0E, 0x00]),
            (
                Command::LsWrite {
                    port: 1,
                    tx: vec![0x02, 0x42],
                    rx_len: 6,
                },
                vec![0x00, 0x0F, 0x01, 0x02, 0x06, 0x02, 0x42],
            ),
            (Command::LsRead { port: 1 }, vec![0x00, 0x10, 0x01]),
            (Command::GetCurrentProgramName, vec![0x00, 0x11]),
            (
                Command::MessageRead {
                    remote_inbox: 10,
                    local_inbox: 0,
                    remove: true,
                },
                vec![0x00, 0x13, 0x0A, 0x00, 0x01],
            ),
            (
                Command::MessageWrite {
                    inbox: 1,
                    message: b"hi".to_vec(),
                },
                vec![0x00, 0x09, 0x01, 0x03, b'h', b'i', 0x00],
            ),
            (Command::StopProgram, vec![0x00, 0x01]),
        ];
        for (cmd, want) in cases {
            let got = cmd.encode(true).unwrap();
            assert_eq!(got, want, "{cmd:?}");
            assert_eq!(direct_request_len(&got), Some(got.len()), "{cmd:?}");
        }
    }

    #[test]
    fn filename_layouts() {
        let mut want = vec![0x00, 0x00];
        want.extend(name20("balance.rxe"));
        let start = Command::StartProgram {
            name: "balance.rxe".into(),
        };
        assert_eq!(start.encode(true).unwrap(), want);
        assert_eq!(direct_request_len(&want), Some(22));

        let mut want = vec![0x80, 0x02, 0x01];
        want.extend(name20("! Startup.rso"));
        let snd = Command::PlaySoundFile {
            looping: true,
            name: "! Startup.rso".into(),
        };
        assert_eq!(snd.encode(false).unwrap(), want);
        assert_eq!(direct_request_len(&want), Some(23));

        let mut want = vec![0x01, 0x81];
        want.extend(name20("prog.rxe"));
        want.extend_from_slice(&[0x10, 0x27, 0x00, 0x00]);
        let ow = Command::OpenWrite {
            name: "prog.rxe".into(),
            size_bytes: 10_000,
        };
        assert_eq!(ow.encode(true).unwrap(), want);
        assert_eq!(direct_request_len(&want), None);

        let mut want = vec![0x01, 0x86];
        want.extend(name20("*.*"));
        let ff = Command::FindFirst {
            pattern: "*.*".into(),
        };
        assert_eq!(ff.encode(true).unwrap(), want);

        // A 19-character name fills the field but for the final NUL.
        let nineteen = "abcdefghijklmno.rxe";
        let mut want = vec![0x01, 0x80];
        want.extend_from_slice(nineteen.as_bytes());
        want.push(0);
        let or = Command::OpenRead {
            name: nineteen.into(),
        };
        assert_eq!(or.encode(true).unwrap(), want);
    }

    #[test]
    fn system_layouts() {
        let cases: Vec<(Command, Vec<u8>)> = vec![
            (
                Command::Read {
                    handle: 3,
                    count: 58,
                },
                vec![0x01, 0x82, 0x03, 0x3A, 0x00],
            ),
            (
                Command::Write {
                    handle: 3,
                    data: vec![9, 8, 7],
                },
                vec![0x01, 0x83, 0x03, 9, 8, 7],
            ),
            (Command::Close { handle: 3 }, vec![0x01, 0x84, 0x03]),
            (Command::FindNext { handle: 4 }, vec![0x01, 0x87, 0x04]),
            (Command::GetFirmwareVersion, vec![0x01, 0x88]),
            (Command::GetBtAddress, vec![0x01, 0x9A]),
            (Command::GetDeviceInfo, vec![0x01, 0x9B]),
            (Command::DeleteUserFlash, vec![0x01, 0xA0]),
        ];
        for (cmd, want) in cases {
            assert_eq!(cmd.encode(true).unwrap(), want, "{cmd:?}");
            let mut no_reply = want.clone();
            no_reply[0] = 0x81;
            assert_eq!(cmd.encode(false).unwrap(), no_reply, "{cmd:?}");
        }
        let mut want = vec![0x01, 0x98];
        want.extend_from_slice(b"NXT\0\0\0\0\0\0\0\0\0\0\0\0\0");
        let name = Command::SetBrickName { name: "NXT".into() };
        assert_eq!(name.encode(true).unwrap(), want);
        for (cmd, op) in [
            (
                Command::OpenWriteLinear {
                    name: "a.rxe".into(),
                    size_bytes: 1,
                },
                0x89,
            ),
            (
                Command::OpenWriteData {
                    name: "a.dat".into(),
                    size_bytes: 1,
                },
                0x8B,
            ),
            (
                Command::OpenAppendData {
                    name: "a.dat".into(),
                },
                0x8C,
            ),
            (
                Command::Delete {
                    name: "a.dat".into(),
                },
                0x85,
            ),
        ] {
            let t = cmd.encode(true).unwrap();
            assert_eq!(&t[..2], &[0x01, op]);
            assert_eq!(&t[2..4], b"a.");
            assert_eq!(t.len(), if op == 0x89 || op == 0x8B { 26 } else { 22 });
        }
    }

    #[test]
    fn bad_arguments_name_the_field() {
        let bad = |cmd: Command, field: &str| match cmd.encode(true) {
            Err(ProtocolError::BadArgument { field: f, .. }) => assert_eq!(f, field, "{cmd:?}"),
            other => panic!("{cmd:?} gave {other:?}"),
        };
        bad(
            Command::OpenRead {
                name: "abcdefghijklmnop.rxe".into(),
            },
            "name",
        );
        bad(Command::OpenRead { name: "".into() }, "name");
        bad(
            Command::OpenRead {
                name: "größe.txt".into(),
            },
            "name",
        );
        bad(
            Command::Delete {
                name: "a\0b".into(),
            },
            "name",
        );
        bad(
            Command::FindFirst {
                pattern: "x".repeat(20),
            },
            "pattern",
        );
        bad(
            Command::SetBrickName {
                name: "sixteen_chars_xx".into(),
            },
            "name",
        );
        bad(
            Command::MessageWrite {
                inbox: 0,
                message: vec![b'x'; 59],
            },
            "message",
        );
        bad(
            Command::MessageWrite {
                inbox: 20,
                message: vec![],
            },
            "inbox",
        );
        bad(
            Command::MessageRead {
                remote_inbox: 20,
                local_inbox: 0,
                remove: false,
            },
            "remote_inbox",
        );
        bad(
            Command::LsWrite {
                port: 0,
                tx: vec![0; 17],
                rx_len: 0,
            },
            "tx",
        );
        bad(
            Command::LsWrite {
                port: 0,
                tx: vec![],
                rx_len: 0,
            },
            "tx",
        );
        bad(
            Command::LsWrite {
                port: 0,
                tx: vec![2],
                rx_len: 17,
            },
            "rx_len",
        );
        bad(
            Command::LsWrite {
                port: 4,
                tx: vec![2],
                rx_len: 1,
            },
            "port",
        );
        bad(Command::GetOutputState { port: 3 }, "port");
        bad(Command::GetOutputState { port: 0xFF }, "port");
        bad(Command::GetInputValues { port: 4 }, "port");
        let mut s = OutputSettings::run(0, -101);
        bad(Command::SetOutputState(s), "power_pct");
        s.power_pct = 0;
        s.turn_ratio_pct = 101;
        bad(Command::SetOutputState(s), "turn_ratio_pct");
        bad(Command::SetOutputState(OutputSettings::run(3, 10)), "port");
        bad(
            Command::SetInputMode {
                port: 0,
                sensor_type: SensorType::Switch,
                sensor_mode: SensorMode::Raw,
                slope: 32,
            },
            "slope",
        );
        bad(
            Command::Write {
                handle: 0,
                data: vec![],
            },
            "data",
        );
        // A 58-byte message is the longest allowed.
        let ok = Command::MessageWrite {
            inbox: 19,
            message: vec![b'x'; 58],
        };
        let t = ok.encode(true).unwrap();
        assert_eq!((t.len(), t[3]), (63, 59));
        assert_eq!(direct_request_len(&t), Some(63));
        let msg = ProtocolError::BadArgument {
            field: "power_pct",
            value: "101".into(),
            rule: "must be -100..=100",
        };
        assert_eq!(
            msg.to_string(),
            "bad argument power_pct = 101: must be -100..=100"
        );
    }

    #[test]
    fn firmware_version_decodes_minor_first() {
        let v = FirmwareVersion::decode_reply(&[0x02, 0x88, 0x00, 0x01, 0x02, 0x03, 0x04]).unwrap();
        assert_eq!((v.protocol_major, v.protocol_minor), (2, 1));
        assert_eq!((v.firmware_major, v.firmware_minor), (4, 3));
        assert_eq!(v.protocol().to_string(), "2.1");
        assert_eq!(v.firmware().to_string(), "4.3");
        let stock =
            FirmwareVersion::decode_reply(&[0x02, 0x88, 0x00, 0x7C, 0x01, 0x1D, 0x01]).unwrap();
        assert_eq!(stock.to_string(), "firmware 1.29, protocol 1.124");
        assert_eq!(
            reply_telegram(0x88, BrickStatus::Success, &stock.to_payload()),
            vec![0x02, 0x88, 0x00, 0x7C, 0x01, 0x1D, 0x01]
        );
    }

    #[test]
    fn accelerometer_ls_read() {
        let mut r = vec![0x02, 0x10, 0x00, 0x06, 0x12, 0x23, 0xCE, 0x03, 0x00, 0x02];
        r.resize(20, 0);
        let data = decode_ls_read(&r).unwrap();
        assert_eq!(data, vec![0x12, 0x23, 0xCE, 0x03, 0x00, 0x02]);
        // (signed upper << 2) | lower gives the nxt-python test values.
        let axis = |hi: u8, lo: u8| (i16::from(hi as i8) << 2) | i16::from(lo & 3);
        assert_eq!(
            (
                axis(data[0], data[3]),
                axis(data[1], data[4]),
                axis(data[2], data[5])
            ),
            (75, 140, -198)
        );
        let mut bad = r.clone();
        bad[3] = 17;
        assert!(matches!(
            decode_ls_read(&bad),
            Err(ProtocolError::BadReplyField { field: "count", .. })
        ));
        assert_eq!(decode_ls_status(&[0x02, 0x0E, 0x00, 0x06]).unwrap(), 6);
        assert_eq!(
            decode_ls_status(&[0x02, 0x0E, 0x20, 0x00]),
            Err(ProtocolError::Status(BrickStatus::Pending))
        );
    }

    #[test]
    fn output_state_round_trip() {
        let s = OutputState {
            port: 1,
            power_pct: -40,
            mode: OutputMode::MOTOR_ON | OutputMode::BRAKE,
            regulation_mode: RegulationMode::MotorSync,
            turn_ratio_pct: -100,
            run_state: RunState::RampDown,
            tacho_limit_deg: 720,
            tacho_count_deg: -5,
            block_tacho_count_deg: 123_456,
            rotation_count_deg: -123_456,
        };
        let r = reply_telegram(0x06, BrickStatus::Success, &s.to_payload());
        assert_eq!(r.len(), 25);
        assert_eq!(
            &r[..9],
            &[0x02, 0x06, 0x00, 1, 0xD8, 0x03, 0x02, 0x9C, 0x40]
        );
        assert_eq!(&r[13..17], &[0xFB, 0xFF, 0xFF, 0xFF]);
        assert_eq!(OutputState::decode_reply(&r).unwrap(), s);
        assert!(s.mode.contains(OutputMode::BRAKE));
        assert!(!s.mode.contains(OutputMode::REGULATED));
    }

    #[test]
    fn input_values_round_trip() {
        let r = [
            0x02, 0x07, 0x00, 0x00, 0x01, 0x00, 0x06, 0x00, 0x58, 0x02, 0xB3, 0x01, 0xB3, 0x01,
            0xB3, 0x01,
        ];
        let v = InputValues::decode_reply(&r).unwrap();
        assert_eq!(v.raw_adc, 600);
        assert_eq!(v.normalized, 435);
        assert_eq!(v.scaled, 435);
        assert!(v.valid && !v.calibrated);
        assert_eq!(v.sensor_type, SensorType::LightInactive);
        assert_eq!(v.sensor_mode, SensorMode::Raw);
        assert_eq!(
            reply_telegram(0x07, BrickStatus::Success, &v.to_payload()),
            r.to_vec()
        );
    }

    #[test]
    fn device_info_and_address() {
        let mut r = vec![0x02, 0x9B, 0x00];
        r.extend_from_slice(b"NXT\0\0\0\0\0\0\0\0\0\0\0\0");
        r.extend_from_slice(&[0x00, 0x16, 0x53, 0x01, 0xE2, 0xCB, 0x00]);
        r.extend_from_slice(&[0, 0, 0, 0]);
        r.extend_from_slice(&52_000u32.to_le_bytes());
        let d = DeviceInfo::decode_reply(&r).unwrap();
        assert_eq!(d.name, "NXT");
        assert_eq!(d.bluetooth_address_string(), "00:16:53:01:E2:CB");
        assert_eq!(d.free_flash_bytes, 52_000);
        assert_eq!(
            reply_telegram(0x9B, BrickStatus::Success, &d.to_payload()),
            r
        );
        assert_eq!(format_bt_address(&[1, 2, 3, 4, 5, 6]), "01:02:03:04:05:06");
        let a = decode_bt_address(&[0x02, 0x9A, 0x00, 1, 2, 3, 4, 5, 6, 0]).unwrap();
        assert_eq!(a, [1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn file_replies() {
        let f = FindResult {
            handle: 2,
            name: "balance.rxe".into(),
            size_bytes: 4096,
        };
        let r = reply_telegram(0x86, BrickStatus::Success, &f.to_payload());
        assert_eq!(r.len(), 28);
        assert_eq!(FindResult::decode_reply(0x86, &r).unwrap(), f);
        assert!(matches!(
            FindResult::decode_reply(0x87, &r),
            Err(ProtocolError::WrongOpcode {
                expected: 0x87,
                got: 0x86
            })
        ));
        let o = OpenReply::decode_reply(0x80, &[0x02, 0x80, 0x00, 5, 0x00, 0x01, 0, 0]).unwrap();
        assert_eq!((o.handle, o.size_bytes), (5, 256));
        assert_eq!(decode_handle(0x81, &[0x02, 0x81, 0x00, 7]).unwrap(), 7);
        let w = WriteReply::decode_reply(&[0x02, 0x83, 0x00, 7, 61, 0]).unwrap();
        assert_eq!(w.written_bytes, 61);
        let rd = ReadReply::decode_reply(&[0x02, 0x82, 0x00, 1, 3, 0, 0xAA, 0xBB, 0xCC]).unwrap();
        assert_eq!(rd.data, vec![0xAA, 0xBB, 0xCC]);
        // The data is never taken past the echoed count.
        let rd = ReadReply::decode_reply(&[0x02, 0x82, 0x00, 1, 2, 0, 0xAA, 0xBB, 0xCC]).unwrap();
        assert_eq!(rd.data, vec![0xAA, 0xBB]);
        assert!(matches!(
            ReadReply::decode_reply(&[0x02, 0x82, 0x00, 1, 2]),
            Err(ProtocolError::Malformed {
                expected_len: 6,
                got_len: 5
            })
        ));
        let mut del = vec![0x02, 0x85, 0x00];
        del.extend(name20("x.rxe"));
        assert_eq!(decode_delete(&del).unwrap(), "x.rxe");
        let mut prog = vec![0x02, 0x11, 0x00];
        prog.extend(name20("balance.rxe"));
        assert_eq!(decode_program_name(&prog).unwrap(), "balance.rxe");
    }

    #[test]
    fn message_read_reply() {
        let mut r = vec![0x02, 0x13, 0x00, 0x01, 0x04, b'a', b'b', b'c', 0x00];
        r.resize(64, 0);
        let m = MessageReadReply::decode_reply(&r).unwrap();
        assert_eq!((m.local_inbox, m.message), (1, b"abc".to_vec()));
        r[4] = 60;
        assert!(matches!(
            MessageReadReply::decode_reply(&r),
            Err(ProtocolError::BadReplyField { field: "size", .. })
        ));
        let mut empty = vec![0x02, 0x13, 0x40];
        empty.resize(64, 0);
        assert_eq!(
            MessageReadReply::decode_reply(&empty),
            Err(ProtocolError::Status(BrickStatus::EmptyMailbox))
        );
    }

    #[test]
    fn reply_validation_faults() {
        // Wrong type byte.
        assert_eq!(
            decode_battery_mv(&[0x01, 0x0B, 0x00, 0x00, 0x1F]),
            Err(ProtocolError::WrongReplyType { got: 0x01 })
        );
        // Wrong opcode echo.
        assert_eq!(
            decode_battery_mv(&[0x02, 0x0C, 0x00, 0x00, 0x1F]),
            Err(ProtocolError::WrongOpcode {
                expected: 0x0B,
                got: 0x0C
            })
        );
        // Short and long replies.
        assert_eq!(
            decode_battery_mv(&[0x02, 0x0B, 0x00, 0x00]),
            Err(ProtocolError::Malformed {
                expected_len: 5,
                got_len: 4
            })
        );
        assert_eq!(
            decode_battery_mv(&[0x02, 0x0B, 0x00, 0x00, 0x1F, 0x00]),
            Err(ProtocolError::Malformed {
                expected_len: 5,
                got_len: 6
            })
        );
        assert_eq!(
            decode_battery_mv(&[0x02]),
            Err(ProtocolError::Malformed {
                expected_len: 5,
                got_len: 1
            })
        );
        assert_eq!(
            decode_battery_mv(&[]),
            Err(ProtocolError::Malformed {
                expected_len: 5,
                got_len: 0
            })
        );
        // Error status wins over the length (a short error reply still reports its status).
        assert_eq!(
            decode_empty_reply(0x00, &[0x02, 0x00, 0xC0]),
            Err(ProtocolError::Status(BrickStatus::IllegalValue))
        );
        assert_eq!(
            OpenReply::decode_reply(0x80, &[0x02, 0x80, 0x87]),
            Err(ProtocolError::Status(BrickStatus::FileNotFound))
        );
        assert_eq!(
            decode_battery_mv(&[0x02, 0x0B, 0x00, 0x2C, 0x1F]),
            Ok(0x1F2C)
        );
        assert_eq!(
            decode_keep_alive_ms(&[0x02, 0x0D, 0x00, 0x60, 0xEA, 0, 0]),
            Ok(60_000)
        );
        let err = ProtocolError::Status(BrickStatus::FileNotFound);
        assert_eq!(err.to_string(), "the brick reported: file not found (0x87)");
    }

    #[test]
    fn every_status_code_maps_and_round_trips() {
        let table: &[(u8, BrickStatus, &str)] = &[
            (0x00, BrickStatus::Success, "success"),
            (0x10, BrickStatus::BufferWrap, "datalog buffer wrapped"),
            (
                0x20,
                BrickStatus::Pending,
                "pending communication transaction in progress",
            ),
            (
                0x40,
                BrickStatus::EmptyMailbox,
                "specified mailbox queue is empty",
            ),
            (0x81, BrickStatus::NoMoreHandles, "no more handles"),
            (0x82, BrickStatus::NoSpace, "no space"),
            (0x83, BrickStatus::NoMoreFiles, "no more files"),
            (0x84, BrickStatus::EndOfFileExpected, "end of file expected"),
            (0x85, BrickStatus::EndOfFile, "end of file"),
            (0x86, BrickStatus::NotLinearFile, "not a linear file"),
            (0x87, BrickStatus::FileNotFound, "file not found"),
            (
                0x88,
                BrickStatus::HandleAlreadyClosed,
                "handle already closed",
            ),
            (0x89, BrickStatus::NoLinearSpace, "no linear space"),
            (0x8A, BrickStatus::UndefinedError, "undefined error"),
            (0x8B, BrickStatus::FileBusy, "file is busy"),
            (0x8C, BrickStatus::NoWriteBuffers, "no write buffers"),
            (0x8D, BrickStatus::AppendNotPossible, "append not possible"),
            (0x8E, BrickStatus::FileFull, "file is full"),
            (0x8F, BrickStatus::FileExists, "file exists"),
            (0x90, BrickStatus::ModuleNotFound, "module not found"),
            (0x91, BrickStatus::OutOfBoundary, "out of boundary"),
            (0x92, BrickStatus::IllegalFileName, "illegal file name"),
            (0x93, BrickStatus::IllegalHandle, "illegal handle"),
            (0x94, BrickStatus::BtBusy, "Bluetooth busy"),
            (0x95, BrickStatus::BtConnectFail, "Bluetooth connect failed"),
            (0x96, BrickStatus::BtTimeout, "Bluetooth timeout"),
            (
                0x97,
                BrickStatus::FileTransferTimeout,
                "file-transfer timeout",
            ),
            (
                0x98,
                BrickStatus::FileTransferDestinationExists,
                "file-transfer destination exists",
            ),
            (
                0x99,
                BrickStatus::FileTransferSourceMissing,
                "file-transfer source missing",
            ),
            (
                0x9A,
                BrickStatus::FileTransferStreamError,
                "file-transfer stream error",
            ),
            (
                0x9B,
                BrickStatus::FileTransferCloseError,
                "file-transfer close error",
            ),
            (
                0xBD,
                BrickStatus::RequestFailed,
                "request failed (e.g. specified file not found)",
            ),
            (0xBE, BrickStatus::UnknownCommand, "unknown command opcode"),
            (0xBF, BrickStatus::InsanePacket, "insane packet"),
            (
                0xC0,
                BrickStatus::IllegalValue,
                "data contains out-of-range values",
            ),
            (0xDD, BrickStatus::CommBusError, "communication bus error"),
            (
                0xDE,
                BrickStatus::CommBufferFull,
                "no free memory in communication buffer",
            ),
            (
                0xDF,
                BrickStatus::ChannelInvalid,
                "specified channel/connection is not valid",
            ),
            (
                0xE0,
                BrickStatus::ChannelNotReady,
                "specified channel/connection not configured or busy",
            ),
            (0xEC, BrickStatus::NoActiveProgram, "no active program"),
            (0xED, BrickStatus::IllegalSize, "illegal size specified"),
            (
                0xEE,
                BrickStatus::IllegalMailbox,
                "illegal mailbox queue ID specified",
            ),
            (
                0xEF,
                BrickStatus::InvalidField,
                "attempted to access invalid field of a structure",
            ),
            (0xF0, BrickStatus::BadPort, "bad input or output specified"),
            (0xFA, BrickStatus::BadPointer, "bad pointer"),
            (
                0xFB,
                BrickStatus::OutOfMemory,
                "insufficient memory available",
            ),
            (
                0xFC,
                BrickStatus::VersionMismatch,
                "version mismatch between firmware and compiler",
            ),
            (0xFD, BrickStatus::MalformedFile, "malformed file contents"),
            (
                0xFE,
                BrickStatus::IllegalInstruction,
                "illegal bytecode instruction",
            ),
            (0xFF, BrickStatus::BadArguments, "bad arguments"),
        ];
        for &(code, status, text) in table {
            assert_eq!(BrickStatus::from_byte(code), status);
            assert_eq!(BrickStatus::from(code), status);
            assert_eq!(status.code(), code);
            assert_eq!(status.meaning(), text);
            assert_eq!(status.to_string(), format!("{text} (0x{code:02X})"));
        }
        let known: Vec<u8> = table.iter().map(|t| t.0).collect();
        for code in 0..=255u8 {
            let s = BrickStatus::from_byte(code);
            assert_eq!(s.code(), code);
            if !known.contains(&code) {
                assert_eq!(s, BrickStatus::Unknown(code));
                assert_eq!(s.to_string(), format!("unknown status (0x{code:02X})"));
            }
        }
    }

    #[test]
    fn enums_round_trip_with_unknown_fallbacks() {
        for b in 0..=255u8 {
            assert_eq!(RegulationMode::from_byte(b).to_byte(), b);
            assert_eq!(RunState::from_byte(b).to_byte(), b);
            assert_eq!(SensorType::from_byte(b).to_byte(), b);
            assert_eq!(SensorMode::from_byte(b).to_byte(), b & 0xE0);
        }
        assert_eq!(SensorType::from_byte(0x0B), SensorType::LowSpeed9V);
        assert_eq!(SensorType::from_byte(0x13), SensorType::Unknown(0x13));
        assert_eq!(RunState::from_byte(0x20), RunState::Running);
        assert_eq!(RegulationMode::from_byte(3), RegulationMode::Unknown(3));
        assert_eq!(SensorMode::from_byte(0xA5), SensorMode::Celsius);
    }

    #[test]
    fn request_lengths_for_splitting() {
        assert_eq!(
            direct_request_len(&[0x80, 0x03, 1, 2, 3, 4, 0x00, 0x0B]),
            Some(6)
        );
        assert_eq!(direct_request_len(&[0x00, 0x0F, 0x00, 0x02]), Some(7));
        assert_eq!(direct_request_len(&[0x00, 0x0F, 0x00]), None);
        assert_eq!(direct_request_len(&[0x80, 0x09, 0x00]), None);
        assert_eq!(direct_request_len(&[0x80, 0x09, 0x00, 0x03]), Some(7));
        assert_eq!(direct_request_len(&[0x01, 0x88]), None);
        assert_eq!(direct_request_len(&[0x00, 0x12]), None);
        assert_eq!(direct_request_len(&[0x00]), None);
        assert_eq!(direct_request_len(&[]), None);
        assert!(wants_reply(&[0x00, 0x0B]));
        assert!(wants_reply(&[0x01, 0x88]));
        assert!(!wants_reply(&[0x80, 0x03]));
        assert!(!wants_reply(&[0x81, 0x83]));
        assert!(!wants_reply(&[0x02, 0x13]));
        assert!(!wants_reply(&[]));
    }

    #[test]
    fn requests_decode_back_to_commands() {
        let cmds = vec![
            Command::StartProgram {
                name: "b.rxe".into(),
            },
            Command::StopProgram,
            Command::PlaySoundFile {
                looping: false,
                name: "s.rso".into(),
            },
            Command::PlayTone {
                frequency_hz: 300,
                duration_ms: 50,
            },
            Command::SetOutputState(OutputSettings::brake(ALL_OUTPUTS)),
            Command::SetInputMode {
                port: 3,
                sensor_type: SensorType::Custom,
                sensor_mode: SensorMode::Raw,
                slope: 0,
            },
            Command::GetOutputState { port: 2 },
            Command::GetInputValues { port: 1 },
            Command::ResetInputScaledValue { port: 0 },
            Command::MessageWrite {
                inbox: 5,
                message: b"go".to_vec(),
            },
            Command::ResetMotorPosition {
                port: 0,
                relative: false,
            },
            Command::GetBatteryLevel,
            Command::StopSoundPlayback,
            Command::KeepAlive,
            Command::LsGetStatus { port: 0 },
            Command::LsWrite {
                port: 0,
                tx: vec![2, 0x42],
                rx_len: 6,
            },
            Command::LsRead { port: 0 },
            Command::GetCurrentProgramName,
            Command::MessageRead {
                remote_inbox: 12,
                local_inbox: 2,
                remove: true,
            },
            Command::OpenRead { name: "a".into() },
            Command::OpenWrite {
                name: "a".into(),
                size_bytes: 9,
            },
            Command::Read {
                handle: 1,
                count: 58,
            },
            Command::Write {
                handle: 1,
                data: vec![1, 2],
            },
            Command::Close { handle: 1 },
            Command::Delete { name: "a".into() },
            Command::FindFirst {
                pattern: "*.*".into(),
            },
            Command::FindNext { handle: 1 },
            Command::GetFirmwareVersion,
            Command::OpenWriteLinear {
                name: "a".into(),
                size_bytes: 9,
            },
            Command::OpenWriteData {
                name: "a".into(),
                size_bytes: 9,
            },
            Command::OpenAppendData { name: "a".into() },
            Command::SetBrickName { name: "NXT".into() },
            Command::GetBtAddress,
            Command::GetDeviceInfo,
            Command::DeleteUserFlash,
        ];
        for cmd in cmds {
            for reply_wanted in [true, false] {
                let t = cmd.encode(reply_wanted).unwrap();
                assert_eq!(
                    Command::decode_request(&t).unwrap(),
                    (cmd.clone(), reply_wanted),
                    "{t:02X?}"
                );
            }
        }
        // nxt-python's 15-byte brick-name field.
        let mut t = vec![0x01, 0x98];
        t.extend_from_slice(b"abc\0\0\0\0\0\0\0\0\0\0\0\0");
        assert_eq!(
            Command::decode_request(&t).unwrap().0,
            Command::SetBrickName { name: "abc".into() }
        );
    }

    #[test]
    fn bad_requests_are_refused() {
        assert!(matches!(
            Command::decode_request(&[0x00, 0x12]),
            Err(ProtocolError::UnknownCommand { opcode: 0x12, .. })
        ));
        assert!(matches!(
            Command::decode_request(&[0x01, 0x0B]),
            Err(ProtocolError::UnknownCommand { .. })
        ));
        assert!(matches!(
            Command::decode_request(&[0x05, 0x0B]),
            Err(ProtocolError::UnknownCommand { .. })
        ));
        assert_eq!(
            Command::decode_request(&[0x00, 0x03, 1, 2, 3]),
            Err(ProtocolError::Malformed {
                expected_len: 6,
                got_len: 5
            })
        );
        assert!(Command::decode_request(&[0x00]).is_err());
        assert!(matches!(
            Command::decode_request(&[0x00, 0x06, 7]),
            Err(ProtocolError::BadArgument { field: "port", .. })
        ));
        assert!(matches!(
            Command::decode_request(&[0x00, 0x09, 0, 2, b'x', b'y']),
            Err(ProtocolError::BadArgument {
                field: "message",
                ..
            })
        ));
        assert!(Command::decode_request(&[0x01, 0x83, 1]).is_err());
    }

    #[test]
    fn every_command_has_a_reply_length() {
        let cmds = [
            Command::StopProgram,
            Command::GetBatteryLevel,
            Command::KeepAlive,
            Command::GetCurrentProgramName,
            Command::GetFirmwareVersion,
            Command::GetBtAddress,
            Command::GetDeviceInfo,
            Command::DeleteUserFlash,
            Command::SetBrickName { name: "x".into() },
            Command::OpenAppendData { name: "x".into() },
        ];
        for c in cmds {
            assert!(expected_reply_len(c.opcode()).is_some(), "{c:?}");
        }
        assert_eq!(expected_reply_len(opcode::READ), None);
        assert!(Command::GetDeviceInfo.is_system());
        assert!(!Command::KeepAlive.is_system());
    }
}
