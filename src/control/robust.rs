//! Robust tuning of the NXTway-GS servo gains `[k_f(4), k_i]` by particle swarm.
//!
//! A [`Scenario`] is one thing a real robot meets: a battery voltage, its physical parameters
//! off by a few per cent, a gyro with a constant offset error and a drift, an initial tilt and a
//! push (an impulse on the pitch rate). [`draw_scenarios`] draws a set with a seeded RNG
//! (xoshiro256++), before the swarm runs, so a seed gives bit-identical gains with any thread
//! count.
//!
//! The cost of gains on one scenario ([`scenario_cost`]) is the quadratic cost
//! `∫ (x'Qx + u'Ru) dt` of the run on the nonlinear model (ZOH at the control period, PWM
//! saturation at the scenario's battery), plus a penalty per second of saturated PWM, squashed
//! below the fall penalty; a fall costs between the fall penalty and twice it, more the earlier
//! it falls. The cost is never NaN.
//!
//! [`RobustProblem`] takes the mean or the worst cost over a scenario set ([`Aggregate`]);
//! [`tune_robot`] runs the LQR design or the swarm and reports the nominal and worst-case costs
//! and the [`Margins`]: the largest push and the worst gyro drift the gains survive.
//!
//! The settings come from an optional `[robot.tune]` table of the robot file
//! ([`RobustSettings`]; every key has a default):
//!
//! ```toml
//! [robot.tune]
//! scenarios = 24              # drawn scenarios for --robust
//! aggregate = "mean"          # or "worst"
//! evaluations = 2000          # swarm budget (each evaluation runs every scenario)
//! seed = 1
//! duration_s = 4.0            # tuning runs
//! fall_penalty = 1.0e7        # a fall costs 1e7..2e7, any upright run less than 1e7
//! saturation_penalty_per_s = 1.0e5
//! # q = [1.0, 6.0e5, 1.0, 1.0, 400.0]   # default: [robot.lqr].q, and r likewise
//! [robot.tune.spread]
//! battery_min_mv = 6500.0
//! battery_max_mv = 8400.0
//! mass_rel = 0.15             # ±15 %
//! gyro_offset_counts = 1.0    # ±1 count (≈ deg/s) of offset error
//! gyro_drift_counts_per_min = 30.0
//! initial_tilt_deg = 5.0
//! push_deg_s = 120.0          # a push of up to ±120 deg/s on the pitch rate
//! ```
//!
//! The gyro errors act as on the robot, which integrates the gyro for the pitch: the measured
//! pitch rate is off by `offset + drift·t`, and the pitch by its integral. The initial tilt is
//! known to the controller (the robot is released from a measured lean).

use crate::control::servo::{LqrDesign, ServoGains};
use crate::model::nxtway::{coefficients, NxtwayParams, RobotConfig};
use crate::optim::pedersen::{self, TableRow};
use crate::optim::{self, Algorithm, HistoryPoint, Problem, SwarmError, SwarmSettings};
use rand_xoshiro::rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::Serialize;
use std::time::Instant;

pub use crate::io::config::{Aggregate, RobustSettings, Spread};

/// One situation the robot meets.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Scenario {
    /// The robot's physical parameters in this scenario (battery included).
    pub params: NxtwayParams,
    /// Constant bias of the measured pitch rate, counts (≈ deg/s).
    pub gyro_offset_counts: f64,
    /// Growth of that bias, counts/min.
    pub gyro_drift_counts_per_min: f64,
    /// Initial pitch, deg.
    pub initial_tilt_deg: f64,
    /// The push, deg/s added to the pitch rate.
    pub push_deg_s: f64,
    /// When the push comes, s.
    pub push_time_s: f64,
}

impl Scenario {
    /// The unperturbed robot with an initial tilt and nothing else.
    pub fn nominal(params: &NxtwayParams, tilt_deg: f64) -> Scenario {
        Scenario {
            params: *params,
            gyro_offset_counts: 0.0,
            gyro_drift_counts_per_min: 0.0,
            initial_tilt_deg: tilt_deg,
            push_deg_s: 0.0,
            push_time_s: 0.0,
        }
    }
}

