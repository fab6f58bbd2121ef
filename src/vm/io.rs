//! The IO map behind a trait: what the VM reads and writes outside its dataspace (the input and
//! output modules' fields, the battery, buttons, sound, the screen, files). The virtual brick
//! can implement [`Io`] over its own motors and sensors; [`HeadlessIo`] is a simple world for
//! tests and `nxtbal vm run`: first-order motors, sensors with constant raw values.
//!
//! Timing as in the firmware's 1 ms loop (`m_sched.c`): [`Io::frame`] runs the other modules
//! once per millisecond before the VM. The output module applies the update flags that the
//! program set during the previous frame; the ARM and the AVR exchange PWM (even ticks) and A/D
//! values (odd ticks) every 2 ms each; encoders are published every 1 ms.

use super::rxe::TypeCode;
use crate::model::motor::{Drive, MotorParams, MotorState};
use std::collections::BTreeMap;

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
}

/// The handle the running program holds on a brick where nothing else is open.
pub const PROGRAM_HANDLE: u8 = 0;

/// NXT loader status words for file syscalls (`modules.h`).
#[allow(missing_docs)]
pub mod file_status {
    pub const SUCCESS: u16 = 0x0000;
    pub const NO_MORE_HANDLES: u16 = 0x8100;
    pub const NO_SPACE: u16 = 0x8200;
    pub const END_OF_FILE: u16 = 0x8500;
    pub const FILE_NOT_FOUND: u16 = 0x8700;
    pub const HANDLE_ALREADY_CLOSED: u16 = 0x8800;
    pub const EOF_EXPECTED: u16 = 0x8400;
    pub const FILE_IS_BUSY: u16 = 0x8B00;
    pub const FILE_IS_FULL: u16 = 0x8E00;
    pub const FILE_EXISTS: u16 = 0x8F00;
    pub const ILLEGAL_FILENAME: u16 = 0x9200;
    pub const ILLEGAL_HANDLE: u16 = 0x9300;
}

/// What the VM needs from the brick around it. Field values are raw bits of the field's width
/// (see [`INPUT_FIELDS`], [`OUTPUT_FIELDS`]); the VM does every conversion.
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
    /// Creates a file of `size` bytes for writing: handle or status.
    fn file_open_write(&mut self, name: &str, size: u32) -> Result<u8, u16>;
    /// Opens a file for reading: handle and length, or status.
    fn file_open_read(&mut self, name: &str) -> Result<(u8, u32), u16>;
    /// Opens a file to append: handle and bytes still free, or status.
    fn file_open_append(&mut self, name: &str) -> Result<(u8, u32), u16>;
    /// Reads up to `len` bytes.
    fn file_read(&mut self, handle: u8, len: u32) -> (u16, Vec<u8>);
    /// Writes bytes: (status, bytes written).
    fn file_write(&mut self, handle: u8, bytes: &[u8]) -> (u16, u32);
    /// Closes a handle.
    fn file_close(&mut self, handle: u8) -> u16;
    /// Deletes a file.
    fn file_delete(&mut self, name: &str) -> u16;
    /// CommLSWrite: starts an I2C transaction on a port (bytes to send, bytes to read back);
    /// the firmware's result (0, or e.g. −32 channel not ready, −19 bad size, −35 bus error).
    /// The default: nothing answers on the bus.
    fn ls_write(&mut self, _port: usize, _tx: &[u8], _rx_len: u8) -> i8 {
        LS_BUS_ERROR
    }
    /// CommLSCheckStatus: (0 done, 32 pending, or an error; bytes ready).
    fn ls_check_status(&mut self, _port: usize) -> (i8, u8) {
        (LS_BUS_ERROR, 0)
    }
    /// CommLSRead: (result, the bytes read, at most `len`).
    fn ls_read(&mut self, _port: usize, _len: u8) -> (i8, Vec<u8>) {
        (LS_BUS_ERROR, Vec::new())
    }
}

/// The low-speed results of the firmware (`ERR_COMM_*`, `STAT_COMM_PENDING`).
pub const LS_BUS_ERROR: i8 = -35;
/// The port is not configured for I2C, or busy.
pub const LS_CHANNEL_NOT_READY: i8 = -32;
/// A transaction is still running.
pub const LS_PENDING: i8 = 32;
/// More than 16 bytes asked for.
pub const LS_INVALID_SIZE: i8 = -19;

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

