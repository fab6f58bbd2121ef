//! The motors: a first-order model and the DC motor that reduces to one.
//!
//! [`MotorParams`] is the first-order motor: `speed' = (power / 100 · no_load_speed − speed) /
//! time_constant` while driven; braking pulls the speed to 0 with the same time constant,
//! coasting with a slower one. Integration over a step is exact for a constant input, so any step
//! size gives the same curve.
//!
//! [`DcMotorParams`] is the NXTway-GS DC motor (the robot's, [`crate::model::nxtway`]): the PWM
//! share of the battery voltage `V`, back-EMF `Kb`, resistance `Rm`, torque constant `Kt`, viscous
//! friction `fm` and the inertia `J` the shaft turns. Driven or braked (`V = 0`, the H-bridge
//! shorts the winding) `J ω' = α V − β ω` with `α = n Kt / Rm`, `β = n Kt Kb / Rm + fm`; coasting
//! (no current) `J ω' = −fm ω`. Those are first-order too, so [`DcMotorParams::first_order`] turns
//! one into the [`MotorParams`] it behaves as at a battery voltage: speed `α V / β` at full power,
//! time constant `J / β` driven or braked and `J / fm` coasting. [`MotorModel`] is either.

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

/// A DC motor, in the NXTway-GS model's units and names (SI, at the output shaft).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DcMotorParams {
    /// Kb, the back-EMF constant, V s/rad.
    pub back_emf_v_s_rad: f64,
    /// Kt, the torque constant, N m/A.
    pub torque_constant_n_m_a: f64,
    /// Rm, the armature resistance, ohm.
    pub resistance_ohm: f64,
    /// n, the gear ratio between motor and shaft (1 when Kt and Kb are taken at the output shaft).
    pub gear_ratio: f64,
    /// fm, the viscous friction, N m s/rad.
    pub friction_n_m_s_rad: f64,
    /// J, the inertia the shaft turns (rotor through the gears plus what is mounted), kg m².
    pub inertia_kg_m2: f64,
    /// Volts of full-scale PWM per mV of battery.
    pub pwm_scale_v_per_mv: f64,
    /// Volts lost at full-scale PWM.
    pub pwm_offset_v: f64,
}

impl DcMotorParams {
    /// The motor of an NXTway-GS robot on the bench, turning its wheel in the air:
    /// `J = n² Jm + Jw`.
    pub fn from_nxtway(p: &crate::model::nxtway::NxtwayParams) -> DcMotorParams {
        DcMotorParams {
            back_emf_v_s_rad: p.back_emf_v_s_rad,
            torque_constant_n_m_a: p.torque_constant_n_m_a,
            resistance_ohm: p.motor_resistance_ohm,
            gear_ratio: p.gear_ratio,
            friction_n_m_s_rad: p.friction_body_motor,
            inertia_kg_m2: p.gear_ratio.powi(2) * p.motor_inertia_kg_m2 + p.wheel_inertia_kg_m2(),
            pwm_scale_v_per_mv: p.pwm_scale_v_per_mv,
            pwm_offset_v: p.pwm_offset_v,
        }
    }

    /// α = n Kt / Rm: torque per volt at standstill, N m/V.
    pub fn alpha(&self) -> f64 {
        self.gear_ratio * self.torque_constant_n_m_a / self.resistance_ohm
    }

    /// β = n Kt Kb / Rm + fm: the damping of the driven (or shorted) motor, N m s/rad.
    pub fn beta(&self) -> f64 {
        self.alpha() * self.back_emf_v_s_rad + self.friction_n_m_s_rad
    }

    /// The voltage at full-scale PWM on a battery of `battery_mv`, V (never negative).
    pub fn max_voltage_v(&self, battery_mv: f64) -> f64 {
        (self.pwm_scale_v_per_mv * battery_mv - self.pwm_offset_v).max(0.0)
    }

    /// The first-order motor this one behaves as on a battery of `battery_mv`.
    pub fn first_order(&self, battery_mv: f64) -> MotorParams {
        let beta = self.beta();
        MotorParams {
            no_load_speed_deg_s: (self.alpha() * self.max_voltage_v(battery_mv) / beta)
                .to_degrees(),
            time_constant_s: self.inertia_kg_m2 / beta,
            coast_time_constant_s: if self.friction_n_m_s_rad > 0.0 {
                self.inertia_kg_m2 / self.friction_n_m_s_rad
            } else {
                f64::INFINITY
            },
        }
    }
}

/// Which motor a virtual brick's ports model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MotorModel {
    /// The seed's first-order motor (`[virtual.motor]`), the same at any battery voltage.
    FirstOrder(MotorParams),
    /// The NXTway-GS DC motor (`[robot]`), whose speed follows the battery.
    Dc(DcMotorParams),
}

impl MotorModel {
    /// The first-order motor it behaves as on a battery of `battery_mv`.
    pub fn at_battery(&self, battery_mv: f64) -> MotorParams {
        match self {
            MotorModel::FirstOrder(p) => *p,
            MotorModel::Dc(dc) => dc.first_order(battery_mv),
        }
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
        let gap = self.speed_deg_s - target;
        if tau.is_infinite() {
            // No friction at all: the speed holds.
            self.angle_deg += self.speed_deg_s * dt_s;
            return;
        }
        let decay = (-dt_s / tau).exp();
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

    #[test]
    fn dc_motor_matches_its_ode_integrated_by_hand() {
        let dc = DcMotorParams {
            back_emf_v_s_rad: 0.5,
            torque_constant_n_m_a: 0.3,
            resistance_ohm: 6.0,
            gear_ratio: 1.0,
            friction_n_m_s_rad: 0.002,
            inertia_kg_m2: 1e-3,
            pwm_scale_v_per_mv: 0.001,
            pwm_offset_v: 0.5,
        };
        let battery_mv = 8500.0;
        // Euler on J w' = alpha V - beta w with the current i = (V - Kb w)/Rm written out.
        let v = 0.6 * (0.001 * battery_mv - 0.5);
        let (mut w, mut th) = (0.0f64, 0.0f64);
        let h = 1e-6;
        for _ in 0..200_000 {
            let i = (v - 0.5 * w) / 6.0;
            let dw = (0.3 * i - 0.002 * w) / 1e-3;
            th += w * h;
            w += dw * h;
        }
        let mut m = MotorState::default();
        m.step(&dc.first_order(battery_mv), Drive::Power(60.0), 0.2);
        assert!((m.speed_deg_s - w.to_degrees()).abs() < 1e-3 * w.to_degrees());
        assert!((m.angle_deg - th.to_degrees()).abs() < 1e-3 * th.to_degrees());
        // Coasting without current: w decays as exp(-fm t / J).
        let mut c = m;
        c.step(&dc.first_order(battery_mv), Drive::Coast, 0.5);
        let expect = m.speed_deg_s * (-0.002 * 0.5 / 1e-3f64).exp();
        assert!((c.speed_deg_s - expect).abs() < 1e-9);
        // No friction: coasting keeps the speed.
        let free = DcMotorParams {
            friction_n_m_s_rad: 0.0,
            ..dc
        };
        let mut f = m;
        f.step(&free.first_order(battery_mv), Drive::Coast, 0.5);
        assert_eq!(f.speed_deg_s, m.speed_deg_s);
        assert!((f.angle_deg - m.angle_deg - 0.5 * m.speed_deg_s).abs() < 1e-9);
    }
}
