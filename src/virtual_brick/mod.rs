//! A virtual NXT: it answers telegrams byte for byte as firmware 1.29 does, with simulated motors,
//! encoders, a HiTechnic gyro and accelerometer, battery, flash, programs and mailboxes.
//!
//! [`Firmware`] is the brick itself: `handle(telegram) -> Option<reply>`, which reads a telegram
//! with the protocol's own decoder ([`Command::decode_fields`]) and carries out the typed command
//! ([`Firmware::execute`]), plus a simulated clock that advances the motors. [`VirtualBrick`] puts
//! it behind the [`Transport`] trait in process (on a simulated clock, so runs go faster than real
//! time with the same sample timing), and [`server`] serves it over TCP with nxt-python's
//! `nxt-server` protocol (in real time).
//!
//! The motor shafts and the gyro's rate come from the shared [`crate::model`] layer, through a
//! [`Body`] that a simulated robot can replace.

pub use crate::vm::fs;
pub mod hardware;
pub mod server;

use crate::model::gyro::{Gyro, GyroParams};
use crate::model::motor::{DcMotorParams, Drive, MotorModel, MotorParams};
use crate::nxt::clock::Clock;
use crate::nxt::protocol::{
    opcode, request_spec, BrickStatus, Command, Family, OutputSettings, ProtocolError, Reply,
    ALL_OUTPUTS, BRICK_NAME_FIELD_LEN, FILENAME_FIELD_LEN, MAILBOX_COUNT, MAX_LS_LEN,
    NO_REPLY_FLAG,
};
use crate::nxt::transport::{Transport, TransportError};
pub use crate::vm::io::{normalize, scale};
use crate::vm::io::{Io, Kept, Modules};
use crate::vm::rxe::Program;
use crate::vm::{Fault, Interpreter, Status as VmStatus, VmSettings};
use fs::Flash;
use hardware::{BrickWorld, Hardware, Scene};
pub use hardware::{RobotWorld, RobotWorldState};
use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// Status codes the firmware answers with, as bytes for the devices' code: names for rows of
/// [`BrickStatus`], the one status table (the protocol reference §4).
pub mod status {
    use crate::nxt::protocol::BrickStatus;
    /// Success.
    pub const OK: u8 = BrickStatus::Success.code();
    /// Pending communication transaction in progress.
    pub const PENDING: u8 = BrickStatus::Pending.code();
    /// Specified mailbox queue is empty.
    pub const MAILBOX_EMPTY: u8 = BrickStatus::EmptyMailbox.code();
    /// Undefined error (also "not allowed over this link").
    pub const UNDEFINED: u8 = BrickStatus::UndefinedError.code();
    /// Unknown command opcode.
    pub const UNKNOWN_COMMAND: u8 = BrickStatus::UnknownCommand.code();
    /// Insane packet.
    pub const BAD_PACKET: u8 = BrickStatus::InsanePacket.code();
    /// Data contains out-of-range values.
    pub const ILLEGAL_VALUE: u8 = BrickStatus::IllegalValue.code();
    /// Communication bus error.
    pub const BUS_ERROR: u8 = BrickStatus::CommBusError.code();
    /// Channel not configured or busy.
    pub const CHANNEL_NOT_READY: u8 = BrickStatus::ChannelNotReady.code();
    /// No active program.
    pub const NO_PROGRAM: u8 = BrickStatus::NoActiveProgram.code();
    /// Illegal size specified.
    pub const INVALID_SIZE: u8 = BrickStatus::IllegalSize.code();
    /// Illegal mailbox queue ID.
    pub const INVALID_QUEUE: u8 = BrickStatus::IllegalMailbox.code();
}

/// What moves the sensors: the robot's body. The default, [`Resting`], is a robot held still.
pub trait Body: Send {
    /// Advances the body by `dt_s`, given the three motor shaft speeds (deg/s).
    fn advance(&mut self, dt_s: f64, motor_speeds_deg_s: [f64; 3]);
    /// The rate the gyro senses, deg/s.
    fn gyro_rate_deg_s(&self) -> f64;
    /// The accelerometer's x, y, z in counts (about 200 per g).
    fn accel_counts(&self) -> [i16; 3];
}

/// A robot held still and upright: no rotation, 1 g along the accelerometer's x (up) axis.
#[derive(Debug, Clone, Copy, Default)]
pub struct Resting;

impl Body for Resting {
    fn advance(&mut self, _: f64, _: [f64; 3]) {}
    fn gyro_rate_deg_s(&self) -> f64 {
        0.0
    }
    fn accel_counts(&self) -> [i16; 3] {
        [200, 0, 0]
    }
}

/// The brick's own constants, typed: what `[virtual]` gives the firmware (the config layer
/// builds them from the robot file; [`Default`] is the file's defaults).
#[derive(Debug, Clone, PartialEq)]
pub struct BrickSettings {
    /// Seed of the brick's noise streams.
    pub seed: u64,
    /// Brick name.
    pub name: String,
    /// Battery voltage, mV.
    pub battery_mv: u32,
    /// Simulated time one command round trip takes in process, ms.
    pub command_latency_ms: f64,
    /// An inertia clamped on each DC motor's shaft on the bench, kg m².
    pub bench_load_inertia_kg_m2: f64,
    /// User flash, bytes.
    pub flash_bytes: u32,
    /// Sensor port of the HiTechnic gyro, 1..=4.
    pub gyro_port: u8,
    /// Sensor port of the HiTechnic accelerometer, 1..=4.
    pub accel_port: u8,
    /// The gyro (the truth).
    pub gyro: GyroParams,
    /// The seed's first-order motors (all three alike).
    pub motor: MotorParams,
    /// The analog sensors besides the gyro: a touch sensor and a light sensor.
    pub sensors: BenchSensors,
}

