//! The IO map and the modules behind it: what the VM reads and writes outside its dataspace (the
//! input and output modules' fields, the battery, buttons, sound, the screen, files).
//!
//! [`Modules`] is the one implementation of the brick's output, input and file-system modules,
//! with the speaker's and the screen's logs; both the headless VM (`nxtbal vm run`, the tests)
//! and the virtual brick use it, so a program and the direct commands see the same fields. What
//! the modules sit in, the motors' shafts and what the sensors sense, is the [`World`]: the
//! virtual brick's bench or robot, or the [`HeadlessWorld`] (first-order motors, sensors with
//! constant raw values).
//!
//! Timing as in the firmware's 1 ms loop (`m_sched.c`): [`Io::frame`] runs the other modules
//! once per millisecond before the VM: encoders are published every 1 ms; the output module
//! applies the update flags that were set since the last frame, and the PWM reaches the
//! H-bridges on the next even frame; A/D values are latched on odd frames. So a power set takes
//! 1–3 ms to act and an analog reading is up to 2 ms old, whether a program or a direct command
//! set or reads it.

use super::display::{Screen, GLYPH_WIDTH, HEIGHT, TEXT_LINES, WIDTH};
use super::fs::{self, Flash, Status};
use super::input::InputPort;
pub use super::input::{normalize, scale};
use super::iomap::Images;
use super::output::{self, Motor, PortFields};
use super::rxe::TypeCode;
use super::sound::Sound;
use crate::model::motor::{Drive, MotorParams, MotorState};
use crate::nxt::protocol::BrickStatus;
use std::collections::{BTreeMap, VecDeque};

/// Input fields per port (`IO_IN_FPP`), with their types.
pub const INPUT_FIELDS: [(&str, TypeCode); 6] = [
    ("Type", TypeCode::UByte),
    ("InputMode", TypeCode::UByte),
    ("RawValue", TypeCode::UWord),
    ("NormalizedValue", TypeCode::UWord),
    ("ScaledValue", TypeCode::SWord),
    ("InvalidData", TypeCode::UByte),
];

/// Output fields per port (`IO_OUT_FPP` = 18 in NXT Improved Firmware 1.29; LEGO's 1.29 has
/// the first 15), with their types.
pub const OUTPUT_FIELDS: [(&str, TypeCode); 18] = [
    ("UpdateFlags", TypeCode::UByte),
    ("OutputMode", TypeCode::UByte),
    ("Power", TypeCode::SByte),
    ("ActualSpeed", TypeCode::SByte),
    ("TachoCount", TypeCode::SLong),
    ("TachoLimit", TypeCode::ULong),
    ("RunState", TypeCode::UByte),
    ("TurnRatio", TypeCode::SByte),
    ("RegMode", TypeCode::UByte),
    ("Overload", TypeCode::UByte),
    ("RegPValue", TypeCode::UByte),
    ("RegIValue", TypeCode::UByte),
    ("RegDValue", TypeCode::UByte),
    ("BlockTachoCount", TypeCode::SLong),
    ("RotationCount", TypeCode::SLong),
    ("Options", TypeCode::UByte),
    ("MaxSpeed", TypeCode::SByte),
    ("MaxAcceleration", TypeCode::SByte),
];

/// Input ports.
pub const INPUT_PORTS: usize = 4;
/// Output ports.
pub const OUTPUT_PORTS: usize = 3;

/// Output field ids used by the output module.
#[allow(missing_docs)]
pub mod out_field {
    pub const UPDATE_FLAGS: usize = 0;
    pub const MODE: usize = 1;
    pub const POWER: usize = 2;
    pub const ACTUAL_SPEED: usize = 3;
    pub const TACHO_COUNT: usize = 4;
    pub const TACHO_LIMIT: usize = 5;
    pub const RUN_STATE: usize = 6;
    pub const OVERLOAD: usize = 9;
    pub const BLOCK_TACHO_COUNT: usize = 13;
    pub const ROTATION_COUNT: usize = 14;
}

/// What the output module has taken from a port's fields, as `c_output.c` does: UPDATE_SPEED
/// (0x02) takes the power and run state when the mode has MOTORON; UPDATE_MODE (0x01) takes the
/// brake bit and, without MOTORON, stops the motor; UPDATE_TACHO_LIMIT (0x04) takes the limit.
/// Fields written without their flag change nothing. Both IO maps (this headless world and the
/// virtual brick's) use it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TakenOutput {
    /// Brake (rather than float) when not driven.
    pub brake: bool,
    /// The run state taken (0: idle).
    pub run_state: u8,
    /// The power taken, %.
    pub power: i8,
    /// The tacho limit taken (0: none).
    pub tacho_limit: u32,
}

impl TakenOutput {
    /// The output module's pass over one port's update flags.
    pub fn update(&mut self, flags: u8, mode: u8, run_state: u8, power: i8, tacho_limit: u32) {
        if flags & 0x02 != 0 && mode & 0x01 != 0 {
            self.power = power;
            self.run_state = run_state;
        }
        if flags & 0x01 != 0 {
            self.brake = mode & 0x02 != 0;
            if mode & 0x01 == 0 {
                self.power = 0;
                self.run_state = 0;
            }
        }
        if flags & 0x04 != 0 {
            self.tacho_limit = tacho_limit;
        }
    }

    /// The ActualSpeed field while the H-bridge is driven (`driven`), else 0: unregulated, the
    /// stored speed byte itself, not clamped to ±100 (`d_output.c` dOutputSetSpeed sets
    /// MotorTargetSpeed = Speed, dOutputTachoLimitControl sets MotorActualSpeed =
    /// MotorTargetSpeed under REGSTATE_IDLE; `c_output.c` cOutputUpdateIomap copies it).
    pub fn actual_speed(&self, driven: bool) -> u32 {
        if driven {
            self.power as u8 as u32
        } else {
            0
        }
    }

    /// What the H-bridge is asked for: the power while running, else brake or float.
    pub fn drive(&self) -> Drive {
        if self.run_state != 0 {
            Drive::Power(f64::from(self.power.clamp(-100, 100)))
        } else if self.brake {
            Drive::Brake
        } else {
            Drive::Coast
        }
    }
}

/// Input field ids.
#[allow(missing_docs)]
pub mod in_field {
    pub const TYPE: usize = 0;
    pub const MODE: usize = 1;
    pub const RAW: usize = 2;
    pub const NORMALIZED: usize = 3;
    pub const SCALED: usize = 4;
    pub const INVALID: usize = 5;
    // Past INPUT_FIELDS: the IO map's fields no opcode names (IOMapRead/IOMapWrite only).
    pub const BOOLEAN: usize = 6;
    pub const CUSTOM_ZERO: usize = 7;
    pub const CUSTOM_PCT_FULL_SCALE: usize = 8;
    pub const CALIBRATION_STATE: usize = 9;
}

