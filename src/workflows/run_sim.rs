//! `run --sim`: the balancing controller as the seed deployed it, in closed loop with a simulated
//! robot.
//!
//! Every loop (of `deploy.loop_period_ms`, but never shorter than `run.overhead_ms`) the program reads the gyro (offset, noise, drift and
//! quantisation from `[virtual.gyro]`) and the encoders (whole degrees), tracks the gyro offset
//! with an EMA, integrates the rate into an angle, computes `u = -K x`, and maps it to a motor power
//! as the seed's hardware model does: m/s² → deg/s² (÷ deg2m), plus the mean encoder speed, times
//! the power gain and the motor sign, rounded and bounded to ±100. The power takes effect after the
//! loop's overhead. The program's settings come from `[deploy]`, as `nxtbal deploy` builds it. The motors are the first-order model of `[virtual.motor]`; they drive the
//! seed's pendulum ([`SeedRobot`]), whose motors are mounted backwards (hence the program's sign).

use crate::control::deployed::SeedController;
use crate::io::config::{Config, RunSettings};
use crate::model::gyro::{Gyro, GyroParams};
use crate::model::motor::{Drive, MotorParams, MotorState};
use crate::model::robot::SeedRobot;
use crate::model::{deg2m, Gains, SeedPlant};

/// The motors are mounted backwards: a positive power drives the base backwards.
const MOUNT_SIGN: f64 = -1.0;
/// Physics step, s.
const PHYSICS_DT_S: f64 = 0.001;

/// How to run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSimOptions {
    /// The controller gains (`u = -(k1 theta + k2 theta_dot)`, theta in rad).
    pub gains: Gains,
    /// Simulated time, s.
    pub duration_s: f64,
    /// `[run]` settings: loop timing, EMA, power mapping, fall angle, push size.
    pub settings: RunSettings,
    /// A push (a sudden change of the pitch rate) at this time, s.
    pub push_at_s: Option<f64>,
    /// Hold the body upright by hand (the blog's test), so only the wheels move.
    pub held: bool,
}

/// One loop of the program, as written to `run.csv`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RunSample {
    /// Time, s.
    pub t_s: f64,
    /// True pitch, deg.
    pub pitch_deg: f64,
    /// The program's pitch estimate, deg.
    pub pitch_est_deg: f64,
    /// True pitch rate, deg/s.
    pub rate_deg_s: f64,
    /// Raw gyro reading, counts.
    pub gyro_raw: u16,
    /// The program's offset estimate, counts.
    pub offset_est_counts: f64,
    /// Motor power set this loop, %.
    pub power: i32,
    /// Wheel speed, deg/s.
    pub wheel_speed_deg_s: f64,
    /// Encoder count, deg.
    pub encoder_deg: i64,
}

/// What happened.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RunReport {
    /// |pitch| stayed below the fall angle for the whole run.
    pub stayed_up: bool,
    /// Simulated time, s.
    pub duration_s: f64,
    /// When it fell, s (None if it stayed up).
    pub fell_at_s: Option<f64>,
    /// RMS of the true pitch while up, deg.
    pub rms_pitch_deg: f64,
    /// Largest |power|, %.
    pub max_power: i32,
    /// Share of loops at full power (bang-bang, "jerky"), 0..1.
    pub saturated_fraction: f64,
    /// Reversals of the power's sign per second.
    pub power_reversals_per_s: f64,
    /// The estimate's error at the end (estimated − true pitch), deg.
    pub angle_drift_deg: f64,
    /// Wheel speed at the end, deg/s.
    pub final_wheel_speed_deg_s: f64,
    /// The loop period, ms.
    pub loop_period_ms: f64,
    /// Why the run went as it did, in words.
    pub verdict: String,
    /// Where the simulated gyro's figures came from.
    pub gyro_source: String,
}

/// Tallies of the power a run's loops set: peak, time at full power, reversals.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct PowerStats {
    loops: usize,
    /// Largest |power|, %.
    pub(crate) max_power: i32,
    saturated: usize,
    reversals: usize,
    last_sign: i32,
}

