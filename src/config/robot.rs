//! The `[robot]` section of a robot file (`model.kind = "nxtway"`): the NXTway-GS robot's
//! physical parameters, the servo LQR weights (`[robot.lqr]`) and the robust tuning
//! (`[robot.tune]`), each with its validation. `crate::model::nxtway::NxtwayParams` is built from
//! [`Robot`]; nothing below this layer reads a file.

use super::ConfigError;
pub use crate::control::robust::{Aggregate, RobustSettings, Spread};
pub use crate::control::servo::{
    ServoLqrSettings, NXTWAY_GS_Q, NXTWAY_GS_R, NXTWAY_GS_SPEED_GAIN_SCALE,
};
pub use crate::model::nxtway::{DEFAULT_FALLEN_PITCH_RAD, PWM_OFFSET_V, PWM_SCALE_V_PER_MV};
use serde::{Deserialize, Serialize};

fn default_battery_mv() -> f64 {
    8000.0
}

fn default_pwm_scale() -> f64 {
    PWM_SCALE_V_PER_MV
}

fn default_pwm_offset() -> f64 {
    PWM_OFFSET_V
}

/// The `[robot]` table: a two-wheeled NXT robot in the NXTway-GS model, in SI units (the unit is
/// in each key), with its `[robot.lqr]` and `[robot.tune]` tables.
///
/// The moments of inertia are derived by the model, never typed here: a wheel is a uniform disc,
/// the body a rod about its centre of mass for pitch and a cuboid for yaw.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Robot {
    /// m, the mass of one wheel, kg.
    pub wheel_mass_kg: f64,
    /// R, the wheel radius, m.
    pub wheel_radius_m: f64,
    /// M, the body mass (everything that pitches), kg.
    pub body_mass_kg: f64,
    /// W, the body width (the track between the wheels), m.
    pub body_width_m: f64,
    /// D, the body depth, m.
    pub body_depth_m: f64,
    /// H, the body height, m.
    pub body_height_m: f64,
    /// L, the distance from the axle to the body's centre of mass, m. `None` means H/2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub com_to_axle_m: Option<f64>,
    /// Jm, the motor's rotor inertia, kg m².
    pub motor_inertia_kg_m2: f64,
    /// Rm, the motor's armature resistance, ohm.
    pub motor_resistance_ohm: f64,
    /// Kb, the back-EMF constant, V s/rad.
    pub back_emf_v_s_rad: f64,
    /// Kt, the torque constant, N m/A.
    pub torque_constant_n_m_a: f64,
    /// n, the gear ratio between motor and wheel (1 when Kt and Kb are taken at the output shaft).
    pub gear_ratio: f64,
    /// fm, the friction coefficient between body and motor, N m s/rad.
    pub friction_body_motor: f64,
    /// fw, the friction coefficient between wheel and floor, N m s/rad.
    pub friction_wheel_floor: f64,
    /// g, the gravitational acceleration, m/s².
    pub gravity_m_s2: f64,
    /// The battery voltage the motors see, mV (default 8000 mV, a loaded set of six AA cells).
    #[serde(default = "default_battery_mv")]
    pub battery_mv: f64,
    /// The PWM mapping's scale, V of full-scale drive per mV of battery (default 0.001089).
    #[serde(default = "default_pwm_scale")]
    pub pwm_scale_v_per_mv: f64,
    /// The PWM mapping's offset, V (default 0.625).
    #[serde(default = "default_pwm_offset")]
    pub pwm_offset_v: f64,
    /// `[robot.lqr]`: the servo LQR weights (default: the published NXTway-GS design).
    #[serde(default)]
    pub lqr: ServoLqrSettings,
    /// `[robot.tune]`: the swarm tuning's cost, scenarios and budget (every key defaulted).
    #[serde(default)]
    pub tune: RobustSettings,
}