/// Output mode bit MOTORON.
pub const MOTORON: u8 = 0x01;
/// Run state idle.
pub const RUN_IDLE: u8 = 0x00;
/// Update flags the output module acts on (the counts' resets are 0x08, 0x20, 0x40).
pub const UPDATE_MODE: u8 = 0x01;
/// UPDATE_SPEED: take the power and the run state.
pub const UPDATE_SPEED: u8 = 0x02;
/// UPDATE_TACHO_LIMIT: take the limit.
pub const UPDATE_TACHO_LIMIT: u8 = 0x04;

/// Sensor type LOWSPEED (I2C).
pub const LOWSPEED: u8 = 0x0A;
/// Sensor type LOWSPEED_9V (I2C, powered).
pub const LOWSPEED_9V: u8 = 0x0B;

/// What the VM needs from the brick around it. Field values are raw bits of the field's width
/// (see [`INPUT_FIELDS`], [`OUTPUT_FIELDS`]); the VM does every conversion. The file calls
/// answer with the loader's status ([`fs::Status`], the brick's own status byte).
pub trait Io {
    /// The other modules' pass at the start of frame `tick_ms` (input, output, AVR exchange).
    fn frame(&mut self, tick_ms: u32);
    /// Resets motors and sensors as the firmware does when a program starts or stops.
    fn reset_devices(&mut self);
    /// An input field of a port (0..4).
    fn input(&self, port: usize, field: usize) -> u32;
    /// Writes an input field.
    fn set_input(&mut self, port: usize, field: usize, value: u32);
    /// An output field of a port (0..3).
    fn output(&self, port: usize, field: usize) -> u32;
    /// Writes an output field.
    fn set_output(&mut self, port: usize, field: usize, value: u32);
    /// Battery voltage, mV.
    fn battery_mv(&self) -> u16;
    /// Button state: (pressed, press count); `reset` clears the count after reading.
    fn button(&mut self, index: u8, reset: bool) -> (bool, u8);
    /// A tone was started.
    fn play_tone(&mut self, tick_ms: u32, frequency_hz: u16, duration_ms: u16, volume: u8);
    /// A sound file was asked for (SoundPlayFile): what would play, at what volume (0..=4).
    fn play_file(&mut self, tick_ms: u32, name: &str, looped: bool, volume: u8);
    /// Text drawn at pixel (x, y); `clear` = the clear-screen option.
    fn draw_text(&mut self, x: i16, y: i16, text: &str, clear: bool);
    /// The screen was cleared (DrawPoint/others with the clear option).
    fn clear_screen(&mut self);
    /// The display module's screen, for the drawing calls.
    fn display(&mut self) -> &mut Screen;
    /// Creates a data file of `size` bytes for writing: the handle.
    fn file_open_write(&mut self, name: &str, size: u32) -> Result<u8, Status>;
    /// Opens a file for reading: handle and length.
    fn file_open_read(&mut self, name: &str) -> Result<(u8, u32), Status>;
    /// Opens a file to append: handle and bytes still free.
    fn file_open_append(&mut self, name: &str) -> Result<(u8, u32), Status>;
    /// The lowest free file handle (`d_loader.c` dLoaderGetFreeHandle), if any.
    fn free_handle(&self) -> Option<u8>;
    /// A whole file's bytes, as OPENREADLINEAR maps them, if it is on the flash.
    fn file_data(&self, name: &str) -> Option<Vec<u8>>;
    /// Reads up to `len` bytes.
    fn file_read(&mut self, handle: u8, len: u32) -> (Status, Vec<u8>);
    /// Writes bytes: (status, bytes written).
    fn file_write(&mut self, handle: u8, bytes: &[u8]) -> (Status, u32);
    /// Closes a handle.
    fn file_close(&mut self, handle: u8) -> Status;
    /// Deletes a file.
    fn file_delete(&mut self, name: &str) -> Status;
    /// CommLSWrite: starts an I2C transaction on a port (bytes to send, bytes to read back);
    /// the firmware's result (0, or e.g. −32 channel not ready, −19 bad size, −35 bus error).
    fn ls_write(&mut self, port: usize, tx: &[u8], rx_len: u8) -> i8;
    /// CommLSCheckStatus: (0 done, 32 pending, or an error; bytes ready).
    fn ls_check_status(&mut self, port: usize) -> (i8, u8);
    /// CommLSRead: (result, the bytes read, at most `len`).
    fn ls_read(&mut self, port: usize, len: u8) -> (i8, Vec<u8>);
    /// Renames a file (FileRename).
    fn file_rename(&mut self, old: &str, new: &str) -> Status;
    /// The names of the files matching a pattern (ListFiles).
    fn list_files(&self, pattern: &str) -> Vec<String>;
    /// The sound module (`c_sound.c`): its IO map, run each frame.
    fn sound(&mut self) -> &mut Sound;
    /// The bytes of the modules' IO maps that no other part holds (IOMapRead/IOMapWrite).
    fn iomaps(&mut self) -> &mut Images;
    /// The loader's FreeUserFlash, bytes.
    fn free_user_flash(&self) -> u32;
}

/// The low-speed results of the firmware (`ERR_COMM_*`, `STAT_COMM_PENDING`).
pub const LS_BUS_ERROR: i8 = -35;
/// The port is not configured for I2C, or busy.
pub const LS_CHANNEL_NOT_READY: i8 = -32;
/// A transaction is still running.
pub const LS_PENDING: i8 = 32;
/// More than 16 bytes asked for.
pub const LS_INVALID_SIZE: i8 = -19;

/// What the modules sit in: the motors' shafts, what the sensors sense, the battery. The
/// modules step it between frames and read it at theirs.
pub trait World {
    /// Moves the world on by `dt_s` (at most 1 ms, within one frame) from `now_s`, the
    /// H-bridges doing `drives`.
    fn advance(&mut self, now_s: f64, dt_s: f64, drives: [Drive; OUTPUT_PORTS]);
    /// A motor's shaft angle now, deg (what its encoder counts).
    fn shaft_deg(&self, port: usize) -> f64;
    /// What the A/D converter reads now on an input port configured as `sensor_type`, 0..=1023.
    fn adc(&mut self, port: usize, sensor_type: u8, now_s: f64) -> u16;
    /// The battery, mV.
    fn battery_mv(&self) -> u16;
    /// The answer to an I2C transaction on a port (the bytes read back), or None when nothing
    /// answers (a bus error when it completes).
    fn i2c(&mut self, _port: usize, _tx: &[u8], _rx_len: usize) -> Option<Vec<u8>> {
        None
    }
    /// A program set a port's update flags (non-zero) while its fields ask the motor to run
    /// (`running`: MOTORON and a run state), at `now_s`.
    fn output_updated(&mut self, _port: usize, _running: bool, _now_s: f64) {}
}

