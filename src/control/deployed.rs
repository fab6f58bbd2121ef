//! The deployed programs' control laws, one loop at a time, as `data/nxc/*.nxc` compute them:
//! each is a [`DeployedLaw`], fed what the program reads each loop ([`Readings`]: the raw gyro,
//! the motors' rotation count, the measured dt and the battery) and answering the whole-percent
//! power it sets.
//!
//! - [`SeedController`]: the seed's program (`seed.nxc`): `u = -K x` on the gyro angle and rate,
//!   mapped from acceleration to power as the seed's hardware did;
//! - [`HtwayController`]: HiTechnic's HTWay law (`htway.nxc`), four gains;
//! - [`ServoController`]: the NXTway-GS servo law in volts (`servo.nxc`), with the wheel-speed
//!   filter and battery compensation.
//!
//! All three share the gyro estimator of `common.nxc` ([`GyroEstimator`]): the offset starts
//! from HTWay's calibration and follows an EMA of the raw reading; the rate is raw − offset and
//! the angle its integral over the measured dt, **from 0**, whatever the true start tilt. The
//! motors are mounted as `motor_sign` says: every law multiplies the encoder reading and its power
//! by it.
//!
//! [`crate::control::driver`] runs these laws in closed loop with a simulated robot.

use crate::model::nxtway::{PWM_OFFSET_V, PWM_SCALE_V_PER_MV};
use crate::model::Gains;

/// The servo template's battery low-pass: weight of the old value per loop (nxtOSEK's a_b).
pub const SERVO_BATTERY_FILTER: f64 = 0.8;
/// The servo template's wheel-speed low-pass: weight of the old value per loop (nxtOSEK's a_d).
pub const SERVO_THETA_DOT_FILTER: f64 = 0.8;
/// The servo template's floor on the full-scale motor voltage, V: a battery too flat to give it
/// saturates the output (and fall detection stops the motors) instead of dividing by ~0.
pub const SERVO_VMAX_FLOOR_V: f64 = 0.1;

/// HTWay's calibration, as every balancing template and `nxtbal calibrate` do it: this many gyro
/// readings per attempt, ...
pub const CALIBRATION_SAMPLES: u32 = 100;
/// ... this far apart, ms, ...
pub const CALIBRATION_PERIOD_MS: u32 = 5;
/// ... accepted when max − min is at most this many counts (the analysis layer's rule), ...
pub use crate::analysis::CALIBRATION_MAX_RANGE_COUNTS;
/// ... at most this many attempts. A deployed program then carries on with the mean of its last
/// attempt (and says so with a low tone); `nxtbal calibrate` stops with an error.
pub const CALIBRATION_MAX_ATTEMPTS: u32 = 10;

/// The mailbox a balancing program reports its phase to (a response mailbox: the host reads it
/// with MESSAGE READ, remote inbox 10). Each message is `"<phase> <attempts>"`, e.g.
/// `"calibrating 3"`, `"balancing 10"`, `"fallen 1"`: the phase ([`Phase::name`]) and the
/// calibration attempts made so far (the one under way included). The program writes one when its
/// phase or attempt changes, never in its control loop.
pub const PHASE_MAILBOX: u8 = 10;

/// Where a balancing program is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    /// Taking the gyro's offset, the robot held still.
    Calibrating,
    /// Running its control loop.
    Balancing,
    /// Stopped itself after its power stayed at full scale (`drive_motors`' fall detection).
    Fallen,
}

impl Phase {
    /// The name in the program's messages and in `run --brick --json`'s `phase`.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Calibrating => "calibrating",
            Phase::Balancing => "balancing",
            Phase::Fallen => "fallen",
        }
    }

    /// A program's phase message (`"<phase> <attempts>"`, see [`PHASE_MAILBOX`]): the phase and
    /// the calibration attempts, or None for anything else.
    pub fn parse_message(message: &[u8]) -> Option<(Phase, u32)> {
        let text = std::str::from_utf8(message).ok()?;
        let mut words = text.trim_end_matches('\0').split_ascii_whitespace();
        let phase = match words.next()? {
            "calibrating" => Phase::Calibrating,
            "balancing" => Phase::Balancing,
            "fallen" => Phase::Fallen,
            _ => return None,
        };
        let attempts = words.next()?.parse().ok()?;
        words.next().is_none().then_some((phase, attempts))
    }
}

