//! Robust tuning of the NXTway-GS servo gains `[k_f(4), k_i]` by particle swarm, in the loop
//! as deployed.
//!
//! A [`Scenario`] is one thing a real robot meets: a battery voltage, its physical parameters
//! off by a few per cent (masses, Jm, Kt/Kb, Rm, friction, the centre of mass's height, the pitch
//! inertia), a gyro whose offset shifts after calibration and drifts, an initial tilt, a push (an
//! impulse on the body), and the loop's timing: an output delay beyond `run.overhead_ms`, jitter
//! and occasional overruns ([`TimingError`]). [`draw_scenarios`] draws a set with a seeded RNG
//! (xoshiro256++), before the swarm runs, so a seed gives bit-identical gains with any thread
//! count.
//!
//! Every scenario runs the servo template through the one closed-loop driver
//! ([`crate::control::driver`]) with the [`DeployedLoop`]: HTWay's calibration, the pitch
//! integrated from 0 while the robot starts tilted, the EMA offset, whole-degree encoders, the
//! wheel-speed filter, the loop period and overhead, whole-percent PWM with battery compensation,
//! the nonlinear robot. The cost of gains on one scenario ([`scenario_cost`]) is the quadratic
//! cost `∫ (x'Qx + u'Ru) dt` of the true state, plus a penalty per second of saturated PWM,
//! plus `reversal_penalty_per_reversal_per_s` per power reversal per second (chatter), squashed
//! below the fall penalty; a fall costs between the fall penalty and twice it, more the earlier
//! it falls. The cost is never NaN.
//!
//! [`RobustProblem`] takes the worst cost (the default), a high quantile or the mean over a
//! scenario set ([`Aggregate`]); [`tune_with`] runs the LQR design or the swarm, reports the
//! nominal and worst-case costs and the [`Margins`] (the delay margin among them,
//! [`delay_margin_ms`]), and checks a robust answer on held-out scenarios, drawn from a spread
//! `held_out_spread` times wider ([`held_out_scenarios`]), against the LQR baseline
//! ([`HeldOut`]): unless it is at least as good on falls, worst-case push, delay margin and
//! chatter and better on something ([`failed_criteria`]), the result keeps the first blend of the
//! two that passes the same criteria ([`blend_toward_lqr`]), else the LQR gains, so a robust
//! result is never worse than the LQR one on what it reports.
//!
//! The settings come from an optional `[robot.tune]` table of the robot file
//! ([`RobustSettings`]; every key has a default):
//!
//! ```toml
//! [robot.tune]
//! scenarios = 24              # drawn scenarios for --robust
//! aggregate = "worst"         # or "quantile" (with quantile = 0.9) or "mean"
//! evaluations = 4000          # swarm budget (each evaluation runs every scenario)
//! seed = 1
//! held_out_scenarios = 12     # the held-out check, drawn with held_out_seed (default: from seed)
//! duration_s = 4.0            # tuning runs
//! fall_penalty = 1.0e7        # a fall costs 1e7..2e7, any upright run less than 1e7
//! saturation_penalty_per_s = 1.0e5
//! reversal_penalty_per_reversal_per_s = 3000.0   # chatter
//! held_out_spread = 1.5       # the held-out set's spread: the training one times this
//! delay_margin_limit_ms = 40.0
//! delay_margin_settled_pitch_deg = 2.0
//! # q = [1.0, 6.0e5, 1.0, 1.0, 400.0]   # default: [robot.lqr].q, and r likewise
//! [robot.tune.spread]
//! battery_min_mv = 6500.0
//! battery_max_mv = 8400.0
//! mass_rel = 0.15             # ±15 %
//! gyro_offset_counts = 1.0    # ±1 count (≈ deg/s) of offset shift after calibration
//! gyro_drift_counts_per_min = 30.0
//! initial_tilt_deg = 5.0      # the program does not know it: its pitch starts at 0
//! push_deg_s = 120.0          # a push that changes the pitch rate by up to ±120 deg/s
//! com_height_rel = 0.1        # ±10 % of L, the centre of mass's height above the axle
//! pitch_inertia_rel = 0.2     # ±20 % of the pitch inertia M L²/3
//! output_delay_max_ms = 2.0   # output delay beyond run.overhead_ms, 0..2 ms
//! loop_jitter_ms = 1.0        # each loop's output up to a drawn 0..1 ms later still
//! overrun_probability = 0.01  # a drawn 0..1 % chance per loop of an overrun ...
//! overrun_max_ms = 4.0        # ... of a drawn 0..4 ms
//! ```

use crate::control::deployed::ProgramSettings;
use crate::control::driver::{
    drive_timed, Disturbances, DriveSetup, LoopTiming, Plant, Push, TimingError,
};
use crate::control::program::ProgramGains;
use crate::control::servo::{LqrDesign, ServoGains, ServoLqrSettings};
use crate::model::gyro::GyroParams;
use crate::model::nxtway::NxtwayParams;
use crate::optim::pedersen::{self, TableRow};
use crate::optim::{self, Algorithm, HistoryPoint, Problem, SwarmError, SwarmSettings};
use rand_xoshiro::rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};
use std::time::Instant;

pub mod lanes;
mod settings;
pub use settings::{Aggregate, RobustSettings, Spread};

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
    /// The seed of the gyro's noise in this scenario.
    pub gyro_seed: u64,
    /// How the loop's timing strays: output delay beyond `run.overhead_ms`, jitter, overruns.
    pub timing: TimingError,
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
            gyro_seed: 0x6e78_7477,
            timing: TimingError::default(),
        }
    }
}

/// Uniform in [0, 1) from the top 53 bits.
fn uniform(rng: &mut Xoshiro256PlusPlus) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// `count` scenarios around `params`, drawn from `seed` in a fixed order (the training set's
/// draw).
pub fn draw_scenarios(
    params: &NxtwayParams,
    spread: &Spread,
    count: usize,
    seed: u64,
) -> Vec<Scenario> {
    draw_scenarios_beyond(params, spread, count, seed, None)
}

/// The held-out scenarios of a tuning: `held_out_scenarios` drawn with the held-out seed from the
/// training spread widened by `held_out_spread`; when that is above 1, every third one (the first
/// included) has an output delay beyond the training range (above `spread.output_delay_max_ms`).
pub fn held_out_scenarios(
    params: &NxtwayParams,
    settings: &RobustSettings,
    seed: u64,
) -> Vec<Scenario> {
    let wide = settings.spread.widened(settings.held_out_spread);
    let beyond = (settings.held_out_spread > 1.0).then_some(settings.spread.output_delay_max_ms);
    draw_scenarios_beyond(params, &wide, settings.held_out_scenarios, seed, beyond)
}