impl PowerStats {
    /// Counts one loop's power.
    pub(crate) fn add(&mut self, power: i32) {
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
    pub(crate) fn saturated_fraction(&self) -> f64 {
        self.saturated as f64 / self.loops.max(1) as f64
    }

    /// Sign reversals per second over `ran_s`.
    pub(crate) fn reversals_per_s(&self, ran_s: f64) -> f64 {
        self.reversals as f64 / ran_s.max(1e-9)
    }
}

/// Runs the deployed controller on the simulated robot, handing each loop's sample to `on_sample`.
pub fn run_sim(
    config: &Config,
    options: &RunSimOptions,
    on_sample: &mut dyn FnMut(&RunSample),
) -> RunReport {
    let s = &options.settings;
    let v = &config.virtual_brick;
    let k = deg2m(config.physical.wheel_diameter_mm);
    let mut robot = SeedRobot::new(
        SeedPlant::from_config(config),
        k,
        s.initial_pitch_deg.to_radians(),
    );
    robot.held = options.held;
    let motor = MotorParams {
        no_load_speed_deg_s: v.motor.no_load_speed_deg_s,
        time_constant_s: v.motor.time_constant_s,
        coast_time_constant_s: v.motor.coast_time_constant_s,
    };
    let mut shaft = MotorState::default();
    let (gyro_params, gyro_source) = GyroParams::for_run(config);
    let mut gyro = Gyro::new(gyro_params, v.seed ^ 0x7275_6e00);
    // HTWay's calibration with the robot held still: 100 readings 5 ms apart before the start.
    let calibration: f64 = (0..100)
        .map(|i| f64::from(gyro.read_raw(i as f64 * 0.005, 0.0)))
        .sum::<f64>()
        / 100.0;
    let t_start = 0.5;

    let program = &config.deploy;
    let period_s = f64::from(program.loop_period_ms).max(s.overhead_ms) / 1000.0;
    // Time runs in whole physics steps (1 ms), so the loop and its overhead never drift apart.
    let period_ticks = ((period_s / PHYSICS_DT_S).round() as u64).max(1);
    let overhead_ticks = ((s.overhead_ms.min(period_s * 1000.0) / 1000.0 / PHYSICS_DT_S).round()
        as u64)
        .min(period_ticks);
    let total_ticks = (options.duration_s / PHYSICS_DT_S).round() as u64;
    // The loop runs every whole number of ticks; that is the dt the program sees.
    let period_s = period_ticks as f64 * PHYSICS_DT_S;
    let mut controller = SeedController::new(options.gains, k, program, calibration);
    let mut power = 0i32;
    let mut pending: Option<(u64, i32)> = None;
    let mut t = 0.0;
    let mut pushed = false;
    let (mut sum_sq, mut n_up) = (0.0, 0usize);
    let mut stats = PowerStats::default();
    let mut fell_at = None;
    let mut last_est = 0.0;
    for tick in 0..total_ticks {
        t = tick as f64 * PHYSICS_DT_S;
        if let Some((at, p)) = pending {
            if tick >= at {
                power = p;
                pending = None;
            }
        }
        if tick % period_ticks == 0 {
            // The program's loop: read the sensors, compute, set the power after the overhead.
            let rate_deg_s = robot.pitch_rate_rad_s.to_degrees();
            let raw = gyro.read_raw(t_start + t, rate_deg_s);
            let encoder = shaft.angle_deg.floor() as i64;
            let out = controller.step(raw, encoder, period_s);
            let p = out.power;
            pending = Some((tick + overhead_ticks, p));
            if overhead_ticks == 0 {
                power = p;
                pending = None;
            }
            stats.add(p);
            last_est = out.angle_est_deg;
            on_sample(&RunSample {
                t_s: t,
                pitch_deg: robot.pitch_rad.to_degrees(),
                pitch_est_deg: out.angle_est_deg,
                rate_deg_s,
                gyro_raw: raw,
                offset_est_counts: out.offset_counts,
                power: p,
                wheel_speed_deg_s: MOUNT_SIGN * shaft.speed_deg_s,
                encoder_deg: encoder,
            });
        }
        if let Some(push_at) = options.push_at_s {
            if !pushed && t >= push_at {
                robot.push(s.push_rate_deg_s.to_radians());
                pushed = true;
            }
        }
        shaft.step(&motor, Drive::Power(f64::from(power)), PHYSICS_DT_S);
        robot.advance(PHYSICS_DT_S, MOUNT_SIGN * shaft.speed_deg_s);
        t = (tick + 1) as f64 * PHYSICS_DT_S;
        let pitch_deg = robot.pitch_rad.to_degrees();
        sum_sq += pitch_deg * pitch_deg;
        n_up += 1;
        if !pitch_deg.is_finite() || pitch_deg.abs() > s.fall_angle_deg {
            fell_at = Some(t);
            break;
        }
    }
    let ran_s = t;
    let saturated_fraction = stats.saturated_fraction();
    let angle_drift_deg = last_est - robot.pitch_rad.to_degrees();
    let final_wheel = MOUNT_SIGN * shaft.speed_deg_s;
    let verdict = verdict(
        fell_at,
        saturated_fraction,
        angle_drift_deg,
        final_wheel,
        &motor,
        options.held,
    );
    RunReport {
        stayed_up: fell_at.is_none(),
        duration_s: options.duration_s,
        fell_at_s: fell_at,
        rms_pitch_deg: (sum_sq / n_up.max(1) as f64).sqrt(),
        max_power: stats.max_power,
        saturated_fraction,
        power_reversals_per_s: stats.reversals_per_s(ran_s),
        angle_drift_deg,
        final_wheel_speed_deg_s: final_wheel,
        loop_period_ms: period_s * 1000.0,
        verdict,
        gyro_source: gyro_source.to_string(),
    }
}

fn verdict(
    fell_at: Option<f64>,
    saturated_fraction: f64,
    drift_deg: f64,
    final_wheel_deg_s: f64,
    motor: &MotorParams,
    held: bool,
) -> String {
    let mut parts = Vec::new();
    if saturated_fraction > 0.3 {
        parts.push(format!(
            "the power was at ±100 in {:.0} % of the loops: bang-bang control, the jerky motion the seed saw",
            saturated_fraction * 100.0
        ));
    }
    if drift_deg.abs() > 2.0 {
        parts.push(format!(
            "the gyro's drift walked the angle estimate {drift_deg:+.1} deg away from the truth, so the \
             controller balanced around the wrong angle"
        ));
    }
    if final_wheel_deg_s.abs() > 0.8 * motor.no_load_speed_deg_s {
        parts
            .push("the wheels ran up to full speed, leaving nothing to catch the body with".into());
    }
    match (fell_at, held) {
        (Some(t), _) => format!(
            "fell at {t:.2} s: {}",
            if parts.is_empty() {
                "the loop could not hold it".to_string()
            } else {
                parts.join("; ")
            }
        ),
        (None, true) => format!(
            "held by hand: {}",
            if parts.is_empty() {
                "the wheels stayed calm".to_string()
            } else {
                parts.join("; ")
            }
        ),
        (None, false) if parts.is_empty() => "stayed up".into(),
        (None, false) => format!("stayed up, but {}", parts.join("; ")),
    }
}