/// Uniform in [0, 1) from the top 53 bits.
fn uniform(rng: &mut Xoshiro256PlusPlus) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// `count` scenarios around `params`, drawn from `seed` in a fixed order.
pub fn draw_scenarios(
    params: &NxtwayParams,
    spread: &Spread,
    count: usize,
    seed: u64,
) -> Vec<Scenario> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let sym = |rng: &mut Xoshiro256PlusPlus, half: f64| (2.0 * uniform(rng) - 1.0) * half;
    (0..count)
        .map(|_| {
            let mut p = *params;
            p.battery_mv = spread.battery_min_mv
                + uniform(&mut rng) * (spread.battery_max_mv - spread.battery_min_mv);
            let mass = 1.0 + sym(&mut rng, spread.mass_rel);
            p.wheel_mass_kg *= mass;
            p.body_mass_kg *= 1.0 + sym(&mut rng, spread.mass_rel);
            p.motor_inertia_kg_m2 *= 1.0 + sym(&mut rng, spread.motor_inertia_rel);
            p.torque_constant_n_m_a *= 1.0 + sym(&mut rng, spread.motor_constant_rel);
            p.back_emf_v_s_rad *= 1.0 + sym(&mut rng, spread.motor_constant_rel);
            p.motor_resistance_ohm *= 1.0 + sym(&mut rng, spread.resistance_rel);
            p.friction_body_motor *= 1.0 + sym(&mut rng, spread.friction_rel);
            Scenario {
                params: p,
                gyro_offset_counts: sym(&mut rng, spread.gyro_offset_counts),
                gyro_drift_counts_per_min: sym(&mut rng, spread.gyro_drift_counts_per_min),
                initial_tilt_deg: sym(&mut rng, spread.initial_tilt_deg),
                push_deg_s: sym(&mut rng, spread.push_deg_s),
                push_time_s: spread.push_min_s
                    + uniform(&mut rng) * (spread.push_max_s - spread.push_min_s),
            }
        })
        .collect()
}

/// The nonlinear pitch/wheel model with its constants computed once: the same equations as
/// [`crate::model::nxtway::derivatives`], cheaper per call.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FastModel {
    alpha: f64,
    beta: f64,
    fw: f64,
    e11: f64,
    e22: f64,
    mlr: f64,
    n2jm: f64,
    mgl: f64,
    max_v: f64,
}

impl FastModel {
    /// Precomputes the constants of `p`.
    pub fn new(p: &NxtwayParams) -> FastModel {
        let c = coefficients(p);
        FastModel {
            alpha: c.alpha,
            beta: c.beta,
            fw: p.friction_wheel_floor,
            e11: c.e[(0, 0)],
            e22: c.e[(1, 1)],
            mlr: p.body_mass_kg * p.com_to_axle() * p.wheel_radius_m,
            n2jm: p.gear_ratio.powi(2) * p.motor_inertia_kg_m2,
            mgl: p.body_mass_kg * p.gravity_m_s2 * p.com_to_axle(),
            max_v: p.max_voltage_v(),
        }
    }

    /// `x'` for `x = [theta, psi, theta_dot, psi_dot]` with the same voltage on both motors
    /// (`v_sum = vl + vr`, V).
    pub fn derivatives(&self, x: &[f64; 4], v_sum: f64) -> [f64; 4] {
        let [_, psi, th_d, psi_d] = *x;
        let (s, co) = psi.sin_cos();
        let f_th =
            self.alpha * v_sum - 2.0 * (self.beta + self.fw) * th_d + 2.0 * self.beta * psi_d;
        let f_psi = -self.alpha * v_sum + 2.0 * self.beta * th_d - 2.0 * self.beta * psi_d;
        let e12 = self.mlr * co - 2.0 * self.n2jm;
        let rhs1 = f_th + self.mlr * psi_d * psi_d * s;
        let rhs2 = f_psi + self.mgl * s;
        let det = self.e11 * self.e22 - e12 * e12;
        [
            th_d,
            psi_d,
            (self.e22 * rhs1 - e12 * rhs2) / det,
            (self.e11 * rhs2 - e12 * rhs1) / det,
        ]
    }

