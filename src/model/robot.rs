//! The seed's robot as a body the motors drive: its pendulum (the seed's constants, with the
//! nonlinear sin/cos terms so that a fall is a fall) on a base moved by the wheel motors.
//!
//! `theta'' = a21 sin(theta) + b2 a cos(theta)`, where `a` is the base acceleration the wheels
//! give (wheel angular acceleration × deg2m). For small angles it is the seed's `x' = A x + B a`.

use super::SeedPlant;

/// The seed's pendulum on its wheels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeedRobot {
    /// The seed's plant constants.
    pub plant: SeedPlant,
    /// Metres of travel per wheel degree.
    pub deg2m: f64,
    /// Pitch, rad (0 = upright; positive leans the way positive wheel motion drives).
    pub pitch_rad: f64,
    /// Pitch rate, rad/s.
    pub pitch_rate_rad_s: f64,
    /// Held upright by hand (the blog's test: hold it and watch the wheels).
    pub held: bool,
    last_wheel_speed_deg_s: Option<f64>,
}

impl SeedRobot {
    /// A robot at `pitch_rad`, at rest.
    pub fn new(plant: SeedPlant, deg2m: f64, pitch_rad: f64) -> SeedRobot {
        SeedRobot {
            plant,
            deg2m,
            pitch_rad,
            pitch_rate_rad_s: 0.0,
            held: false,
            last_wheel_speed_deg_s: None,
        }
    }

    /// Advances by `dt_s` while the wheels turn at `wheel_speed_deg_s` (the mean of both wheels,
    /// in the direction that moves the base forward).
    pub fn advance(&mut self, dt_s: f64, wheel_speed_deg_s: f64) {
        let last = self.last_wheel_speed_deg_s.replace(wheel_speed_deg_s);
        if self.held {
            self.pitch_rad = 0.0;
            self.pitch_rate_rad_s = 0.0;
            return;
        }
        let accel_m_s2 = last.map_or(0.0, |w| (wheel_speed_deg_s - w) / dt_s) * self.deg2m;
        // Semi-implicit Euler at the (short) physics step: stable for the pendulum's time scale.
        let th = self.pitch_rad;
        let th_dd = self.plant.a21 * th.sin() + self.plant.b2 * accel_m_s2 * th.cos();
        self.pitch_rate_rad_s += th_dd * dt_s;
        self.pitch_rad += self.pitch_rate_rad_s * dt_s;
    }

    /// Gives the body a push: a sudden change of its pitch rate, rad/s.
    pub fn push(&mut self, rate_change_rad_s: f64) {
        if !self.held {
            self.pitch_rate_rad_s += rate_change_rad_s;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn falls_from_a_small_tilt_at_the_open_loop_rate() {
        // The seed's plant: a21 = g / (2 l) with l = 0.11125 m (simplebalance_env.m); b2 plays
        // no part with no input.
        let plant = SeedPlant {
            a21: 9.81 / (2.0 * 0.11125),
            b2: 1.0,
        };
        let mut r = SeedRobot::new(plant, crate::model::deg2m(81.6), 1e-4);
        let dt = 1e-4;
        let mut t = 0.0;
        while r.pitch_rad < 1e-2 {
            r.advance(dt, 0.0);
            t += dt;
        }
        // theta = theta0 cosh(sqrt(a21) t) for small angles.
        let expected = (100.0f64).acosh() / plant.a21.sqrt();
        assert!((t - expected).abs() < 0.01, "{t} vs {expected}");
        let mut held = SeedRobot::new(plant, 1.0, 0.1);
        held.held = true;
        held.advance(0.01, 100.0);
        assert_eq!(held.pitch_rad, 0.0);
    }
}
