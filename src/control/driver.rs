//! The one closed-loop driver: a deployed program's law ([`crate::control::deployed`]) in closed
//! loop with a simulated robot, as the program runs on the brick. `run --sim` (every template, both
//! models) and the tuners' scenarios run this.
//!
//! What it simulates, in whole physics steps of 1 ms (so a loop period and its overhead never
//! drift apart):
//!
//! - **Calibration**, as `common.nxc` does it (HTWay's): 100 gyro readings 5 ms apart with the
//!   robot held still, again while they span more than 1 count, at most
//!   [`CALIBRATION_MAX_ATTEMPTS`] times (then it carries on with the last mean); the run starts
//!   when the last attempt ends. The gyro ([`crate::model::gyro`]) has an offset, white noise, a
//!   drift and whole counts; a scenario may also shift the offset between calibration and start.
//! - **The start**: the robot is released at `initial_pitch_deg`, but the program's pitch is the
//!   integral of its gyro from 0 (the program cannot know the start tilt).
//! - **The loop**: every `period_ms` (never shorter than `overhead_ms`: a program whose loop takes
//!   longer simply runs late, as on the brick) the program reads the gyro, the encoders (whole
//!   degrees of the shaft relative to the body, through the motor mount, counted from the held
//!   start pose where the program reset them) and the battery, and
//!   sets a whole-percent power, which takes effect `overhead_ms` later (the output delay).
//!   Power held at ±100 longer than `fall_time_ms` stops the program, as `drive_motors` does.
//! - **The robot**: the nonlinear NXTway-GS model ([`crate::model::nxtway`], DC motors driven by a
//!   PWM share of the battery, RK4 at 1 ms), or the seed's pendulum on first-order motors
//!   ([`crate::model::robot`]).
//! - **A push**: an impulse on the body at its centre of mass, sized by the pitch-rate change it
//!   makes; on the NXTway-GS robot the wheel rate changes as `M⁻¹ Jᵀ p` dictates
//!   ([`FastModel::push`]); the seed's pendulum has its base driven by the motors, so only its
//!   pitch rate changes.

use crate::control::deployed::{
    DeployedLaw, LoopOutput, ProgramSettings, Readings, CALIBRATION_MAX_ATTEMPTS,
    CALIBRATION_MAX_RANGE_COUNTS, CALIBRATION_PERIOD_MS, CALIBRATION_SAMPLES,
};
use crate::control::program::ProgramGains;
use crate::model::gyro::{Gyro, GyroParams};
use crate::model::motor::{Drive, MotorParams, MotorState};
use crate::model::nxtway::{FastModel, NxtwayParams};
use crate::model::robot::SeedRobot;
use crate::model::SeedPlant;
use rand_xoshiro::rand_core::SeedableRng;

/// The physics step, s.
pub const PHYSICS_DT_S: f64 = 0.001;

/// The seed's pendulum robot has its motors mounted backwards: a positive power drives the base
/// backwards.
pub const PENDULUM_MOUNT_SIGN: f64 = -1.0;

/// The loop's timing, from `[deploy]` and `[run]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopTiming {
    /// `deploy.loop_period_ms`, the period the program asks for.
    pub period_ms: u32,
    /// `run.overhead_ms`: reading and computing per loop; the power takes effect this late.
    pub overhead_ms: f64,
    /// `deploy.fall_time_ms`: power saturated longer than this stops the program.
    pub fall_time_ms: u32,
}

impl LoopTiming {
    /// The period the loop really runs at, in whole physics steps: the asked period, or the
    /// overhead when the loop takes longer than that.
    pub fn period_ticks(&self) -> u64 {
        let ms = f64::from(self.period_ms).max(self.overhead_ms);
        ((ms / 1000.0 / PHYSICS_DT_S).round() as u64).max(1)
    }

    /// The output delay in whole physics steps (at most one period).
    pub fn overhead_ticks(&self) -> u64 {
        ((self.overhead_ms.max(0.0) / 1000.0 / PHYSICS_DT_S).round() as u64)
            .min(self.period_ticks())
    }