impl HeadlessSettings {
    /// The virtual brick's motors and battery from the config, its gyro at rest (the offset,
    /// rounded) on `virtual.gyro_port`; the other ports read 1023 (nothing attached).
    pub fn from_config(v: &crate::config::VirtualBrick) -> HeadlessSettings {
        let mut sensors = [SensorConstant { raw: 1023 }; INPUT_PORTS];
        let port = (v.gyro_port as usize).clamp(1, INPUT_PORTS) - 1;
        sensors[port].raw = v.gyro.offset_counts.round().clamp(0.0, 1023.0) as u16;
        HeadlessSettings {
            motor: MotorParams {
                no_load_speed_deg_s: v.motor.no_load_speed_deg_s,
                time_constant_s: v.motor.time_constant_s,
                coast_time_constant_s: v.motor.coast_time_constant_s,
            },
            sensors,
            battery_mv: v.battery_mv.min(u16::MAX as u32) as u16,
        }
    }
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

impl HeadlessIo {
    /// The IO map now.
    pub fn sample(&self, t_ms: u32) -> IoSample {
        let mut outputs = [(0i8, None, 0i32, 0i32); OUTPUT_PORTS];
        for (p, o) in outputs.iter_mut().enumerate() {
            let f = &self.motors[p].fields;
            *o = (
                f[out_field::POWER] as u8 as i8,
                self.applied_power(p),
                f[out_field::TACHO_COUNT] as i32,
                f[out_field::ROTATION_COUNT] as i32,
            );
        }
        let mut inputs = [(0u8, 0u16); INPUT_PORTS];
        for (p, i) in inputs.iter_mut().enumerate() {
            let f = &self.sensors[p].fields;
            *i = (f[in_field::TYPE] as u8, f[in_field::RAW] as u16);
        }
        IoSample {
            t_ms,
            outputs,
            inputs,
        }
    }
}

#[derive(Debug, Clone, Default)]
struct Motor {
    fields: [u32; 18],
    /// What the output module last computed, waiting for the next AVR send.
    pending: DriveState,
    /// What the H-bridge does now.
    applied: DriveState,
    state: MotorState,
    /// What the output module took from the fields.
    taken: TakenOutput,
    /// Encoder count at the last TachoCount / BlockTachoCount / RotationCount reset.
    zero_tacho: i64,
    zero_block: i64,
    zero_rotation: i64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
enum DriveState {
    #[default]
    Coast,
    Brake,
    Power(i8),
}

#[derive(Debug, Clone, Default)]
struct Sensor {
    fields: [u32; 6],
    adc_latched: u16,
    invalid_timer: u16,
    old_type: u32,
}

/// A file of the headless flash.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct FlashFile {
    /// Bytes written so far.
    pub bytes: Vec<u8>,
    /// Size fixed at creation.
    pub capacity: u32,
}

#[derive(Debug, Clone)]
struct Handle {
    name: String,
    write: bool,
    pos: usize,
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

/// A tone the program played.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tone {
    /// When, ms.
    pub tick_ms: u32,
    /// Frequency, Hz.
    pub frequency_hz: u16,
    /// Duration, ms.
    pub duration_ms: u16,
}

/// The headless world: first-order motors, constant sensors, a flash of files, a text screen.
#[derive(Debug, Clone)]
pub struct HeadlessIo {
    settings: HeadlessSettings,
    motors: [Motor; OUTPUT_PORTS],
    sensors: [Sensor; INPUT_PORTS],
    /// Files in the flash.
    pub files: BTreeMap<String, FlashFile>,
    handles: Vec<Option<Handle>>,
    /// The screen as 8 text lines of 16 characters (line 0 at the top, y = 56).
    pub screen: [String; 8],
    /// Every text drawn, in order: (x, y, text).
    pub texts: Vec<(i16, i16, String)>,
    /// Tones played.
    pub tones: Vec<Tone>,
    /// Sound files that would have played.
    pub sound_files: Vec<SoundFile>,
    /// Button press counts (exit, right, left, enter).
    pub button_counts: [u8; 4],
}

/// Flash capacity of the headless brick, bytes (an NXT 1.29 has about 64 KB free).
pub const HEADLESS_FLASH_BYTES: u32 = 64 * 1024;

impl HeadlessIo {
    /// A new world.
    pub fn new(settings: HeadlessSettings) -> HeadlessIo {
        let mut io = HeadlessIo {
            settings,
            motors: Default::default(),
            sensors: Default::default(),
            files: BTreeMap::new(),
            handles: vec![None; 16],
            screen: Default::default(),
            texts: Vec::new(),
            tones: Vec::new(),
            sound_files: Vec::new(),
            button_counts: [0; 4],
        };
        io.reset_devices();
        io
    }

