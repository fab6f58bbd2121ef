//! The virtual brick's hardware: the output and input modules' IO map, the AVR exchange, the
//! motors, the sensors and the world they sit in, the flash, the speaker and the screen. The
//! direct commands and a running program (through [`Io`]) see the same IO map, as on a brick.
//!
//! Timing as the firmware's 1 ms loop runs it ([`Hardware::frame`]): encoders are published
//! every 1 ms; the output module applies the IO map once a frame, and the PWM reaches the
//! H-bridges on the next even frame; A/D values are latched on odd frames. So a power set
//! takes 1–3 ms to act and an analog reading is up to 2 ms old, whether a program or a direct
//! command set or reads it.

use super::fs::{self, Flash};
use super::Body;
use crate::control::driver::RobotBody;
use crate::model::gyro::Gyro;
use crate::model::motor::{Drive, MotorModel, MotorParams, MotorState};
use crate::vm::io::{file_status, in_field, out_field, Io, TakenOutput};

/// Output mode bits.
pub(super) const MOTORON: u8 = 0x01;
/// Run state idle.
pub(super) const RUN_IDLE: u8 = 0x00;
/// Update flags the output module acts on (the counts' resets are 0x08, 0x20, 0x40).
pub(super) const UPDATE_MODE: u8 = 0x01;
pub(super) const UPDATE_SPEED: u8 = 0x02;
pub(super) const UPDATE_TACHO_LIMIT: u8 = 0x04;

/// Sensor types that talk I2C.
pub(super) const LOWSPEED: u8 = 0x0A;
pub(super) const LOWSPEED_9V: u8 = 0x0B;

/// One output port's IO map fields and its motor.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Output {
    pub power: i8,
    pub mode: u8,
    pub regulation_mode: u8,
    pub turn_ratio: i8,
    pub run_state: u8,
    pub tacho_limit: u32,
    pub update_flags: u8,
    /// What the output module took from the fields.
    pub taken: TakenOutput,
    /// The fields the output module stores without acting on them (PID values, options...).
    pub other: [u32; 18],
    /// What the output module computed last frame, waiting for the next PWM send.
    pub pending: Option<Drive>,
    /// What the H-bridge does now.
    pub applied: Option<Drive>,
    pub motor: MotorState,
    /// The shaft angle the encoders published last, deg.
    pub published_deg: f64,
    pub tacho_zero_deg: f64,
    pub block_zero_deg: f64,
    pub rotation_zero_deg: f64,
}

impl Output {
    /// What the H-bridge does.
    pub fn drive(&self) -> Drive {
        self.applied.unwrap_or(Drive::Coast)
    }

    /// A published count since `zero`, whole degrees.
    pub fn count(&self, zero: f64) -> i32 {
        (self.published_deg - zero).floor() as i32
    }
}

/// One input port's settings.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Input {
    pub sensor_type: u8,
    pub mode: u8,
    /// When the readings become valid after a type change, s.
    pub valid_at_s: f64,
    /// A program set InvalidData: cleared by the input module's next pass.
    pub invalid: bool,
}

impl Input {
    /// The port as SET INPUT MODE (or a program's Type write) leaves it.
    pub fn configured(sensor_type: u8, mode: u8, now_s: f64) -> Input {
        let settle_s = match sensor_type {
            0x07 | 0x08 => 0.300,
            0x0D..=0x11 => 0.400,
            _ => 0.020,
        };
        Input {
            sensor_type,
            mode,
            valid_at_s: now_s + settle_s,
            invalid: false,
        }
    }
}

#[derive(Debug, Clone, Default)]
pub(super) struct LowSpeed {
    /// When the running transaction completes, s.
    pub done_at_s: f64,
    pub data: Vec<u8>,
    pub error: bool,
}