    /// The period simulated, ms.
    pub fn simulated_period_ms(&self) -> f64 {
        self.period_ticks() as f64 * PHYSICS_DT_S * 1000.0
    }

    /// Whether the overhead makes the loop slower than asked.
    pub fn runs_late(&self) -> bool {
        self.overhead_ms > f64::from(self.period_ms)
    }
}

/// The simulated robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Plant {
    /// The NXTway-GS robot; its motors are mounted as `ProgramSettings::motor_sign` says.
    Nxtway(NxtwayParams),
    /// The seed's pendulum on first-order motors, mounted backwards.
    Pendulum {
        /// The seed's plant.
        plant: SeedPlant,
        /// m per wheel degree.
        deg2m: f64,
        /// The motors (`[virtual.motor]`).
        motor: MotorParams,
        /// Held upright by hand (the blog's test): only the wheels move.
        held: bool,
        /// The battery the brick reports, mV.
        battery_mv: f64,
    },
}

/// A push during the run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Push {
    /// When, s after the start.
    pub at_s: f64,
    /// The pitch-rate change it makes, deg/s (`run.push_rate_deg_s`).
    pub pitch_rate_deg_s: f64,
}

/// What the robot meets in one run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disturbances {
    /// The true pitch at release, deg.
    pub initial_pitch_deg: f64,
    /// A push, if any.
    pub push: Option<Push>,
    /// The gyro.
    pub gyro: GyroParams,
    /// The seed of the gyro's noise.
    pub gyro_seed: u64,
    /// A shift of the gyro's offset between the calibration and the start, counts (e.g. warming
    /// up).
    pub offset_shift_counts: f64,
}

/// How the loop's timing strays from `[deploy]`/`[run]` in one run: a longer output delay, jitter
/// and occasional overruns (the robust tuner's scenarios draw these; `run --sim` runs without).
/// The default is none of them, which [`drive`] and [`drive_with_pushes`] take.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct TimingError {
    /// Output delay added to the overhead's, ms: the power takes effect `overhead_ms` plus this
    /// after the loop read its sensors, even beyond a period (the driver keeps a queue). A
    /// fraction of a physics step is simulated by splitting that step.
    pub extra_delay_ms: f64,
    /// Each loop's output comes up to this much later still, uniformly drawn per loop, ms.
    pub jitter_ms: f64,
    /// The chance that a loop overruns.
    pub overrun_probability: f64,
    /// An overrun's length, ms: that loop's output comes this much later and the next loop starts
    /// this much late (rounded to whole physics steps).
    pub overrun_ms: f64,
    /// Seed of the jitter and overrun draws (their own xoshiro256++ stream).
    pub seed: u64,
}

impl TimingError {
    /// Whether any loop is drawn at random.
    fn random(&self) -> bool {
        self.jitter_ms > 0.0 || self.overrun_probability > 0.0
    }

    /// The stream of the jitter and overrun draws (none when nothing is drawn).
    pub(crate) fn stream(&self) -> Option<rand_xoshiro::Xoshiro256PlusPlus> {
        self.random()
            .then(|| rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(self.seed))
    }

    /// One loop's output delay, physics steps: `base_ticks` plus the loop's jitter and overrun,
    /// drawn from `stream`; and how many whole steps late an overrun starts the next loop.
    pub(crate) fn loop_delay(
        &self,
        base_ticks: f64,
        stream: Option<&mut rand_xoshiro::Xoshiro256PlusPlus>,
    ) -> (f64, u64) {
        let mut delay = base_ticks;
        let mut late = 0;
        if let Some(rng) = stream {
            delay += ms_to_ticks(self.jitter_ms) * unit_draw(rng);
            if unit_draw(rng) < self.overrun_probability {
                delay += ms_to_ticks(self.overrun_ms);
                late = ms_to_ticks(self.overrun_ms).round() as u64;
            }
        }
        (delay, late)
    }
}

/// A time, ms (negative: none), in physics steps (possibly fractional).
pub(crate) fn ms_to_ticks(ms: f64) -> f64 {
    ms.max(0.0) / 1000.0 / PHYSICS_DT_S
}