    /// Changes the A/D value a port delivers from the next exchange on.
    pub fn set_sensor_raw(&mut self, port: usize, raw: u16) {
        self.settings.sensors[port].raw = raw;
    }

    /// Encoder count of a motor (whole degrees since power-on).
    pub fn encoder(&self, port: usize) -> i64 {
        self.motors[port].state.angle_deg.floor() as i64
    }

    /// The power the H-bridge applies now (None: braking or coasting).
    pub fn applied_power(&self, port: usize) -> Option<i8> {
        match self.motors[port].applied {
            DriveState::Power(p) => Some(p),
            _ => None,
        }
    }

    fn publish_encoders(&mut self) {
        for m in &mut self.motors {
            let enc = m.state.angle_deg.floor() as i64;
            m.fields[out_field::TACHO_COUNT] = (enc - m.zero_tacho) as i32 as u32;
            m.fields[out_field::BLOCK_TACHO_COUNT] = (enc - m.zero_block) as i32 as u32;
            m.fields[out_field::ROTATION_COUNT] = (enc - m.zero_rotation) as i32 as u32;
            // Unregulated, the firmware reports the speed byte it runs at.
            let driven = matches!(m.applied, DriveState::Power(_));
            m.fields[out_field::ACTUAL_SPEED] = m.taken.actual_speed(driven);
        }
    }

    fn output_module(&mut self) {
        for m in &mut self.motors {
            let flags = m.fields[out_field::UPDATE_FLAGS];
            let enc = m.state.angle_deg.floor() as i64;
            if flags != 0 {
                m.taken.update(
                    flags as u8,
                    m.fields[out_field::MODE] as u8,
                    m.fields[out_field::RUN_STATE] as u8,
                    m.fields[out_field::POWER] as u8 as i8,
                    m.fields[out_field::TACHO_LIMIT],
                );
                if flags & 0x08 != 0 {
                    m.zero_tacho = enc;
                }
                if flags & 0x20 != 0 {
                    m.zero_block = enc;
                }
                if flags & 0x40 != 0 {
                    m.zero_rotation = enc;
                }
                m.fields[out_field::UPDATE_FLAGS] = 0;
            }
            let limit = m.taken.tacho_limit;
            let tacho = (enc - m.zero_tacho).unsigned_abs();
            if limit != 0 && tacho >= u64::from(limit) && m.taken.run_state != 0 {
                m.fields[out_field::RUN_STATE] = 0;
                m.taken.run_state = 0;
            }
            m.pending = match m.taken.drive() {
                Drive::Power(p) => DriveState::Power(p as i8),
                Drive::Brake => DriveState::Brake,
                Drive::Coast => DriveState::Coast,
            };
        }
    }
}

impl Io for HeadlessIo {
    fn frame(&mut self, tick_ms: u32) {
        // Input module: A/D values latched on the last receive frame; the invalid timer.
        for s in &mut self.sensors {
            if s.fields[in_field::TYPE] != s.old_type {
                s.old_type = s.fields[in_field::TYPE];
                s.fields[in_field::INVALID] = 1;
                s.invalid_timer = 20;
            } else if s.invalid_timer > 0 {
                s.invalid_timer -= 1;
                if s.invalid_timer == 0 {
                    s.fields[in_field::INVALID] = 0;
                }
            } else {
                s.fields[in_field::INVALID] = 0;
            }
            if s.fields[in_field::INVALID] == 0 {
                s.fields[in_field::RAW] = s.adc_latched as u32;
                s.fields[in_field::NORMALIZED] = s.adc_latched as u32;
                s.fields[in_field::SCALED] = s.adc_latched as u32;
            }
        }
        self.output_module();
        // The AVR exchange: send PWM on even ticks, receive A/D on odd ones.
        if tick_ms.is_multiple_of(2) {
            for m in &mut self.motors {
                m.applied = m.pending;
            }
        } else {
            for (s, c) in self.sensors.iter_mut().zip(self.settings.sensors) {
                s.adc_latched = c.raw.min(1023);
            }
        }
        // The motors turn for this millisecond; encoders are published every 1 ms.
        let params = self.settings.motor;
        for m in &mut self.motors {
            let drive = match m.applied {
                DriveState::Power(p) => Drive::Power(p as f64),
                DriveState::Brake => Drive::Brake,
                DriveState::Coast => Drive::Coast,
            };
            m.state.step(&params, drive, 0.001);
        }
        self.publish_encoders();
    }