/// The robot of a config standing on the floor: its wheels are two of the brick's motors, its
/// pitch rate is what the gyro senses.
pub struct RobotWorld {
    body: RobotBody,
    /// The robot as it stands before a program starts (a new program finds it there again).
    standing: RobotBody,
    /// No program runs: the world's tallies stop (the robot is picked up).
    idle: bool,
    /// The wheel ports (0..3).
    wheel_ports: [usize; 2],
    /// The motor mount: shaft angle = mount × (wheel − pitch).
    mount: f64,
    /// The gyro reads `gyro_sign` × pitch rate.
    gyro_sign: f64,
    fall_rad: f64,
    /// The pushes, `(s after the release, pitch-rate change deg/s)`, in time order.
    pushes: Vec<(f64, f64)>,
    /// The actuator delay, s: the wheels feel the mean power of this long ago.
    output_delay_s: f64,
    /// The mean powers of the last `output_delay_s` (and the one in force before them), each
    /// with the time it was applied from, oldest first.
    delayed: std::collections::VecDeque<(f64, f64)>,
    /// What happened since the robot was last stood up.
    run: Tallies,
}

/// A run's tallies in the robot world, from the moment the robot is stood up.
#[derive(Debug, Clone, Copy, Default)]
struct Tallies {
    released_at_s: Option<f64>,
    fell_at_s: Option<f64>,
    /// How many of the pushes have been given.
    pushed: usize,
    sum_sq_pitch: f64,
    steps: u64,
    max_power: i32,
    /// The program's writes to the left wheel's output (count, first and last time, s) since
    /// the release: one a loop.
    writes: (u64, f64, f64),
}

/// What the robot world saw, for a report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotWorldState {
    /// When the program first drove a wheel (the user let go), s of brick time.
    pub released_at_s: Option<f64>,
    /// When |pitch| passed the fall angle, s of brick time.
    pub fell_at_s: Option<f64>,
    /// The true state `[theta, psi, theta_dot, psi_dot]` (the robot's convention).
    pub state: [f64; 4],
    /// RMS of the true pitch since the release, deg.
    pub rms_pitch_deg: f64,
    /// The largest |power| the wheels were driven at, %.
    pub max_power: i32,
    /// The mean interval between the program's writes to the left wheel's output since the
    /// release (the loop period the program achieves), ms; None before two writes.
    pub loop_period_ms: Option<f64>,
}

impl RobotWorld {
    /// `body` with its wheels on `wheel_ports`, the motor mount sign, the sign the gyro reads
    /// the pitch rate with, the fall angle (deg), the pushes (`(s after the release, pitch-rate
    /// change deg/s)`) and the actuator delay beyond the firmware's, ms. The robot is held still
    /// where it stands until the program first drives a wheel.
    pub fn new(
        body: RobotBody,
        wheel_ports: [usize; 2],
        mount: f64,
        gyro_sign: f64,
        fall_angle_deg: f64,
        mut pushes: Vec<(f64, f64)>,
        output_delay_ms: u32,
    ) -> RobotWorld {
        pushes.sort_by(|a, b| a.0.total_cmp(&b.0));
        RobotWorld {
            pushes,
            output_delay_s: f64::from(output_delay_ms) / 1000.0,
            delayed: std::collections::VecDeque::new(),
            body,
            standing: body,
            idle: false,
            wheel_ports: wheel_ports.map(|p| p.min(2)),
            mount,
            gyro_sign,
            fall_rad: fall_angle_deg.to_radians(),
            run: Tallies::default(),
        }
    }

    /// A program starts: the robot stands where it stood at first, held, and the tallies
    /// start again (as a user stands the robot up before starting a program).
    pub(super) fn restart(&mut self) {
        self.body = self.standing;
        self.idle = false;
        self.run = Tallies::default();
        self.delayed.clear();
    }

    /// The program ended: what happens next is not the program's run.
    pub(super) fn stop(&mut self) {
        self.idle = true;
    }