/// The analog sensors the brick's world holds besides the gyro (`virtual.touch_port`,
/// `virtual.light_port`): a touch sensor pressed on a schedule and a light sensor over the
/// floor. The input module (`vm::input`) turns their A/D values into the readings.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BenchSensors {
    /// The touch sensor's port (0..4), if one is attached.
    pub touch_port: Option<usize>,
    /// When it is held down: each `(on_s, off_s)` on the brick's clock, s.
    pub touch_presses: Vec<(f64, f64)>,
    /// The light sensor's port (0..4), if one is attached.
    pub light_port: Option<usize>,
    /// The floor under it, as the percent its lamp-lit reading gives (0..=100).
    pub light_floor_pct: f64,
}

/// A touch sensor's A/D value released: nothing pulls the input down.
pub const TOUCH_RELEASED_AD: u16 = 1023;
/// A touch sensor's A/D value held down (its switch pulls the input low).
pub const TOUCH_PRESSED_AD: u16 = 183;

impl BenchSensors {
    /// What the A/D converter reads on `port` at `now_s`, if one of these sensors is there.
    /// The light sensor's value is the one whose LIGHT_ACTIVE percent reading is the floor's
    /// (the inverse of `c_input.c`'s full scale: zero 200, 68 % of full scale), the same with
    /// the lamp off (no ambient light is modelled).
    pub fn adc(&self, port: usize, now_s: f64) -> Option<u16> {
        if self.touch_port == Some(port) {
            let held = self
                .touch_presses
                .iter()
                .any(|&(on, off)| (on..off).contains(&now_s));
            Some(if held {
                TOUCH_PRESSED_AD
            } else {
                TOUCH_RELEASED_AD
            })
        } else if self.light_port == Some(port) {
            let normalized = (self.light_floor_pct.clamp(0.0, 100.0) * 1023.0 / 100.0).round();
            Some((200.0 + (1023.0 - normalized) * 0.68).round() as u16)
        } else {
            None
        }
    }
}

impl Default for BrickSettings {
    fn default() -> BrickSettings {
        BrickSettings {
            seed: 1,
            name: "NXT".into(),
            battery_mv: 8200,
            command_latency_ms: 2.0,
            bench_load_inertia_kg_m2: 0.0,
            flash_bytes: 131_072,
            gyro_port: 4,
            accel_port: 1,
            gyro: GyroParams {
                offset_counts: 599.6,
                noise_std_counts: 0.2,
                drift_counts_per_min: 1.0,
                counts_per_deg_s: 1.0,
            },
            motor: MotorParams {
                no_load_speed_deg_s: 900.0,
                time_constant_s: 0.1,
                coast_time_constant_s: 0.5,
            },
            sensors: BenchSensors {
                light_floor_pct: 50.0,
                ..BenchSensors::default()
            },
        }
    }
}

impl BrickSettings {
    /// The first-order motors of [`BrickSettings::motor`], all three alike.
    pub fn first_order_motors(&self) -> MotorModel {
        MotorModel::FirstOrder(self.motor)
    }
}

/// How a program ended on the virtual brick.
#[derive(Debug, Clone, PartialEq)]
pub enum ProgramEnd {
    /// It ran to its end.
    Finished,
    /// STOP PROGRAM (or a new START) stopped it.
    Stopped,
    /// It faulted: the firmware stops it and shows the error.
    Faulted(Fault),
    /// The file is not a program the firmware runs ("File error!" on the brick).
    NotLoaded(String),
}

/// A program that ran on the virtual brick.
#[derive(Debug, Clone, PartialEq)]
pub struct ProgramOutcome {
    /// Its file name.
    pub name: String,
    /// Brick time when it started and ended, s.
    pub started_at_s: f64,
    /// Brick time when it ended, s.
    pub ended_at_s: f64,
    /// How.
    pub end: ProgramEnd,
}

/// The virtual brick's firmware and hardware.
pub struct Firmware {
    name: String,
    bt_address: [u8; 6],
    /// The brick's modules over its world: the firmware owns them and lends them to the
    /// running program's VM for each frame.
    modules: Box<Hardware>,
    /// The running program's VM.
    vm: Option<Box<Interpreter>>,
    /// The running program's name and start time.
    program: Option<(String, f64)>,
    last_outcome: Option<ProgramOutcome>,
    vm_settings: VmSettings,
}

impl std::fmt::Debug for Firmware {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Firmware")
            .field("now_s", &self.now_s())
            .field("name", &self.name)
            .field("program", &self.program())
            .finish_non_exhaustive()
    }
}

fn put_name(out: &mut Vec<u8>, name: &str, width: usize) {
    let mut field = vec![0u8; width];
    let n = name.len().min(width - 1);
    field[..n].copy_from_slice(&name.as_bytes()[..n]);
    out.extend_from_slice(&field);
}

/// A failed command: its status, and the payload to send when it is not all zeros.
struct Fail {
    status: u8,
    payload: Option<Vec<u8>>,
}

impl From<u8> for Fail {
    fn from(status: u8) -> Fail {
        Fail {
            status,
            payload: None,
        }
    }
}

impl From<BrickStatus> for Fail {
    fn from(status: BrickStatus) -> Fail {
        Fail::from(status.code())
    }
}

/// The most data one READ reply carries on a 64-byte link.
const MAX_READ_DATA: usize = 58;