/// What a program reads in one loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Readings {
    /// The raw gyro reading, counts.
    pub gyro_raw: u16,
    /// The mean rotation count of the two motors, whole degrees, as the motors report it (before
    /// the program's motor sign).
    pub encoder_deg: i64,
    /// The time since the last loop, s (0 on the first).
    pub dt_s: f64,
    /// The battery the brick reports, mV.
    pub battery_mv: f64,
}

/// What one loop computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopOutput {
    /// Power to set, % (whole, bounded to ±100, before the motor sign is undone by the mount).
    pub power: i32,
    /// The angle estimate, deg.
    pub angle_est_deg: f64,
    /// The rate estimate, deg/s.
    pub rate_est_deg_s: f64,
    /// The offset estimate, counts.
    pub offset_counts: f64,
}

/// A deployed program's law: one call per loop.
pub trait DeployedLaw {
    /// One loop.
    fn step(&mut self, readings: &Readings) -> LoopOutput;
}

/// The gyro estimator of `common.nxc`: `offset = w raw + (1 − w) offset`, `rate = raw − offset`,
/// `angle += rate dt`, the angle starting at 0 after the calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroEstimator {
    /// Weight of the newest reading in the offset's EMA.
    pub ema_weight: f64,
    /// The offset estimate, counts.
    pub offset_counts: f64,
    /// The rate estimate, deg/s.
    pub rate_deg_s: f64,
    /// The angle estimate, deg.
    pub angle_deg: f64,
}

impl GyroEstimator {
    /// An estimator from a calibrated offset, at angle 0.
    pub fn new(ema_weight: f64, calibrated_offset_counts: f64) -> GyroEstimator {
        GyroEstimator {
            ema_weight,
            offset_counts: calibrated_offset_counts,
            rate_deg_s: 0.0,
            angle_deg: 0.0,
        }
    }

    /// `gyro_step(dt)`.
    pub fn step(&mut self, raw: u16, dt_s: f64) {
        let raw = f64::from(raw);
        self.offset_counts = self.ema_weight * raw + (1.0 - self.ema_weight) * self.offset_counts;
        self.rate_deg_s = raw - self.offset_counts;
        self.angle_deg += self.rate_deg_s * dt_s;
    }

    fn output(&self, power: i32) -> LoopOutput {
        LoopOutput {
            power,
            angle_est_deg: self.angle_deg,
            rate_est_deg_s: self.rate_deg_s,
            offset_counts: self.offset_counts,
        }
    }
}

/// `drive_motors`' bound and rounding: to ±100, then to the nearest whole percent.
pub fn whole_power(power: f64) -> i32 {
    if power.is_nan() {
        return 0;
    }
    power.clamp(-100.0, 100.0).round() as i32
}

/// The settings `deploy` writes into every template (`[deploy]` and the wheel).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProgramSettings {
    /// `deploy.gyro_ema_weight`.
    pub gyro_ema_weight: f64,
    /// `deploy.motor_sign`: -1 when the motors are mounted backwards.
    pub motor_sign: f64,
    /// The wheel diameter, mm (the seed's deg2m, HTWay's RATIO_WHEEL).
    pub wheel_diameter_mm: f64,
    /// `deploy.power_per_deg_s` (the seed's program).
    pub power_per_deg_s: f64,
}

impl ProgramSettings {
    /// m of wheel travel per wheel degree, as the seed's program holds it.
    pub fn deg2m(&self) -> f64 {
        crate::model::deg2m(self.wheel_diameter_mm)
    }

    /// HTWay's RATIO_WHEEL (leJOS's ratioWheel): the wheel diameter over the NXT 1.0 wheel's 56 mm.
    pub fn ratio_wheel(&self) -> f64 {
        self.wheel_diameter_mm / 56.0
    }
}