    fn shaft_deg(&self) -> (f64, f64) {
        let x = self.body.state();
        match self.body {
            RobotBody::Nxtway { .. } => (
                self.mount * (x[0] - x[1]).to_degrees(),
                self.mount * (x[2] - x[3]).to_degrees(),
            ),
            // The pendulum's shaft is its own state.
            RobotBody::Pendulum { shaft, .. } => (shaft.angle_deg, shaft.speed_deg_s),
        }
    }

    fn state_report(&self) -> RobotWorldState {
        let r = &self.run;
        RobotWorldState {
            released_at_s: r.released_at_s,
            fell_at_s: r.fell_at_s,
            state: self.body.state(),
            rms_pitch_deg: (r.sum_sq_pitch / r.steps.max(1) as f64).sqrt(),
            max_power: r.max_power,
            loop_period_ms: (r.writes.0 >= 2)
                .then(|| 1000.0 * (r.writes.2 - r.writes.1) / (r.writes.0 - 1) as f64),
        }
    }
}

/// What the brick's motors and sensors sit in.
pub enum World {
    /// Motors spin free, the robot is held (`virtual.world = "bench"`).
    Bench(Box<dyn Body>),
    /// The robot stands on the floor (`virtual.world = "robot"`).
    Robot(Box<RobotWorld>),
}

/// A text line captured from the screen, at most this many kept.
const TEXTS_KEPT: usize = 64;
/// Tones kept (a program that beeps in a loop must not grow the brick for ever).
pub const TONES_KEPT: usize = 256;

/// The brick's hardware (see the module documentation).
pub struct Hardware {
    pub(super) now_s: f64,
    /// The tick of the next frame, ms since power-on.
    pub(super) next_frame_ms: u64,
    pub(super) battery_mv: u16,
    pub(super) motor_model: MotorModel,
    /// `motor_model` at `battery_mv`.
    pub(super) motor_params: MotorParams,
    pub(super) outputs: [Output; 3],
    pub(super) inputs: [Input; 4],
    pub(super) adc: [u16; 4],
    pub(super) lowspeed: [LowSpeed; 4],
    pub(super) gyro: Gyro,
    pub(super) gyro_port: usize,
    pub(super) accel_port: usize,
    pub(super) world: World,
    pub(super) flash: Flash,
    pub(super) tones: Vec<(u16, u16)>,
    /// The sound files programs asked for (name, looped, volume), the last [`TONES_KEPT`].
    pub(super) sound_files: Vec<(String, bool, u8)>,
    /// The screen as 8 text lines.
    pub(super) screen: [String; 8],
    /// The last texts drawn (x, y, text).
    pub(super) texts: std::collections::VecDeque<(i16, i16, String)>,
    /// The file handles the running program opened: the firmware closes them when it ends.
    pub(super) program_handles: Vec<u8>,
}

impl Hardware {
    /// Records a tone (by a program or PLAY TONE), keeping the last [`TONES_KEPT`].
    pub(super) fn tone(&mut self, frequency_hz: u16, duration_ms: u16) {
        if self.tones.len() >= TONES_KEPT {
            self.tones.remove(0);
        }
        self.tones.push((frequency_hz, duration_ms));
    }

    /// The robot world, if the brick stands in one.
    pub(super) fn robot_mut(&mut self) -> Option<&mut RobotWorld> {
        match &mut self.world {
            World::Robot(r) => Some(r),
            World::Bench(_) => None,
        }
    }

    /// Resets the outputs and inputs as the firmware does when a program starts or stops:
    /// motors off (coasting), counts zeroed, sensors unconfigured.
    pub(super) fn reset_io(&mut self) {
        let now = self.now_s;
        for o in &mut self.outputs {
            let angle = o.motor.angle_deg;
            *o = Output {
                motor: o.motor,
                applied: o.applied,
                published_deg: o.published_deg,
                tacho_zero_deg: angle,
                block_zero_deg: angle,
                rotation_zero_deg: angle,
                ..Output::default()
            };
        }
        self.inputs = [Input::configured(0, 0, now); 4];
        self.lowspeed = Default::default();
    }