impl Firmware {
    /// A brick with `settings`, at time 0, holding still, whose three motors are `motors` (the
    /// seed's first-order motors, [`BrickSettings::first_order_motors`], or the robot's DC motors).
    /// On the bench a DC motor's shaft also turns `settings.bench_load_inertia_kg_m2`.
    pub fn from_settings(config: &BrickSettings, motors: MotorModel) -> Firmware {
        let motors = match motors {
            MotorModel::Dc(dc) => MotorModel::Dc(DcMotorParams {
                inertia_kg_m2: dc.inertia_kg_m2 + config.bench_load_inertia_kg_m2.max(0.0),
                ..dc
            }),
            first_order => first_order,
        };
        let seed = config.seed;
        let battery_mv = config.battery_mv.min(u32::from(u16::MAX)) as u16;
        let motor_params = motors.at_battery(f64::from(battery_mv));
        let world = BrickWorld {
            battery_mv,
            motor_model: motors,
            motor_params,
            motors: Default::default(),
            gyro: Gyro::new(
                config.gyro,
                // The gyro's noise has its own stream.
                seed ^ 0x6779_726f,
            ),
            gyro_port: usize::from(config.gyro_port.saturating_sub(1)),
            accel_port: usize::from(config.accel_port.saturating_sub(1)),
            sensors: config.sensors.clone(),
            touch_held_by_hand: false,
            scene: Scene::Bench(Box::new(Resting)),
        };
        let flash = Flash::new(config.flash_bytes as usize);
        let modules = Modules::with_world(world, flash, Kept::BRICK);
        Firmware {
            name: config.name.clone(),
            // LEGO's OUI 00:16:53, then three bytes from the seed.
            bt_address: [
                0x00,
                0x16,
                0x53,
                (seed >> 16) as u8,
                (seed >> 8) as u8,
                seed as u8,
            ],
            modules: Box::new(modules),
            vm: None,
            program: None,
            last_outcome: None,
            vm_settings: VmSettings {
                seed,
                ..VmSettings::default()
            },
        }
    }

    fn hw(&self) -> &Hardware {
        &self.modules
    }

    fn hw_mut(&mut self) -> &mut Hardware {
        &mut self.modules
    }

    /// The flash file system.
    pub fn flash(&self) -> &Flash {
        &self.hw().flash
    }

    /// The flash file system, to stage or inspect files.
    pub fn flash_mut(&mut self) -> &mut Flash {
        &mut self.hw_mut().flash
    }

    /// Replaces what moves the sensors on the bench (e.g. a simulated pendulum); the robot is
    /// held and its motors spin free.
    pub fn set_body(&mut self, body: Box<dyn Body>) {
        self.hw_mut().world.scene = Scene::Bench(body);
    }

    /// Stands the brick in a robot on the floor (`virtual.world = "robot"`): two of its motors
    /// are the robot's wheels, its gyro senses the robot's pitch rate, and the battery is the
    /// robot's.
    pub fn set_robot(&mut self, robot: RobotWorld, battery_mv: u16) {
        self.set_battery_mv(battery_mv);
        self.hw_mut().world.scene = Scene::Robot(Box::new(robot));
    }

    /// Holds the touch sensor (`virtual.touch_port`) down by hand, or lets it go; its schedule
    /// (`virtual.touch_presses`) presses it as well. Returns the sensor's port (0..4), or `None`
    /// (and changes nothing) when the brick has no touch sensor.
    pub fn set_touch_held(&mut self, held: bool) -> Option<usize> {
        let world = &mut self.hw_mut().world;
        let port = world.sensors.touch_port?;
        world.touch_held_by_hand = held;
        Some(port)
    }

    /// The gyro's constants (what a measurement of it should find).
    pub fn gyro_params(&self) -> GyroParams {
        *self.hw().world.gyro.params()
    }

    /// Replaces the gyro (e.g. by the one `run --sim` simulates), with the seed of its noise.
    pub fn set_gyro(&mut self, params: GyroParams, seed: u64) {
        self.hw_mut().world.gyro = Gyro::new(params, seed);
    }

    /// The robot world's state, when the brick stands in one.
    pub fn robot_state(&self) -> Option<RobotWorldState> {
        self.hw().world.robot_state()
    }

    /// The settings of the VM that runs programs (its timing estimate, its random seed).
    pub fn set_vm_settings(&mut self, settings: VmSettings) {
        self.vm_settings = settings;
    }

    /// How the last program that ran ended (None while none has ended).
    pub fn last_outcome(&self) -> Option<&ProgramOutcome> {
        self.last_outcome.as_ref()
    }

    /// The screen's 8 text lines (what programs drew).
    pub fn screen(&self) -> &[String; 8] {
        &self.hw().screen
    }

    /// The motor model of the three ports.
    pub fn motor_model(&self) -> &MotorModel {
        &self.hw().world.motor_model
    }

    /// The battery voltage GET BATTERY LEVEL reports, mV.
    pub fn battery_mv(&self) -> u16 {
        self.hw().world.battery_mv
    }

    /// Changes the battery voltage: what GET BATTERY LEVEL reports and, for DC motors, what
    /// drives them from now on.
    pub fn set_battery_mv(&mut self, battery_mv: u16) {
        self.hw_mut().world.set_battery_mv(battery_mv);
    }

    /// The simulated time, s.
    pub fn now_s(&self) -> f64 {
        self.hw().now_s
    }

    /// The last tones played (frequency Hz, duration ms), by direct commands and programs (at
    /// most [`hardware::TONES_KEPT`]).
    pub fn tones(&self) -> Vec<(u16, u16)> {
        let tones = self.hw().tones.iter();
        tones.map(|t| (t.frequency_hz, t.duration_ms)).collect()
    }

    /// The sound files programs asked to play (name, looped, volume 0..=4), oldest first.
    pub fn sound_files(&self) -> Vec<(String, bool, u8)> {
        let files = self.hw().sound_files.iter();
        files
            .map(|f| (f.name.clone(), f.looped, f.volume))
            .collect()
    }

    /// The power a motor port is driven at (0 when idle), %.
    pub fn motor_power(&self, port: usize) -> i8 {
        match self.hw().outputs[port].drive() {
            Drive::Power(p) => p as i8,
            _ => 0,
        }
    }

    /// The shaft speed of a motor, deg/s.
    pub fn motor_speed_deg_s(&self, port: usize) -> f64 {
        self.hw().world.motors[port].speed_deg_s
    }

    /// The running program's name, if any.
    pub fn program(&self) -> Option<&str> {
        self.program.as_ref().map(|(n, _)| n.as_str())
    }