/// The seed's program.
#[derive(Debug, Clone, PartialEq)]
pub struct SeedController {
    gains: Gains,
    deg2m: f64,
    power_gain: f64,
    motor_sign: f64,
    gyro: GyroEstimator,
    last_encoder: Option<i64>,
}

impl SeedController {
    /// A controller with the program's settings (its deg2m from the wheel), starting from a
    /// calibrated gyro offset (counts) at angle 0.
    pub fn new(gains: Gains, program: &ProgramSettings, offset_counts: f64) -> SeedController {
        SeedController {
            gains,
            deg2m: program.deg2m(),
            power_gain: program.power_per_deg_s,
            motor_sign: program.motor_sign,
            gyro: GyroEstimator::new(program.gyro_ema_weight, offset_counts),
            last_encoder: None,
        }
    }

    /// One loop: the raw gyro, the mean encoder count (deg) and the time since the last loop (s).
    pub fn step(&mut self, gyro_raw: u16, encoder_deg: i64, dt_s: f64) -> LoopOutput {
        self.gyro.step(gyro_raw, dt_s);
        let (angle, rate) = (self.gyro.angle_deg, self.gyro.rate_deg_s);
        let u_m_s2 = -(self.gains.k1 * angle.to_radians() + self.gains.k2 * rate.to_radians());
        let encoder_speed = match self.last_encoder {
            Some(last) if dt_s > 0.0 => (encoder_deg - last) as f64 / dt_s,
            _ => 0.0,
        };
        self.last_encoder = Some(encoder_deg);
        // The seed: the acceleration in deg/s² is summed with the wheels' speed in deg/s (as the
        // seed's model does, without a time step), times the power gain, through the motor sign
        // (the motors are mounted backwards), bounded.
        let speed = self.motor_sign * encoder_speed + u_m_s2 / self.deg2m;
        self.gyro
            .output(whole_power(self.motor_sign * speed * self.power_gain))
    }
}

impl DeployedLaw for SeedController {
    fn step(&mut self, r: &Readings) -> LoopOutput {
        SeedController::step(self, r.gyro_raw, r.encoder_deg, r.dt_s)
    }
}

/// HiTechnic's HTWay law (`data/nxc/htway.nxc`): the encoder sum in the robot's frame, its change,
/// the mean of the last four changes per second, and
/// `power = (KGYROSPEED rate + KGYROANGLE angle) / RATIO_WHEEL + KPOS pos + KSPEED speed`.
#[derive(Debug, Clone, PartialEq)]
pub struct HtwayController {
    gains: [f64; 4],
    ratio_wheel: f64,
    motor_sign: f64,
    gyro: GyroEstimator,
    last_sum_deg: Option<f64>,
    motor_pos_deg: f64,
    deltas: [f64; 3],
}

impl HtwayController {
    /// `[KGYROANGLE, KGYROSPEED, KPOS, KSPEED]`, the program's settings (RATIO_WHEEL from the
    /// wheel) and the calibrated offset.
    pub fn new(gains: [f64; 4], program: &ProgramSettings, offset_counts: f64) -> HtwayController {
        HtwayController {
            gains,
            ratio_wheel: program.ratio_wheel(),
            motor_sign: program.motor_sign,
            gyro: GyroEstimator::new(program.gyro_ema_weight, offset_counts),
            last_sum_deg: None,
            motor_pos_deg: 0.0,
            deltas: [0.0; 3],
        }
    }
}

impl DeployedLaw for HtwayController {
    fn step(&mut self, r: &Readings) -> LoopOutput {
        self.gyro.step(r.gyro_raw, r.dt_s);
        let k = &self.gains;
        let sum_deg = 2.0 * self.motor_sign * r.encoder_deg as f64;
        let diff = self.last_sum_deg.map_or(0.0, |last| sum_deg - last);
        self.last_sum_deg = Some(sum_deg);
        self.motor_pos_deg += diff;
        let speed = if r.dt_s > 0.0 {
            (diff + self.deltas.iter().sum::<f64>()) / (4.0 * r.dt_s)
        } else {
            0.0
        };
        self.deltas = [diff, self.deltas[0], self.deltas[1]];
        let power = (k[1] * self.gyro.rate_deg_s + k[0] * self.gyro.angle_deg) / self.ratio_wheel
            + k[2] * self.motor_pos_deg
            + k[3] * speed;
        self.gyro.output(whole_power(self.motor_sign * power))
    }
}

