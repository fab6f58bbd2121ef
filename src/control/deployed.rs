//! The seed's balancing program as it runs on the brick, one loop at a time: EMA tracking of the
//! gyro offset, integration of the rate into an angle, `u = -K x`, and the seed's hardware mapping
//! from acceleration to motor power, with `[deploy]`'s settings: the same arithmetic as
//! `data/nxc/seed.nxc`. `run --sim` runs this piece.

use crate::io::config::Deploy;
use crate::model::Gains;

/// What one loop computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopOutput {
    /// Power to set, % (whole, bounded to ±100).
    pub power: i32,
    /// The angle estimate, deg.
    pub angle_est_deg: f64,
    /// The rate estimate, deg/s.
    pub rate_est_deg_s: f64,
    /// The offset estimate, counts.
    pub offset_counts: f64,
}

/// The deployed program's state.
#[derive(Debug, Clone, PartialEq)]
pub struct SeedController {
    gains: Gains,
    deg2m: f64,
    ema_weight: f64,
    power_gain: f64,
    motor_sign: f64,
    offset: f64,
    angle_est_deg: f64,
    last_encoder: Option<i64>,
}

impl SeedController {
    /// A controller with `[deploy]`'s settings, starting from a calibrated gyro offset (counts)
    /// at angle 0.
    pub fn new(gains: Gains, deg2m: f64, program: &Deploy, offset_counts: f64) -> SeedController {
        SeedController {
            gains,
            deg2m,
            ema_weight: program.gyro_ema_weight,
            power_gain: program.power_per_deg_s,
            motor_sign: f64::from(program.motor_sign),
            offset: offset_counts,
            angle_est_deg: 0.0,
            last_encoder: None,
        }
    }

    /// One loop: the raw gyro, the mean encoder count (deg) and the time since the last loop (s).
    pub fn step(&mut self, gyro_raw: u16, encoder_deg: i64, dt_s: f64) -> LoopOutput {
        let raw = f64::from(gyro_raw);
        self.offset = self.ema_weight * raw + (1.0 - self.ema_weight) * self.offset;
        let rate = raw - self.offset;
        self.angle_est_deg += rate * dt_s;
        let u_m_s2 =
            -(self.gains.k1 * self.angle_est_deg.to_radians() + self.gains.k2 * rate.to_radians());
        let encoder_speed = match self.last_encoder {
            Some(last) if dt_s > 0.0 => (encoder_deg - last) as f64 / dt_s,
            _ => 0.0,
        };
        self.last_encoder = Some(encoder_deg);
        // The seed: the acceleration in deg/s² is summed with the wheels' speed in deg/s (as the
        // seed's model does, without a time step), times the power gain, through the motor sign
        // (the motors are mounted backwards), bounded.
        let speed = self.motor_sign * encoder_speed + u_m_s2 / self.deg2m;
        let power = (self.motor_sign * speed * self.power_gain)
            .round()
            .clamp(-100.0, 100.0) as i32;
        LoopOutput {
            power,
            angle_est_deg: self.angle_est_deg,
            rate_est_deg_s: rate,
            offset_counts: self.offset,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_acceleration_to_power_as_the_seed() {
        let program = Deploy {
            gyro_ema_weight: 0.0,
            ..Deploy::default()
        };
        // K1 only; a 1 deg/s reading over 20 ms gives angle 0.02 deg.
        let mut c = SeedController::new(Gains::state_feedback(10.0, 0.0), 7.12e-4, &program, 600.0);
        let out = c.step(601, 0, 0.02);
        assert!((out.angle_est_deg - 0.02).abs() < 1e-12);
        // By hand: u = -10 * 0.02 deg = -3.4907e-3 m/s^2; / 7.12e-4 m/deg = -4.9026 deg/s^2;
        // speed 0 + that; power = (-1) * (-4.9026) / 9 = 0.545, rounded: 1.
        assert_eq!(out.power, 1);
        let mut c =
            SeedController::new(Gains::state_feedback(100.0, 0.0), 7.12e-4, &program, 600.0);
        // Ten times the gain: 5.45, rounded 5; a negative reading, the other way.
        assert_eq!(c.step(601, 0, 0.02).power, 5);
        let mut c =
            SeedController::new(Gains::state_feedback(100.0, 0.0), 7.12e-4, &program, 600.0);
        assert_eq!(c.step(599, 0, 0.02).power, -5);
        // At standstill the encoders add nothing; moving, their speed is carried over.
        let mut c = SeedController::new(Gains::default(), 7.12e-4, &Deploy::default(), 600.0);
        c.step(600, 0, 0.02);
        let out = c.step(600, -18, 0.02); // shaft -900 deg/s: wheels +900 (mounted backwards)
        assert_eq!(out.power, -100);
    }
}