/// As [`draw_scenarios`]; with `beyond = Some(d)`, every third scenario draws its extra output
/// delay from `(d, spread.output_delay_max_ms]` instead of `[0, spread.output_delay_max_ms)`.
pub fn draw_scenarios_beyond(
    params: &NxtwayParams,
    spread: &Spread,
    count: usize,
    seed: u64,
    beyond: Option<f64>,
) -> Vec<Scenario> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let sym = |rng: &mut Xoshiro256PlusPlus, half: f64| (2.0 * uniform(rng) - 1.0) * half;
    (0..count)
        .map(|i| {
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
            let gyro_offset_counts = sym(&mut rng, spread.gyro_offset_counts);
            let gyro_drift_counts_per_min = sym(&mut rng, spread.gyro_drift_counts_per_min);
            let initial_tilt_deg = sym(&mut rng, spread.initial_tilt_deg);
            let push_deg_s = sym(&mut rng, spread.push_deg_s);
            let push_time_s =
                spread.push_min_s + uniform(&mut rng) * (spread.push_max_s - spread.push_min_s);
            let gyro_seed = rng.next_u64();
            p.com_to_axle_m = Some(p.com_to_axle() * (1.0 + sym(&mut rng, spread.com_height_rel)));
            p.pitch_inertia_scale *= 1.0 + sym(&mut rng, spread.pitch_inertia_rel);
            let max_delay = spread.output_delay_max_ms;
            let extra_delay_ms = match beyond {
                Some(d) if i % 3 == 0 && max_delay > d => {
                    max_delay - uniform(&mut rng) * (max_delay - d)
                }
                _ => uniform(&mut rng) * max_delay,
            };
            let timing = TimingError {
                extra_delay_ms,
                jitter_ms: uniform(&mut rng) * spread.loop_jitter_ms,
                overrun_probability: uniform(&mut rng) * spread.overrun_probability,
                overrun_ms: uniform(&mut rng) * spread.overrun_max_ms,
                seed: rng.next_u64(),
            };
            Scenario {
                params: p,
                gyro_offset_counts,
                gyro_drift_counts_per_min,
                initial_tilt_deg,
                push_deg_s,
                push_time_s,
                gyro_seed,
                timing,
            }
        })
        .collect()
}

/// What the deployed loop is, besides the robot: the timing, the program's settings and the
/// gyro (its noise and drift before a scenario adds its own). The tuner's scenarios run the servo
/// template through [`crate::control::driver`] with these.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeployedLoop {
    /// The loop's timing (`deploy.loop_period_ms`, `run.overhead_ms`, `deploy.fall_time_ms`).
    pub timing: LoopTiming,
    /// `deploy.gyro_ema_weight`, `deploy.motor_sign`.
    pub program: ProgramSettings,
    /// The gyro the robot carries.
    pub gyro: GyroParams,
}

/// The simulation and cost constants of a tuning.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CostSetup {
    /// Diagonal of Q on `[theta, psi, theta_dot, psi_dot, ∫theta]`.
    pub q: [f64; 5],
    /// Weight on each motor voltage, per V².
    pub r: f64,
    /// Cost per second of saturated PWM.
    pub saturation_penalty_per_s: f64,
    /// Cost per (power reversal per second).
    pub reversal_penalty_per_reversal_per_s: f64,
    /// The fall penalty.
    pub fall_penalty: f64,
    /// Run length, s.
    pub duration_s: f64,
    /// Fall threshold, rad.
    pub fallen_pitch_rad: f64,
    /// The deployed loop.
    pub deployed: DeployedLoop,
}

impl CostSetup {
    /// The setup of a tuning: Q and R from `[robot.tune]`, else `[robot.lqr]`.
    pub fn new(lqr: &ServoLqrSettings, t: &RobustSettings, deployed: &DeployedLoop) -> CostSetup {
        CostSetup {
            q: t.q.unwrap_or(lqr.q),
            r: t.r.unwrap_or(lqr.r),
            saturation_penalty_per_s: t.saturation_penalty_per_s,
            reversal_penalty_per_reversal_per_s: t.reversal_penalty_per_reversal_per_s,
            fall_penalty: t.fall_penalty,
            duration_s: t.duration_s,
            fallen_pitch_rad: t.fallen_pitch_rad,
            deployed: *deployed,
        }
    }

    /// The setup of a robot file, in the loop it deploys.
    pub fn from_robot(config: &RobotConfig) -> CostSetup {
        CostSetup::new(&config.lqr, &config.tune, &config.deployed)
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
    /// The estimate's drift at the end (estimated − true pitch, less its error at the start), deg.
    pub estimate_drift_deg: f64,
    /// Power sign reversals per second of the run (chatter).
    pub reversals_per_s: f64,
    /// The largest |power| the program set, %.
    pub peak_power_pct: f64,
    /// The largest |pitch| at the loops of the run's last quarter, deg.
    pub late_peak_pitch_deg: f64,
    /// The largest |power| the program set in the run's last quarter, %.
    pub late_peak_power_pct: f64,
    /// Physics steps of 1 ms simulated after the start.
    pub physics_steps: u64,
}

/// Physics steps simulated by [`run_scenario`] in this process (every thread), for
/// `physics_steps`: [`tune_with`] reports the growth over its run, which counts another tune
/// running at the same time in the process too.
static PHYSICS_STEPS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// The physics steps [`run_scenario`] has simulated in this process so far.
pub fn physics_steps_so_far() -> u64 {
    PHYSICS_STEPS.load(std::sync::atomic::Ordering::Relaxed)
}

/// What [`run_scenario`] hands the driver for `scenario` over `duration_s`: the disturbances and
/// the run's settings (the lanes kernel, [`lanes`], starts from the same).
pub(crate) fn drive_inputs(
    setup: &CostSetup,
    scenario: &Scenario,
    duration_s: f64,
) -> (Disturbances, DriveSetup) {
    let d = &setup.deployed;
    let mut gyro = d.gyro;
    gyro.drift_counts_per_min += scenario.gyro_drift_counts_per_min;
    let disturbances = Disturbances {
        initial_pitch_deg: scenario.initial_tilt_deg,
        push: (scenario.push_deg_s != 0.0).then_some(Push {
            at_s: scenario.push_time_s,
            pitch_rate_deg_s: scenario.push_deg_s,
        }),
        gyro,
        gyro_seed: scenario.gyro_seed,
        offset_shift_counts: scenario.gyro_offset_counts,
    };
    let drive_setup = DriveSetup {
        timing: d.timing,
        duration_s,
        fall_angle_deg: setup.fallen_pitch_rad.to_degrees(),
    };
    (disturbances, drive_setup)
}

/// The quadratic cost's share of one loop, `(x'Qx + q_i z² + 2 r v²) dt`, for the true state
/// `x`, the integral `z` of theta and the motor voltage `v`.
#[inline(always)]
pub(crate) fn loop_cost(q: &[f64; 5], r: f64, x: &[f64; 4], z: f64, v: f64, dt: f64) -> f64 {
    let state_cost =
        q[0] * x[0] * x[0] + q[1] * x[1] * x[1] + q[2] * x[2] * x[2] + q[3] * x[3] * x[3];
    (state_cost + q[4] * z * z + 2.0 * r * v * v) * dt
}

/// What a run's loops added up, besides the driver's own outcome.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct LoopTally {
    /// `∫ (x'Qx + u'Ru) dt` over the loops.
    pub quad: f64,
    /// The largest |pitch| at the loops of the last quarter, rad.
    pub late_peak_rad: f64,
    /// The largest |power| in the last quarter, %.
    pub late_power: i32,
}