/// The NXTway-GS servo law (`data/nxc/servo.nxc`):
/// `u = -(k_f · [theta, psi, theta_dot, psi_dot] + k_i ∫theta)` in volts from the estimates (theta = encoder + psi; theta_dot low-passed), the
/// integral updated after u, and the volts turned into PWM with the filtered battery voltage and
/// the published mapping (the program's constants, whatever the robot's motors really do).
#[derive(Debug, Clone, PartialEq)]
pub struct ServoController {
    gains: [f64; 5],
    motor_sign: f64,
    gyro: GyroEstimator,
    last_theta_rad: Option<f64>,
    theta_dot_rad_s: f64,
    int_theta_rad_s: f64,
    battery_mv: Option<f64>,
}

impl ServoController {
    /// The gains `[k_f(4), k_i]`, the program's settings and the calibrated offset.
    pub fn new(gains: [f64; 5], program: &ProgramSettings, offset_counts: f64) -> ServoController {
        ServoController {
            gains,
            motor_sign: program.motor_sign,
            gyro: GyroEstimator::new(program.gyro_ema_weight, offset_counts),
            last_theta_rad: None,
            theta_dot_rad_s: 0.0,
            int_theta_rad_s: 0.0,
            battery_mv: None,
        }
    }
}

impl DeployedLaw for ServoController {
    fn step(&mut self, r: &Readings) -> LoopOutput {
        self.gyro.step(r.gyro_raw, r.dt_s);
        let wheel_rad = (self.motor_sign * r.encoder_deg as f64).to_radians();
        let psi = self.gyro.angle_deg.to_radians();
        let psi_dot = self.gyro.rate_deg_s.to_radians();
        let theta = wheel_rad + psi;
        // The template starts the filter before its first loop, from the encoders (psi is 0
        // after calibration).
        let last = self.last_theta_rad.unwrap_or(wheel_rad);
        if r.dt_s > 0.0 {
            let a = SERVO_THETA_DOT_FILTER;
            self.theta_dot_rad_s = a * self.theta_dot_rad_s + (1.0 - a) * (theta - last) / r.dt_s;
        }
        self.last_theta_rad = Some(theta);
        let g = &self.gains;
        let u_v = -(g[0] * theta
            + g[1] * psi
            + g[2] * self.theta_dot_rad_s
            + g[3] * psi_dot
            + g[4] * self.int_theta_rad_s);
        self.int_theta_rad_s += theta * r.dt_s;
        let vb = match self.battery_mv {
            Some(vb) => SERVO_BATTERY_FILTER * vb + (1.0 - SERVO_BATTERY_FILTER) * r.battery_mv,
            None => r.battery_mv,
        };
        self.battery_mv = Some(vb);
        let vmax = (PWM_SCALE_V_PER_MV * vb - PWM_OFFSET_V).max(SERVO_VMAX_FLOOR_V);
        self.gyro
            .output(whole_power(self.motor_sign * 100.0 * u_v / vmax))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `[deploy]`'s defaults (power 1/9 per deg/s, the motors mounted backwards) with an EMA
    /// weight, on a wheel whose deg2m is 7.12e-4 m per degree.
    fn seed_settings(gyro_ema_weight: f64) -> ProgramSettings {
        ProgramSettings {
            gyro_ema_weight,
            motor_sign: -1.0,
            wheel_diameter_mm: 7.12e-4 * 360_000.0 / std::f64::consts::PI,
            power_per_deg_s: 1.0 / 9.0,
        }
    }

    #[test]
    fn maps_acceleration_to_power_as_the_seed() {
        let program = seed_settings(0.0);
        assert!((program.deg2m() - 7.12e-4).abs() < 1e-15);
        // K1 only; a 1 deg/s reading over 20 ms gives angle 0.02 deg.
        let mut c = SeedController::new(Gains::state_feedback(10.0, 0.0), &program, 600.0);
        let out = c.step(601, 0, 0.02);
        assert!((out.angle_est_deg - 0.02).abs() < 1e-12);
        // By hand: u = -10 * 0.02 deg = -3.4907e-3 m/s^2; / 7.12e-4 m/deg = -4.9026 deg/s^2;
        // speed 0 + that; power = (-1) * (-4.9026) / 9 = 0.545, rounded: 1.
        assert_eq!(out.power, 1);
        let mut c = SeedController::new(Gains::state_feedback(100.0, 0.0), &program, 600.0);
        // Ten times the gain: 5.45, rounded 5; a negative reading, the other way.
        assert_eq!(c.step(601, 0, 0.02).power, 5);
        let mut c = SeedController::new(Gains::state_feedback(100.0, 0.0), &program, 600.0);
        assert_eq!(c.step(599, 0, 0.02).power, -5);
        // At standstill the encoders add nothing; moving, their speed is carried over.
        let mut c = SeedController::new(Gains::default(), &seed_settings(0.0005), 600.0);
        c.step(600, 0, 0.02);
        let out = c.step(600, -18, 0.02); // shaft -900 deg/s: wheels +900 (mounted backwards)
        assert_eq!(out.power, -100);
    }

    #[test]
    fn servo_law_in_volts_with_battery_compensation_by_hand() {
        let program = ProgramSettings {
            gyro_ema_weight: 0.0,
            motor_sign: 1.0,
            wheel_diameter_mm: 81.6,
            power_per_deg_s: 1.0 / 9.0,
        };
        // Only the pitch gain: a reading 10 counts over the offset for 0.1 s is psi = 1 deg.
        let mut c = ServoController::new([0.0, -30.0, 0.0, 0.0, 0.0], &program, 600.0);
        let out = c.step(&Readings {
            gyro_raw: 610,
            encoder_deg: 0,
            dt_s: 0.1,
            battery_mv: 8000.0,
        });
        // u = 30 * 1 deg = 0.5236 V; vmax = 0.001089 * 8000 - 0.625 = 8.087 V: 6.47 %, 6.
        assert_eq!(out.power, 6);
        // A flatter battery (6500 mV: vmax 6.4535 V) needs more PWM for the same volts: 8.1 %.
        let mut c = ServoController::new([0.0, -30.0, 0.0, 0.0, 0.0], &program, 600.0);
        let out = c.step(&Readings {
            gyro_raw: 610,
            encoder_deg: 0,
            dt_s: 0.1,
            battery_mv: 6500.0,
        });
        assert_eq!(out.power, 8);
    }

    #[test]
    fn phase_messages_parse_and_anything_else_does_not() {
        assert_eq!(
            Phase::parse_message(b"calibrating 3"),
            Some((Phase::Calibrating, 3))
        );
        assert_eq!(
            Phase::parse_message(b"balancing 10"),
            Some((Phase::Balancing, 10))
        );
        assert_eq!(
            Phase::parse_message(b"fallen 1\0"),
            Some((Phase::Fallen, 1))
        );
        for bad in [
            &b""[..],
            b"balancing",
            b"balancing x",
            b"balancing -1",
            b"resting 2",
            b"fallen 1 2",
            b"\xff 1",
        ] {
            assert_eq!(Phase::parse_message(bad), None, "{bad:?}");
        }
        assert_eq!(Phase::Calibrating.name(), "calibrating");
        assert_eq!(
            serde_json::to_value(Phase::Fallen).unwrap(),
            serde_json::json!("fallen")
        );
    }

    #[test]
    fn whole_power_bounds_and_rounds() {
        assert_eq!(whole_power(250.0), 100);
        assert_eq!(whole_power(-0.6), -1);
        assert_eq!(whole_power(0.4), 0);
        assert_eq!(whole_power(f64::NAN), 0);
    }
}