    /// Closes the files the program left open (a data file keeps what was written).
    pub(super) fn close_program_files(&mut self) {
        for h in std::mem::take(&mut self.program_handles) {
            let _ = self.flash.close(h);
        }
    }

    fn opened(&mut self, handle: u8) -> u8 {
        self.program_handles.push(handle);
        handle
    }

    /// Moves the motors and the world on by `dt_s` (within one frame).
    pub(super) fn physics(&mut self, dt_s: f64) {
        match &mut self.world {
            World::Bench(body) => {
                for o in &mut self.outputs {
                    o.motor.step(&self.motor_params, o.drive(), dt_s);
                }
                let speeds = self.outputs.map(|o| o.motor.speed_deg_s);
                body.advance(dt_s, speeds);
            }
            World::Robot(robot) => {
                let [l, r] = robot.wheel_ports;
                for (p, o) in self.outputs.iter_mut().enumerate() {
                    if p != l && p != r {
                        o.motor.step(&self.motor_params, o.drive(), dt_s);
                    }
                }
                let power_of = |d: Drive| match d {
                    Drive::Power(p) => p,
                    // A shorted motor and, approximately, a free one: no drive voltage.
                    Drive::Brake | Drive::Coast => 0.0,
                };
                let mean =
                    (power_of(self.outputs[l].drive()) + power_of(self.outputs[r].drive())) / 2.0;
                let driven = matches!(self.outputs[l].drive(), Drive::Power(_))
                    || matches!(self.outputs[r].drive(), Drive::Power(_));
                if robot.run.released_at_s.is_none() && driven && !robot.idle {
                    robot.run.released_at_s = Some(self.now_s);
                }
                if let (Some(released), None, false) =
                    (robot.run.released_at_s, robot.run.fell_at_s, robot.idle)
                {
                    while let Some(&(at_s, rate)) = robot.pushes.get(robot.run.pushed) {
                        if self.now_s - released < at_s {
                            break;
                        }
                        robot.body.push(rate.to_radians());
                        robot.run.pushed += 1;
                    }
                    robot.run.max_power = robot.run.max_power.max(mean.abs().round() as i32);
                    // The power the wheels feel: the one applied `output_delay_s` ago (none
                    // before the release). The physics steps are at most 1 ms but of any
                    // length, so the delay is kept in time, not in steps.
                    if robot.delayed.back().is_none_or(|&(_, p)| p != mean) {
                        robot.delayed.push_back((self.now_s, mean));
                    }
                    let felt_at = self.now_s - robot.output_delay_s + 1e-9;
                    while robot.delayed.len() > 1 && robot.delayed[1].0 <= felt_at {
                        robot.delayed.pop_front();
                    }
                    let felt = match robot.delayed.front() {
                        Some(&(t, p)) if t <= felt_at => p,
                        _ => 0.0,
                    };
                    let drive = robot.body.drive_for(felt.round() as i32, robot.mount);
                    robot.body.apply(drive);
                    robot.body.advance_by(dt_s);
                    let psi = robot.body.state()[1];
                    robot.run.sum_sq_pitch += psi.to_degrees().powi(2);
                    robot.run.steps += 1;
                    if !psi.is_finite() || psi.abs() > robot.fall_rad {
                        robot.run.fell_at_s = Some(self.now_s + dt_s);
                    }
                }
                let (angle, speed) = robot.shaft_deg();
                for p in [l, r] {
                    self.outputs[p].motor = MotorState {
                        angle_deg: angle,
                        speed_deg_s: if robot.run.fell_at_s.is_some() {
                            0.0
                        } else {
                            speed
                        },
                    };
                }
            }
        }
    }

    /// The rate the gyro senses now, deg/s.
    fn gyro_rate_deg_s(&self) -> f64 {
        match &self.world {
            World::Bench(body) => body.gyro_rate_deg_s(),
            World::Robot(robot) => {
                if robot.run.released_at_s.is_none() || robot.run.fell_at_s.is_some() {
                    0.0
                } else {
                    robot.gyro_sign * robot.body.state()[3].to_degrees()
                }
            }
        }
    }