/// The scenario outcome of a driven run (`out`) and its loops' tally, over `duration_s`.
pub(crate) fn scenario_outcome(
    setup: &CostSetup,
    duration_s: f64,
    out: &crate::control::driver::DriveOutcome,
    tally: &LoopTally,
) -> ScenarioOutcome {
    let dt = setup.deployed.timing.period_ticks() as f64 * crate::control::driver::PHYSICS_DT_S;
    let quad = tally.quad;
    let saturated_s = out.power.saturated as f64 * dt;
    let reversals_per_s = out.power.reversals_per_s(out.ran_s);
    let physics_steps = (out.ran_s / crate::control::driver::PHYSICS_DT_S).round() as u64;
    let big = setup.fall_penalty;
    let cost = match out.fell_at_s {
        Some(t) => big * (2.0 - (t / duration_s.max(dt)).clamp(0.0, 1.0)),
        None => upright_cost(setup, quad, saturated_s, reversals_per_s),
    };
    ScenarioOutcome {
        cost,
        quadratic: if quad.is_nan() { f64::INFINITY } else { quad },
        saturated_s,
        fall_s: out.fell_at_s,
        estimate_drift_deg: out.estimate_error_deg - out.first_estimate_error_deg,
        reversals_per_s,
        peak_power_pct: f64::from(out.power.max_power),
        late_peak_pitch_deg: tally.late_peak_rad.to_degrees(),
        late_peak_power_pct: f64::from(tally.late_power),
        physics_steps,
    }
}

/// The cost of a run that stays up: `quad + saturation_penalty_per_s * saturated_s +
/// reversal_penalty_per_reversal_per_s * reversals_per_s`, squashed below the fall penalty.
/// Non-decreasing in each argument (the weights are at least 0), up to a few ulps of rounding.
#[inline(always)]
pub(crate) fn upright_cost(
    setup: &CostSetup,
    quad: f64,
    saturated_s: f64,
    reversals_per_s: f64,
) -> f64 {
    let big = setup.fall_penalty;
    let c = quad
        + setup.saturation_penalty_per_s * saturated_s
        + setup.reversal_penalty_per_reversal_per_s * reversals_per_s;
    if c.is_finite() {
        big * c / (c + big)
    } else {
        big
    }
}

/// Counts `steps` physics steps in [`physics_steps_so_far`].
pub(crate) fn count_physics_steps(steps: u64) {
    PHYSICS_STEPS.fetch_add(steps, std::sync::atomic::Ordering::Relaxed);
}

/// Runs `gains = [k_f(4), k_i]` (the servo template) on one scenario for `duration_s`, in the
/// deployed loop.
pub fn run_scenario(
    setup: &CostSetup,
    scenario: &Scenario,
    gains: &[f64; 5],
    duration_s: f64,
) -> ScenarioOutcome {
    let d = &setup.deployed;
    let (disturbances, drive_setup) = drive_inputs(setup, scenario, duration_s);
    let (q, r) = (setup.q, setup.r);
    let dt = d.timing.period_ticks() as f64 * crate::control::driver::PHYSICS_DT_S;
    let mut z = 0.0;
    let late_from_s = 0.75 * duration_s;
    let mut tally = LoopTally::default();
    let out = drive_timed(
        &Plant::Nxtway(scenario.params),
        &ProgramGains::Servo(*gains),
        &d.program,
        &disturbances,
        disturbances.push.as_slice(),
        &drive_setup,
        &scenario.timing,
        &mut |l| {
            if l.t_s >= late_from_s {
                tally.late_peak_rad = tally.late_peak_rad.max(l.state[1].abs());
                tally.late_power = tally.late_power.max(l.output.power.abs());
            }
            tally.quad += loop_cost(&q, r, &l.state, z, l.voltage_v, dt);
            z += l.state[0] * dt;
        },
    );
    let outcome = scenario_outcome(setup, duration_s, &out, &tally);
    count_physics_steps(outcome.physics_steps);
    outcome
}

/// The cost of `gains` on one scenario over the setup's run length.
pub fn scenario_cost(setup: &CostSetup, scenario: &Scenario, gains: &[f64; 5]) -> f64 {
    run_scenario(setup, scenario, gains, setup.duration_s).cost
}

/// The tuning problem over a fixed scenario set: the aggregate cost of `[k_f(4), k_i]`.
pub struct RobustProblem {
    setup: CostSetup,
    scenarios: Vec<Scenario>,
    aggregate: Aggregate,
    quantile: f64,
    /// For each point index and scenario (`i * n + s`), the point's last known cost there (or
    /// the floor at which its run stopped): the order in which [`Problem::evaluate_bounded`]
    /// runs its scenarios (a guess that only sets how much is run).
    last_costs: std::sync::Mutex<Vec<f64>>,
}

impl RobustProblem {
    /// The problem over `scenarios` (`quantile` is used by [`Aggregate::Quantile`]).
    pub fn new(
        setup: CostSetup,
        scenarios: &[Scenario],
        aggregate: Aggregate,
        quantile: f64,
    ) -> RobustProblem {
        RobustProblem {
            setup,
            scenarios: scenarios.to_vec(),
            aggregate,
            quantile,
            last_costs: std::sync::Mutex::new(Vec::new()),
        }
    }

    /// Each scenario's run for `gains`, in scenario order (run in parallel).
    pub fn outcomes(&self, gains: &[f64; 5]) -> Vec<ScenarioOutcome> {
        use rayon::prelude::*;
        self.scenarios
            .par_iter()
            .map(|s| run_scenario(&self.setup, s, gains, self.setup.duration_s))
            .collect()
    }

    /// The cost of each scenario for `gains`, in scenario order (run in parallel).
    pub fn costs(&self, gains: &[f64; 5]) -> Vec<f64> {
        self.outcomes(gains).iter().map(|o| o.cost).collect()
    }

    /// The aggregate cost of `gains`.
    pub fn cost(&self, gains: &[f64; 5]) -> f64 {
        aggregate(self.aggregate, self.quantile, &self.costs(gains))
    }
}

/// Combines costs: the mean, the largest, or the `quantile` (the smallest cost that at least
/// that share of the scenarios does not exceed).
pub fn aggregate(kind: Aggregate, quantile: f64, costs: &[f64]) -> f64 {
    if costs.is_empty() {
        return f64::INFINITY;
    }
    match kind {
        Aggregate::Mean => costs.iter().sum::<f64>() / costs.len() as f64,
        Aggregate::Worst => costs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        Aggregate::Quantile => {
            let mut sorted = costs.to_vec();
            sorted.sort_by(f64::total_cmp);
            let rank = (quantile * sorted.len() as f64).ceil() as usize;
            sorted[rank.clamp(1, sorted.len()) - 1]
        }
    }
}