    fn rk4(&self, x: &[f64; 4], v_sum: f64, h: f64) -> [f64; 4] {
        let add = |a: &[f64; 4], k: &[f64; 4], s: f64| {
            [
                a[0] + s * k[0],
                a[1] + s * k[1],
                a[2] + s * k[2],
                a[3] + s * k[3],
            ]
        };
        let k1 = self.derivatives(x, v_sum);
        let k2 = self.derivatives(&add(x, &k1, h / 2.0), v_sum);
        let k3 = self.derivatives(&add(x, &k2, h / 2.0), v_sum);
        let k4 = self.derivatives(&add(x, &k3, h), v_sum);
        let mut out = *x;
        for i in 0..4 {
            out[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        out
    }
}

/// The simulation and cost constants of a tuning, taken from [`RobustSettings`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CostSetup {
    /// Diagonal of Q on `[theta, psi, theta_dot, psi_dot, ∫theta]`.
    pub q: [f64; 5],
    /// Weight on each motor voltage, per V².
    pub r: f64,
    /// Cost per second of saturated PWM.
    pub saturation_penalty_per_s: f64,
    /// The fall penalty.
    pub fall_penalty: f64,
    /// Run length, s.
    pub duration_s: f64,
    /// Control period, s.
    pub control_period_s: f64,
    /// RK4 steps per period.
    pub substeps: usize,
    /// Sensor delay, periods.
    pub sensor_delay_periods: usize,
    /// Actuator delay, periods.
    pub actuator_delay_periods: usize,
    /// Fall threshold, rad.
    pub fallen_pitch_rad: f64,
}

impl CostSetup {
    /// The setup of a robot file (Q and R from `[robot.tune]`, else `[robot.lqr]`).
    pub fn from_robot(config: &RobotConfig) -> CostSetup {
        let t = &config.tune;
        CostSetup {
            q: t.q.unwrap_or(config.lqr.q),
            r: t.r.unwrap_or(config.lqr.r),
            saturation_penalty_per_s: t.saturation_penalty_per_s,
            fall_penalty: t.fall_penalty,
            duration_s: t.duration_s,
            control_period_s: t.control_period_s,
            substeps: t.substeps.max(1),
            sensor_delay_periods: t.sensor_delay_periods,
            actuator_delay_periods: t.actuator_delay_periods,
            fallen_pitch_rad: t.fallen_pitch_rad,
        }
    }
}

/// What one scenario run gave.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ScenarioOutcome {
    /// The cost (never NaN).
    pub cost: f64,
    /// `∫ (x'Qx + u'Ru) dt` up to the end or the fall.
    pub quadratic: f64,
    /// Seconds of saturated PWM.
    pub saturated_s: f64,
    /// When it fell, s, if it fell.
    pub fall_s: Option<f64>,
}

/// Beyond the threshold, or not finite.
fn fallen(x: &[f64; 4], threshold_rad: f64) -> bool {
    x.iter().any(|v| !v.is_finite()) || x[1].abs() > threshold_rad
}