/// One output port's IO map fields, as the output module keeps them.
#[derive(Debug, Clone, Copy, Default)]
pub struct Output {
    /// Power, %.
    pub power: i8,
    /// OutputMode.
    pub mode: u8,
    /// RegMode.
    pub regulation_mode: u8,
    /// TurnRatio.
    pub turn_ratio: i8,
    /// RunState.
    pub run_state: u8,
    /// TachoLimit.
    pub tacho_limit: u32,
    /// UpdateFlags.
    pub update_flags: u8,
    /// What the output module took from the fields.
    pub taken: TakenOutput,
    /// The firmware's regulation state of the motor (`d_output.c` MOTORDATA).
    pub motor: Motor,
    /// The encoder count the output module read last (whole degrees since power-on).
    pub read_count: i32,
    /// The fields the output module stores without acting on them (PID values, options...).
    pub other: [u32; 18],
    /// What the output module computed last frame, waiting for the next PWM send.
    pub pending: Option<Drive>,
    /// What the H-bridge does now.
    pub applied: Option<Drive>,
    /// The shaft angle the encoders published last, deg.
    pub published_deg: f64,
    /// Where TachoCount counts from, deg.
    pub tacho_zero_deg: f64,
    /// Where BlockTachoCount counts from, deg.
    pub block_zero_deg: f64,
    /// Where RotationCount counts from, deg.
    pub rotation_zero_deg: f64,
}

impl Output {
    /// The fields the output module reads when update flags are set.
    fn port_fields(&self) -> PortFields {
        PortFields {
            flags: self.update_flags,
            mode: self.mode,
            power: self.power,
            run_state: self.run_state,
            turn: self.turn_ratio,
            regulation_mode: self.regulation_mode,
            tacho_limit: self.tacho_limit,
            pid: [10, 11, 12].map(|f| self.other[f] as u8),
        }
    }

    /// What the output module sends the H-bridge this frame. When the program asks for
    /// speed regulation or a ramp, the firmware's PWM (ActualSpeed, `d_output.c`); otherwise
    /// the power the program set, as [`TakenOutput`] took it. (An idle motor's PWM tail, which
    /// the firmware sends in coast mode while ActualSpeed decays, is not sent: the motor
    /// models have no coast-mode PWM, and the motor coasts at once.)
    fn firmware_drive(&mut self, was_engaged: bool) -> Drive {
        let engaged = self.motor.engaged();
        if engaged || was_engaged {
            // cOutputUpdateIomap: the run state the firmware is in (RAMPUP, RUNNING, IDLE...).
            self.run_state = self.motor.run_state;
            self.taken.run_state = self.motor.run_state;
        }
        if !engaged {
            return self.taken.drive();
        }
        if self.motor.run_state == output::RUN_STATE_IDLE {
            if self.taken.brake {
                Drive::Brake
            } else {
                Drive::Coast
            }
        } else {
            Drive::Power(f64::from(self.motor.actual_speed.clamp(-100, 100)))
        }
    }

    /// What the H-bridge does.
    pub fn drive(&self) -> Drive {
        self.applied.unwrap_or(Drive::Coast)
    }

    /// A published count since `zero`, whole degrees.
    pub fn count(&self, zero: f64) -> i32 {
        (self.published_deg - zero).floor() as i32
    }
}

/// One port's I2C transaction.
#[derive(Debug, Clone, Default)]
pub struct LowSpeed {
    /// When the running transaction completes, s.
    pub done_at_s: f64,
    /// The bytes read back.
    pub data: Vec<u8>,
    /// Nothing answered.
    pub error: bool,
}

/// A sound file the program asked for (nothing plays: it is logged).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SoundFile {
    /// When, ms.
    pub tick_ms: u32,
    /// The file name as the program gave it.
    pub name: String,
    /// Played in a loop.
    pub looped: bool,
    /// Volume, 0..=4.
    pub volume: u8,
}

/// A tone played (by a program or PLAY TONE).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tone {
    /// When, ms.
    pub tick_ms: u32,
    /// Frequency, Hz.
    pub frequency_hz: u16,
    /// Duration, ms.
    pub duration_ms: u16,
}

/// How many drawn texts and sounds (tones, sound files) the modules keep; past it the oldest
/// go (a program that beeps in a loop must not grow a served brick for ever).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Kept {
    /// Texts drawn.
    pub texts: usize,
    /// Tones, and sound files.
    pub sounds: usize,
}

impl Kept {
    /// The virtual brick's: the last 64 texts and 256 sounds.
    pub const BRICK: Kept = Kept {
        texts: 64,
        sounds: 256,
    };
    /// A bounded run's: everything.
    pub const ALL: Kept = Kept {
        texts: usize::MAX,
        sounds: usize::MAX,
    };
}

/// One row of the IO-map trace of a headless run.
#[derive(Debug, Clone, PartialEq)]
pub struct IoSample {
    /// Milliseconds since the program started.
    pub t_ms: u32,
    /// Per output port: (Power field, applied power or None, TachoCount, RotationCount).
    pub outputs: [(i8, Option<i8>, i32, i32); OUTPUT_PORTS],
    /// Per input port: (Type, RawValue).
    pub inputs: [(u8, u16); INPUT_PORTS],
}

/// The brick's output, input and file-system modules, its speaker's and screen's logs, over a
/// [`World`] (see the module documentation). The clock is the modules': `now_s` moves with the
/// world's steps, and the frames come at every whole millisecond.
pub struct Modules<W: World> {
    /// What the motors and sensors sit in.
    pub world: W,
    /// The time, s since power-on.
    pub now_s: f64,
    /// The tick of the next frame, ms since power-on.
    pub next_frame_ms: u64,
    /// The output ports' fields.
    pub outputs: [Output; OUTPUT_PORTS],
    /// The input ports: their IO map fields and the input module's state (`c_input.c`).
    pub inputs: [InputPort; INPUT_PORTS],
    /// The A/D values latched at the last receive frame.
    pub adc: [u16; INPUT_PORTS],
    /// The ports' I2C transactions.
    pub lowspeed: [LowSpeed; INPUT_PORTS],
    /// The flash file system.
    pub flash: Flash,
    /// The file handles the running program opened: the firmware closes them when it ends.
    pub program_handles: Vec<u8>,
    /// The screen as 8 text lines of 16 characters (line 0 at the top, y = 56).
    pub screen: [String; 8],
    /// The display module's screen, pixel by pixel.
    pub display: Screen,
    /// The output module's synchronisation of two motors.
    pub sync: output::Sync,
    /// The last texts drawn (x, y, text), oldest first.
    pub texts: VecDeque<(i16, i16, String)>,
    /// The last tones played, oldest first.
    pub tones: VecDeque<Tone>,
    /// The last sound files asked for, oldest first.
    pub sound_files: VecDeque<SoundFile>,
    /// Button press counts (exit, right, left, enter).
    pub button_counts: [u8; 4],
    /// The sound module.
    pub sound: Sound,
    /// The modules' IO map bytes that no other part holds.
    pub iomaps: Images,
    kept: Kept,
}

