//! The `[robot]` section of a robot file (`model.kind = "nxtway"`): the NXTway-GS robot's
//! physical parameters, the servo LQR weights (`[robot.lqr]`) and the robust tuning
//! (`[robot.tune]`), each with its validation. `crate::model::nxtway::NxtwayParams` is built from
//! [`Robot`]; nothing below this layer reads a file.

use super::{ConfigError, Variant};
use serde::{Deserialize, Serialize};

/// The default pitch beyond which the robot counts as fallen, rad (about 57°); the model's
/// `DEFAULT_FALLEN_PITCH_RAD` is this value.
pub const DEFAULT_FALLEN_PITCH_RAD: f64 = 1.0;

/// Volts of full-scale PWM per millivolt of battery, in the NXTway-GS balancer's mapping
/// `pwm% = 100 V / (0.001089 VB_mV - 0.625)` (the default of `robot.pwm_scale_v_per_mv`).
pub const PWM_SCALE_V_PER_MV: f64 = 0.001089;

/// Volts lost at full-scale PWM in the same mapping (the default of `robot.pwm_offset_v`).
pub const PWM_OFFSET_V: f64 = 0.625;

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
        if let Some(l) = self.com_to_axle_m {
            if !(l.is_finite() && l > 0.0) {
                return Err(invalid("com_to_axle_m", l, "must be a finite number > 0"));
            }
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

/// The published NXTway-GS state weights: Q = diag(1, 6e5, 1, 1, 400) on `[theta, psi,
/// theta_dot, psi_dot, ∫theta]`.
pub const NXTWAY_GS_Q: [f64; 5] = [1.0, 6e5, 1.0, 1.0, 400.0];

/// The published NXTway-GS input weight: R = 1e3·I2 on `[vl, vr]` (V²).
pub const NXTWAY_GS_R: f64 = 1e3;

/// The published NXTway-GS scale on the wheel-speed gain `k_f[2]`.
pub const NXTWAY_GS_SPEED_GAIN_SCALE: f64 = 0.85;

/// The `[robot.lqr]` settings of a robot file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoLqrSettings {
    /// Diagonal of Q for `[theta_rad, psi_rad, theta_dot_rad_s, psi_dot_rad_s, int_theta_rad_s]`.
    pub q: [f64; 5],
    /// R = r·I2, the weight on each motor voltage, per V².
    pub r: f64,
    /// The factor applied to the wheel-speed gain `k_f[2]` after the design.
    pub speed_gain_scale: f64,
}

impl Default for ServoLqrSettings {
    /// The published NXTway-GS design: [`NXTWAY_GS_Q`], [`NXTWAY_GS_R`],
    /// [`NXTWAY_GS_SPEED_GAIN_SCALE`].
    fn default() -> ServoLqrSettings {
        ServoLqrSettings {
            q: NXTWAY_GS_Q,
            r: NXTWAY_GS_R,
            speed_gain_scale: NXTWAY_GS_SPEED_GAIN_SCALE,
        }
    }
}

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

/// How the costs of a scenario set combine into one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Aggregate {
    /// The mean cost over the scenarios.
    Mean,
    /// The largest cost over the scenarios.
    Worst,
    /// The `quantile` of the costs (e.g. 0.9: nine in ten scenarios cost no more).
    Quantile,
}

impl Aggregate {
    /// `"mean"` or `"worst"`.
    pub fn name(self) -> &'static str {
        match self {
            Aggregate::Mean => "mean",
            Aggregate::Worst => "worst",
            Aggregate::Quantile => "quantile",
        }
    }
}