impl Problem for RobustProblem {
    fn dim(&self) -> usize {
        5
    }
    fn evaluate(&self, xs: &[f64], out: &mut [f64]) {
        self.evaluate_bounded(xs, &vec![f64::INFINITY; out.len()], out);
    }
    /// With the worst-case aggregate, a particle's run on one scenario stops as soon as its
    /// cost there is sure to end above the particle's bound ([`lanes::run_lanes_bounded`]):
    /// the largest cost is then above it too, and the particle's value is at least that sure
    /// floor (so above its bound). It runs in waves: each particle's scenarios in the order of
    /// its last known costs there, largest first, one scenario in the first wave, then two, then
    /// four, then the rest; a particle whose cost ends above its bound in one
    /// wave is decided (its value is then above the bound) and runs nothing more. The largest
    /// cost of a particle that stays within its bound is so still exact. Each (scenario, batch) task stops its own runs
    /// from what it alone knows, and the waves and their batches follow from the previous calls
    /// alone, so the values, and `physics_steps`, do not depend on the thread count. With the
    /// mean or a quantile nothing stops early: one scenario's cost does not decide them.
    fn evaluate_bounded(&self, xs: &[f64], bounds: &[f64], out: &mut [f64]) {
        let n = self.scenarios.len();
        if n == 0 {
            // No scenario, no evidence: every point ranks worst.
            out.iter_mut().for_each(|o| *o = f64::INFINITY);
            return;
        }
        let gains: Vec<[f64; 5]> = xs
            .chunks_exact(5)
            .map(|p| [p[0], p[1], p[2], p[3], p[4]])
            .collect();
        let m = gains.len();
        let worst = self.aggregate == Aggregate::Worst;
        let bounded = worst && bounds.iter().take(m).any(|b| *b < f64::INFINITY);
        let mut last = match self.last_costs.lock() {
            Ok(w) => w,
            Err(poisoned) => poisoned.into_inner(),
        };
        if last.len() < m * n {
            last.resize(m * n, f64::NEG_INFINITY);
        }
        // costs[i * n + s]: point i on scenario s (NaN: not run).
        let mut costs = vec![f64::NAN; m * n];
        let beat = |i: usize| match bounded {
            true => bounds.get(i).copied().unwrap_or(f64::INFINITY),
            false => f64::INFINITY,
        };
        if bounded {
            // Each point's scenarios from its largest known cost down (ties by index), run in
            // waves of FIRST_WAVES and then the rest, a point left out once it is decided.
            let order: Vec<Vec<usize>> = (0..m)
                .map(|i| {
                    let mut o: Vec<usize> = (0..n).collect();
                    o.sort_by(|&a, &b| last[i * n + b].total_cmp(&last[i * n + a]));
                    o
                })
                .collect();
            let mut from = 0;
            for size in FIRST_WAVES.into_iter().chain([n]) {
                let to = (from + size).min(n);
                if to <= from {
                    continue;
                }
                let pairs: Vec<(usize, usize)> = (0..m)
                    .filter(|&i| {
                        !costs[i * n..(i + 1) * n]
                            .iter()
                            .any(|c| !c.is_nan() && *c > beat(i))
                    })
                    .flat_map(|i| order[i][from..to].iter().map(move |&s| (i, s)))
                    .collect();
                self.run_wave(&gains, &pairs, &beat, &mut costs);
                from = to;
            }
        } else {
            let all: Vec<(usize, usize)> =
                (0..m).flat_map(|i| (0..n).map(move |s| (i, s))).collect();
            self.run_wave(&gains, &all, &beat, &mut costs);
        }
        for (i, (o, chunk)) in out.iter_mut().zip(costs.chunks(n)).enumerate() {
            let run: Vec<f64> = chunk.iter().copied().filter(|c| !c.is_nan()).collect();
            *o = aggregate(self.aggregate, self.quantile, &run);
            for (s, c) in chunk.iter().enumerate() {
                if !c.is_nan() {
                    last[i * n + s] = *c;
                }
            }
        }
    }
}

impl RobustProblem {
    /// Runs the `(point, scenario)` pairs of `pairs`, point `i` stopped once its cost is sure to
    /// end above `beat(i)`, into `costs[i * n + s]`: one task per scenario and batch of
    /// [`lanes::LANES`] of its points, in the order the pairs come (so the batches, and what each
    /// run gives, do not depend on the thread count).
    fn run_wave(
        &self,
        gains: &[[f64; 5]],
        pairs: &[(usize, usize)],
        beat: &(impl Fn(usize) -> f64 + Sync),
        costs: &mut [f64],
    ) {
        use rayon::prelude::*;
        let n = self.scenarios.len();
        let mut by_scenario: Vec<Vec<usize>> = vec![Vec::new(); n];
        for &(i, s) in pairs {
            by_scenario[s].push(i);
        }
        let tasks: Vec<(usize, &[usize])> = by_scenario
            .iter()
            .enumerate()
            .flat_map(|(s, points)| points.chunks(lanes::LANES).map(move |c| (s, c)))
            .collect();
        let runs: Vec<Vec<ScenarioOutcome>> = tasks
            .par_iter()
            .map(|&(s, points)| {
                let g: Vec<[f64; 5]> = points.iter().map(|&i| gains[i]).collect();
                let b: Vec<f64> = points.iter().map(|&i| beat(i)).collect();
                let duration_s = self.setup.duration_s;
                lanes::outcomes_bounded(&self.setup, &self.scenarios[s], &g, &b, duration_s)
            })
            .collect();
        for (&(s, points), batch) in tasks.iter().zip(&runs) {
            for (&i, run) in points.iter().zip(batch) {
                costs[i * n + s] = run.cost;
            }
        }
    }
}

/// The sizes of [`RobustProblem`]'s first waves of scenarios per point (the rest run after).
/// Measured on the default tune: `[1]` 122.3 M physics steps, `[1, 1]` 111.1 M, `[1, 2]`
/// 106.1 M, `[1, 2, 4]` 100.2 M, `[1, 1, 2, 4, 8]` 97.9 M (the CPU time the same within the
/// noise from `[1, 2]` on: the later waves' batches are narrow).
const FIRST_WAVES: [usize; 3] = [1, 2, 4];

/// The margins a user understands, on the nominal robot (no tilt, no gyro error).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Margins {
    /// The largest push on the pitch rate survived, deg/s (at `margin_push_time_s`, over
    /// `margin_duration_s`); the limit if the bisection never found a fall, 0 if even no push
    /// falls.
    pub max_push_deg_s: f64,
    /// The worst gyro drift survived over `margin_duration_s`, counts/min.
    pub max_drift_counts_per_min: f64,
    /// The length of the margin runs, s.
    pub duration_s: f64,
    /// The largest output delay (`run.overhead_ms` plus extra) the gains hold the robot with from
    /// the nominal tilt, ms, to within [`DELAY_MARGIN_STEP_MS`] ([`delay_margin_ms`]).
    #[serde(default)]
    pub delay_margin_ms: f64,
    /// Power reversals per second on the nominal scenario (the nominal tilt, no push).
    #[serde(default)]
    pub reversals_per_s: f64,
    /// The largest |power| on the nominal scenario, %.
    #[serde(default)]
    pub peak_power_pct: f64,
}

/// The bisection step of the delay margins, ms.
pub const DELAY_MARGIN_STEP_MS: f64 = 0.5;

/// Whether `gains` hold `base` (run as given but for its extra output delay, `extra_ms`) over
/// `dur`: no fall, and over the last quarter |pitch| below `delay_margin_settled_pitch_deg` and
/// the power never at ±100 % (a loop the delay made unstable limit-cycles against saturation,
/// or falls).
fn holds_with_delay(
    setup: &CostSetup,
    settings: &RobustSettings,
    base: &Scenario,
    gains: &[f64; 5],
    extra_ms: f64,
    dur: f64,
) -> bool {
    let sc = Scenario {
        timing: TimingError {
            extra_delay_ms: extra_ms,
            ..base.timing
        },
        ..*base
    };
    let run = run_scenario(setup, &sc, gains, dur);
    run.fall_s.is_none()
        && run.late_peak_pitch_deg < settings.delay_margin_settled_pitch_deg
        && run.late_peak_power_pct < 100.0
}

/// The delay margin of `gains` on `base`: the largest output delay, ms, from the loop's reading
/// to the power taking effect (the loop's `run.overhead_ms` in whole steps plus an extra delay
/// found by bisection in the deployed loop, to within [`DELAY_MARGIN_STEP_MS`], up to
/// `delay_margin_limit_ms`) with which they still hold it (no fall, no late saturation, over
/// `margin_duration_s`); 0 if they do not hold it even without extra delay.
pub fn delay_margin_ms(
    setup: &CostSetup,
    settings: &RobustSettings,
    base: &Scenario,
    gains: &[f64; 5],
) -> f64 {
    let dur = settings.margin_duration_s;
    let overhead_ms = setup.deployed.timing.overhead_ticks() as f64
        * crate::control::driver::PHYSICS_DT_S
        * 1000.0;
    let limit = (settings.delay_margin_limit_ms - overhead_ms).max(0.0);
    let holds = |extra: f64| holds_with_delay(setup, settings, base, gains, extra, dur);
    if !holds(0.0) {
        return 0.0;
    }
    // The bisection's own first question is the one just answered.
    overhead_ms + bisect(limit, DELAY_MARGIN_STEP_MS, |x| x == 0.0 || holds(x))
}