impl<W: World> Modules<W> {
    /// The modules of a brick just powered on in `world`, with `flash`, keeping `kept` of the
    /// logs.
    pub fn with_world(world: W, flash: Flash, kept: Kept) -> Modules<W> {
        Modules {
            world,
            now_s: 0.0,
            next_frame_ms: 0,
            outputs: [Output::default(); OUTPUT_PORTS],
            inputs: [InputPort::power_on(); INPUT_PORTS],
            adc: [1023; INPUT_PORTS],
            lowspeed: Default::default(),
            flash,
            program_handles: Vec::new(),
            screen: Default::default(),
            display: Screen::default(),
            sync: output::Sync::default(),
            texts: VecDeque::new(),
            tones: VecDeque::new(),
            sound_files: VecDeque::new(),
            button_counts: [0; 4],
            sound: Sound::new(),
            iomaps: Images::new(),
            kept,
        }
    }

    /// Moves the world on by `dt_s` (within one frame), the H-bridges doing what they do. The
    /// clock is the caller's to move ([`Modules::now_s`]).
    pub fn physics(&mut self, dt_s: f64) {
        let drives = self.outputs.map(|o| o.drive());
        self.world.advance(self.now_s, dt_s, drives);
    }

    /// Moves the world and the clock on to `t_s` in steps of at most 1 ms (no frame runs).
    fn physics_to(&mut self, t_s: f64) {
        while t_s - self.now_s > 1e-9 {
            let dt = (t_s - self.now_s).min(0.001);
            self.physics(dt);
            self.now_s = if dt < 0.001 { t_s } else { self.now_s + dt };
        }
    }

    /// The other modules' pass of frame `tick_ms`: encoders published, the input module, the
    /// output module, then the AVR exchange (PWM on even ticks, A/D on odd ones).
    fn modules(&mut self, tick_ms: u32) {
        let now = self.now_s;
        for (p, o) in self.outputs.iter_mut().enumerate() {
            o.published_deg = self.world.shaft_deg(p);
        }
        for (i, ad) in self.inputs.iter_mut().zip(self.adc) {
            i.frame(ad);
        }
        let mut engaged = [false; OUTPUT_PORTS];
        let mut counts = [0; OUTPUT_PORTS];
        let mut motors = self.outputs.map(|o| o.motor);
        // cOutputCtrl: every port's flags, then dOutputCtrl over the motors together.
        for (p, o) in self.outputs.iter_mut().enumerate() {
            let flags = o.update_flags;
            let mut was_engaged = motors[p].engaged();
            if flags != 0 {
                output::take(&mut motors, p, &o.port_fields(), &mut self.sync);
                // A ramp can start and end within one frame: the run state still goes back.
                was_engaged |= motors[p].engaged();
                o.taken
                    .update(flags, o.mode, o.run_state, o.power, o.tacho_limit);
                if flags & 0x08 != 0 {
                    o.tacho_zero_deg = o.published_deg;
                }
                if flags & 0x20 != 0 {
                    o.block_zero_deg = o.published_deg;
                }
                if flags & 0x40 != 0 {
                    o.rotation_zero_deg = o.published_deg;
                }
                o.update_flags = 0;
            }
            let limit = o.taken.tacho_limit;
            if limit != 0
                && o.taken.run_state != RUN_IDLE
                && (o.published_deg - o.tacho_zero_deg).abs() >= f64::from(limit)
            {
                o.run_state = RUN_IDLE;
                o.taken.run_state = RUN_IDLE;
            }
            let count = o.published_deg.floor() as i32;
            counts[p] = count.wrapping_sub(o.read_count);
            o.read_count = count;
            engaged[p] = was_engaged;
        }
        output::ctrl(&mut motors, &mut self.sync, counts);
        for (p, o) in self.outputs.iter_mut().enumerate() {
            o.motor = motors[p];
            o.pending = Some(o.firmware_drive(engaged[p]));
        }
        let flash = &self.flash;
        self.sound.ctrl(tick_ms, |name| flash.contents(name));
        if tick_ms.is_multiple_of(2) {
            for o in &mut self.outputs {
                o.applied = o.pending;
            }
        } else {
            for p in 0..INPUT_PORTS {
                let t = self.inputs[p].sensor_type;
                self.adc[p] = self.world.adc(p, t, now).min(1023);
            }
        }
    }

    /// Resets the outputs and inputs as the firmware does when a program starts or stops:
    /// motors off (coasting), counts zeroed, sensors unconfigured.
    pub fn reset_io(&mut self) {
        // cCmdResetDevices: every field to 0 with the flags for mode, speed, limit and the
        // counts; the output module's state (a motor's decaying ActualSpeed, its PID values)
        // carries on through them.
        let reset = PortFields {
            flags: 0x6F,
            ..PortFields::default()
        };
        let mut motors = self.outputs.map(|o| o.motor);
        for (p, o) in self.outputs.iter_mut().enumerate() {
            let angle = self.world.shaft_deg(p);
            output::take(&mut motors, p, &reset, &mut self.sync);
            *o = Output {
                applied: o.applied,
                published_deg: o.published_deg,
                read_count: o.read_count,
                motor: motors[p],
                tacho_zero_deg: angle,
                block_zero_deg: angle,
                rotation_zero_deg: angle,
                ..Output::default()
            };
        }
        for i in &mut self.inputs {
            i.reset_by_program();
        }
        self.lowspeed = Default::default();
        self.display.release();
    }

    /// Closes the files the program left open (a data file keeps what was written).
    pub fn close_program_files(&mut self) {
        for h in std::mem::take(&mut self.program_handles) {
            let _ = self.flash.close(h);
        }
    }

    fn opened(&mut self, handle: u8) -> u8 {
        self.program_handles.push(handle);
        handle
    }

    /// The tick now, ms since power-on.
    fn tick_now(&self) -> u32 {
        (self.now_s * 1000.0).round() as u32
    }

    /// Records a tone (by a program or PLAY TONE), keeping the last [`Kept::sounds`].
    pub fn tone(&mut self, frequency_hz: u16, duration_ms: u16) {
        // c_cmd.c cCmdHandleRemoteCommands RC_PLAY_TONE: Freq, Duration, Mode TONE, UPDATE.
        let volume = self.sound.map[super::sound::offset::VOLUME];
        self.sound
            .request_tone(frequency_hz, duration_ms, false, volume);
        let tick_ms = self.tick_now();
        keep(
            &mut self.tones,
            self.kept.sounds,
            Tone {
                tick_ms,
                frequency_hz,
                duration_ms,
            },
        );
    }

    /// Whether a port's readings are valid now (InvalidData clear).
    pub fn input_valid(&self, port: usize) -> bool {
        self.inputs[port].valid()
    }