/// One run's settings besides the program.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveSetup {
    /// The loop's timing.
    pub timing: LoopTiming,
    /// Simulated time after the start, s.
    pub duration_s: f64,
    /// |pitch| beyond which the robot has fallen and the run stops, deg.
    pub fall_angle_deg: f64,
}

/// One loop, as the driver saw it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopSample {
    /// Time since the start, s.
    pub t_s: f64,
    /// The true state `[theta, psi, theta_dot, psi_dot]` (rad, rad/s; the pendulum: wheel
    /// angle and pitch in its own convention).
    pub state: [f64; 4],
    /// The raw gyro reading, counts.
    pub gyro_raw: u16,
    /// The encoder reading, deg.
    pub encoder_deg: i64,
    /// What the program computed (its pitch estimate in the robot's convention).
    pub output: LoopOutput,
    /// The motor voltage that power gives (NXTway-GS), V; 0 on the pendulum.
    pub voltage_v: f64,
}

/// Tallies of the power a run's loops set: peak, time at full power, reversals.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PowerStats {
    /// Loops run.
    pub loops: usize,
    /// Largest |power|, %.
    pub max_power: i32,
    /// Loops at ±100.
    pub saturated: usize,
    /// Sign reversals of the power.
    pub reversals: usize,
    last_sign: i32,
}

impl PowerStats {
    /// Counts one loop's power.
    pub fn add(&mut self, power: i32) {
        self.loops += 1;
        self.max_power = self.max_power.max(power.abs());
        self.saturated += usize::from(power.abs() == 100);
        if power != 0 {
            if self.last_sign != 0 && power.signum() != self.last_sign {
                self.reversals += 1;
            }
            self.last_sign = power.signum();
        }
    }

    /// Share of the loops at ±100.
    pub fn saturated_fraction(&self) -> f64 {
        self.saturated as f64 / self.loops.max(1) as f64
    }

    /// Sign reversals per second over `ran_s`.
    pub fn reversals_per_s(&self, ran_s: f64) -> f64 {
        self.reversals as f64 / ran_s.max(1e-9)
    }
}

/// What a closed loop tallies as its robot moves, from the start: the pushes given, the pitch
/// over the physics steps, the fall. The driver's loop and the virtual brick's robot world
/// (`virtual_brick::RobotWorld`) both keep one.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Tallies {
    /// How many of the pushes have been given.
    pub pushed: usize,
    /// The sum of the squared true pitch over the physics steps, deg².
    pub sum_sq_pitch_deg2: f64,
    /// Physics steps counted.
    pub steps: u64,
    /// When |pitch| passed the fall angle (or stopped being a number), in the caller's clock, s.
    pub fell_at_s: Option<f64>,
}

impl Tallies {
    /// The pushes of `pushes` (`(when, pitch-rate change)`, sorted by time) due by `t` and not
    /// given yet, in order; `t` and the times are in the caller's unit. They count as given.
    pub fn due_pushes<'a>(&mut self, pushes: &'a [(f64, f64)], t: f64) -> &'a [(f64, f64)] {
        let first = self.pushed.min(pushes.len());
        let due = pushes[first..]
            .iter()
            .take_while(|(at, _)| *at <= t)
            .count();
        self.pushed = first + due;
        &pushes[first..first + due]
    }

    /// Counts one physics step that ended at `t_s` with the true pitch `psi_rad`; true when the
    /// robot has fallen (|pitch| past `fall_rad`, or not a number), which is then recorded.
    pub fn pitch_step(&mut self, psi_rad: f64, t_s: f64, fall_rad: f64) -> bool {
        self.sum_sq_pitch_deg2 += psi_rad.to_degrees().powi(2);
        self.steps += 1;
        let fell = !psi_rad.is_finite() || psi_rad.abs() > fall_rad;
        if fell {
            self.fell_at_s = Some(t_s);
        }
        fell
    }

    /// RMS of the true pitch over the steps counted, deg (0 before any).
    pub fn rms_pitch_deg(&self) -> f64 {
        (self.sum_sq_pitch_deg2 / self.steps.max(1) as f64).sqrt()
    }
}