    fn reset_devices(&mut self) {
        for m in &mut self.motors {
            m.fields = [0; 18];
            m.taken = TakenOutput::default();
            m.pending = DriveState::Coast;
            m.applied = DriveState::Coast;
            let enc = m.state.angle_deg.floor() as i64;
            m.zero_tacho = enc;
            m.zero_block = enc;
            m.zero_rotation = enc;
        }
        for s in &mut self.sensors {
            s.fields = [0; 6];
            s.old_type = 0;
        }
        self.publish_encoders();
    }

    fn input(&self, port: usize, field: usize) -> u32 {
        self.sensors[port].fields[field]
    }

    fn set_input(&mut self, port: usize, field: usize, value: u32) {
        self.sensors[port].fields[field] = value;
    }

    fn output(&self, port: usize, field: usize) -> u32 {
        self.motors[port].fields[field]
    }

    fn set_output(&mut self, port: usize, field: usize, value: u32) {
        self.motors[port].fields[field] = value;
    }

    fn battery_mv(&self) -> u16 {
        self.settings.battery_mv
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
        self.sound_files.push(SoundFile {
            tick_ms,
            name: name.to_string(),
            looped,
            volume,
        });
    }

    fn play_tone(&mut self, tick_ms: u32, frequency_hz: u16, duration_ms: u16, _volume: u8) {
        self.tones.push(Tone {
            tick_ms,
            frequency_hz,
            duration_ms,
        });
    }

    fn draw_text(&mut self, x: i16, y: i16, text: &str, clear: bool) {
        if clear {
            self.clear_screen();
        }
        self.texts.push((x, y, text.to_string()));
        place_text(&mut self.screen, x, y, text);
    }

    fn clear_screen(&mut self) {
        self.screen = Default::default();
    }

    fn file_open_write(&mut self, name: &str, size: u32) -> Result<u8, u16> {
        if !valid_name(name) {
            return Err(file_status::ILLEGAL_FILENAME);
        }
        if self.files.contains_key(name) {
            return Err(file_status::FILE_EXISTS);
        }
        let used: u32 = self.files.values().map(|f| f.capacity).sum();
        if used
            .checked_add(size)
            .is_none_or(|total| total > HEADLESS_FLASH_BYTES)
        {
            return Err(file_status::NO_SPACE);
        }
        let slot = self.free_handle()?;
        self.files.insert(
            name.to_string(),
            FlashFile {
                bytes: Vec::new(),
                capacity: size,
            },
        );
        self.handles[slot] = Some(Handle {
            name: name.to_string(),
            write: true,
            pos: 0,
        });
        Ok(slot as u8)
    }

    fn file_open_read(&mut self, name: &str) -> Result<(u8, u32), u16> {
        let len = self
            .files
            .get(name)
            .ok_or(file_status::FILE_NOT_FOUND)?
            .bytes
            .len() as u32;
        let slot = self.free_handle()?;
        self.handles[slot] = Some(Handle {
            name: name.to_string(),
            write: false,
            pos: 0,
        });
        Ok((slot as u8, len))
    }

    fn file_open_append(&mut self, name: &str) -> Result<(u8, u32), u16> {
        let f = self.files.get(name).ok_or(file_status::FILE_NOT_FOUND)?;
        let free = f.capacity.saturating_sub(f.bytes.len() as u32);
        if free == 0 {
            return Err(file_status::FILE_IS_FULL);
        }
        let pos = f.bytes.len();
        let slot = self.free_handle()?;
        self.handles[slot] = Some(Handle {
            name: name.to_string(),
            write: true,
            pos,
        });
        Ok((slot as u8, free))
    }

    fn file_read(&mut self, handle: u8, len: u32) -> (u16, Vec<u8>) {
        let Some(Some(h)) = self.handles.get_mut(handle as usize) else {
            return (file_status::ILLEGAL_HANDLE, Vec::new());
        };
        if h.write {
            return (file_status::ILLEGAL_HANDLE, Vec::new());
        }
        let data = &self.files[&h.name].bytes;
        let end = (h.pos + len as usize).min(data.len());
        let out = data[h.pos..end].to_vec();
        h.pos = end;
        let status = if (out.len() as u32) < len {
            file_status::END_OF_FILE
        } else {
            file_status::SUCCESS
        };
        (status, out)
    }