/// How far the scenarios spread (the `[robot.tune.spread]` table). Every range is symmetric
/// about the nominal value except the battery's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Spread {
    /// Lowest battery voltage, mV (six flat AA cells: 6500).
    pub battery_min_mv: f64,
    /// Highest battery voltage, mV (six fresh AA cells: 8400).
    pub battery_max_mv: f64,
    /// Relative spread of the masses (wheel and body), e.g. 0.15 for ±15 %.
    pub mass_rel: f64,
    /// Relative spread of the motor inertia Jm.
    pub motor_inertia_rel: f64,
    /// Relative spread of the torque and back-EMF constants Kt and Kb (drawn separately).
    pub motor_constant_rel: f64,
    /// Relative spread of the armature resistance Rm.
    pub resistance_rel: f64,
    /// Relative spread of the body–motor friction fm.
    pub friction_rel: f64,
    /// Largest shift of the gyro offset between calibration and start, counts (≈ deg/s): a bias
    /// the calibration did not see.
    pub gyro_offset_counts: f64,
    /// Largest gyro drift, counts/min: a bias in the measured pitch rate growing linearly.
    pub gyro_drift_counts_per_min: f64,
    /// Largest initial tilt, deg.
    pub initial_tilt_deg: f64,
    /// Largest push, deg/s added to the pitch rate at once.
    pub push_deg_s: f64,
    /// Earliest push, s.
    pub push_min_s: f64,
    /// Latest push, s.
    pub push_max_s: f64,
    /// Relative spread of L, the centre of mass's height above the axle.
    pub com_height_rel: f64,
    /// Relative spread of the body's pitch inertia (about the rod's `M L²/3`).
    pub pitch_inertia_rel: f64,
    /// Largest output delay added to `run.overhead_ms`, ms (drawn uniformly from 0).
    pub output_delay_max_ms: f64,
    /// Largest loop jitter, ms: a scenario draws its jitter from 0 to this, and each loop's
    /// output then comes up to that much later still.
    pub loop_jitter_ms: f64,
    /// Largest chance per loop of an overrun (a scenario draws its chance from 0 to this).
    pub overrun_probability: f64,
    /// Largest overrun, ms: that loop's output and the next loop come this much late.
    pub overrun_max_ms: f64,
}

impl Spread {
    /// The spread widened by `factor` (the held-out set's, `held_out_spread`): every half-width
    /// times `factor` (relative ones kept below 0.9, the chance at most 1), the battery's range
    /// extended downwards (a flatter battery; the fresh cells' top stays), the push times kept.
    pub fn widened(&self, factor: f64) -> Spread {
        let rel = |v: f64| (v * factor).min(0.89);
        Spread {
            battery_min_mv: (self.battery_max_mv
                - factor * (self.battery_max_mv - self.battery_min_mv))
                .max(1.0),
            battery_max_mv: self.battery_max_mv,
            mass_rel: rel(self.mass_rel),
            motor_inertia_rel: rel(self.motor_inertia_rel),
            motor_constant_rel: rel(self.motor_constant_rel),
            resistance_rel: rel(self.resistance_rel),
            friction_rel: rel(self.friction_rel),
            gyro_offset_counts: self.gyro_offset_counts * factor,
            gyro_drift_counts_per_min: self.gyro_drift_counts_per_min * factor,
            initial_tilt_deg: self.initial_tilt_deg * factor,
            push_deg_s: self.push_deg_s * factor,
            push_min_s: self.push_min_s,
            push_max_s: self.push_max_s,
            com_height_rel: rel(self.com_height_rel),
            pitch_inertia_rel: rel(self.pitch_inertia_rel),
            output_delay_max_ms: self.output_delay_max_ms * factor,
            loop_jitter_ms: self.loop_jitter_ms * factor,
            overrun_probability: (self.overrun_probability * factor).min(1.0),
            overrun_max_ms: self.overrun_max_ms * factor,
        }
    }
}

impl Default for Spread {
    fn default() -> Spread {
        Spread {
            battery_min_mv: 6500.0,
            battery_max_mv: 8400.0,
            mass_rel: 0.15,
            motor_inertia_rel: 0.2,
            motor_constant_rel: 0.1,
            resistance_rel: 0.15,
            friction_rel: 0.2,
            gyro_offset_counts: 1.0,
            gyro_drift_counts_per_min: 30.0,
            initial_tilt_deg: 5.0,
            push_deg_s: 120.0,
            push_min_s: 0.5,
            push_max_s: 2.0,
            com_height_rel: 0.1,
            pitch_inertia_rel: 0.2,
            output_delay_max_ms: 2.0,
            loop_jitter_ms: 1.0,
            overrun_probability: 0.01,
            overrun_max_ms: 4.0,
        }
    }
}