/// Runs `gains = [k_f(4), k_i]` on one scenario for `duration_s`.
pub fn run_scenario(
    setup: &CostSetup,
    model: &FastModel,
    scenario: &Scenario,
    gains: &[f64; 5],
    duration_s: f64,
) -> ScenarioOutcome {
    let period = setup.control_period_s;
    let periods = (duration_s / period).round().max(0.0) as usize;
    let h = period / setup.substeps as f64;
    let deg = std::f64::consts::PI / 180.0;
    let offset = scenario.gyro_offset_counts * deg;
    let drift_per_s = scenario.gyro_drift_counts_per_min / 60.0 * deg;
    let push_period = (scenario.push_time_s / period).round() as usize;
    let mut x = [0.0, scenario.initial_tilt_deg * deg, 0.0, 0.0];
    let mut z = 0.0; // true ∫theta, for the cost
    let mut z_ctrl = 0.0; // the controller's integral
    let mut seen = std::collections::VecDeque::with_capacity(setup.sensor_delay_periods + 1);
    let mut out = std::collections::VecDeque::with_capacity(setup.actuator_delay_periods + 1);
    out.extend(std::iter::repeat_n(0.0, setup.actuator_delay_periods));
    let (q, r) = (setup.q, setup.r);
    let mut quad = 0.0;
    let mut saturated = 0usize;
    let mut fall = None;
    for k in 0..periods {
        let t = k as f64 * period;
        if k == push_period && scenario.push_deg_s != 0.0 {
            x[3] += scenario.push_deg_s * deg;
        }
        if fallen(&x, setup.fallen_pitch_rad) {
            fall = Some(t);
            break;
        }
        // The pitch comes from integrating the biased gyro: its error is ∫bias.
        let measured = [
            x[0],
            x[1] + offset * t + drift_per_s * t * t / 2.0,
            x[2],
            x[3] + offset + drift_per_s * t,
        ];
        seen.push_back(measured);
        let m = if seen.len() > setup.sensor_delay_periods {
            seen.pop_front().unwrap_or(measured)
        } else {
            *seen.front().unwrap_or(&measured)
        };
        let u = -(gains[0] * m[0] + gains[1] * m[1] + gains[2] * m[2] + gains[3] * m[3])
            - gains[4] * z_ctrl;
        z_ctrl += m[0] * period;
        out.push_back(u);
        let command = out.pop_front().unwrap_or(0.0);
        let v = if model.max_v > 0.0 {
            command.clamp(-model.max_v, model.max_v)
        } else {
            0.0
        };
        if command.abs() >= model.max_v {
            saturated += 1;
        }
        let state_cost =
            q[0] * x[0] * x[0] + q[1] * x[1] * x[1] + q[2] * x[2] * x[2] + q[3] * x[3] * x[3];
        quad += (state_cost + q[4] * z * z + 2.0 * r * v * v) * period;
        for _ in 0..setup.substeps {
            x = model.rk4(&x, 2.0 * v, h);
        }
        z += x[0] * period;
    }
    if fall.is_none() && fallen(&x, setup.fallen_pitch_rad) {
        fall = Some(periods as f64 * period);
    }
    let saturated_s = saturated as f64 * period;
    let big = setup.fall_penalty;
    let cost = match fall {
        Some(t) => big * (2.0 - (t / duration_s.max(period)).clamp(0.0, 1.0)),
        None => {
            let c = quad + setup.saturation_penalty_per_s * saturated_s;
            if c.is_finite() {
                big * c / (c + big)
            } else {
                big
            }
        }
    };
    ScenarioOutcome {
        cost,
        quadratic: if quad.is_nan() { f64::INFINITY } else { quad },
        saturated_s,
        fall_s: fall,
    }
}

/// The cost of `gains` on one scenario over the setup's run length.
pub fn scenario_cost(setup: &CostSetup, scenario: &Scenario, gains: &[f64; 5]) -> f64 {
    run_scenario(
        setup,
        &FastModel::new(&scenario.params),
        scenario,
        gains,
        setup.duration_s,
    )
    .cost
}

/// The tuning problem over a fixed scenario set: the aggregate cost of `[k_f(4), k_i]`.
pub struct RobustProblem {
    setup: CostSetup,
    scenarios: Vec<(Scenario, FastModel)>,
    aggregate: Aggregate,
}

impl RobustProblem {
    /// The problem over `scenarios`.
    pub fn new(setup: CostSetup, scenarios: &[Scenario], aggregate: Aggregate) -> RobustProblem {
        RobustProblem {
            setup,
            scenarios: scenarios
                .iter()
                .map(|s| (*s, FastModel::new(&s.params)))
                .collect(),
            aggregate,
        }
    }