    /// Sets a port's type and mode as SET INPUT MODE does (`c_cmd.c` RC_SET_IN_MODE: the
    /// fields written, InvalidData set; the input module sets the type up at its next pass).
    pub fn set_input_mode(&mut self, port: usize, sensor_type: u8, mode: u8) {
        let i = &mut self.inputs[port];
        if sensor_type != i.sensor_type {
            self.lowspeed[port] = LowSpeed::default();
        }
        i.sensor_type = sensor_type;
        i.mode = mode;
        i.invalid = true;
    }

    /// The port, if it is configured for I2C and its data are valid; else CHANNEL NOT READY
    /// (`c_cmd.c` cCmdLSCheckStatus).
    pub fn lowspeed_port(&self, p: usize) -> Result<usize, BrickStatus> {
        let input = self.inputs[p];
        if !matches!(input.sensor_type, LOWSPEED | LOWSPEED_9V) || input.invalid {
            return Err(BrickStatus::ChannelNotReady);
        }
        Ok(p)
    }

    /// LS WRITE: starts a transaction (the world answers it, or it is a bus error when it
    /// completes).
    pub fn ls_start(&mut self, port: usize, tx: &[u8], rx_len: usize) -> Result<(), BrickStatus> {
        let p = self.lowspeed_port(port)?;
        if tx.len() > 16 || rx_len > 16 {
            return Err(BrickStatus::IllegalSize);
        }
        let response = self.world.i2c(p, tx, rx_len);
        // About a millisecond a byte on the NXT's slow bus.
        let done_at_s = self.now_s + 0.001 * (tx.len() + rx_len) as f64;
        self.lowspeed[p] = LowSpeed {
            done_at_s,
            error: response.is_none(),
            data: response.unwrap_or_default(),
        };
        Ok(())
    }

    /// LS GET STATUS: the bytes ready, or PENDING / BUS ERROR / CHANNEL NOT READY.
    pub fn ls_status(&self, port: usize) -> Result<u8, BrickStatus> {
        let p = self.lowspeed_port(port)?;
        let ls = &self.lowspeed[p];
        if self.now_s < ls.done_at_s {
            return Err(BrickStatus::Pending);
        }
        if ls.error {
            return Err(BrickStatus::CommBusError);
        }
        Ok(ls.data.len() as u8)
    }

    /// LS READ: the bytes the transaction read (taken), or the status of
    /// [`Modules::ls_status`].
    pub fn ls_take(&mut self, port: usize) -> Result<Vec<u8>, BrickStatus> {
        self.ls_status(port)?;
        Ok(std::mem::take(&mut self.lowspeed[port].data))
    }

    /// A direct command's low-speed status as a program's result.
    fn ls_result(status: BrickStatus) -> i8 {
        match status {
            BrickStatus::Pending => LS_PENDING,
            BrickStatus::CommBusError => LS_BUS_ERROR,
            BrickStatus::IllegalSize => LS_INVALID_SIZE,
            _ => LS_CHANNEL_NOT_READY,
        }
    }

    /// The power the H-bridge applies now (None: braking or coasting).
    pub fn applied_power(&self, port: usize) -> Option<i8> {
        match self.outputs[port].applied {
            Some(Drive::Power(p)) => Some(p as i8),
            _ => None,
        }
    }

    /// The IO map now, `t_ms` after the program started.
    pub fn sample(&self, t_ms: u32) -> IoSample {
        let mut outputs = [(0i8, None, 0i32, 0i32); OUTPUT_PORTS];
        for (p, o) in outputs.iter_mut().enumerate() {
            let f = &self.outputs[p];
            *o = (
                f.power,
                self.applied_power(p),
                f.count(f.tacho_zero_deg),
                f.count(f.rotation_zero_deg),
            );
        }
        let mut inputs = [(0u8, 0u16); INPUT_PORTS];
        for (p, i) in inputs.iter_mut().enumerate() {
            *i = (self.inputs[p].sensor_type, self.inputs[p].ad_raw);
        }
        IoSample {
            t_ms,
            outputs,
            inputs,
        }
    }
}

/// Appends `item` to `log`, keeping the last `max`.
fn keep<T>(log: &mut VecDeque<T>, max: usize, item: T) {
    if log.len() >= max {
        log.pop_front();
    }
    log.push_back(item);
}

impl<W: World> Io for Modules<W> {
    fn frame(&mut self, tick_ms: u32) {
        // A world nobody stepped up to this frame (a headless run) is stepped here.
        self.physics_to(f64::from(tick_ms) / 1000.0);
        self.modules(tick_ms);
    }

    fn reset_devices(&mut self) {
        self.reset_io();
    }

    fn input(&self, port: usize, field: usize) -> u32 {
        let i = &self.inputs[port];
        match field {
            in_field::TYPE => u32::from(i.sensor_type),
            in_field::MODE => u32::from(i.mode),
            in_field::RAW => u32::from(i.ad_raw),
            in_field::NORMALIZED => u32::from(i.normalized),
            in_field::SCALED => i.scaled as u16 as u32,
            in_field::INVALID => u32::from(i.invalid),
            in_field::BOOLEAN => u32::from(i.boolean),
            in_field::CUSTOM_ZERO => u32::from(i.custom_zero),
            in_field::CUSTOM_PCT_FULL_SCALE => u32::from(i.custom_pct_full_scale),
            in_field::CALIBRATION_STATE => u32::from(i.calibration_state),
            _ => 0,
        }
    }

    /// The fields as the IO map stores them; the input module acts on a new type at its next
    /// pass, and overwrites the values it computes.
    fn set_input(&mut self, port: usize, field: usize, value: u32) {
        let i = &mut self.inputs[port];
        match field {
            in_field::TYPE => {
                if value as u8 != i.sensor_type {
                    self.lowspeed[port] = LowSpeed::default();
                }
                i.sensor_type = value as u8;
            }
            in_field::MODE => i.mode = value as u8,
            in_field::RAW => i.ad_raw = value as u16,
            in_field::NORMALIZED => i.normalized = value as u16,
            in_field::SCALED => i.scaled = value as u16 as i16,
            in_field::INVALID => i.invalid = value as u8 & 0x01 != 0,
            in_field::BOOLEAN => i.boolean = value as u8,
            in_field::CUSTOM_ZERO => i.custom_zero = value as u16,
            in_field::CUSTOM_PCT_FULL_SCALE => i.custom_pct_full_scale = value as u8,
            in_field::CALIBRATION_STATE => i.calibration_state = value as u8,
            _ => {}
        }
    }