    /// Advances the simulation to `t_s` (at most a day at a time; a non-finite time is
    /// ignored): the physics in steps of at most 1 ms, and at every millisecond the firmware's
    /// frame: the other modules, then the running program's VM.
    pub fn advance_to(&mut self, t_s: f64) {
        if !t_s.is_finite() {
            return;
        }
        let t_s = t_s.min(self.now_s() + 86_400.0);
        loop {
            let hw = self.hw_mut();
            let boundary = hw.next_frame_ms as f64 / 1000.0;
            if boundary <= hw.now_s + 1e-9 {
                let tick = hw.next_frame_ms;
                hw.now_s = hw.now_s.max(boundary);
                hw.next_frame_ms += 1;
                self.frame(tick as u32);
                continue;
            }
            if hw.now_s >= t_s {
                break;
            }
            let until = t_s.min(boundary);
            let dt = until - hw.now_s;
            hw.physics(dt);
            hw.now_s = if until == boundary {
                boundary
            } else {
                hw.now_s + dt
            };
        }
    }

    /// One 1 ms frame: the modules' pass, then the running program's VM, on the modules the
    /// firmware lends it.
    fn frame(&mut self, tick_ms: u32) {
        let Some(vm) = self.vm.as_mut() else {
            self.modules.frame(tick_ms);
            return;
        };
        vm.frame(&mut *self.modules);
        let ended = match vm.status() {
            VmStatus::Running => None,
            VmStatus::Finished => Some(ProgramEnd::Finished),
            VmStatus::Faulted(f) => Some(ProgramEnd::Faulted(f.clone())),
            // DeactivateFlag (STOP PROGRAM, or the program through the IO map): the devices
            // are reset in this frame. The firmware resets them one pass later (VM_RESET1,
            // which also ends ActiveProgHandle), so motors stop here up to 1 ms sooner and
            // GET CURRENT PROGRAM NAME answers ERR_NO_PROG a pass sooner.
            VmStatus::Aborted => Some(ProgramEnd::Stopped),
        };
        if let Some(end) = ended {
            self.end_program(end);
        }
    }

    /// Starts `program` (already loaded) on the VM: the devices are reset and the mailboxes
    /// emptied, as the firmware does.
    fn start_program(&mut self, name: String, program: Program) {
        if self.program.is_some() {
            self.end_program(ProgramEnd::Stopped);
        }
        let hw = &mut *self.modules;
        if let Some(robot) = hw.world.robot_mut() {
            robot.restart();
        }
        // The firmware holds the program's file open while it runs (`c_cmd.c`
        // cCmdActivateProgram keeps ActiveProgHandle), on the lowest free handle: 0 on an idle
        // brick, so the program's first own file gets 1. It is closed when the program ends.
        if let Ok((h, _)) = hw.flash.open_read(&name) {
            hw.program_handles.push(h);
        }
        // The UI's EXECUTE_FILE (`Functions.inl`): strcpy(pMapCmd->FileName, the file's name),
        // then ActivateFlag, which cCmdCtrl clears as it activates the program.
        {
            use crate::vm::iomap::{command, module};
            let cmd = hw.iomaps.map_mut(module::COMMAND);
            let n = name.len().min(command::FILE_NAME_BYTES - 1);
            cmd[command::FILE_NAME..command::FILE_NAME + n].copy_from_slice(&name.as_bytes()[..n]);
            cmd[command::FILE_NAME + n] = 0;
        }
        let now = hw.now_s;
        let settings = VmSettings {
            start_tick_ms: hw.next_frame_ms as u32,
            ..self.vm_settings.clone()
        };
        let vm = Interpreter::new(std::sync::Arc::new(program), hw, settings);
        self.vm = Some(Box::new(vm));
        self.program = Some((name, now));
    }

    /// Ends the running program (its devices are reset) and records how.
    fn end_program(&mut self, end: ProgramEnd) {
        if let Some(mut vm) = self.vm.take() {
            vm.stop(&mut *self.modules);
        }
        let hw = &mut *self.modules;
        let now = hw.now_s;
        // A STOP PROGRAM not yet acted on was for this program (cCmdCtrl would have consumed
        // it before the next one ran): it must not abort the next.
        let at = crate::vm::iomap::command::DEACTIVATE_FLAG;
        hw.iomaps.map_mut(crate::vm::iomap::module::COMMAND)[at] = 0;
        hw.close_program_files();
        if let Some(robot) = hw.world.robot_mut() {
            robot.stop();
        }
        if let Some((name, started)) = self.program.take() {
            self.last_outcome = Some(ProgramOutcome {
                name,
                started_at_s: started,
                ended_at_s: now,
                end,
            });
        }
        self.hw_mut().reset_io();
    }

    /// Handles one telegram as the firmware does; `None` when no reply goes back (a no-reply
    /// command, an unknown type byte, or a telegram too short to have an opcode).
    pub fn handle(&mut self, telegram: &[u8]) -> Option<Vec<u8>> {
        let reply = self.respond(telegram)?;
        (telegram[0] & NO_REPLY_FLAG == 0).then_some(reply)
    }

    /// Handles one telegram and returns the reply the firmware would send if one had been
    /// asked for, also for a no-reply telegram (the server needs the handle an OPEN got);
    /// `None` for an unknown type byte or a telegram too short to have an opcode. The telegram
    /// is read by the protocol's own decoder ([`Command::decode_fields`]) and carried out by
    /// [`Firmware::execute`]; what does not decode is answered as the firmware answers it.
    pub fn respond(&mut self, telegram: &[u8]) -> Option<Vec<u8>> {
        if telegram.len() < 2 {
            return None;
        }
        Family::of_type_byte(telegram[0])?;
        let reply = match Command::decode_fields(telegram) {
            // c_cmd.c RC_MESSAGE_READ does all its work inside `if (SendResponse == TRUE)`:
            // asked for no reply, it reads (and removes) nothing.
            Ok((Command::MessageRead { .. }, _)) if telegram[0] & NO_REPLY_FLAG != 0 => {
                let spec = request_spec(telegram)?;
                Firmware::reply(spec.opcode, 0, Ok(vec![0; spec.reply.min_payload()]))
            }
            Ok((command, _)) => self.execute(&command),
            Err(error) => {
                let result = self.refuse(telegram, &error);
                let payload = request_spec(telegram).map_or(0, |s| s.reply.min_payload());
                Firmware::reply(telegram[1], payload, result)
            }
        };
        Some(reply.to_telegram())
    }