/// What a run did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveOutcome {
    /// When |pitch| passed the fall angle, s after the start.
    pub fell_at_s: Option<f64>,
    /// When the program stopped itself (power saturated longer than `fall_time_ms`), s.
    pub program_stopped_at_s: Option<f64>,
    /// Time simulated, s.
    pub ran_s: f64,
    /// The power tallies.
    pub power: PowerStats,
    /// RMS of the true pitch over the physics steps, deg.
    pub rms_pitch_deg: f64,
    /// The estimate's error at the last loop (estimated − true pitch at the same instant), deg.
    pub estimate_error_deg: f64,
    /// The estimate's error at the first loop, deg (minus the start tilt, as the integral starts
    /// from 0).
    pub first_estimate_error_deg: f64,
    /// The true state at the end.
    pub final_state: [f64; 4],
    /// The period simulated, ms.
    pub period_ms: f64,
    /// The gyro time at the start (the calibration's length), s.
    pub calibration_s: f64,
    /// The calibration's attempts (at most [`CALIBRATION_MAX_ATTEMPTS`]).
    pub calibration_attempts: u32,
}

/// HTWay's calibration as the templates do it: [`CALIBRATION_SAMPLES`] readings
/// [`CALIBRATION_PERIOD_MS`] apart, again while they span more than
/// [`CALIBRATION_MAX_RANGE_COUNTS`], at most [`CALIBRATION_MAX_ATTEMPTS`] times; after the last
/// the program carries on with that attempt's mean whatever its range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroCalibration {
    /// The mean of the last attempt, counts.
    pub offset_counts: f64,
    /// When the last attempt ended (the run's start), s of gyro time.
    pub ended_s: f64,
    /// Attempts made.
    pub attempts: u32,
    /// Whether the last attempt's range was accepted (false: the program gave up waiting).
    pub accepted: bool,
}

/// Calibrates `gyro` as the templates' `calibrate_gyro` does (see [`GyroCalibration`]).
pub fn calibrate(gyro: &mut Gyro) -> GyroCalibration {
    let period_s = f64::from(CALIBRATION_PERIOD_MS) / 1000.0;
    let mut t = 0.0;
    let mut attempts = 0;
    loop {
        attempts += 1;
        let (mut sum, mut lo, mut hi) = (0.0, u16::MAX, 0u16);
        for i in 0..CALIBRATION_SAMPLES {
            let raw = gyro.read_raw(t + f64::from(i) * period_s, 0.0);
            sum += f64::from(raw);
            lo = lo.min(raw);
            hi = hi.max(raw);
        }
        t += f64::from(CALIBRATION_SAMPLES) * period_s;
        let accepted = hi - lo <= CALIBRATION_MAX_RANGE_COUNTS;
        if accepted || attempts >= CALIBRATION_MAX_ATTEMPTS {
            return GyroCalibration {
                offset_counts: sum / f64::from(CALIBRATION_SAMPLES),
                ended_s: t,
                attempts,
                accepted,
            };
        }
    }
}