fn survives(setup: &CostSetup, s: &Scenario, g: &[f64; 5], dur: f64) -> bool {
    run_scenario(setup, s, g, dur).fall_s.is_none()
}

/// The largest `x` in `[0, limit]` with `ok(x)`, to within `tolerance` (0 if not even `ok(0)`).
fn bisect(limit: f64, tolerance: f64, mut ok: impl FnMut(f64) -> bool) -> f64 {
    if !ok(0.0) {
        return 0.0;
    }
    if ok(limit) {
        return limit;
    }
    let (mut lo, mut hi) = (0.0, limit);
    while hi - lo > tolerance {
        let mid = (lo + hi) / 2.0;
        if ok(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

/// [`bisect`] with the candidates of two levels at a time: `ok` is asked about the midpoint
/// and, where the search would go on, the next midpoint either way, all at once (so that a
/// caller can run them side by side). The same probes on the path, so the same answer as
/// [`bisect`] with the same `ok`.
fn bisect_two_levels(limit: f64, tolerance: f64, mut ok: impl FnMut(&[f64]) -> Vec<bool>) -> f64 {
    let ends = ok(&[0.0, limit]);
    if !ends[0] {
        return 0.0;
    }
    if ends[1] {
        return limit;
    }
    let (mut lo, mut hi) = (0.0, limit);
    while hi - lo > tolerance {
        let mid = (lo + hi) / 2.0;
        let (up, down) = ((mid + hi) / 2.0, (lo + mid) / 2.0);
        let (go_up, go_down) = (hi - mid > tolerance, mid - lo > tolerance);
        let mut xs = vec![mid];
        xs.extend(go_up.then_some(up));
        xs.extend(go_down.then_some(down));
        let held = ok(&xs);
        if held[0] {
            lo = mid;
            if go_up {
                if held[1] {
                    lo = up;
                } else {
                    hi = up;
                }
            }
        } else {
            hi = mid;
            if go_down {
                if held[xs.len() - 1] {
                    lo = down;
                } else {
                    hi = down;
                }
            }
        }
    }
    lo
}

/// Whether `gains` survive each push size in `sizes`, both ways, from `base` (at
/// `push_time_s`, over `dur`): the runs side by side in the lanes
/// ([`lanes::run_pushes`], two lanes a size), on the scalar driver when the scenario's delays do
/// not fit them.
fn survive_pushes(
    setup: &CostSetup,
    base: &Scenario,
    push_time_s: f64,
    sizes: &[f64],
    gains: &[f64; 5],
    dur: f64,
) -> Vec<bool> {
    const BATCH: usize = 8;
    let sc = Scenario {
        push_time_s,
        ..*base
    };
    let mut held = Vec::with_capacity(sizes.len());
    for chunk in sizes.chunks(BATCH / 2) {
        let mut pushes = [0.0; BATCH];
        for (k, size) in chunk.iter().enumerate() {
            pushes[2 * k] = *size;
            pushes[2 * k + 1] = -size;
        }
        let live = 2 * chunk.len();
        match lanes::run_pushes(setup, &sc, gains, &pushes, live, dur) {
            Some(runs) => {
                for run in &runs[..live] {
                    count_physics_steps(run.physics_steps);
                }
                held.extend(
                    runs[..live]
                        .chunks(2)
                        .map(|pair| pair.iter().all(|r| r.fall_s.is_none())),
                );
            }
            None => held.extend(chunk.iter().map(|size| {
                [*size, -size].iter().all(|s| {
                    let one = Scenario {
                        push_deg_s: *s,
                        ..sc
                    };
                    survives(setup, &one, gains, dur)
                })
            })),
        }
    }
    held
}

/// The largest push (both signs, at the scenario's push time or `push_time_s`) survived from
/// `base`, to within 1 deg/s: a bisection, its candidates run side by side
/// ([`bisect_two_levels`], [`survive_pushes`]).
fn max_push(
    setup: &CostSetup,
    base: &Scenario,
    push_time_s: f64,
    limit: f64,
    gains: &[f64; 5],
    dur: f64,
) -> f64 {
    bisect_two_levels(limit, 1.0, |sizes| {
        survive_pushes(setup, base, push_time_s, sizes, gains, dur)
    })
}

/// Bisects the largest push and the worst drift (both signs) the gains survive on `params`.
pub fn margins(
    params: &NxtwayParams,
    setup: &CostSetup,
    settings: &RobustSettings,
    gains: &[f64; 5],
) -> Margins {
    let dur = settings.margin_duration_s;
    let base = Scenario::nominal(params, 0.0);
    // Drift is only a danger to a robot that needs its gyro: the drift runs start at the nominal
    // tilt (a gyro driven to its rails reads nothing, and an untouched upright robot would stay
    // up blind).
    let tilted = Scenario::nominal(params, settings.nominal_tilt_deg);
    let drift = |size: f64| {
        // No drift either way is one run.
        let signs: &[f64] = if size == 0.0 { &[0.0] } else { &[size, -size] };
        signs.iter().all(|s| {
            let sc = Scenario {
                gyro_drift_counts_per_min: *s,
                ..tilted
            };
            survives(setup, &sc, gains, dur)
        })
    };
    let limit = settings.margin_drift_limit_counts_per_min;
    // The four searches are independent (pure runs): on the pool's threads side by side.
    let ((calm, delay_margin_ms), (max_push_deg_s, max_drift_counts_per_min)) = rayon::join(
        || {
            rayon::join(
                || run_scenario(setup, &tilted, gains, dur),
                || delay_margin_ms(setup, settings, &tilted, gains),
            )
        },
        || {
            rayon::join(
                || {
                    max_push(
                        setup,
                        &base,
                        settings.margin_push_time_s,
                        settings.margin_push_limit_deg_s,
                        gains,
                        dur,
                    )
                },
                || bisect(limit, 1e-3 * limit, drift),
            )
        },
    );
    Margins {
        delay_margin_ms,
        reversals_per_s: calm.reversals_per_s,
        peak_power_pct: calm.peak_power_pct,
        max_push_deg_s,
        max_drift_counts_per_min,
        duration_s: dur,
    }
}

/// One gain set on the held-out scenarios.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HeldOutFigures {
    /// Held-out scenarios (as drawn, with their push) in which the robot fell.
    pub falls: usize,
    /// The worst case over the held-out scenarios of the largest push survived (both signs, at
    /// the scenario's push time), deg/s.
    pub worst_max_push_deg_s: f64,
    /// The largest |drift| of the pitch estimate over the held-out runs, deg.
    pub worst_estimate_drift_deg: f64,
    /// The worst gyro drift survived on the nominal robot ([`Margins`]), counts/min.
    pub max_drift_counts_per_min: f64,
    /// The lowest battery at which the nominal robot survives the spread's largest push (both
    /// signs, at `margin_push_time_s`), mV.
    pub min_battery_mv: f64,
    /// The largest cost over the held-out scenarios.
    pub worst_cost: f64,
    /// The worst-case push survived over the held-out scenarios, deg/s (the same figure as
    /// `worst_max_push_deg_s`, under the name the criteria use).
    #[serde(default)]
    pub worst_push_deg_s: f64,
    /// The smallest delay margin over the held-out scenarios (each without its push, its own
    /// extra delay replaced by the bisection's), ms ([`delay_margin_ms`]).
    #[serde(default)]
    pub delay_margin_ms: f64,
    /// The mean power reversals per second over the held-out runs (as drawn): the chatter.
    #[serde(default)]
    pub reversals_per_s: f64,
    /// The largest |power| over the held-out runs, %.
    #[serde(default)]
    pub peak_power_pct: f64,
}

/// The held-out check of a robust tune: the tuned gains and the LQR baseline on scenarios the
/// swarm never saw (drawn with another seed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeldOut {
    /// Held-out scenarios.
    pub scenarios: usize,
    /// Their seed.
    pub seed: u64,
    /// The swarm's gains.
    pub tuned: HeldOutFigures,
    /// The LQR baseline's.
    pub lqr: HeldOutFigures,
    /// Whether the swarm's gains are at least as good on falls and worst push and better on
    /// push, drift or battery.
    pub tuned_beats_lqr: bool,
    /// Whether the result keeps the LQR gains: the swarm's did not beat them, nor did any blend
    /// of the two ([`HeldOut::blended`]).
    pub kept_lqr: bool,
    /// The criteria the swarm's gains failed ([`failed_criteria`]); empty when they were kept.
    #[serde(default)]
    pub failed_criteria: Vec<String>,
    /// The swarm's gains `[k_f, k_i]`, kept or not.
    #[serde(default)]
    pub swarm_gains: [f64; 5],
    /// When the swarm's gains failed and a blend of them with LQR's passed every criterion: the
    /// blend the result keeps ([`blend_toward_lqr`]).
    #[serde(default)]
    pub blended: Option<Blended>,
}

/// Gains part way from LQR's to the swarm's, `lqr + swarm_share (swarm − lqr)`, and their
/// held-out figures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Blended {
    /// How far from LQR's gains toward the swarm's (0: LQR's, 1: the swarm's).
    pub swarm_share: f64,
    /// The blend's gains `[k_f, k_i]`.
    pub gains: [f64; 5],
    /// Its figures on the held-out set.
    pub figures: HeldOutFigures,
}