    /// Carries out one command as the firmware does and returns its reply (which goes back only
    /// when the telegram asked for one).
    pub fn execute(&mut self, command: &Command) -> Reply {
        let spec = command.spec();
        let result = match command {
            Command::StartProgram { name } => self.start(name),
            Command::StopProgram if self.program.is_none() => Err(status::NO_PROGRAM.into()),
            Command::StopProgram => {
                // c_cmd.c RC_STOP_PROGRAM sets Command.mod's DeactivateFlag and answers at
                // once; the program runs no further instruction: cCmdCtrl, next in the same
                // scheduler pass (m_sched.c runs Comm first, Cmd after it), aborts it
                // (PROG_ABORT), so here the next frame does (`frame`: VmStatus::Aborted), and
                // until then it is still the current program.
                let at = crate::vm::iomap::command::DEACTIVATE_FLAG;
                self.hw_mut()
                    .iomaps
                    .map_mut(crate::vm::iomap::module::COMMAND)[at] = 1;
                Ok(vec![])
            }
            Command::PlaySoundFile { name, looping } => {
                let found = ascii(name).is_some_and(|n| self.flash().contents(n).is_some());
                if found {
                    // c_cmd.c RC_PLAY_SOUND_FILE: Mode ONCE or LOOP, the name, SOUND_UPDATE
                    // (the volume stays as it is).
                    let sound = &mut self.hw_mut().sound;
                    let volume = sound.map[crate::vm::sound::offset::VOLUME];
                    sound.request_file(name, *looping, volume);
                    Ok(vec![])
                } else {
                    Err(status::ILLEGAL_VALUE.into())
                }
            }
            Command::PlayTone {
                frequency_hz,
                duration_ms,
            } => {
                self.hw_mut().tone(*frequency_hz, *duration_ms);
                Ok(vec![])
            }
            Command::SetOutputState(s) => self.set_output_state(s),
            Command::SetInputMode {
                port,
                sensor_type,
                sensor_mode,
                slope,
            } => self.port_in(*port).map_err(Fail::from).map(|p| {
                let mode = sensor_mode.to_byte() | slope;
                self.hw_mut().set_input_mode(p, sensor_type.to_byte(), mode);
                vec![]
            }),
            Command::GetOutputState { port } => self.output_state(*port),
            Command::GetInputValues { port } => self.input_values(*port),
            // c_cmd.c RC_RESET_IN_VAL: SensorValue = 0 (Raw and Normalized stay).
            Command::ResetInputScaledValue { port } => {
                self.port_in(*port).map_err(Fail::from).map(|p| {
                    self.hw_mut().inputs[p].scaled = 0;
                    vec![]
                })
            }
            Command::MessageWrite { inbox, message } => self.message_write(*inbox, message),
            Command::ResetMotorPosition { port, relative } => {
                self.port_out(*port).map_err(Fail::from).map(|p| {
                    let o = &mut self.hw_mut().outputs[p];
                    if *relative {
                        o.block_zero_deg = o.published_deg;
                    } else {
                        o.rotation_zero_deg = o.published_deg;
                    }
                    vec![]
                })
            }
            Command::GetBatteryLevel => Ok(self.battery_mv().to_le_bytes().to_vec()),
            Command::StopSoundPlayback => {
                // c_cmd.c RC_STOP_SOUND: the sound module's State = SOUND_STOP.
                self.hw_mut().sound.map[crate::vm::sound::offset::STATE] = crate::vm::sound::STOP;
                Ok(vec![])
            }
            Command::KeepAlive => {
                // c_cmd.c RC_KEEP_ALIVE: the UI's SleepTimeout (minutes) in ms.
                let ui = self.hw().iomaps.map(crate::vm::iomap::module::UI);
                let minutes = u32::from(ui[crate::vm::iomap::ui::SLEEP_TIMEOUT]);
                Ok((minutes * 60_000).to_le_bytes().to_vec())
            }
            Command::LsGetStatus { port } => {
                self.port_in(*port)
                    .map_err(Fail::from)
                    .and_then(|p| match self.hw().ls_status(p) {
                        Ok(n) => Ok(vec![n]),
                        Err(st) => Firmware::with_status(st, vec![0]),
                    })
            }
            Command::LsWrite { port, tx, rx_len } => self
                .ls_write_allowed(*port, tx.len(), usize::from(*rx_len))
                .and_then(|p| {
                    self.hw_mut().ls_start(p, tx, usize::from(*rx_len))?;
                    Ok(vec![])
                }),
            Command::LsRead { port } => self.port_in(*port).map_err(Fail::from).and_then(|p| {
                match self.hw_mut().ls_take(p) {
                    Ok(data) => {
                        let mut v = vec![data.len() as u8];
                        v.extend_from_slice(&data);
                        v.resize(17, 0);
                        Ok(v)
                    }
                    Err(st) => Firmware::with_status(st, vec![0; 17]),
                }
            }),
            Command::GetCurrentProgramName => match self.program() {
                Some(name) => {
                    let mut v = Vec::new();
                    put_name(&mut v, name, FILENAME_FIELD_LEN);
                    Ok(v)
                }
                None => Err(status::NO_PROGRAM.into()),
            },
            Command::MessageRead {
                remote_inbox,
                local_inbox,
                remove,
            } => self.message_read(*remote_inbox, *local_inbox, *remove),
            _ => self.system(command),
        };
        Firmware::reply(spec.opcode, spec.reply.min_payload(), result)
    }

    /// The reply to `opcode` for what a command gave: an error's payload, unless it carries its
    /// own, is zero-filled to the command's normal length (`error_payload` bytes), as the
    /// firmware does.
    fn reply(opcode: u8, error_payload: usize, result: Result<Vec<u8>, Fail>) -> Reply {
        let (status, payload) = match result {
            Ok(p) => (status::OK, p),
            Err(Fail { status, payload }) => {
                (status, payload.unwrap_or_else(|| vec![0; error_payload]))
            }
        };
        Reply {
            opcode,
            status: BrickStatus::from_byte(status),
            payload,
        }
    }