    /// The cost of each scenario for `gains`, in scenario order (run in parallel).
    pub fn costs(&self, gains: &[f64; 5]) -> Vec<f64> {
        use rayon::prelude::*;
        self.scenarios
            .par_iter()
            .map(|(s, m)| run_scenario(&self.setup, m, s, gains, self.setup.duration_s).cost)
            .collect()
    }

    /// The aggregate cost of `gains`.
    pub fn cost(&self, gains: &[f64; 5]) -> f64 {
        aggregate(self.aggregate, &self.costs(gains))
    }
}

fn aggregate(kind: Aggregate, costs: &[f64]) -> f64 {
    if costs.is_empty() {
        return f64::INFINITY;
    }
    match kind {
        Aggregate::Mean => costs.iter().sum::<f64>() / costs.len() as f64,
        Aggregate::Worst => costs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    }
}

impl Problem for RobustProblem {
    fn dim(&self) -> usize {
        5
    }
    fn evaluate(&self, xs: &[f64], out: &mut [f64]) {
        use rayon::prelude::*;
        let n = self.scenarios.len();
        if n == 0 {
            // No scenario, no evidence: every point ranks worst.
            out.iter_mut().for_each(|o| *o = f64::INFINITY);
            return;
        }
        let mut all = vec![0.0; out.len() * n];
        all.par_iter_mut().enumerate().for_each(|(i, c)| {
            let p = &xs[(i / n) * 5..(i / n) * 5 + 5];
            let g = [p[0], p[1], p[2], p[3], p[4]];
            let (s, m) = &self.scenarios[i % n];
            *c = run_scenario(&self.setup, m, s, &g, self.setup.duration_s).cost;
        });
        for (o, chunk) in out.iter_mut().zip(all.chunks(n)) {
            *o = aggregate(self.aggregate, chunk);
        }
    }
}

/// The margins a user understands, on the nominal robot (no tilt, no gyro error).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Margins {
    /// The largest push on the pitch rate survived, deg/s (at `margin_push_time_s`, over
    /// `margin_duration_s`); the limit if the bisection never found a fall, 0 if even no push
    /// falls.
    pub max_push_deg_s: f64,
    /// The worst gyro drift survived over `margin_duration_s`, counts/min.
    pub max_drift_counts_per_min: f64,
    /// The length of the margin runs, s.
    pub duration_s: f64,
}

fn survives(setup: &CostSetup, model: &FastModel, s: &Scenario, g: &[f64; 5], dur: f64) -> bool {
    run_scenario(setup, model, s, g, dur).fall_s.is_none()
}

fn bisect(limit: f64, mut ok: impl FnMut(f64) -> bool) -> f64 {
    if !ok(0.0) {
        return 0.0;
    }
    if ok(limit) {
        return limit;
    }
    let (mut lo, mut hi) = (0.0, limit);
    for _ in 0..30 {
        let mid = (lo + hi) / 2.0;
        if ok(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-6 * limit {
            break;
        }
    }
    lo
}

/// Bisects the largest push and the worst drift (both signs) the gains survive on `params`.
pub fn margins(
    params: &NxtwayParams,
    setup: &CostSetup,
    settings: &RobustSettings,
    gains: &[f64; 5],
) -> Margins {
    let model = FastModel::new(params);
    let dur = settings.margin_duration_s;
    let base = Scenario::nominal(params, 0.0);
    let push = |size: f64| {
        [size, -size].iter().all(|s| {
            let sc = Scenario {
                push_deg_s: *s,
                push_time_s: settings.margin_push_time_s,
                ..base
            };
            survives(setup, &model, &sc, gains, dur)
        })
    };
    let drift = |size: f64| {
        [size, -size].iter().all(|s| {
            let sc = Scenario {
                gyro_drift_counts_per_min: *s,
                ..base
            };
            survives(setup, &model, &sc, gains, dur)
        })
    };
    Margins {
        max_push_deg_s: bisect(settings.margin_push_limit_deg_s, push),
        max_drift_counts_per_min: bisect(settings.margin_drift_limit_counts_per_min, drift),
        duration_s: dur,
    }
}

/// How to find the gains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RobotMethod {
    /// The servo LQR of `[robot.lqr]` (with its speed-gain scale).
    Lqr,
    /// Particle swarm over `[k_f(4), k_i]`, started around the LQR gain.
    Pso,
}