/// The shares of the swarm's step away from LQR's gains tried, largest first, when the swarm's
/// gains lose on a criterion. Two stable designs' blend is not always stable, so each is held
/// to the same criteria on the same held-out set as the swarm's gains were.
pub const BLEND_SHARES: [f64; 3] = [0.75, 0.5, 0.25];

/// The first blend of `lqr` and `swarm` (in [`BLEND_SHARES`]' order) whose held-out figures
/// pass every criterion against `lqr_figures` ([`failed_criteria`]); `None` when none does.
/// `figures_of` gives a blend's figures, or `None` when it is already sure they fail one
/// ([`held_out_figures_against`]).
/// On a file made by the README workflow the swarm's 4000-evaluation gains fell once on the
/// held-out set where LQR's did not; three quarters of their step from LQR's beat LQR on worst
/// push (83.5 against 76.9 deg/s), delay margin (40 against 27.2 ms) and chatter (15.0 against
/// 18.5 reversals/s) without a fall.
pub fn blend_toward_lqr(
    lqr: &[f64; 5],
    swarm: &[f64; 5],
    lqr_figures: &HeldOutFigures,
    figures_of: impl Fn(&[f64; 5]) -> Option<HeldOutFigures>,
) -> Option<Blended> {
    BLEND_SHARES.iter().find_map(|&share| {
        let gains: [f64; 5] = std::array::from_fn(|k| lqr[k] + share * (swarm[k] - lqr[k]));
        let figures = figures_of(&gains)?;
        failed_criteria(&figures, lqr_figures)
            .is_empty()
            .then_some(Blended {
                swarm_share: share,
                gains,
                figures,
            })
    })
}

/// The held-out figures of `gains`.
pub fn held_out_figures(
    params: &NxtwayParams,
    setup: &CostSetup,
    settings: &RobustSettings,
    scenarios: &[Scenario],
    gains: &[f64; 5],
) -> HeldOutFigures {
    use rayon::prelude::*;
    // Every scenario's run and its two bisections, the margins and the battery's bisection are
    // independent (pure runs): all on the pool's threads at once, so no core idles at the end.
    let scenario_runs = || -> Vec<(ScenarioOutcome, (f64, f64))> {
        scenarios
            .par_iter()
            .map(|s| {
                rayon::join(
                    || run_scenario(setup, s, gains, settings.margin_duration_s),
                    || push_and_delay_margins(setup, settings, s, gains),
                )
            })
            .collect()
    };
    let ((runs, m), min_battery_mv) = rayon::join(
        || rayon::join(scenario_runs, || margins(params, setup, settings, gains)),
        || min_battery_mv(params, setup, settings, gains),
    );
    let (runs, searched): (Vec<_>, Vec<_>) = runs.into_iter().unzip();
    assemble_figures(&runs, &searched, &m, min_battery_mv)
}

/// Held-out scenarios whose push and delay bisections [`held_out_figures_against`] runs before
/// it looks again whether the gains have already lost (a fixed number, so that the work done,
/// and `physics_steps`, are the same on any thread count).
const SEARCHES_PER_CHECK: usize = 2;

/// [`held_out_figures`] for gains that matter only if they pass every criterion against
/// `lqr`'s figures ([`failed_criteria`]), as a blend does: `None` as soon as they are sure to
/// fail one, `Some` with the same figures as [`held_out_figures`] otherwise. The runs as drawn
/// come first (they decide falls and chatter), then the scenarios' push and delay bisections
/// two scenarios at a time (each can only lower the worst push and the delay margin),
/// and the margins and the battery last. On the shipped file the default tune's three blends
/// all lose on worst push, and most of their held-out work is never run.
pub fn held_out_figures_against(
    params: &NxtwayParams,
    setup: &CostSetup,
    settings: &RobustSettings,
    scenarios: &[Scenario],
    gains: &[f64; 5],
    lqr: &HeldOutFigures,
) -> Option<HeldOutFigures> {
    use rayon::prelude::*;
    let runs: Vec<ScenarioOutcome> = scenarios
        .par_iter()
        .map(|s| run_scenario(setup, s, gains, settings.margin_duration_s))
        .collect();
    let falls = runs.iter().filter(|r| r.fall_s.is_some()).count();
    if falls > lqr.falls || mean_reversals_per_s(&runs) > lqr.reversals_per_s {
        return None;
    }
    let mut searched = Vec::with_capacity(scenarios.len());
    for chunk in scenarios.chunks(SEARCHES_PER_CHECK) {
        let found: Vec<(f64, f64)> = chunk
            .par_iter()
            .map(|s| push_and_delay_margins(setup, settings, s, gains))
            .collect();
        searched.extend(found);
        let (worst_push, delay_margin) = worst_of(&searched);
        if worst_push < lqr.worst_push_deg_s || delay_margin < lqr.delay_margin_ms {
            return None;
        }
    }
    let (m, min_battery_mv) = rayon::join(
        || margins(params, setup, settings, gains),
        || min_battery_mv(params, setup, settings, gains),
    );
    Some(assemble_figures(&runs, &searched, &m, min_battery_mv))
}

