//! The `[robot.tune]` settings of the robust tuning, typed: how the scenarios' costs combine
//! ([`Aggregate`]), how far the scenarios spread around the belief ([`Spread`]) and the rest of
//! the table ([`RobustSettings`]). The robot file's schema re-exports them and validates them.

use crate::model::nxtway::DEFAULT_FALLEN_PITCH_RAD;
use crate::optim::pedersen::Variant;
use serde::{Deserialize, Serialize};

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
    /// The swarm's evaluation budget (one evaluation = one gain vector on every scenario). The
    /// default, 4000, is where the held-out result stopped improving on `data/nxtway-gs.toml`
    /// (3 seeds, 250 to 8000 evaluations: `scripts/budget_curve.py`, `docs/budget-curve.csv`,
    /// `docs/performance.md`).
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
            evaluations: 4000,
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