/// Uniform in [0, 1) from the top 53 bits.
fn unit_draw(rng: &mut rand_xoshiro::Xoshiro256PlusPlus) -> f64 {
    use rand_xoshiro::rand_core::Rng;
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// The simulated robot's state: what the driver steps, and what the virtual brick's `robot`
/// world stands on the floor.
#[derive(Debug, Clone, Copy)]
pub enum RobotBody {
    /// The NXTway-GS robot.
    Nxtway {
        /// Its fast dynamics.
        model: FastModel,
        /// Its parameters.
        params: NxtwayParams,
        /// `[theta, psi, theta_dot, psi_dot]`.
        x: [f64; 4],
        /// The motor voltage applied (both motors alike), V.
        voltage: f64,
    },
    /// The seed's pendulum on first-order motors.
    Pendulum {
        /// The pendulum.
        robot: SeedRobot,
        /// Its motors.
        motor: MotorParams,
        /// The (both) motor shafts.
        shaft: MotorState,
        /// The power applied, %.
        power: f64,
    },
}

impl RobotBody {
    /// The robot `plant` released at `tilt_rad`, with the motor mount the program settings say
    /// (the pendulum's is always backwards) and the battery it runs on, mV.
    pub fn new(plant: &Plant, tilt_rad: f64, settings: &ProgramSettings) -> (RobotBody, f64, f64) {
        match *plant {
            Plant::Nxtway(p) => (
                RobotBody::Nxtway {
                    model: FastModel::new(&p),
                    params: p,
                    x: [0.0, tilt_rad, 0.0, 0.0],
                    voltage: 0.0,
                },
                p.battery_mv,
                settings.motor_sign,
            ),
            Plant::Pendulum {
                plant,
                deg2m,
                motor,
                held,
                battery_mv,
            } => {
                let mut robot = SeedRobot::new(plant, deg2m, tilt_rad);
                robot.held = held;
                (
                    RobotBody::Pendulum {
                        robot,
                        motor,
                        shaft: MotorState::default(),
                        power: 0.0,
                    },
                    battery_mv,
                    PENDULUM_MOUNT_SIGN,
                )
            }
        }
    }

    /// The sign the gyro reads the body's pitch rate with, in the convention of a program that
    /// uses the seed's angle convention (`seed_convention`) or NXTway-GS's.
    pub fn gyro_sign(&self, seed_convention: bool) -> f64 {
        let pendulum = matches!(self, RobotBody::Pendulum { .. });
        if seed_convention == pendulum {
            1.0
        } else {
            -1.0
        }
    }
}

/// Runs `program` on `plant` for `setup.duration_s`, handing each loop to `on_loop`.
pub fn drive(
    plant: &Plant,
    program: &ProgramGains,
    settings: &ProgramSettings,
    disturbances: &Disturbances,
    setup: &DriveSetup,
    on_loop: &mut dyn FnMut(&LoopSample),
) -> DriveOutcome {
    drive_with_pushes(
        plant,
        program,
        settings,
        disturbances,
        disturbances.push.as_slice(),
        setup,
        on_loop,
    )
}

/// As [`drive`], with the pushes `pushes` (in any order) instead of `disturbances.push`.
pub fn drive_with_pushes(
    plant: &Plant,
    program: &ProgramGains,
    settings: &ProgramSettings,
    disturbances: &Disturbances,
    pushes: &[Push],
    setup: &DriveSetup,
    on_loop: &mut dyn FnMut(&LoopSample),
) -> DriveOutcome {
    drive_timed(
        plant,
        program,
        settings,
        disturbances,
        pushes,
        setup,
        &TimingError::default(),
        on_loop,
    )
}

/// As [`drive_with_pushes`], with the loop's timing off by `timing_error`.
#[allow(clippy::too_many_arguments)]
pub fn drive_timed(
    plant: &Plant,
    program: &ProgramGains,
    settings: &ProgramSettings,
    disturbances: &Disturbances,
    pushes: &[Push],
    setup: &DriveSetup,
    timing_error: &TimingError,
    on_loop: &mut dyn FnMut(&LoopSample),
) -> DriveOutcome {
    let mut gyro = Gyro::new(disturbances.gyro, disturbances.gyro_seed);
    let calibration = calibrate(&mut gyro);
    let t_start = calibration.ended_s;
    gyro.shift_offset(disturbances.offset_shift_counts);
    let mut law = program.law(settings, calibration.offset_counts);
    let tilt = disturbances.initial_pitch_deg.to_radians();
    let (mut body, battery_mv, mount) = RobotBody::new(plant, tilt, settings);
    // The gyro reads the body's pitch rate in the program's convention.
    let gyro_sign = body.gyro_sign(program.kind().seed_convention());
    // The program resets its rotation counts before it calibrates, with the robot held at the
    // start tilt: its encoders count from there.
    let encoder_zero = body.encoder_deg(mount);
    let timing = &setup.timing;
    let period_ticks = timing.period_ticks();
    let overhead_ticks = timing.overhead_ticks();
    let dt_s = period_ticks as f64 * PHYSICS_DT_S;
    let total_ticks = (setup.duration_s.max(0.0) / PHYSICS_DT_S).round() as u64;
    // The pushes in whole physics steps after the start, in time order.
    let mut push_ticks: Vec<(f64, f64)> = pushes
        .iter()
        .map(|p| ((p.at_s.max(0.0) / PHYSICS_DT_S).round(), p.pitch_rate_deg_s))
        .collect();
    push_ticks.sort_by(|a, b| a.0.total_cmp(&b.0));
    let fall_rad = setup.fall_angle_deg.to_radians();
    // Outputs on their way to the motors: (when, in physics steps, possibly fractional; drive),
    // in the order the loops computed them.
    let mut pending: std::collections::VecDeque<(f64, f64)> = std::collections::VecDeque::new();
    let extra_ticks = ms_to_ticks(timing_error.extra_delay_ms);
    let mut timing_rng = timing_error.stream();
    let mut next_loop = 0u64;
    let mut last_at = 0.0f64;
    let mut stats = PowerStats::default();
    let mut tallies = Tallies::default();
    let mut outcome = DriveOutcome {
        fell_at_s: None,
        program_stopped_at_s: None,
        ran_s: 0.0,
        power: stats,
        rms_pitch_deg: 0.0,
        estimate_error_deg: 0.0,
        first_estimate_error_deg: 0.0,
        final_state: [0.0; 4],
        period_ms: dt_s * 1000.0,
        calibration_s: t_start,
        calibration_attempts: calibration.attempts,
    };
    let mut saturated_since: Option<u64> = None;
    let mut running = true;
    let mut first_loop = true;
    let mut tick = 0u64;
    while tick < total_ticks {
        while let Some(&(at, drive)) = pending.front() {
            if at > tick as f64 {
                break;
            }
            body.apply(drive);
            pending.pop_front();
        }
        if running && tick == next_loop {
            next_loop += period_ticks;
            let t = tick as f64 * PHYSICS_DT_S;
            let state = body.state();
            let raw = gyro.read_raw(t_start + t, gyro_sign * state[3].to_degrees());
            let encoder = body.encoder_deg(mount) - encoder_zero;
            let mut out = law.step(&Readings {
                gyro_raw: raw,
                encoder_deg: encoder,
                dt_s,
                battery_mv,
            });
            out.angle_est_deg *= gyro_sign;
            out.rate_est_deg_s *= gyro_sign;
            let error = out.angle_est_deg - state[1].to_degrees();
            if first_loop {
                outcome.first_estimate_error_deg = error;
            }
            outcome.estimate_error_deg = error;
            first_loop = false;
            stats.add(out.power);
            let drive = body.drive_for(out.power, mount);
            // `drive_motors`: saturated longer than fall_time_ms, the program stops the motors.
            if out.power.abs() >= 100 {
                let since = *saturated_since.get_or_insert(tick);
                if (tick - since) as f64 * PHYSICS_DT_S * 1000.0 > f64::from(timing.fall_time_ms) {
                    running = false;
                    outcome.program_stopped_at_s = Some(t);
                }
            } else {
                saturated_since = None;
            }
            let drive = if running { drive } else { 0.0 };
            on_loop(&LoopSample {
                t_s: t,
                state,
                gyro_raw: raw,
                encoder_deg: encoder,
                output: out,
                voltage_v: body.voltage_of(drive),
            });
            let (delay, late) =
                timing_error.loop_delay(overhead_ticks as f64 + extra_ticks, timing_rng.as_mut());
            next_loop += late;
            // The outputs keep their order: one computed later never overtakes another.
            let at = (tick as f64 + delay).max(last_at);
            last_at = at;
            if at <= tick as f64 {
                body.apply(drive);
            } else {
                pending.push_back((at, drive));
            }
        }
        for &(_, rate_deg_s) in tallies.due_pushes(&push_ticks, tick as f64) {
            body.push(rate_deg_s.to_radians());
        }
        // An output due inside this step splits it (a delay in fractions of a step).
        let mut done = 0.0;
        while let Some(&(at, drive)) = pending.front() {
            let frac = at - tick as f64;
            if frac >= 1.0 {
                break;
            }
            body.advance_by((frac - done) * PHYSICS_DT_S);
            body.apply(drive);
            pending.pop_front();
            done = frac;
        }
        if done == 0.0 {
            body.advance();
        } else {
            body.advance_by((1.0 - done) * PHYSICS_DT_S);
        }
        tick += 1;
        if tallies.pitch_step(body.state()[1], tick as f64 * PHYSICS_DT_S, fall_rad) {
            break;
        }
    }
    outcome.fell_at_s = tallies.fell_at_s;
    outcome.ran_s = tick as f64 * PHYSICS_DT_S;
    outcome.power = stats;
    outcome.rms_pitch_deg = tallies.rms_pitch_deg();
    outcome.final_state = body.state();
    outcome
}

impl RobotBody {
    /// The true state `[theta, psi, theta_dot, psi_dot]`.
    pub fn state(&self) -> [f64; 4] {
        match self {
            RobotBody::Nxtway { x, .. } => *x,
            RobotBody::Pendulum { robot, shaft, .. } => [
                (PENDULUM_MOUNT_SIGN * shaft.angle_deg).to_radians(),
                robot.pitch_rad,
                (PENDULUM_MOUNT_SIGN * shaft.speed_deg_s).to_radians(),
                robot.pitch_rate_rad_s,
            ],
        }
    }

    /// The encoders: whole degrees of the shaft (relative to the body) as the motors report it.
    pub fn encoder_deg(&self, mount: f64) -> i64 {
        match self {
            RobotBody::Nxtway { x, .. } => (mount * (x[0] - x[1]).to_degrees()).floor() as i64,
            RobotBody::Pendulum { shaft, .. } => shaft.angle_deg.floor() as i64,
        }
    }

    /// What a power does: the motor voltage through the mount (NXTway-GS), or the power itself.
    pub fn drive_for(&self, power: i32, mount: f64) -> f64 {
        match self {
            RobotBody::Nxtway { params, .. } => mount * params.pwm_to_voltage(f64::from(power)),
            RobotBody::Pendulum { .. } => f64::from(power),
        }
    }

    /// The motor voltage a drive gives (NXTway-GS), V; 0 on the pendulum.
    pub fn voltage_of(&self, drive: f64) -> f64 {
        match self {
            RobotBody::Nxtway { .. } => drive,
            RobotBody::Pendulum { .. } => 0.0,
        }
    }

    /// Applies a drive from [`RobotBody::drive_for`] from now on.
    pub fn apply(&mut self, drive: f64) {
        match self {
            RobotBody::Nxtway { voltage, .. } => *voltage = drive,
            RobotBody::Pendulum { power, .. } => *power = drive,
        }
    }

    /// A push that changes the pitch rate by this much (see [`FastModel::push`]).
    pub fn push(&mut self, pitch_rate_change_rad_s: f64) {
        match self {
            RobotBody::Nxtway { model, x, .. } => {
                let (_, dq) = model.push(x[1], pitch_rate_change_rad_s);
                x[2] += dq[0];
                x[3] += dq[1];
            }
            RobotBody::Pendulum { robot, .. } => robot.push(pitch_rate_change_rad_s),
        }
    }

    fn advance(&mut self) {
        self.advance_by(PHYSICS_DT_S);
    }

    /// Advances the robot by `dt_s` (the driver's steps are [`PHYSICS_DT_S`]).
    pub fn advance_by(&mut self, dt_s: f64) {
        match self {
            RobotBody::Nxtway {
                model, x, voltage, ..
            } => *x = model.rk4(x, 2.0 * *voltage, dt_s),
            RobotBody::Pendulum {
                robot,
                motor,
                shaft,
                power,
            } => {
                shaft.step(motor, Drive::Power(*power), dt_s);
                robot.advance(dt_s, PENDULUM_MOUNT_SIGN * shaft.speed_deg_s);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gyro(noise_std_counts: f64) -> GyroParams {
        GyroParams {
            offset_counts: 600.0,
            noise_std_counts,
            drift_counts_per_min: 0.0,
            counts_per_deg_s: 1.0,
        }
    }

    #[test]
    fn calibration_is_bounded_and_carries_on_with_the_last_mean() {
        // A quiet gyro: one attempt of 100 readings 5 ms apart.
        let quiet = calibrate(&mut Gyro::new(gyro(0.0), 1));
        assert_eq!(quiet.attempts, 1);
        assert!(quiet.accepted);
        assert!((quiet.ended_s - 0.5).abs() < 1e-12);
        assert_eq!(quiet.offset_counts, 600.0);
        // A gyro too noisy to ever span 1 count: every attempt is taken, then the program
        // carries on with the last mean (within a few standard errors of the offset).
        let noisy = calibrate(&mut Gyro::new(gyro(3.0), 1));
        assert_eq!(noisy.attempts, CALIBRATION_MAX_ATTEMPTS);
        assert!(!noisy.accepted);
        assert!((noisy.ended_s - 0.5 * f64::from(CALIBRATION_MAX_ATTEMPTS)).abs() < 1e-9);
        assert!((noisy.offset_counts - 600.0).abs() < 1.5, "{noisy:?}");

        // The driver runs the program after the bounded calibration, and says how it went.
        let run = |noise| {
            let mut loops = 0;
            let outcome = drive(
                &Plant::Nxtway(NxtwayParams::nxtway_gs()),
                &ProgramGains::Htway([7.5, 1.15, 0.07, 0.1]),
                &ProgramSettings {
                    gyro_ema_weight: 0.0,
                    motor_sign: 1.0,
                    wheel_diameter_mm: 56.0,
                    power_per_deg_s: 1.0 / 9.0,
                },
                &Disturbances {
                    initial_pitch_deg: 0.0,
                    push: None,
                    gyro: gyro(noise),
                    gyro_seed: 1,
                    offset_shift_counts: 0.0,
                },
                &DriveSetup {
                    timing: LoopTiming {
                        period_ms: 10,
                        overhead_ms: 1.0,
                        fall_time_ms: 1000,
                    },
                    duration_s: 1.0,
                    fall_angle_deg: 60.0,
                },
                &mut |_| loops += 1,
            );
            (outcome, loops)
        };
        let (outcome, loops) = run(3.0);
        assert_eq!(outcome.calibration_attempts, CALIBRATION_MAX_ATTEMPTS);
        assert!((outcome.calibration_s - 5.0).abs() < 1e-9, "{outcome:?}");
        assert!(loops > 0, "the program carried on to its loop");
        let (outcome, _) = run(0.0);
        assert_eq!(outcome.calibration_attempts, 1);
    }

    #[test]
    fn tallies_give_each_push_once_and_the_rms_of_the_steps() {
        let mut t = Tallies::default();
        let pushes = [(0.2, 10.0), (0.5, -5.0)];
        assert!(t.due_pushes(&pushes, 0.1).is_empty());
        assert_eq!(t.due_pushes(&pushes, 0.3), &[(0.2, 10.0)]);
        assert!(t.due_pushes(&pushes, 0.4).is_empty(), "given once");
        assert_eq!(t.due_pushes(&pushes, 1.0), &[(0.5, -5.0)]);
        assert!(!t.pitch_step(3f64.to_radians(), 0.001, 1.0));
        assert!(!t.pitch_step((-4f64).to_radians(), 0.002, 1.0));
        // sqrt((3² + 4²) / 2) deg.
        assert!((t.rms_pitch_deg() - 12.5f64.sqrt()).abs() < 1e-12);
        assert_eq!(t.fell_at_s, None);
        assert!(t.pitch_step(f64::NAN, 0.003, 1.0), "not a number: fallen");
        assert_eq!(t.fell_at_s, Some(0.003));
    }
}