    fn output(&self, port: usize, field: usize) -> u32 {
        let o = &self.outputs[port];
        match field {
            out_field::UPDATE_FLAGS => u32::from(o.update_flags),
            out_field::MODE => u32::from(o.mode),
            out_field::POWER => o.power as u8 as u32,
            // Unregulated, the firmware reports the speed byte it runs at, unclamped.
            // cOutputUpdateIomap: MotorActualSpeed, the stored byte (unclamped; decaying by one
            // per ms once idle, d_output.c dOutputMotorIdleControl).
            out_field::ACTUAL_SPEED => o.motor.actual_speed as u8 as u32,
            out_field::OVERLOAD => u32::from(o.motor.overloaded),
            out_field::TACHO_COUNT => o.count(o.tacho_zero_deg) as u32,
            out_field::TACHO_LIMIT => o.tacho_limit,
            out_field::RUN_STATE => u32::from(o.run_state),
            7 => o.turn_ratio as u8 as u32,
            8 => u32::from(o.regulation_mode),
            out_field::BLOCK_TACHO_COUNT => o.count(o.block_zero_deg) as u32,
            out_field::ROTATION_COUNT => o.count(o.rotation_zero_deg) as u32,
            f => o.other.get(f).copied().unwrap_or(0),
        }
    }

    fn set_output(&mut self, port: usize, field: usize, value: u32) {
        if field == out_field::UPDATE_FLAGS && value != 0 {
            let o = &self.outputs[port];
            let running = o.mode & MOTORON != 0 && o.run_state != RUN_IDLE;
            self.world.output_updated(port, running, self.now_s);
        }
        let o = &mut self.outputs[port];
        match field {
            out_field::UPDATE_FLAGS => o.update_flags = value as u8,
            out_field::MODE => o.mode = value as u8,
            out_field::POWER => o.power = value as u8 as i8,
            out_field::TACHO_LIMIT => o.tacho_limit = value,
            out_field::RUN_STATE => o.run_state = value as u8,
            7 => o.turn_ratio = value as u8 as i8,
            8 => o.regulation_mode = value as u8,
            // Counts and the speed are the firmware's to write.
            out_field::ACTUAL_SPEED
            | out_field::TACHO_COUNT
            | out_field::BLOCK_TACHO_COUNT
            | out_field::ROTATION_COUNT => {}
            f => {
                if let Some(slot) = o.other.get_mut(f) {
                    *slot = value;
                }
            }
        }
    }

    fn battery_mv(&self) -> u16 {
        self.world.battery_mv()
    }

    fn button(&mut self, index: u8, reset: bool) -> (bool, u8) {
        let i = (index as usize).min(3);
        let count = self.button_counts[i];
        if reset {
            self.button_counts[i] = 0;
        }
        (false, count)
    }

    fn play_file(&mut self, tick_ms: u32, name: &str, looped: bool, volume: u8) {
        let file = SoundFile {
            tick_ms,
            name: name.to_string(),
            looped,
            volume,
        };
        keep(&mut self.sound_files, self.kept.sounds, file);
    }

    fn play_tone(&mut self, tick_ms: u32, frequency_hz: u16, duration_ms: u16, _volume: u8) {
        let tone = Tone {
            tick_ms,
            frequency_hz,
            duration_ms,
        };
        keep(&mut self.tones, self.kept.sounds, tone);
    }

    fn draw_text(&mut self, x: i16, y: i16, text: &str, clear: bool) {
        if clear {
            self.clear_screen();
        }
        place_text(&mut self.screen, x, y, text);
        keep(&mut self.texts, self.kept.texts, (x, y, text.to_string()));
    }

    fn clear_screen(&mut self) {
        self.screen = Default::default();
    }

    fn display(&mut self) -> &mut Screen {
        &mut self.display
    }

    fn file_open_write(&mut self, name: &str, size: u32) -> Result<u8, Status> {
        let h = self.flash.open_write(name, size, false, true)?;
        Ok(self.opened(h))
    }

    fn file_open_read(&mut self, name: &str) -> Result<(u8, u32), Status> {
        let (h, n) = self.flash.open_read(name)?;
        Ok((self.opened(h), n))
    }

    fn file_open_append(&mut self, name: &str) -> Result<(u8, u32), Status> {
        let (h, n) = self.flash.open_append(name)?;
        Ok((self.opened(h), n))
    }

    fn free_handle(&self) -> Option<u8> {
        self.flash.free_handle()
    }

    fn file_data(&self, name: &str) -> Option<Vec<u8>> {
        self.flash.contents(name).map(<[u8]>::to_vec)
    }

    fn file_read(&mut self, handle: u8, len: u32) -> (Status, Vec<u8>) {
        match self.flash.read(handle, len as usize) {
            Ok((data, st)) => (st, data),
            Err(st) => (st, Vec::new()),
        }
    }

    fn file_write(&mut self, handle: u8, bytes: &[u8]) -> (Status, u32) {
        match self.flash.write(handle, bytes) {
            Ok((n, st)) => (st, n as u32),
            Err(st) => (st, 0),
        }
    }

    fn file_close(&mut self, handle: u8) -> Status {
        self.program_handles.retain(|h| *h != handle);
        match self.flash.close(handle) {
            Ok(()) => fs::OK,
            Err(st) => st,
        }
    }

    fn file_delete(&mut self, name: &str) -> Status {
        match self.flash.delete(name) {
            Ok(()) => fs::OK,
            Err(st) => st,
        }
    }

    fn ls_write(&mut self, port: usize, tx: &[u8], rx_len: u8) -> i8 {
        match self.ls_start(port, tx, usize::from(rx_len)) {
            Ok(()) => 0,
            Err(st) => Self::ls_result(st),
        }
    }

    fn ls_check_status(&mut self, port: usize) -> (i8, u8) {
        match self.ls_status(port) {
            Ok(n) => (0, n),
            Err(st) => (Self::ls_result(st), 0),
        }
    }

    fn ls_read(&mut self, port: usize, len: u8) -> (i8, Vec<u8>) {
        match self.ls_take(port) {
            Ok(mut data) => {
                data.truncate(usize::from(len));
                (0, data)
            }
            Err(st) => (Self::ls_result(st), Vec::new()),
        }
    }

    fn file_rename(&mut self, old: &str, new: &str) -> Status {
        match self.flash.rename(old, new) {
            Ok(()) => fs::OK,
            Err(st) => st,
        }
    }

    fn list_files(&self, pattern: &str) -> Vec<String> {
        self.flash.matching(pattern)
    }

    fn sound(&mut self) -> &mut Sound {
        &mut self.sound
    }

    fn iomaps(&mut self) -> &mut Images {
        &mut self.iomaps
    }

    fn free_user_flash(&self) -> u32 {
        self.flash.free_bytes() as u32
    }
}

/// A sensor attached to an input port of the headless world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorConstant {
    /// The 10-bit A/D value it delivers (e.g. a HiTechnic gyro at rest: about 600).
    pub raw: u16,
}

/// Settings of the headless world.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadlessSettings {
    /// Motor model of each output port.
    pub motor: MotorParams,
    /// A/D value of each input port.
    pub sensors: [SensorConstant; INPUT_PORTS],
    /// Battery voltage, mV.
    pub battery_mv: u16,
}

impl Default for HeadlessSettings {
    fn default() -> Self {
        HeadlessSettings {
            motor: MotorParams {
                no_load_speed_deg_s: 1000.0,
                time_constant_s: 0.08,
                coast_time_constant_s: 0.5,
            },
            sensors: [SensorConstant { raw: 1023 }; INPUT_PORTS],
            battery_mv: 8000,
        }
    }
}

