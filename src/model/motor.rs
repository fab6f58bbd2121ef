//! A first-order DC motor: the shaft speed follows the commanded power with one time constant.
//!
//! `speed' = (power / 100 · no_load_speed − speed) / time_constant` while driven; braking pulls the
//! speed to 0 with the same time constant, coasting with a slower one. Integration over a step is
//! exact for a constant input, so any step size gives the same curve.

/// What the motor is told to do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Drive {
    /// Driven at a power in −100..=100 %.
    Power(f64),
    /// Short-circuited: stops quickly.
    Brake,
    /// Free-running: slows down by friction only.
    Coast,
}

/// Motor constants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorParams {
    /// Steady shaft speed at power 100, deg/s.
    pub no_load_speed_deg_s: f64,
    /// Time constant of the speed response when driven or braked, s.
    pub time_constant_s: f64,
    /// Time constant of the speed decay when coasting, s.
    pub coast_time_constant_s: f64,
}

impl MotorParams {
    /// The largest acceleration of the model, at a step from rest to full power, deg/s².
    pub fn max_accel_deg_s2(&self) -> f64 {
        self.no_load_speed_deg_s / self.time_constant_s
    }
}

/// A motor's state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorState {
    /// Shaft angle since power-on, deg (continuous; the encoder counts whole degrees of it).
    pub angle_deg: f64,
    /// Shaft speed, deg/s.
    pub speed_deg_s: f64,
}

impl MotorState {
    /// Advances by `dt_s` under `drive`, exactly for a constant drive.
    pub fn step(&mut self, params: &MotorParams, drive: Drive, dt_s: f64) {
        let (target, tau) = match drive {
            Drive::Power(p) => (
                p.clamp(-100.0, 100.0) / 100.0 * params.no_load_speed_deg_s,
                params.time_constant_s,
            ),
            Drive::Brake => (0.0, params.time_constant_s),
            Drive::Coast => (0.0, params.coast_time_constant_s),
        };
        let decay = (-dt_s / tau).exp();
        let gap = self.speed_deg_s - target;
        self.angle_deg += target * dt_s + gap * tau * (1.0 - decay);
        self.speed_deg_s = target + gap * decay;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: MotorParams = MotorParams {
        no_load_speed_deg_s: 900.0,
        time_constant_s: 0.1,
        coast_time_constant_s: 0.5,
    };

    #[test]
    fn step_response_is_the_first_order_solution() {
        let mut m = MotorState::default();
        for _ in 0..1000 {
            m.step(&P, Drive::Power(100.0), 0.001);
        }
        // w(t) = W (1 - e^{-t/tau}); theta(t) = W (t - tau (1 - e^{-t/tau})) at t = 1 s.
        let e = (-10.0f64).exp();
        assert!((m.speed_deg_s - 900.0 * (1.0 - e)).abs() < 1e-9);
        assert!((m.angle_deg - 900.0 * (1.0 - 0.1 * (1.0 - e))).abs() < 1e-9);
        // One big step lands on the same state as many small ones.
        let mut big = MotorState::default();
        big.step(&P, Drive::Power(100.0), 1.0);
        assert!((big.angle_deg - m.angle_deg).abs() < 1e-9);
    }

    #[test]
    fn brake_stops_faster_than_coast() {
        let spinning = MotorState {
            angle_deg: 0.0,
            speed_deg_s: 900.0,
        };
        let (mut b, mut c) = (spinning, spinning);
        b.step(&P, Drive::Brake, 0.3);
        c.step(&P, Drive::Coast, 0.3);
        assert!(b.speed_deg_s < c.speed_deg_s && b.angle_deg < c.angle_deg);
        assert!((P.max_accel_deg_s2() - 9000.0).abs() < 1e-9);
    }
}