/// The `[robot.tune]` table of a robot file: the cost, the scenarios and the swarm. Every key
/// has a default, so robot files without the table load.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobustSettings {
    /// Diagonal of Q on `[theta_rad, psi_rad, theta_dot_rad_s, psi_dot_rad_s, int_theta_rad_s]`;
    /// `None` takes `[robot.lqr].q`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub q: Option<[f64; 5]>,
    /// The weight on each motor voltage, per V²; `None` takes `[robot.lqr].r`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub r: Option<f64>,
    /// Cost per second during which a motor's PWM is saturated at ±100 %.
    pub saturation_penalty_per_s: f64,
    /// Cost of a fall at the end of the run (a fall at t = 0 costs twice this). Upright runs
    /// always cost less.
    pub fall_penalty: f64,
    /// Length of a tuning run, s.
    pub duration_s: f64,
    /// |pitch| beyond which the robot has fallen, rad.
    pub fallen_pitch_rad: f64,
    /// Initial tilt of the nominal scenario (the robot otherwise unperturbed), deg.
    pub nominal_tilt_deg: f64,
    /// Number of drawn scenarios for robust tuning.
    pub scenarios: usize,
    /// How the scenarios' costs combine: the worst (default), a quantile, or the mean.
    pub aggregate: Aggregate,
    /// The quantile of `aggregate = "quantile"`, in (0, 1].
    pub quantile: f64,
    /// Scenarios of the held-out check of `--robust` (drawn with `held_out_seed`).
    pub held_out_scenarios: usize,
    /// Seed of the held-out scenarios; `None` derives one from `seed` that differs from it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub held_out_seed: Option<u64>,
    /// The scenarios' spread.
    pub spread: Spread,
    /// The held-out set's spread is the training spread times this (at least 1); when above 1,
    /// every third held-out scenario's output delay lies beyond the training range.
    pub held_out_spread: f64,
    /// Cost per (power reversal per second) of a run: chatter, which a real robot's gears and
    /// battery punish, added to the quadratic cost.
    pub reversal_penalty_per_reversal_per_s: f64,
    /// The largest output delay the delay-margin bisection tries, ms.
    pub delay_margin_limit_ms: f64,
    /// A delay-margin run holds when it does not fall and, over its last quarter, |pitch| stays
    /// below this, deg, and the power off ±100 % (a loop made unstable by the delay limit-cycles
    /// against saturation, or falls).
    pub delay_margin_settled_pitch_deg: f64,
    /// The swarm's evaluation budget (one evaluation = one gain vector on every scenario).
    pub evaluations: u64,
    /// Seed of the scenario draws and of the swarm.
    pub seed: u64,
    /// Pedersen's parameter set where the budget has two.
    pub variant: Variant,
    /// The initial swarm spans the LQR gain times `[init_scale_min, init_scale_max]`, signs kept.
    pub init_scale_min: f64,
    /// See `init_scale_min`.
    pub init_scale_max: f64,
    /// The search is bounded to the LQR gain times `[0, bound_scale_max]`, signs kept.
    pub bound_scale_max: f64,
    /// Length of the margin runs (push and drift bisection), s.
    pub margin_duration_s: f64,
    /// When the margin push comes, s.
    pub margin_push_time_s: f64,
    /// The largest push the bisection tries, deg/s.
    pub margin_push_limit_deg_s: f64,
    /// The largest drift the bisection tries, counts/min.
    pub margin_drift_limit_counts_per_min: f64,
}

impl Default for RobustSettings {
    fn default() -> RobustSettings {
        RobustSettings {
            q: None,
            r: None,
            saturation_penalty_per_s: 1e5,
            fall_penalty: 1e7,
            duration_s: 4.0,
            fallen_pitch_rad: DEFAULT_FALLEN_PITCH_RAD,
            nominal_tilt_deg: 3.0,
            scenarios: 24,
            aggregate: Aggregate::Worst,
            quantile: 0.9,
            held_out_scenarios: 12,
            held_out_seed: None,
            spread: Spread::default(),
            held_out_spread: 1.5,
            reversal_penalty_per_reversal_per_s: 3000.0,
            delay_margin_limit_ms: 40.0,
            delay_margin_settled_pitch_deg: 2.0,
            evaluations: 2000,
            seed: 1,
            variant: Variant::A,
            init_scale_min: 0.3,
            init_scale_max: 3.0,
            bound_scale_max: 10.0,
            margin_duration_s: 10.0,
            margin_push_time_s: 1.0,
            margin_push_limit_deg_s: 3000.0,
            margin_drift_limit_counts_per_min: 600.0,
        }
    }
}

fn bad(field: &str, value: String, rule: &str) -> ConfigError {
    ConfigError::Invalid {
        key: format!("robot.tune.{field}"),
        value,
        rule: rule.to_string(),
    }
}

impl RobustSettings {
    /// Checks every value; errors name the key as `robot.tune.<field>`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if let Some(q) = self.q {
            if q.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
                return Err(bad(
                    "q",
                    format!("{q:?}"),
                    "every weight must be a finite number >= 0",
                ));
            }
        }
        if let Some(r) = self.r {
            if !(r.is_finite() && r >= 0.0) {
                return Err(bad("r", format!("{r:?}"), "must be a finite number >= 0"));
            }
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