/// The headless world: first-order motors spinning free, sensors with constant A/D values.
#[derive(Debug, Clone)]
pub struct HeadlessWorld {
    settings: HeadlessSettings,
    motors: [MotorState; OUTPUT_PORTS],
}

impl World for HeadlessWorld {
    fn advance(&mut self, _now_s: f64, dt_s: f64, drives: [Drive; OUTPUT_PORTS]) {
        let params = self.settings.motor;
        for (m, d) in self.motors.iter_mut().zip(drives) {
            m.step(&params, d, dt_s);
        }
    }

    fn shaft_deg(&self, port: usize) -> f64 {
        self.motors[port].angle_deg
    }

    fn adc(&mut self, port: usize, _sensor_type: u8, _now_s: f64) -> u16 {
        self.settings.sensors[port].raw
    }

    fn battery_mv(&self) -> u16 {
        self.settings.battery_mv
    }
}

/// The headless brick: the modules over a [`HeadlessWorld`].
pub type HeadlessIo = Modules<HeadlessWorld>;

/// Flash capacity of the headless brick, bytes (an NXT 1.29 has about 64 KB free).
pub const HEADLESS_FLASH_BYTES: u32 = 64 * 1024;

impl Modules<HeadlessWorld> {
    /// A headless brick: `settings`' world, an empty flash of [`HEADLESS_FLASH_BYTES`], every
    /// log kept. The running program holds the flash's first handle (its file is not on this
    /// flash: the run loads it from outside), so its own files get the next ones, as on a brick.
    pub fn new(settings: HeadlessSettings) -> HeadlessIo {
        let world = HeadlessWorld {
            settings,
            motors: Default::default(),
        };
        let mut flash = Flash::new(HEADLESS_FLASH_BYTES as usize);
        // An empty flash has all its handles free.
        let _ = flash.hold_handle();
        let mut io = Modules::with_world(world, flash, Kept::ALL);
        io.reset_io();
        io
    }

    /// Changes the A/D value a port delivers from the next exchange on.
    pub fn set_sensor_raw(&mut self, port: usize, raw: u16) {
        self.world.settings.sensors[port].raw = raw;
    }

    /// Encoder count of a motor (whole degrees since power-on).
    pub fn encoder(&self, port: usize) -> i64 {
        self.world.motors[port].angle_deg.floor() as i64
    }

    /// What the run leaves: the screen, the logs and the files.
    pub fn end_of_run(&self) -> EndOfRun {
        EndOfRun {
            screen: self.screen.clone(),
            display: self.display.clone(),
            texts: self.texts.iter().cloned().collect(),
            tones: self.tones.iter().copied().collect(),
            sound_files: self.sound_files.iter().cloned().collect(),
            files: self
                .flash
                .files()
                .map(|(name, bytes, reserved)| {
                    let file = FlashFile {
                        bytes: bytes.to_vec(),
                        capacity: reserved as u32,
                    };
                    (name.to_string(), file)
                })
                .collect(),
        }
    }
}

/// A file of a headless run's flash, as the run left it.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct FlashFile {
    /// Bytes written so far.
    pub bytes: Vec<u8>,
    /// Size fixed at creation.
    pub capacity: u32,
}

/// What a headless run leaves: the screen, what was drawn and played, and the files.
#[derive(Debug, Clone, PartialEq)]
pub struct EndOfRun {
    /// The screen as 8 text lines of 16 characters (line 0 at the top, y = 56).
    pub screen: [String; 8],
    /// The screen as the program left it, pixel by pixel.
    pub display: Screen,
    /// Every text drawn, in order: (x, y, text).
    pub texts: Vec<(i16, i16, String)>,
    /// Tones played.
    pub tones: Vec<Tone>,
    /// Sound files that would have played.
    pub sound_files: Vec<SoundFile>,
    /// The files on the flash, by name.
    pub files: BTreeMap<String, FlashFile>,
}