    /// The accelerometer's x, y, z in counts (about 200 per g).
    pub(super) fn accel_counts(&self) -> [i16; 3] {
        match &self.world {
            World::Bench(body) => body.accel_counts(),
            World::Robot(robot) => {
                let psi = robot.body.state()[1];
                [(200.0 * psi.cos()) as i16, (200.0 * psi.sin()) as i16, 0]
            }
        }
    }

    /// The robot world's report, if the brick stands in one.
    pub fn robot_state(&self) -> Option<RobotWorldState> {
        match &self.world {
            World::Robot(r) => Some(r.state_report()),
            World::Bench(_) => None,
        }
    }

    /// The other modules' pass of frame `tick_ms`: encoders published, the input module, the
    /// output module, then the AVR exchange (PWM on even ticks, A/D on odd ones).
    pub(super) fn modules(&mut self, tick_ms: u32) {
        let now = self.now_s;
        for o in &mut self.outputs {
            o.published_deg = o.motor.angle_deg;
        }
        for i in &mut self.inputs {
            if i.invalid && now >= i.valid_at_s {
                i.invalid = false;
            }
        }
        for o in &mut self.outputs {
            let flags = o.update_flags;
            if flags != 0 {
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
            o.pending = Some(o.taken.drive());
        }
        if tick_ms.is_multiple_of(2) {
            for o in &mut self.outputs {
                o.applied = o.pending;
            }
        } else {
            for p in 0..4 {
                self.adc[p] = self.sample_adc(p);
            }
        }
    }

    /// What the A/D converter reads on a port now.
    fn sample_adc(&mut self, port: usize) -> u16 {
        let t = self.inputs[port].sensor_type;
        if port == self.gyro_port && !matches!(t, LOWSPEED | LOWSPEED_9V) {
            let rate = self.gyro_rate_deg_s();
            self.gyro.read_raw(self.now_s, rate)
        } else {
            // Nothing analog connected: the input is pulled up.
            1023
        }
    }

    /// Whether a port's readings are valid now.
    pub(super) fn input_valid(&self, port: usize) -> bool {
        let i = &self.inputs[port];
        self.now_s >= i.valid_at_s && !i.invalid
    }

    /// The port, if it is configured for I2C and settled; else CHANNEL NOT READY.
    pub(super) fn lowspeed_port(&self, p: usize) -> Result<usize, u8> {
        let input = self.inputs[p];
        if !matches!(input.sensor_type, LOWSPEED | LOWSPEED_9V) || self.now_s < input.valid_at_s {
            return Err(super::status::CHANNEL_NOT_READY);
        }
        Ok(p)
    }

    /// LS WRITE: starts a transaction (a HiTechnic accelerometer at I2C address 0x02 on
    /// `accel_port` answers register reads; anything else is a bus error when it completes).
    pub(super) fn ls_start(&mut self, port: usize, tx: &[u8], rx_len: usize) -> Result<(), u8> {
        let p = self.lowspeed_port(port)?;
        if tx.len() > 16 || rx_len > 16 {
            return Err(super::status::INVALID_SIZE);
        }
        let response = if p == self.accel_port && tx.first() == Some(&0x02) {
            tx.get(1).map(|reg| self.accel_registers(*reg, rx_len))
        } else {
            None
        };
        // About a millisecond a byte on the NXT's slow bus.
        let done_at_s = self.now_s + 0.001 * (tx.len() + rx_len) as f64;
        self.lowspeed[p] = match response {
            Some(data) => LowSpeed {
                done_at_s,
                data,
                error: false,
            },
            None => LowSpeed {
                done_at_s,
                data: vec![],
                error: true,
            },
        };
        Ok(())
    }

    /// LS GET STATUS: the bytes ready, or PENDING / BUS ERROR / CHANNEL NOT READY.
    pub(super) fn ls_status(&self, port: usize) -> Result<u8, u8> {
        let p = self.lowspeed_port(port)?;
        let ls = &self.lowspeed[p];
        if self.now_s < ls.done_at_s {
            return Err(super::status::PENDING);
        }
        if ls.error {
            return Err(super::status::BUS_ERROR);
        }
        Ok(ls.data.len() as u8)
    }

    /// LS READ: the bytes the transaction read (taken), or the status of [`Hardware::ls_status`].
    pub(super) fn ls_take(&mut self, port: usize) -> Result<Vec<u8>, u8> {
        self.ls_status(port)?;
        Ok(std::mem::take(&mut self.lowspeed[port].data))
    }

    /// The HiTechnic accelerometer's register file (I2C address 0x02).
    pub(super) fn accel_registers(&self, start: u8, count: usize) -> Vec<u8> {
        let mut regs = [0u8; 0x50];
        regs[0x00..0x08].copy_from_slice(b"\xfdV1.1   ");
        regs[0x08..0x10].copy_from_slice(b"HITECHNC");
        regs[0x10..0x18].copy_from_slice(b"Accel.  ");
        for (i, v) in self.accel_counts().iter().enumerate() {
            let v = (*v).clamp(-512, 511);
            regs[0x42 + i] = (v >> 2) as u8;
            regs[0x45 + i] = (v & 0x03) as u8;
        }
        (0..count)
            .map(|k| regs.get(start as usize + k).copied().unwrap_or(0))
            .collect()
    }

    /// A direct command's low-speed status as a program's result.
    fn ls_result(status: u8) -> i8 {
        use crate::vm::io::{LS_BUS_ERROR, LS_CHANNEL_NOT_READY, LS_INVALID_SIZE, LS_PENDING};
        match status {
            super::status::PENDING => LS_PENDING,
            super::status::BUS_ERROR => LS_BUS_ERROR,
            super::status::INVALID_SIZE => LS_INVALID_SIZE,
            _ => LS_CHANNEL_NOT_READY,
        }
    }

    fn flash_status(st: fs::Status) -> u16 {
        u16::from(st) << 8
    }
}

impl Io for Hardware {
    fn frame(&mut self, tick_ms: u32) {
        self.modules(tick_ms);
    }