impl Robot {
    /// Checks every value; errors name the key as `robot.<field>`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |field: &str, value: f64, rule: &str| ConfigError::Invalid {
            key: format!("robot.{field}"),
            value: format!("{value:?}"),
            rule: rule.to_string(),
        };
        let positives = [
            ("wheel_mass_kg", self.wheel_mass_kg),
            ("wheel_radius_m", self.wheel_radius_m),
            ("body_mass_kg", self.body_mass_kg),
            ("body_width_m", self.body_width_m),
            ("body_depth_m", self.body_depth_m),
            ("body_height_m", self.body_height_m),
            ("motor_resistance_ohm", self.motor_resistance_ohm),
            ("back_emf_v_s_rad", self.back_emf_v_s_rad),
            ("torque_constant_n_m_a", self.torque_constant_n_m_a),
            ("gear_ratio", self.gear_ratio),
            ("gravity_m_s2", self.gravity_m_s2),
            ("battery_mv", self.battery_mv),
            ("pwm_scale_v_per_mv", self.pwm_scale_v_per_mv),
        ];
        for (key, value) in positives {
            if !(value.is_finite() && value > 0.0) {
                return Err(invalid(key, value, "must be a finite number > 0"));
            }
        }
        if let Some(l) = self.com_to_axle_m
            && !(l.is_finite() && l > 0.0)
        {
            return Err(invalid("com_to_axle_m", l, "must be a finite number > 0"));
        }
        let non_negatives = [
            ("motor_inertia_kg_m2", self.motor_inertia_kg_m2),
            ("friction_body_motor", self.friction_body_motor),
            ("friction_wheel_floor", self.friction_wheel_floor),
            ("pwm_offset_v", self.pwm_offset_v),
        ];
        for (key, value) in non_negatives {
            if !(value.is_finite() && value >= 0.0) {
                return Err(invalid(key, value, "must be a finite number >= 0"));
            }
        }
        if self.battery_mv * self.pwm_scale_v_per_mv <= self.pwm_offset_v {
            return Err(invalid(
                "battery_mv",
                self.battery_mv,
                "must give a positive motor voltage: battery_mv * pwm_scale_v_per_mv > pwm_offset_v",
            ));
        }
        self.lqr.validate()?;
        self.tune.validate()
    }
}

fn bad(field: &str, value: String, rule: &str) -> ConfigError {
    ConfigError::Invalid {
        key: format!("robot.tune.{field}"),
        value,
        rule: rule.to_string(),
    }
}