    /// The firmware's answer to a telegram the decoder refused, in the firmware's order: an
    /// opcode it does not implement is "unknown command" (BOOT, off USB, "undefined error"); a
    /// MESSAGE WRITE or LS WRITE whose body is short or wrong first gets the checks that come
    /// before the body's; any other short telegram is an "insane packet".
    fn refuse(&mut self, t: &[u8], error: &ProtocolError) -> Result<Vec<u8>, Fail> {
        let row = request_spec(t).map(|s| (s.family, s.opcode));
        if let ProtocolError::UnknownCommand { .. } = error {
            return match row {
                Some((Family::System, opcode::BOOT)) => {
                    Firmware::with_status(status::UNDEFINED, vec![0; 4])
                }
                _ => Err(status::UNKNOWN_COMMAND.into()),
            };
        }
        match row {
            Some((Family::Direct, opcode::MESSAGE_WRITE)) if t.len() >= 4 => {
                self.message_write_allowed(t[2])?;
                Err(status::ILLEGAL_VALUE.into())
            }
            Some((Family::Direct, opcode::LS_WRITE)) if t.len() >= 5 => {
                self.ls_write_allowed(t[2], usize::from(t[3]), usize::from(t[4]))?;
                Err(status::BAD_PACKET.into())
            }
            _ => Err(status::BAD_PACKET.into()),
        }
    }

    /// An error status whose reply still carries a payload (e.g. LS GET STATUS's byte count).
    fn with_status(status: impl Into<BrickStatus>, payload: Vec<u8>) -> Result<Vec<u8>, Fail> {
        Err(Fail {
            status: status.into().code(),
            payload: Some(payload),
        })
    }

    fn port_out(&self, p: u8) -> Result<usize, u8> {
        if p < 3 {
            Ok(p as usize)
        } else {
            Err(status::ILLEGAL_VALUE)
        }
    }

    fn port_in(&self, p: u8) -> Result<usize, u8> {
        if p < 4 {
            Ok(p as usize)
        } else {
            Err(status::ILLEGAL_VALUE)
        }
    }

    /// START PROGRAM: the firmware replies as soon as the file exists; its UI then loads the
    /// program, or shows "File error!" and runs nothing.
    fn start(&mut self, name: &str) -> Result<Vec<u8>, Fail> {
        if ascii(name).and_then(|n| self.flash().contents(n)).is_none() {
            return Err(status::ILLEGAL_VALUE.into());
        }
        // c_cmd.c RC_START_PROGRAM: strncpy(pMapUi->LMSfilename, name, FILENAME_LENGTH + 1),
        // the rest of the 20 bytes NUL.
        let mut lms = [0u8; 20];
        let n = name.len().min(lms.len());
        lms[..n].copy_from_slice(&name.as_bytes()[..n]);
        let at = crate::vm::iomap::ui::LMS_FILENAME;
        self.hw_mut().iomaps.map_mut(crate::vm::iomap::module::UI)[at..at + 20]
            .copy_from_slice(&lms);
        let Some(bytes) = ascii(name).and_then(|n| self.flash().contents(n)) else {
            return Err(status::ILLEGAL_VALUE.into());
        };
        let name = name.to_string();
        match Program::load(bytes) {
            Ok(program) => {
                self.start_program(name, program);
            }
            Err(e) => {
                if self.program.is_some() {
                    self.end_program(ProgramEnd::Stopped);
                }
                let now = self.now_s();
                self.last_outcome = Some(ProgramOutcome {
                    name,
                    started_at_s: now,
                    ended_at_s: now,
                    end: ProgramEnd::NotLoaded(e.to_string()),
                });
            }
        }
        Ok(vec![])
    }

    fn set_output_state(&mut self, s: &OutputSettings) -> Result<Vec<u8>, Fail> {
        let ports: Vec<usize> = if s.port == ALL_OUTPUTS {
            vec![0, 1, 2]
        } else {
            vec![self.port_out(s.port)?]
        };
        for p in ports {
            let o = &mut self.hw_mut().outputs[p];
            o.power = s.power_pct.clamp(-100, 100);
            o.mode = s.mode.0;
            o.regulation_mode = s.regulation_mode.to_byte();
            o.turn_ratio = s.turn_ratio_pct;
            o.run_state = s.run_state.to_byte();
            o.tacho_limit = s.tacho_limit_deg;
            // The firmware's SET OUTPUT STATE asks the output module for all three.
            o.update_flags |=
                hardware::UPDATE_MODE | hardware::UPDATE_SPEED | hardware::UPDATE_TACHO_LIMIT;
            // A new move restarts the tacho count (NXC's OnFwd resets it the same way).
            o.tacho_zero_deg = o.published_deg;
        }
        Ok(vec![])
    }

    fn output_state(&self, port: u8) -> Result<Vec<u8>, Fail> {
        let p = self.port_out(port)?;
        let o = &self.hw().outputs[p];
        let mut v = vec![
            p as u8,
            o.power as u8,
            o.mode,
            o.regulation_mode,
            o.turn_ratio as u8,
            o.run_state,
        ];
        v.extend_from_slice(&o.tacho_limit.to_le_bytes());
        v.extend_from_slice(&o.count(o.tacho_zero_deg).to_le_bytes());
        v.extend_from_slice(&o.count(o.block_zero_deg).to_le_bytes());
        v.extend_from_slice(&o.count(o.rotation_zero_deg).to_le_bytes());
        Ok(v)
    }

    fn input_values(&self, port: u8) -> Result<Vec<u8>, Fail> {
        let p = self.port_in(port)?;
        let hw = self.hw();
        // c_cmd.c RC_GET_IN_VALS: the IO map's fields, the normalized value again in place of
        // the calibrated one.
        let i = hw.inputs[p];
        let mut v = vec![p as u8, u8::from(i.valid()), 0, i.sensor_type, i.mode];
        v.extend_from_slice(&i.ad_raw.to_le_bytes());
        v.extend_from_slice(&i.normalized.to_le_bytes());
        v.extend_from_slice(&i.scaled.to_le_bytes());
        v.extend_from_slice(&i.normalized.to_le_bytes());
        Ok(v)
    }