/// The largest push survived (both signs, at the scenario's push time) and the delay margin of
/// `gains` on held-out scenario `s`, both from `s` without its push.
fn push_and_delay_margins(
    setup: &CostSetup,
    settings: &RobustSettings,
    s: &Scenario,
    gains: &[f64; 5],
) -> (f64, f64) {
    let dur = settings.margin_duration_s;
    let calm = Scenario {
        push_deg_s: 0.0,
        ..*s
    };
    rayon::join(
        || {
            max_push(
                setup,
                &calm,
                s.push_time_s,
                settings.margin_push_limit_deg_s,
                gains,
                dur,
            )
        },
        || delay_margin_ms(setup, settings, &calm, gains),
    )
}

/// The mean power reversals per second over `runs`: the held-out chatter.
fn mean_reversals_per_s(runs: &[ScenarioOutcome]) -> f64 {
    runs.iter().map(|r| r.reversals_per_s).sum::<f64>() / runs.len().max(1) as f64
}

/// The worst push and the smallest delay margin over the scenarios' `(push, delay)` searches.
fn worst_of(searched: &[(f64, f64)]) -> (f64, f64) {
    searched
        .iter()
        .fold((f64::INFINITY, f64::INFINITY), |(p, d), s| {
            (p.min(s.0), d.min(s.1))
        })
}

/// The held-out figures from the runs as drawn, the scenarios' `(push, delay)` searches, the
/// margins and the battery's bisection.
fn assemble_figures(
    runs: &[ScenarioOutcome],
    searched: &[(f64, f64)],
    m: &Margins,
    min_battery_mv: f64,
) -> HeldOutFigures {
    let (worst_push, delay_margin_ms) = worst_of(searched);
    HeldOutFigures {
        falls: runs.iter().filter(|r| r.fall_s.is_some()).count(),
        worst_max_push_deg_s: worst_push,
        worst_estimate_drift_deg: runs
            .iter()
            .map(|r| r.estimate_drift_deg.abs())
            .fold(0.0, f64::max),
        max_drift_counts_per_min: m.max_drift_counts_per_min,
        min_battery_mv,
        worst_cost: runs
            .iter()
            .map(|r| r.cost)
            .fold(f64::NEG_INFINITY, f64::max),
        worst_push_deg_s: worst_push,
        delay_margin_ms,
        reversals_per_s: mean_reversals_per_s(runs),
        peak_power_pct: runs.iter().map(|r| r.peak_power_pct).fold(0.0, f64::max),
    }
}

/// The lowest battery, mV, at which the nominal robot survives the spread's largest push (both
/// signs, at `margin_push_time_s`): [`HeldOutFigures::min_battery_mv`].
fn min_battery_mv(
    params: &NxtwayParams,
    setup: &CostSetup,
    settings: &RobustSettings,
    gains: &[f64; 5],
) -> f64 {
    let dur = settings.margin_duration_s;
    let push = settings.spread.push_deg_s;
    let nominal = *params;
    let battery_ok = |mv: f64| {
        let mut p = nominal;
        p.battery_mv = mv;
        let base = Scenario::nominal(&p, 0.0);
        survive_pushes(
            setup,
            &base,
            settings.margin_push_time_s,
            &[push],
            gains,
            dur,
        )[0]
    };
    // From the flattest battery that still drives to the nominal one, to within 10 mV.
    let floor_mv = params.pwm_offset_v / params.pwm_scale_v_per_mv;
    let span = (params.battery_mv - floor_mv).max(0.0);
    if battery_ok(floor_mv + 1.0) {
        floor_mv + 1.0
    } else if !battery_ok(params.battery_mv) {
        f64::INFINITY
    } else {
        params.battery_mv - bisect(span, 10.0, |down| battery_ok(params.battery_mv - down))
    }
}

/// The criteria on which `tuned` loses to `lqr` on the held-out set, by name: `falls` (more
/// falls), `worst_push_deg_s` (a smaller worst-case push survived), `delay_margin_ms` (a smaller
/// delay margin), `reversals_per_s` (more chatter); or `no_better` when it loses on none but is
/// better on none either (better: a worst push more than 1 deg/s larger, a delay margin more
/// than a bisection step larger, 1 % less chatter, 1 % more drift survived, a battery 10 mV
/// flatter, or fewer falls). Empty: the swarm's gains are kept.
pub fn failed_criteria(tuned: &HeldOutFigures, lqr: &HeldOutFigures) -> Vec<String> {
    let mut failed = Vec::new();
    if tuned.falls > lqr.falls {
        failed.push("falls");
    }
    if tuned.worst_push_deg_s < lqr.worst_push_deg_s {
        failed.push("worst_push_deg_s");
    }
    if tuned.delay_margin_ms < lqr.delay_margin_ms {
        failed.push("delay_margin_ms");
    }
    if tuned.reversals_per_s > lqr.reversals_per_s {
        failed.push("reversals_per_s");
    }
    let better = tuned.worst_push_deg_s > lqr.worst_push_deg_s + 1.0
        || tuned.delay_margin_ms > lqr.delay_margin_ms + DELAY_MARGIN_STEP_MS
        || tuned.reversals_per_s < lqr.reversals_per_s * 0.99
        || tuned.max_drift_counts_per_min > lqr.max_drift_counts_per_min * 1.01
        || tuned.min_battery_mv < lqr.min_battery_mv - 10.0
        || tuned.falls < lqr.falls;
    if failed.is_empty() && !better {
        failed.push("no_better");
    }
    failed.into_iter().map(String::from).collect()
}

/// Whether the swarm's gains are kept: at least as good as `lqr` on falls, worst-case push,
/// delay margin and chatter, and better on something ([`failed_criteria`] is empty).
pub fn beats(tuned: &HeldOutFigures, lqr: &HeldOutFigures) -> bool {
    failed_criteria(tuned, lqr).is_empty()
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
    /// The held-out check of a robust tune (tuned gains against the LQR baseline).
    pub held_out: Option<HeldOut>,
    /// Whether the best cost never improved after the first sweep (a flat cost: the answer is
    /// the best particle of the initial swarm).
    pub flat_cost: bool,
    /// The loop period the gains were tuned for, ms.
    pub loop_period_ms: f64,
    /// Convergence history (PSO).
    #[serde(skip)]
    pub history: Vec<HistoryPoint>,
    /// Physics steps of 1 ms simulated (swarm, held-out check and margins; see
    /// [`physics_steps_so_far`]).
    pub physics_steps: u64,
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

/// Everything a robot tuning takes, typed: the robot, the LQR design, the `[robot.tune]`
/// settings and the deployed loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotTuneInputs {
    /// The robot.
    pub params: NxtwayParams,
    /// The LQR baseline's weights.
    pub lqr: ServoLqrSettings,
    /// The tuning's settings.
    pub settings: RobustSettings,
    /// The deployed loop the gains must work in.
    pub deployed: DeployedLoop,
}

impl RobotTuneInputs {
    /// The inputs of a robot file, in the loop it deploys.
    pub fn from_robot(config: &RobotConfig) -> RobotTuneInputs {
        RobotTuneInputs {
            params: config.params,
            lqr: config.lqr,
            settings: config.tune,
            deployed: config.deployed,
        }
    }

    /// The seed of the held-out scenarios: `held_out_seed`, or one derived from `seed`.
    pub fn held_out_seed(&self) -> u64 {
        let s = &self.settings;
        s.held_out_seed.unwrap_or(s.seed ^ 0x9e37_79b9_7f4a_7c15)
    }
}