/// Declares [`VirtualRobot`] with one optional key per physical `[robot]` key, and how it lays
/// those over a base robot (one list, so the two cannot drift apart).
macro_rules! virtual_robot {
    ($($(#[$doc:meta])* $field:ident),* $(,)?) => {
        /// `[virtual.robot]`: the virtual brick's own robot, the truth its world simulates (bench
        /// and floor alike). Any physical key of `[robot]` may be given; a key left out takes the
        /// model's built-in value (the embedded NXTway-GS template's `[robot]`), never the file's
        /// `[robot]`, so nothing a measurement stores there changes the simulated robot.
        #[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
        #[serde(deny_unknown_fields, default)]
        pub struct VirtualRobot {
            $(
                $(#[$doc])*
                #[serde(skip_serializing_if = "Option::is_none")]
                pub $field: Option<f64>,
            )*
        }

        impl VirtualRobot {
            /// `base` with every key given here in its place.
            pub fn over(&self, base: &Robot) -> Robot {
                let mut r = *base;
                $(
                    if let Some(v) = self.$field {
                        virtual_robot!(@set r, $field, v);
                    }
                )*
                r
            }

            /// Every key given, as `robot` has it: a virtual robot that is exactly this belief.
            pub fn of(robot: &Robot) -> VirtualRobot {
                VirtualRobot {
                    $($field: virtual_robot!(@get robot, $field),)*
                }
            }

            /// Whether no key is given.
            pub fn is_empty(&self) -> bool {
                *self == VirtualRobot::default()
            }
        }
    };
    (@set $r:ident, com_to_axle_m, $v:ident) => { $r.com_to_axle_m = Some($v) };
    // L left out of a robot is H/2 there; spelled out, so the built-in robot's L does not stand in.
    (@get $r:ident, com_to_axle_m) => { Some($r.com_to_axle_m.unwrap_or($r.body_height_m / 2.0)) };
    (@get $r:ident, $field:ident) => { Some($r.$field) };
    (@set $r:ident, $field:ident, $v:ident) => { $r.$field = $v };
}

virtual_robot!(
    /// m, one wheel's mass, kg.
    wheel_mass_kg,
    /// R, the wheel radius, m.
    wheel_radius_m,
    /// M, the body mass, kg.
    body_mass_kg,
    /// W, the body width, m.
    body_width_m,
    /// D, the body depth, m.
    body_depth_m,
    /// H, the body height, m.
    body_height_m,
    /// L, axle to the body's centre of mass, m.
    com_to_axle_m,
    /// Jm, the motor's rotor inertia (at the output shaft when n = 1), kg m².
    motor_inertia_kg_m2,
    /// Rm, ohm.
    motor_resistance_ohm,
    /// Kb, V s/rad.
    back_emf_v_s_rad,
    /// Kt, N m/A.
    torque_constant_n_m_a,
    /// n, the gear ratio.
    gear_ratio,
    /// fm, N m s/rad.
    friction_body_motor,
    /// fw, N m s/rad.
    friction_wheel_floor,
    /// g, m/s².
    gravity_m_s2,
    /// The battery the robot's motors see on the floor, mV.
    battery_mv,
    /// The PWM mapping's scale, V per mV.
    pwm_scale_v_per_mv,
    /// The PWM mapping's offset, V.
    pwm_offset_v,
);

impl ServoLqrSettings {
    /// Checks the weights; errors name the key as `robot.lqr.<field>`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field: &str, value: String, rule: &str| ConfigError::Invalid {
            key: format!("robot.lqr.{field}"),
            value,
            rule: rule.to_string(),
        };
        if self.q.iter().any(|q| !(q.is_finite() && *q >= 0.0)) {
            return Err(bad(
                "q",
                format!("{:?}", self.q),
                "every weight must be a finite number >= 0",
            ));
        }
        if !(self.r.is_finite() && self.r > 0.0) {
            return Err(bad(
                "r",
                format!("{:?}", self.r),
                "must be a finite number > 0",
            ));
        }
        if !(self.speed_gain_scale.is_finite() && self.speed_gain_scale >= 0.0) {
            return Err(bad(
                "speed_gain_scale",
                format!("{:?}", self.speed_gain_scale),
                "must be a finite number >= 0",
            ));
        }
        Ok(())
    }
}

impl RobustSettings {
    /// Checks every value; errors name the key as `robot.tune.<field>`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if let Some(q) = self.q
            && q.iter().any(|v| !(v.is_finite() && *v >= 0.0))
        {
            return Err(bad(
                "q",
                format!("{q:?}"),
                "every weight must be a finite number >= 0",
            ));
        }
        if let Some(r) = self.r
            && !(r.is_finite() && r >= 0.0)
        {
            return Err(bad("r", format!("{r:?}"), "must be a finite number >= 0"));
        }
        let positives = [
            ("fall_penalty", self.fall_penalty),
            ("duration_s", self.duration_s),
            ("fallen_pitch_rad", self.fallen_pitch_rad),
            ("init_scale_max", self.init_scale_max),
            ("bound_scale_max", self.bound_scale_max),
            ("margin_duration_s", self.margin_duration_s),
            ("margin_push_limit_deg_s", self.margin_push_limit_deg_s),
            (
                "margin_drift_limit_counts_per_min",
                self.margin_drift_limit_counts_per_min,
            ),
            ("spread.battery_min_mv", self.spread.battery_min_mv),
            ("delay_margin_limit_ms", self.delay_margin_limit_ms),
            (
                "delay_margin_settled_pitch_deg",
                self.delay_margin_settled_pitch_deg,
            ),
        ];
        for (key, v) in positives {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(key, format!("{v:?}"), "must be a finite number > 0"));
            }
        }
        let s = &self.spread;
        let non_negatives = [
            ("saturation_penalty_per_s", self.saturation_penalty_per_s),
            ("nominal_tilt_deg", self.nominal_tilt_deg),
            ("init_scale_min", self.init_scale_min),
            ("margin_push_time_s", self.margin_push_time_s),
            ("spread.gyro_offset_counts", s.gyro_offset_counts),
            (
                "spread.gyro_drift_counts_per_min",
                s.gyro_drift_counts_per_min,
            ),
            ("spread.initial_tilt_deg", s.initial_tilt_deg),
            ("spread.push_deg_s", s.push_deg_s),
            ("spread.push_min_s", s.push_min_s),
            ("spread.output_delay_max_ms", s.output_delay_max_ms),
            ("spread.loop_jitter_ms", s.loop_jitter_ms),
            ("spread.overrun_max_ms", s.overrun_max_ms),
            (
                "reversal_penalty_per_reversal_per_s",
                self.reversal_penalty_per_reversal_per_s,
            ),
        ];
        for (key, v) in non_negatives {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(key, format!("{v:?}"), "must be a finite number >= 0"));
            }
        }
        let relatives = [
            ("spread.mass_rel", s.mass_rel),
            ("spread.motor_inertia_rel", s.motor_inertia_rel),
            ("spread.motor_constant_rel", s.motor_constant_rel),
            ("spread.resistance_rel", s.resistance_rel),
            ("spread.friction_rel", s.friction_rel),
            ("spread.com_height_rel", s.com_height_rel),
            ("spread.pitch_inertia_rel", s.pitch_inertia_rel),
        ];
        for (key, v) in relatives {
            if !(v.is_finite() && (0.0..0.9).contains(&v)) {
                return Err(bad(key, format!("{v:?}"), "must be in [0, 0.9)"));
            }
        }
        if !(s.overrun_probability.is_finite() && (0.0..=1.0).contains(&s.overrun_probability)) {
            return Err(bad(
                "spread.overrun_probability",
                format!("{:?}", s.overrun_probability),
                "must be in [0, 1]",
            ));
        }
        if !(self.held_out_spread.is_finite() && (1.0..=10.0).contains(&self.held_out_spread)) {
            return Err(bad(
                "held_out_spread",
                format!("{:?}", self.held_out_spread),
                "must be in [1, 10] (the held-out set is at least as wide as the training set)",
            ));
        }
        if self.delay_margin_limit_ms > 1000.0 {
            return Err(bad(
                "delay_margin_limit_ms",
                format!("{:?}", self.delay_margin_limit_ms),
                "must be at most 1000 ms",
            ));
        }
        if !(s.battery_max_mv.is_finite() && s.battery_max_mv >= s.battery_min_mv) {
            return Err(bad(
                "spread.battery_max_mv",
                format!("{:?}", s.battery_max_mv),
                "must be finite and >= spread.battery_min_mv",
            ));
        }
        if !(s.push_max_s.is_finite() && s.push_max_s >= s.push_min_s) {
            return Err(bad(
                "spread.push_max_s",
                format!("{:?}", s.push_max_s),
                "must be finite and >= spread.push_min_s",
            ));
        }
        if self.init_scale_max <= self.init_scale_min {
            return Err(bad(
                "init_scale_max",
                format!("{:?}", self.init_scale_max),
                "must exceed init_scale_min",
            ));
        }
        if self.bound_scale_max < self.init_scale_max {
            return Err(bad(
                "bound_scale_max",
                format!("{:?}", self.bound_scale_max),
                "must be >= init_scale_max",
            ));
        }
        if !(self.quantile.is_finite() && self.quantile > 0.0 && self.quantile <= 1.0) {
            return Err(bad(
                "quantile",
                format!("{:?}", self.quantile),
                "must be in (0, 1]",
            ));
        }
        if self.held_out_scenarios > 100_000 {
            return Err(bad(
                "held_out_scenarios",
                self.held_out_scenarios.to_string(),
                "must be 0 to 100000",
            ));
        }
        if self.scenarios == 0 || self.scenarios > 100_000 {
            return Err(bad(
                "scenarios",
                self.scenarios.to_string(),
                "must be 1 to 100000",
            ));
        }
        if !(1..=super::MAX_EVALUATIONS).contains(&self.evaluations) {
            return Err(bad(
                "evaluations",
                self.evaluations.to_string(),
                &format!("must be in 1..={}", super::MAX_EVALUATIONS),
            ));
        }
        if self.duration_s > 3600.0 || self.margin_duration_s > 3600.0 {
            return Err(bad(
                "duration_s",
                format!("{:?}", self.duration_s.max(self.margin_duration_s)),
                "runs must last at most 3600 s",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every physical key of [`Robot`] is a key of [`VirtualRobot`]: the destructuring names each
    /// field, so a new `[robot]` key does not compile here until it is listed (or said not to be
    /// physical), and each listed key reaches the robot `over` builds.
    #[test]
    fn every_physical_robot_key_has_its_virtual_key() {
        let base = *crate::config::builtin_robot();
        let Robot {
            wheel_mass_kg,
            wheel_radius_m,
            body_mass_kg,
            body_width_m,
            body_depth_m,
            body_height_m,
            com_to_axle_m: _,
            motor_inertia_kg_m2,
            motor_resistance_ohm,
            back_emf_v_s_rad,
            torque_constant_n_m_a,
            gear_ratio,
            friction_body_motor,
            friction_wheel_floor,
            gravity_m_s2,
            battery_mv,
            pwm_scale_v_per_mv,
            pwm_offset_v,
            lqr: _,  // design weights, not physics
            tune: _, // the tuner's settings, not physics
        } = base;
        // Another robot, every physical value changed.
        let other = Robot {
            wheel_mass_kg: wheel_mass_kg * 1.1,
            wheel_radius_m: wheel_radius_m * 1.1,
            body_mass_kg: body_mass_kg * 1.1,
            body_width_m: body_width_m * 1.1,
            body_depth_m: body_depth_m * 1.1,
            body_height_m: body_height_m * 1.1,
            com_to_axle_m: None,
            motor_inertia_kg_m2: motor_inertia_kg_m2 * 1.1,
            motor_resistance_ohm: motor_resistance_ohm * 1.1,
            back_emf_v_s_rad: back_emf_v_s_rad * 1.1,
            torque_constant_n_m_a: torque_constant_n_m_a * 1.1,
            gear_ratio: gear_ratio * 1.1,
            friction_body_motor: friction_body_motor * 1.1,
            friction_wheel_floor: friction_wheel_floor + 0.001,
            gravity_m_s2: gravity_m_s2 * 1.1,
            battery_mv: battery_mv * 1.1,
            pwm_scale_v_per_mv: pwm_scale_v_per_mv * 1.1,
            pwm_offset_v: pwm_offset_v * 1.1,
            ..base
        };
        let truth = VirtualRobot::of(&other).over(&base);
        // L left out of `other` is its H/2, not the built-in robot's 0.072 m.
        assert_eq!(truth.com_to_axle_m, Some(other.body_height_m / 2.0));
        assert_eq!(
            Robot {
                com_to_axle_m: None,
                ..truth
            },
            other
        );
        // Nothing given: the built-in robot.
        assert_eq!(VirtualRobot::default().over(&base), base);
    }
}