/// Draws `text` at pixel (x, y) on a screen of 8 text lines of 16 characters: lines are 8
/// pixels high, line 0 at y = 56 (LCD_LINE1), characters 6 pixels wide, in the column x / 6.
/// Where the text goes follows `cCmdDrawString` (`c_cmd_drawing.inc`, as [`Screen::text`]
/// draws the pixels): x and y are cut to bytes, the line is that of row 63 − y, the text ends
/// where a character would reach x >= 100, and a character the font lacks (below ' ', above
/// 0x7F) takes no column but counts its width against that edge.
pub fn place_text(screen: &mut [String; 8], x: i16, y: i16, text: &str) {
    let (x, y) = (x as u8, y as u8);
    let row = (HEIGHT as u32 - 1).wrapping_sub(u32::from(y));
    let line = ((row & 0xF8) / 8) as usize;
    if line >= TEXT_LINES {
        return;
    }
    let col = usize::from(x) / GLYPH_WIDTH;
    let row = &mut screen[line];
    let mut chars: Vec<char> = format!("{row:<16}").chars().collect();
    let mut edge = usize::from(x);
    let mut at = col;
    for c in text.chars() {
        edge += GLYPH_WIDTH;
        if edge >= WIDTH {
            break;
        }
        if (' '..='\u{7f}').contains(&c) {
            if at < chars.len() {
                chars[at] = c;
            }
            at += 1;
        }
    }
    *row = chars.into_iter().collect::<String>().trim_end().to_string();
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vm::fs::loader_word;

    #[test]
    fn output_flags_act_one_frame_later_and_pwm_on_the_next_send() {
        let mut io = HeadlessIo::new(HeadlessSettings::default());
        io.frame(0);
        // The program sets power 50, motor on, running, during frame 0.
        io.set_output(0, out_field::MODE, 1);
        io.set_output(0, out_field::POWER, 50);
        io.set_output(0, out_field::RUN_STATE, 0x20);
        io.set_output(0, out_field::UPDATE_FLAGS, 0x03);
        io.frame(1); // output module computes the drive; odd tick: no PWM sent
        assert_eq!(io.applied_power(0), None);
        io.frame(2); // even tick: PWM reaches the H-bridge
        assert_eq!(io.applied_power(0), Some(50));
        assert_eq!(io.output(0, out_field::UPDATE_FLAGS), 0);
    }

    #[test]
    fn fields_act_only_when_their_update_flag_says_so() {
        let mut io = HeadlessIo::new(HeadlessSettings::default());
        io.set_output(0, out_field::MODE, 1);
        io.set_output(0, out_field::POWER, 50);
        io.set_output(0, out_field::RUN_STATE, 0x20);
        // No update flags: the output module leaves the motor off.
        for t in 0..4 {
            io.frame(t);
        }
        assert_eq!(io.applied_power(0), None);
        // UPDATE_MODE takes only the brake bit: still not running.
        io.set_output(0, out_field::UPDATE_FLAGS, 0x01);
        for t in 4..8 {
            io.frame(t);
        }
        assert_eq!(io.applied_power(0), None);
        // UPDATE_SPEED takes the power and the run state (the mode has MOTORON).
        io.set_output(0, out_field::UPDATE_FLAGS, 0x02);
        for t in 8..12 {
            io.frame(t);
        }
        assert_eq!(io.applied_power(0), Some(50));
        assert_eq!(io.output(0, out_field::ACTUAL_SPEED), 50, "the applied PWM");
        // A mode without MOTORON, with UPDATE_MODE, stops the motor (braking: BRAKE is set).
        io.set_output(0, out_field::MODE, 0x02);
        io.set_output(0, out_field::UPDATE_FLAGS, 0x01);
        for t in 12..16 {
            io.frame(t);
        }
        assert_eq!(io.applied_power(0), None);
        // d_output.c dOutputMotorIdleControl: idle from frame 12, ActualSpeed loses one per
        // frame, 50 - 4 after frames 12..16.
        assert_eq!(io.output(0, out_field::ACTUAL_SPEED), 46);
    }

    #[test]
    fn sensor_values_follow_the_a_d_exchange_and_the_invalid_timer() {
        let mut settings = HeadlessSettings::default();
        settings.sensors[0].raw = 600;
        let mut io = HeadlessIo::new(settings);
        io.set_input(0, in_field::TYPE, 6);
        io.frame(0);
        assert_eq!(io.input(0, in_field::INVALID), 1);
        for t in 1..=20 {
            io.frame(t);
        }
        assert_eq!(io.input(0, in_field::INVALID), 0);
        assert_eq!(io.input(0, in_field::RAW), 600);
    }

    #[test]
    fn files_have_a_fixed_size_and_the_nxt_status_codes() {
        let mut io = HeadlessIo::new(HeadlessSettings::default());
        let h = io.file_open_write("log.txt", 4).unwrap();
        assert_eq!(io.file_open_write("log.txt", 4), Err(fs::FILE_EXISTS));
        // The running program holds handle 0 (c_cmd.c cCmdActivateProgram).
        assert_eq!(h, 1, "the first free handle after the program's");
        // d_loader.c dLoaderWriteData: cut to the size, EOFEXSPECTED, again on a full file.
        assert_eq!(io.file_write(h, b"abcdef"), (fs::EOF_EXPECTED, 4));
        assert_eq!(io.file_write(h, b"g"), (fs::EOF_EXPECTED, 0));
        // d_loader.c dLoaderCheckFiles: FILEISBUSY while a handle is open on it.
        assert_eq!(io.file_delete("log.txt"), fs::FILE_BUSY);
        assert_eq!(io.file_close(h), fs::OK);
        assert_eq!(io.file_close(h), fs::HANDLE_CLOSED);
        assert_eq!(io.flash.contents("log.txt"), Some(&b"abcd"[..]));
        // d_loader.c dLoaderFind: a name longer than FILENAME_LENGTH (19) is ILLEGALFILENAME.
        assert_eq!(
            io.file_open_write("twenty_chars_long.xx", 4),
            Err(fs::ILLEGAL_NAME)
        );
    }

    /// Frames `from..to` of a headless brick.
    fn frames(io: &mut HeadlessIo, from: u32, to: u32) {
        for t in from..to {
            io.frame(t);
        }
    }

    #[test]
    fn headless_sensors_are_invalid_for_the_firmwares_period_by_type() {
        // c_input.c (lego-1.29) cInputSetupType: InvalidTimer = INVALID_RELOAD_NORMAL (20)
        // for the plain types such as LIGHT_INACTIVE (0x06), INVALID_RELOAD_SOUND (300) for
        // SOUND_DB and SOUND_DBA (0x07, 0x08); cInputCtrl counts it down once a 1 ms frame and
        // clears INVALID_DATA at 0. (The headless world had 20 frames for every type.) The
        // type is written between frames, so the model is held to the period within one frame
        // either way. (A colour type, INVALID_RELOAD_COLOR, never gets valid data without a
        // colour sensor: see vm::input.)
        for (sensor_type, period_ms) in [(0x06, 20), (0x07, 300), (0x08, 300)] {
            let mut io = HeadlessIo::new(HeadlessSettings::default());
            frames(&mut io, 0, 30); // past the reset's own invalid period
            assert_eq!(io.input(0, in_field::INVALID), 0);
            io.set_input(0, in_field::TYPE, sensor_type);
            frames(&mut io, 30, 30 + period_ms - 1);
            assert_eq!(io.input(0, in_field::INVALID), 1, "type {sensor_type:#x}");
            frames(&mut io, 30 + period_ms - 1, 30 + period_ms + 1);
            assert_eq!(io.input(0, in_field::INVALID), 0, "type {sensor_type:#x}");
        }
    }

    #[test]
    fn the_headless_flash_holds_the_firmwares_127_files() {
        // d_loader.c / d_loader.h (lego-1.29): FILETABLE_SIZE = (2 * SECTORSIZE) / 4 = 128
        // pointers with SECTORSIZE 256, the last the version entry, so MAX_FILES = 127;
        // dLoaderAvailFileNo refuses another with NOMOREFILES, 0x8300 in modules.h. (The
        // headless flash had no table.)
        let mut io = HeadlessIo::new(HeadlessSettings::default());
        for i in 0..127 {
            let h = io.file_open_write(&format!("f{i}.txt"), 1).unwrap();
            assert_eq!(io.file_write(h, b"x"), (fs::OK, 1));
            assert_eq!(io.file_close(h), fs::OK);
        }
        let refused = io.file_open_write("more.txt", 1).unwrap_err();
        assert_eq!(loader_word(refused), 0x8300);
        assert_eq!(io.file_delete("f0.txt"), fs::OK);
        assert!(
            io.file_open_write("more.txt", 1).is_ok(),
            "a deleted file frees its slot"
        );
    }

    #[test]
    fn headless_file_calls_get_the_loaders_codes() {
        let mut io = HeadlessIo::new(HeadlessSettings::default());
        // d_loader.c dLoaderOpenAppend: a data file with no room left is FILEISFULL (0x8E00).
        let h = io.file_open_write("full.txt", 2).unwrap();
        io.file_write(h, b"ab");
        io.file_close(h);
        let full = io.file_open_append("full.txt").unwrap_err();
        assert_eq!(loader_word(full), 0x8E00);
        // d_loader.c dLoaderFind checks only the name's length (FILENAME_LENGTH, 19): a name
        // without an extension is a name. (The headless flash asked for a 3-letter one.)
        let h = io.file_open_write("no extension", 1).unwrap();
        assert_eq!(io.file_close(h), fs::OK);
        // d_loader.c dLoaderFind: a missing file is FILENOTFOUND (0x8700).
        let missing = io.file_open_read("none.txt").unwrap_err();
        assert_eq!(loader_word(missing), 0x8700);
    }
}