    /// MESSAGE WRITE's checks before its message's, in `c_cmd.c` cCmdMessageWrite's order: the
    /// mailbox is 0..=19, a program runs.
    fn message_write_allowed(&self, inbox: u8) -> Result<(), Fail> {
        if inbox >= MAILBOX_COUNT {
            return Err(status::INVALID_QUEUE.into());
        }
        self.program.as_ref().ok_or(status::NO_PROGRAM)?;
        Ok(())
    }

    /// RC_MESSAGE_WRITE: the message, with the NUL the telegram carried, into the running
    /// program's mailbox, in its pool (`vm::mailbox`); a full pool is ERR_MEM (the firmware
    /// compacts and tries again first, which the VM's pool count already includes).
    fn message_write(&mut self, inbox: u8, message: &[u8]) -> Result<Vec<u8>, Fail> {
        self.message_write_allowed(inbox)?;
        let vm = self.vm.as_mut().ok_or(status::NO_PROGRAM)?;
        let st = vm
            .message_write(usize::from(inbox), &[message, &[0]].concat())
            .unwrap_or_else(|f| f.kind.code());
        match st {
            0 => Ok(vec![]),
            st => Err((st as u8).into()),
        }
    }

    /// RC_MESSAGE_READ: cCmdMessageGetSize (no program, then the mailbox's range, checked
    /// first), then cCmdMessageRead; the reply carries the local mailbox, the count and the
    /// message padded to MAX_MESSAGE_SIZE.
    fn message_read(&mut self, remote: u8, local: u8, remove: bool) -> Result<Vec<u8>, Fail> {
        let vm = self.vm.as_mut().ok_or(status::NO_PROGRAM)?;
        if remote >= MAILBOX_COUNT {
            return Err(status::INVALID_QUEUE.into());
        }
        let (st, m) = vm
            .message_read(usize::from(remote), remove)
            .unwrap_or_else(|f| (f.kind.code(), Vec::new()));
        let mut v = vec![local, m.len() as u8];
        v.extend_from_slice(&m);
        v.resize(61, 0);
        match st as u8 {
            status::OK => Ok(v),
            st => Firmware::with_status(st, v),
        }
    }

    /// LS WRITE's checks before its data's: the port, its low-speed setup, the two lengths.
    fn ls_write_allowed(&self, port: u8, tx_len: usize, rx_len: usize) -> Result<usize, Fail> {
        let p = self.port_in(port)?;
        self.hw().lowspeed_port(p)?;
        if tx_len > MAX_LS_LEN || rx_len > MAX_LS_LEN {
            return Err(status::INVALID_SIZE.into());
        }
        Ok(p)
    }

    /// The system commands (files, versions, names).
    fn system(&mut self, command: &Command) -> Result<Vec<u8>, Fail> {
        match command {
            Command::OpenRead { name } => {
                let (h, size) = self.hw_mut().flash.open_read(file_name(name)?)?;
                let mut v = vec![h];
                v.extend_from_slice(&size.to_le_bytes());
                Ok(v)
            }
            Command::OpenWrite { name, size_bytes } => {
                self.open_write(name, *size_bytes, false, false)
            }
            Command::OpenWriteLinear { name, size_bytes } => {
                self.open_write(name, *size_bytes, true, false)
            }
            Command::OpenWriteData { name, size_bytes } => {
                self.open_write(name, *size_bytes, false, true)
            }
            Command::Read { handle, count } => {
                let (h, count) = (*handle, *count);
                let want = usize::from(count).min(MAX_READ_DATA);
                let mut v = vec![h];
                v.extend_from_slice(&count.to_le_bytes());
                match self.hw_mut().flash.read(h, want) {
                    Ok((mut data, st)) => {
                        data.resize(want, 0);
                        v.extend_from_slice(&data);
                        if st == fs::OK {
                            Ok(v)
                        } else {
                            Firmware::with_status(st, v)
                        }
                    }
                    Err(st) => Firmware::with_status(st, v),
                }
            }
            Command::Write { handle, data } => {
                let h = *handle;
                let (n, st) = self.hw_mut().flash.write(h, data)?;
                let mut v = vec![h];
                v.extend_from_slice(&(n as u16).to_le_bytes());
                if st == fs::OK {
                    Ok(v)
                } else {
                    Firmware::with_status(st, v)
                }
            }
            Command::Close { handle } => {
                let h = *handle;
                // A client may close a handle the program opened (the firmware lets it); the
                // program then no longer owns it.
                self.hw_mut().program_handles.retain(|p| *p != h);
                match self.hw_mut().flash.close(h) {
                    Ok(()) => Ok(vec![h]),
                    Err(st) => Firmware::with_status(st, vec![h]),
                }
            }
            Command::Delete { name } => {
                let name = file_name(name)?;
                let mut v = Vec::new();
                put_name(&mut v, name, FILENAME_FIELD_LEN);
                match self.hw_mut().flash.delete(name) {
                    Ok(()) => Ok(v),
                    Err(st) => Firmware::with_status(st, v),
                }
            }
            Command::FindFirst { pattern } => {
                let found = self.hw_mut().flash.find_first(file_name(pattern)?);
                Firmware::found(found, 0)
            }
            Command::FindNext { handle } => {
                let found = self.hw_mut().flash.find_next(*handle);
                Firmware::found(found, *handle)
            }
            Command::GetFirmwareVersion => Ok(vec![0x7C, 0x01, 0x1D, 0x01]),
            Command::OpenAppendData { name } => {
                let (h, available) = self.hw_mut().flash.open_append(file_name(name)?)?;
                let mut v = vec![h];
                v.extend_from_slice(&available.to_le_bytes());
                Ok(v)
            }
            Command::SetBrickName { name } => {
                if name.is_empty() || name.len() > BRICK_NAME_FIELD_LEN - 1 || !name.is_ascii() {
                    return Err(status::ILLEGAL_VALUE.into());
                }
                self.name = name.clone();
                Ok(vec![])
            }
            Command::GetBtAddress => {
                let mut v = self.bt_address.to_vec();
                v.push(0);
                Ok(v)
            }
            Command::GetDeviceInfo => {
                let mut v = Vec::new();
                put_name(&mut v, &self.name, 15);
                v.extend_from_slice(&self.bt_address);
                v.push(0);
                v.extend_from_slice(&[0, 0, 0, 0]);
                v.extend_from_slice(&(self.flash().free_bytes() as u32).to_le_bytes());
                Ok(v)
            }
            Command::DeleteUserFlash => {
                self.hw_mut().program_handles.clear();
                self.hw_mut().flash.erase_all();
                Ok(vec![])
            }
            // The direct commands are carried out by `execute`.
            _ => Err(status::UNKNOWN_COMMAND.into()),
        }
    }