impl RobotMethod {
    /// `"lqr"` or `"pso"`.
    pub fn name(self) -> &'static str {
        match self {
            RobotMethod::Lqr => "lqr",
            RobotMethod::Pso => "pso",
        }
    }
}

/// A robot tuning that could not run.
#[derive(Debug, thiserror::Error)]
pub enum RobustError {
    /// The LQR design failed.
    #[error("the servo LQR design failed: {0}")]
    Design(#[from] crate::control::design::DesignError),
    /// The swarm's settings were rejected.
    #[error(transparent)]
    Swarm(#[from] SwarmError),
}

/// What a robot tuning found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotTuneOutcome {
    /// The method.
    pub method: RobotMethod,
    /// Whether the swarm minimised the scenario-set cost (else the nominal cost).
    pub robust: bool,
    /// The aggregate used for the robust cost.
    pub aggregate: Aggregate,
    /// State gains k_f, V per [rad, rad, rad/s, rad/s].
    pub k_f: [f64; 4],
    /// Integral gain k_i, V per rad s.
    pub k_i: f64,
    /// The servo LQR gain the swarm started from, `[k_f, k_i]`.
    pub lqr_gains: [f64; 5],
    /// The cost the method minimised (the robust cost when robust, else the nominal cost).
    pub cost: f64,
    /// The cost on the nominal scenario.
    pub nominal_cost: f64,
    /// The aggregate cost over the scenario set.
    pub robust_cost: f64,
    /// The largest cost over the scenario set.
    pub worst_cost: f64,
    /// Scenarios of the set in which the robot fell.
    pub falls: usize,
    /// The margins.
    pub margins: Margins,
    /// Cost evaluations made (each over every scenario when robust).
    pub evaluations: u64,
    /// Scenarios in the set.
    pub scenarios: usize,
    /// Seed of the scenarios and of the swarm.
    pub seed: u64,
    /// Pedersen's row (PSO).
    pub swarm: Option<TableRow>,
    /// Convergence history (PSO).
    #[serde(skip)]
    pub history: Vec<HistoryPoint>,
    /// Wall-clock time, s.
    pub wall_s: f64,
}

impl RobotTuneOutcome {
    /// `[k_f, k_i]`.
    pub fn gains(&self) -> [f64; 5] {
        [self.k_f[0], self.k_f[1], self.k_f[2], self.k_f[3], self.k_i]
    }
}

/// The swarm settings for a robot: Pedersen's 5-dimension row for the budget, the initial swarm
/// at `lqr` times `[init_scale_min, init_scale_max]` and bounds at `[0, bound_scale_max]` times
/// it, signs kept (a zero gain gets ±1 V per unit).
pub fn robot_swarm_settings(
    settings: &RobustSettings,
    lqr: &[f64; 5],
) -> (TableRow, SwarmSettings) {
    let row = pedersen::choose(
        pedersen::PSO_TABLE,
        5,
        settings.evaluations,
        settings.variant,
    );
    let span = |lo: f64, hi: f64| -> (Vec<f64>, Vec<f64>) {
        lqr.iter()
            .map(|g| {
                let g = if *g == 0.0 { 1.0 } else { *g };
                let (a, b) = (g * lo, g * hi);
                (a.min(b), a.max(b))
            })
            .unzip()
    };
    let (init_min, init_max) = span(settings.init_scale_min, settings.init_scale_max);
    let (bmin, bmax) = span(0.0, settings.bound_scale_max);
    (
        row,
        SwarmSettings {
            algorithm: Algorithm::Pso,
            params: row.params,
            evaluations: settings.evaluations,
            init_min,
            init_max,
            bounds: Some((bmin, bmax)),
            target_cost: None,
            seed: settings.seed,
        },
    )
}

/// Tunes the servo gains of a robot file: the LQR design, or the swarm over the nominal
/// scenario (`robust = false`) or over `settings.scenarios` drawn scenarios. Either way the
/// answer is scored on the nominal scenario and the drawn set, and its margins bisected.
pub fn tune_robot(
    config: &RobotConfig,
    method: RobotMethod,
    robust: bool,
    observer: &mut impl optim::Observer,
) -> Result<RobotTuneOutcome, RobustError> {
    let started = Instant::now();
    let settings = &config.tune;
    let setup = CostSetup::from_robot(config);
    let lqr: ServoGains = config.lqr.design(&config.params)?;
    let lqr_gains = lqr.vector();
    let nominal = [Scenario::nominal(&config.params, settings.nominal_tilt_deg)];
    let drawn = draw_scenarios(
        &config.params,
        &settings.spread,
        settings.scenarios,
        settings.seed,
    );
    let nominal_problem = RobustProblem::new(setup, &nominal, Aggregate::Mean);
    let set_problem = RobustProblem::new(setup, &drawn, settings.aggregate);
    let (gains, evaluations, swarm, history) = match method {
        RobotMethod::Lqr => (lqr_gains, 1, None, Vec::new()),
        RobotMethod::Pso => {
            let (row, swarm) = robot_swarm_settings(settings, &lqr_gains);
            let result = if robust {
                optim::minimize(&set_problem, &swarm, observer)?
            } else {
                optim::minimize(&nominal_problem, &swarm, observer)?
            };
            let b = &result.best;
            (
                [b[0], b[1], b[2], b[3], b[4]],
                result.evaluations,
                Some(row),
                result.history,
            )
        }
    };
    let costs = set_problem.costs(&gains);
    let robust_cost = aggregate(settings.aggregate, &costs);
    let worst_cost = aggregate(Aggregate::Worst, &costs);
    let falls = costs.iter().filter(|c| **c >= setup.fall_penalty).count();
    let nominal_cost = nominal_problem.cost(&gains);
    let cost = if robust && method == RobotMethod::Pso {
        robust_cost
    } else {
        nominal_cost
    };
    Ok(RobotTuneOutcome {
        method,
        robust,
        aggregate: settings.aggregate,
        k_f: [gains[0], gains[1], gains[2], gains[3]],
        k_i: gains[4],
        lqr_gains,
        cost,
        nominal_cost,
        robust_cost,
        worst_cost,
        falls,
        margins: margins(&config.params, &setup, settings, &gains),
        evaluations,
        scenarios: drawn.len(),
        seed: settings.seed,
        swarm,
        history,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::nxtway::derivatives;

    #[test]
    fn fast_model_is_the_nonlinear_model() {
        let p = NxtwayParams::nxtway_gs();
        let m = FastModel::new(&p);
        let x = [0.3, 0.4, -1.0, 2.0];
        let a = m.derivatives(&x, 2.0 * 1.5);
        let b = derivatives(&p, &x, [1.5, 1.5]);
        for i in 0..4 {
            assert!(
                (a[i] - b[i]).abs() <= 1e-12 * b[i].abs().max(1.0),
                "{a:?} {b:?}"
            );
        }
    }

    #[test]
    fn fall_costs_more_than_upright_and_more_when_earlier() {
        let p = NxtwayParams::nxtway_gs();
        let setup = CostSetup::from_robot(&RobotConfig {
            params: p,
            lqr: Default::default(),
            tune: RobustSettings::default(),
        });
        let s = Scenario::nominal(&p, 3.0);
        let none = scenario_cost(&setup, &s, &[0.0; 5]);
        assert!(none >= setup.fall_penalty);
        let tilted = Scenario::nominal(&p, 20.0);
        assert!(scenario_cost(&setup, &tilted, &[0.0; 5]) > none);
        let nan = scenario_cost(&setup, &s, &[f64::NAN; 5]);
        assert!(!nan.is_nan() && nan >= setup.fall_penalty);
        let lqr = crate::control::servo::ServoLqrSettings::default()
            .design(&p)
            .unwrap()
            .vector();
        let c = scenario_cost(&setup, &s, &lqr);
        assert!(c < setup.fall_penalty, "{c}");
    }
}