    fn file_write(&mut self, handle: u8, bytes: &[u8]) -> (u16, u32) {
        let Some(Some(h)) = self.handles.get_mut(handle as usize) else {
            return (file_status::ILLEGAL_HANDLE, 0);
        };
        if !h.write {
            return (file_status::ILLEGAL_HANDLE, 0);
        }
        let Some(f) = self.files.get_mut(&h.name) else {
            return (file_status::ILLEGAL_HANDLE, 0);
        };
        let room = f.capacity as usize - f.bytes.len().min(f.capacity as usize);
        let n = bytes.len().min(room);
        f.bytes.extend_from_slice(&bytes[..n]);
        h.pos += n;
        if n < bytes.len() {
            // d_loader.c dLoaderWriteData: a write past the declared size writes up to it and
            // answers EOFEXSPECTED (also for every later write).
            (file_status::EOF_EXPECTED, n as u32)
        } else {
            (file_status::SUCCESS, n as u32)
        }
    }

    fn file_close(&mut self, handle: u8) -> u16 {
        match self.handles.get_mut(handle as usize) {
            Some(slot @ Some(_)) => {
                *slot = None;
                file_status::SUCCESS
            }
            Some(None) => file_status::HANDLE_ALREADY_CLOSED,
            None => file_status::ILLEGAL_HANDLE,
        }
    }

    fn file_delete(&mut self, name: &str) -> u16 {
        if self.handles.iter().flatten().any(|h| h.name == name) {
            // d_loader.c dLoaderDelete → dLoaderDeleteFilePtr → dLoaderCheckFiles: another
            // handle on the file gives FILEISBUSY.
            return file_status::FILE_IS_BUSY;
        }
        match self.files.remove(name) {
            Some(_) => file_status::SUCCESS,
            None => file_status::FILE_NOT_FOUND,
        }
    }
}

impl HeadlessIo {
    fn free_handle(&self) -> Result<usize, u16> {
        // Handle 0 is the running program's: the firmware opens the program with the lowest
        // free handle and holds it while it runs (`c_cmd.c` cCmdActivateProgram keeps
        // ActiveProgHandle; `d_loader.c` dLoaderGetFreeHandle takes the lowest FREE one).
        self.handles
            .iter()
            .skip(PROGRAM_HANDLE as usize + 1)
            .position(Option::is_none)
            .map(|i| i + PROGRAM_HANDLE as usize + 1)
            .ok_or(file_status::NO_MORE_HANDLES)
    }
}

/// Draws `text` at pixel (x, y) on a screen of 8 text lines of 16 characters: lines are 8
/// pixels high, line 0 at y = 56 (LCD_LINE1), characters 6 pixels wide; what falls outside is
/// clipped.
pub fn place_text(screen: &mut [String; 8], x: i16, y: i16, text: &str) {
    if (0..64).contains(&y) && (0..100).contains(&x) {
        let line = 7 - (y as usize / 8);
        let col = x as usize / 6;
        let row = &mut screen[line];
        let mut chars: Vec<char> = format!("{row:<16}").chars().collect();
        for (i, c) in text.chars().enumerate() {
            if col + i < 16 {
                chars[col + i] = c;
            }
        }
        *row = chars.into_iter().collect::<String>().trim_end().to_string();
    }
}

/// The NXT's file-name rule: 1–15 characters before a 3-letter extension, printable ASCII
/// without spaces or wildcards.
fn valid_name(name: &str) -> bool {
    let Some((stem, ext)) = name.rsplit_once('.') else {
        return false;
    };
    !stem.is_empty()
        && name.len() <= 19
        && ext.len() == 3
        && name
            .bytes()
            .all(|b| b.is_ascii_graphic() && b != b'*' && b != b'?')
}

#[cfg(test)]
mod tests {
    use super::*;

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
        assert_eq!(io.output(0, out_field::ACTUAL_SPEED), 0);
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
        assert_eq!(
            io.file_open_write("log.txt", 4),
            Err(file_status::FILE_EXISTS)
        );
        // The running program holds handle 0 (c_cmd.c cCmdActivateProgram).
        assert_eq!(h, 1, "the first free handle after the program's");
        // d_loader.c dLoaderWriteData: cut to the size, EOFEXSPECTED, again on a full file.
        assert_eq!(io.file_write(h, b"abcdef"), (file_status::EOF_EXPECTED, 4));
        assert_eq!(io.file_write(h, b"g"), (file_status::EOF_EXPECTED, 0));
        // d_loader.c dLoaderCheckFiles: FILEISBUSY while a handle is open on it.
        assert_eq!(io.file_delete("log.txt"), file_status::FILE_IS_BUSY);
        assert_eq!(io.file_close(h), file_status::SUCCESS);
        assert_eq!(io.file_close(h), file_status::HANDLE_ALREADY_CLOSED);
        assert_eq!(io.files["log.txt"].bytes, b"abcd");
        assert_eq!(
            io.file_open_write("bad name", 4),
            Err(file_status::ILLEGAL_FILENAME)
        );
    }
}