/// Tunes the servo gains of a robot file (see [`tune_with`]) in the loop it deploys.
pub fn tune_robot(
    config: &RobotConfig,
    method: RobotMethod,
    robust: bool,
    observer: &mut impl optim::Observer,
) -> Result<RobotTuneOutcome, RobustError> {
    tune_with(
        &RobotTuneInputs::from_robot(config),
        method,
        robust,
        observer,
    )
}

/// Tunes the servo gains: the LQR design, or the swarm over the nominal scenario (`robust =
/// false`) or over `settings.scenarios` drawn scenarios, every one simulated in the deployed loop
/// (the servo template through [`crate::control::driver`]). Either way the answer is scored on
/// the nominal scenario and the drawn set, and its margins bisected. A robust swarm's gains are
/// then checked against the LQR baseline on `held_out_scenarios` drawn with another seed; if they
/// do not beat it, the result keeps a blend of the two that does ([`HeldOut::blended`]), else
/// the LQR gains ([`HeldOut::kept_lqr`]).
pub fn tune_with(
    inputs: &RobotTuneInputs,
    method: RobotMethod,
    robust: bool,
    observer: &mut impl optim::Observer,
) -> Result<RobotTuneOutcome, RobustError> {
    let started = Instant::now();
    let steps_before = physics_steps_so_far();
    let settings = &inputs.settings;
    let params = &inputs.params;
    let setup = CostSetup::new(&inputs.lqr, settings, &inputs.deployed);
    let lqr: ServoGains = inputs.lqr.design(params)?;
    let lqr_gains = lqr.vector();
    let nominal = [Scenario::nominal(params, settings.nominal_tilt_deg)];
    // Every scenario is drawn here, on one thread, before the swarm runs.
    let drawn = draw_scenarios(params, &settings.spread, settings.scenarios, settings.seed);
    let nominal_problem = RobustProblem::new(setup, &nominal, Aggregate::Mean, 1.0);
    let set_problem = RobustProblem::new(setup, &drawn, settings.aggregate, settings.quantile);
    let (mut gains, evaluations, swarm, history) = match method {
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
    let flat_cost = crate::control::tune::cost_is_flat(&history);
    let held_out = if robust && method == RobotMethod::Pso && settings.held_out_scenarios > 0 {
        let seed = inputs.held_out_seed();
        let unseen = held_out_scenarios(params, settings, seed);
        let (tuned, base) = rayon::join(
            || held_out_figures(params, &setup, settings, &unseen, &gains),
            || held_out_figures(params, &setup, settings, &unseen, &lqr_gains),
        );
        let failed = failed_criteria(&tuned, &base);
        let tuned_beats_lqr = failed.is_empty();
        let swarm_gains = gains;
        let blended = if tuned_beats_lqr {
            None
        } else {
            blend_toward_lqr(&lqr_gains, &swarm_gains, &base, |g| {
                held_out_figures_against(params, &setup, settings, &unseen, g, &base)
            })
        };
        if !tuned_beats_lqr {
            gains = blended.map_or(lqr_gains, |b| b.gains);
        }
        Some(HeldOut {
            scenarios: unseen.len(),
            seed,
            tuned,
            lqr: base,
            tuned_beats_lqr,
            kept_lqr: !tuned_beats_lqr && blended.is_none(),
            failed_criteria: failed,
            swarm_gains,
            blended,
        })
    } else {
        None
    };
    let costs = set_problem.costs(&gains);
    let robust_cost = aggregate(settings.aggregate, settings.quantile, &costs);
    let worst_cost = aggregate(Aggregate::Worst, 1.0, &costs);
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
        margins: margins(params, &setup, settings, &gains),
        evaluations,
        scenarios: drawn.len(),
        seed: settings.seed,
        swarm,
        held_out,
        flat_cost,
        loop_period_ms: inputs.deployed.timing.simulated_period_ms(),
        history,
        physics_steps: physics_steps_so_far() - steps_before,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// The robot of an `nxtway` config as the designs and tuners take it: the physical parameters,
/// the `[robot.lqr]` weights, the `[robot.tune]` settings and the loop the file deploys, all
/// typed. The file's schema and validation are the config layer's; nothing here reads a file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotConfig {
    /// The physical parameters.
    pub params: NxtwayParams,
    /// The servo LQR settings.
    pub lqr: ServoLqrSettings,
    /// The `[robot.tune]` settings of the swarm tuning.
    pub tune: RobustSettings,
    /// The loop the gains run in: `[deploy]`'s period and program settings, `run.overhead_ms`,
    /// the gyro `run --sim` believes in.
    pub deployed: DeployedLoop,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two levels at a time take the same path as one at a time, on monotone and on
    /// non-monotone predicates, in about half the rounds of asking.
    #[test]
    fn bisecting_two_levels_at_a_time_finds_what_bisecting_finds() {
        let predicates: [&dyn Fn(f64) -> bool; 4] = [
            &|x| x <= 118.3,
            &|x| x < 0.2,
            &|_| true,
            // Not monotone: holds below 700 except on (300, 400).
            &|x| x < 700.0 && !(300.0 < x && x < 400.0),
        ];
        for ok in predicates {
            for (limit, tolerance) in [(3000.0, 1.0), (600.0, 0.6), (40.0, 0.5), (1.0, 2.0)] {
                let one = bisect(limit, tolerance, ok);
                let mut asked = 0;
                let two = bisect_two_levels(limit, tolerance, |xs| {
                    asked += 1;
                    xs.iter().map(|x| ok(*x)).collect()
                });
                assert_eq!(
                    one.to_bits(),
                    two.to_bits(),
                    "limit {limit}, tol {tolerance}"
                );
                // About half the rounds of asking.
                let levels = (limit / tolerance).log2().ceil().max(0.0) as usize;
                assert!(
                    asked <= 1 + levels.div_ceil(2),
                    "{asked} rounds for {levels} levels"
                );
            }
        }
    }

    #[test]
    fn fall_costs_more_than_upright_and_more_when_earlier() {
        let p = NxtwayParams::nxtway_gs();
        // The NXTway-GS loop: 4 ms, 1 ms of overhead, fall detection after 1 s at full power,
        // HTWay's EMA weight, a quiet gyro.
        let deployed = DeployedLoop {
            timing: LoopTiming {
                period_ms: 4,
                overhead_ms: 1.0,
                fall_time_ms: 1000,
            },
            program: ProgramSettings {
                gyro_ema_weight: 0.0005,
                motor_sign: 1.0,
                wheel_diameter_mm: 80.0,
                power_per_deg_s: 1.0 / 9.0,
            },
            gyro: GyroParams {
                offset_counts: 600.0,
                noise_std_counts: 0.2,
                drift_counts_per_min: 0.0,
                counts_per_deg_s: 1.0,
            },
        };
        let setup = CostSetup::new(&Default::default(), &RobustSettings::default(), &deployed);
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

    #[test]
    fn quantile_is_the_order_statistic() {
        let costs = [5.0, 1.0, 4.0, 2.0, 3.0, 10.0, 6.0, 7.0, 9.0, 8.0];
        assert_eq!(aggregate(Aggregate::Quantile, 0.9, &costs), 9.0);
        assert_eq!(aggregate(Aggregate::Quantile, 1.0, &costs), 10.0);
        assert_eq!(aggregate(Aggregate::Quantile, 0.05, &costs), 1.0);
        assert_eq!(aggregate(Aggregate::Worst, 0.5, &costs), 10.0);
        assert_eq!(aggregate(Aggregate::Mean, 0.5, &costs), 5.5);
    }
}