    fn open_write(
        &mut self,
        name: &str,
        size_bytes: u32,
        linear: bool,
        data: bool,
    ) -> Result<Vec<u8>, Fail> {
        let name = file_name(name)?;
        let h = self
            .hw_mut()
            .flash
            .open_write(name, size_bytes, linear, data)?;
        Ok(vec![h])
    }

    /// FIND FIRST's or FIND NEXT's reply: the file, or the error with the handle byte (FIND
    /// NEXT's own; 0 for FIND FIRST) and zeros.
    fn found(found: Result<fs::Found, fs::Status>, handle: u8) -> Result<Vec<u8>, Fail> {
        match found {
            Ok(f) => {
                let mut v = vec![f.handle];
                put_name(&mut v, &f.name, FILENAME_FIELD_LEN);
                v.extend_from_slice(&f.size.to_le_bytes());
                Ok(v)
            }
            Err(st) => {
                let mut v = vec![handle];
                v.resize(25, 0);
                Firmware::with_status(st, v)
            }
        }
    }
}

/// A name the firmware accepts only in ASCII (a decoded name holds U+FFFD for other bytes).
fn ascii(name: &str) -> Option<&str> {
    name.is_ascii().then_some(name)
}

/// A file name for the file system: not ASCII is an illegal file name.
fn file_name(name: &str) -> Result<&str, BrickStatus> {
    ascii(name).ok_or(fs::ILLEGAL_NAME)
}

/// The virtual brick in process: a [`Transport`] on a simulated clock.
///
/// Every command costs `[virtual] command_latency_ms` of simulated time, half on the way out and
/// half on the way back; a [`SimClock`] from [`VirtualBrick::clock`] lets a workflow wait on the
/// same clock.
pub struct VirtualBrick {
    firmware: Arc<Mutex<Firmware>>,
    latency_s: f64,
    replies: VecDeque<Vec<u8>>,
}

impl VirtualBrick {
    /// A brick with `settings` whose motors are `motors` (see [`Firmware::from_settings`]).
    pub fn from_settings(settings: &BrickSettings, motors: MotorModel) -> VirtualBrick {
        VirtualBrick::from_firmware(Firmware::from_settings(settings, motors), settings)
    }

    fn from_firmware(firmware: Firmware, config: &BrickSettings) -> VirtualBrick {
        VirtualBrick {
            firmware: Arc::new(Mutex::new(firmware)),
            latency_s: config.command_latency_ms / 1000.0,
            replies: VecDeque::new(),
        }
    }

    /// The firmware, to inspect or stage (e.g. place a file on its flash).
    pub fn firmware(&self) -> MutexGuard<'_, Firmware> {
        lock(&self.firmware)
    }

    /// A shared handle on the firmware (e.g. for a test that watches the motors).
    pub fn shared(&self) -> Arc<Mutex<Firmware>> {
        self.firmware.clone()
    }

    /// Another link to the same brick (e.g. to reconnect after this one dropped).
    pub fn another_link(&self) -> VirtualBrick {
        VirtualBrick {
            firmware: self.firmware.clone(),
            latency_s: self.latency_s,
            replies: VecDeque::new(),
        }
    }

    /// The brick's simulated clock.
    pub fn clock(&self) -> SimClock {
        SimClock {
            firmware: self.firmware.clone(),
        }
    }
}

fn lock(m: &Mutex<Firmware>) -> MutexGuard<'_, Firmware> {
    // A panic while holding the lock leaves a usable brick: its state is plain data.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Transport for VirtualBrick {
    fn send(&mut self, telegram: &[u8]) -> Result<(), TransportError> {
        if telegram.len() > 64 {
            return Err(TransportError::TooLong {
                len: telegram.len(),
                max: 64,
            });
        }
        let mut fw = lock(&self.firmware);
        let t = fw.now_s() + self.latency_s / 2.0;
        fw.advance_to(t);
        if let Some(reply) = fw.handle(telegram) {
            self.replies.push_back(reply);
        }
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Vec<u8>, TransportError> {
        match self.replies.pop_front() {
            Some(reply) => {
                let mut fw = lock(&self.firmware);
                let t = fw.now_s() + self.latency_s / 2.0;
                fw.advance_to(t);
                Ok(reply)
            }
            None => {
                let mut fw = lock(&self.firmware);
                // A long timeout on an empty queue need not simulate a day of nothing.
                let t = fw.now_s() + timeout.as_secs_f64().min(60.0);
                fw.advance_to(t);
                Err(TransportError::Timeout {
                    after_ms: timeout.as_millis() as u64,
                })
            }
        }
    }

    fn describe(&self) -> String {
        "sim".into()
    }
}

/// The virtual brick's simulated clock.
#[derive(Clone)]
pub struct SimClock {
    firmware: Arc<Mutex<Firmware>>,
}

impl Clock for SimClock {
    fn now_s(&self) -> f64 {
        lock(&self.firmware).now_s()
    }

    fn sleep_until_s(&self, t_s: f64) {
        lock(&self.firmware).advance_to(t_s);
    }
}

#[cfg(test)]
mod tests;