    fn reset_devices(&mut self) {
        self.reset_io();
    }

    fn input(&self, port: usize, field: usize) -> u32 {
        let i = &self.inputs[port];
        let raw = self.adc[port];
        let normalized = super::normalize(i.sensor_type, raw);
        match field {
            in_field::TYPE => u32::from(i.sensor_type),
            in_field::MODE => u32::from(i.mode),
            in_field::RAW => u32::from(raw),
            in_field::NORMALIZED => u32::from(normalized),
            in_field::SCALED => super::scale(i.mode, normalized) as u16 as u32,
            in_field::INVALID => u32::from(!self.input_valid(port)),
            _ => 0,
        }
    }

    fn set_input(&mut self, port: usize, field: usize, value: u32) {
        let now = self.now_s;
        let i = &mut self.inputs[port];
        match field {
            in_field::TYPE if value as u8 != i.sensor_type => {
                *i = Input::configured(value as u8, i.mode, now);
                self.lowspeed[port] = LowSpeed::default();
            }
            in_field::MODE => i.mode = value as u8,
            in_field::INVALID => i.invalid = value != 0,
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
            out_field::ACTUAL_SPEED => o.taken.actual_speed(matches!(o.drive(), Drive::Power(_))),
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
        if let World::Robot(robot) = &mut self.world {
            let o = &self.outputs[port];
            if field == out_field::UPDATE_FLAGS
                && value != 0
                && robot.wheel_ports.contains(&port)
                && robot.run.released_at_s.is_none()
                && !robot.idle
                && o.mode & MOTORON != 0
                && o.run_state != RUN_IDLE
            {
                // The program drives a wheel for the first time: the user lets go.
                robot.run.released_at_s = Some(self.now_s);
            }
            if field == out_field::UPDATE_FLAGS
                && value != 0
                && port == robot.wheel_ports[0]
                && robot.run.released_at_s.is_some()
            {
                let now = self.now_s;
                let w = &mut robot.run.writes;
                if w.0 == 0 {
                    w.1 = now;
                }
                w.0 += 1;
                w.2 = now;
            }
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
        self.battery_mv
    }

    fn button(&mut self, _index: u8, _reset: bool) -> (bool, u8) {
        (false, 0)
    }

    fn play_file(&mut self, _tick_ms: u32, name: &str, looped: bool, volume: u8) {
        if self.sound_files.len() >= TONES_KEPT {
            self.sound_files.remove(0);
        }
        self.sound_files.push((name.to_string(), looped, volume));
    }

    fn play_tone(&mut self, _tick_ms: u32, frequency_hz: u16, duration_ms: u16, _volume: u8) {
        self.tone(frequency_hz, duration_ms);
    }

    fn draw_text(&mut self, x: i16, y: i16, text: &str, clear: bool) {
        if clear {
            self.clear_screen();
        }
        crate::vm::io::place_text(&mut self.screen, x, y, text);
        if self.texts.len() == TEXTS_KEPT {
            self.texts.pop_front();
        }
        self.texts.push_back((x, y, text.to_string()));
    }

    fn clear_screen(&mut self) {
        self.screen = Default::default();
    }

    fn file_open_write(&mut self, name: &str, size: u32) -> Result<u8, u16> {
        let h = self
            .flash
            .open_write(name, size, false, true)
            .map_err(Hardware::flash_status)?;
        Ok(self.opened(h))
    }

    fn file_open_read(&mut self, name: &str) -> Result<(u8, u32), u16> {
        let (h, n) = self.flash.open_read(name).map_err(Hardware::flash_status)?;
        Ok((self.opened(h), n))
    }

    fn file_open_append(&mut self, name: &str) -> Result<(u8, u32), u16> {
        let (h, n) = self
            .flash
            .open_append(name)
            .map_err(Hardware::flash_status)?;
        Ok((self.opened(h), n))
    }

    fn file_read(&mut self, handle: u8, len: u32) -> (u16, Vec<u8>) {
        match self.flash.read(handle, len as usize) {
            Ok((data, st)) => (Hardware::flash_status(st), data),
            Err(st) => (Hardware::flash_status(st), Vec::new()),
        }
    }

    fn file_write(&mut self, handle: u8, bytes: &[u8]) -> (u16, u32) {
        match self.flash.write(handle, bytes) {
            Ok((n, st)) => (Hardware::flash_status(st), n as u32),
            Err(st) => (Hardware::flash_status(st), 0),
        }
    }

    fn file_close(&mut self, handle: u8) -> u16 {
        self.program_handles.retain(|h| *h != handle);
        match self.flash.close(handle) {
            Ok(()) => file_status::SUCCESS,
            Err(st) => Hardware::flash_status(st),
        }
    }

    fn file_delete(&mut self, name: &str) -> u16 {
        match self.flash.delete(name) {
            Ok(()) => file_status::SUCCESS,
            Err(st) => Hardware::flash_status(st),
        }
    }

    fn ls_write(&mut self, port: usize, tx: &[u8], rx_len: u8) -> i8 {
        match self.ls_start(port, tx, usize::from(rx_len)) {
            Ok(()) => 0,
            Err(st) => Hardware::ls_result(st),
        }
    }

    fn ls_check_status(&mut self, port: usize) -> (i8, u8) {
        match self.ls_status(port) {
            Ok(n) => (0, n),
            Err(st) => (Hardware::ls_result(st), 0),
        }
    }

    fn ls_read(&mut self, port: usize, len: u8) -> (i8, Vec<u8>) {
        match self.ls_take(port) {
            Ok(mut data) => {
                data.truncate(usize::from(len));
                (0, data)
            }
            Err(st) => (Hardware::ls_result(st), Vec::new()),
        }
    }
}
