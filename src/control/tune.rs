//! The `tune` workflow: finds state-feedback gains for the seed's model by the configured method.

use super::cost::{evaluate, evaluate_batch, Cost};
use super::design::{lqr, place_ackermann, ziegler_nichols, DesignError, Pid};
use crate::config::{Config, CostKind, Method};
use crate::model::{Gains, SimSetup};
use crate::optim::pedersen::{self, TableRow};
use crate::optim::{
    self, Algorithm, HistoryPoint, Problem, SwarmError, SwarmSettings, Termination,
};
use nalgebra::{DMatrix, DVector};
use std::time::Instant;

/// A tuning that could not run.
#[derive(Debug, thiserror::Error)]
pub enum TuneError {
    /// The swarm's settings were rejected.
    #[error(transparent)]
    Swarm(#[from] SwarmError),
    /// A classical design failed.
    #[error(transparent)]
    Design(#[from] DesignError),
}

/// Whether a swarm's best cost never improved after its first sweep (a flat cost: the answer is
/// the best particle of the initial swarm, one of many equally good ones).
pub fn cost_is_flat(history: &[HistoryPoint]) -> bool {
    history.len() > 1
        && history
            .iter()
            .all(|h| h.best_cost.to_bits() == history[0].best_cost.to_bits())
}

/// What a tuning found.
#[derive(Debug, Clone, PartialEq)]
pub struct TuneOutcome {
    /// The method used.
    pub method: Method,
    /// The cost minimised (or reported).
    pub cost_kind: CostKind,
    /// The gains.
    pub gains: Gains,
    /// Their cost.
    pub cost: f64,
    /// Cost evaluations made (1 for the classical designs, which evaluate their answer once).
    pub evaluations: u64,
    /// Wall-clock time, s.
    pub wall_s: f64,
    /// The swarm's parameter row and effective parameters (PSO and MOL).
    pub swarm: Option<(TableRow, optim::SwarmParams)>,
    /// Convergence history (PSO and MOL).
    pub history: Vec<HistoryPoint>,
    /// Why the swarm stopped (PSO and MOL).
    pub termination: Option<Termination>,
    /// The PID gains (Ziegler–Nichols).
    pub pid: Option<Pid>,
    /// The Riccati solution P, row by row (LQR); x0'Px0 is the optimal quadratic cost.
    pub riccati: Option<[f64; 4]>,
}

/// The seed's tuning problem: the cost of gains `[K1, K2]` on the configured simulation.
pub struct SeedProblem {
    setup: SimSetup,
    cost: Cost,
}

impl SeedProblem {
    /// The problem a config describes.
    pub fn from_config(config: &Config) -> SeedProblem {
        SeedProblem {
            setup: SimSetup::from_config(config),
            cost: Cost::from_config(config),
        }
    }
}

impl Problem for SeedProblem {
    fn dim(&self) -> usize {
        2
    }
    fn evaluate(&self, xs: &[f64], out: &mut [f64]) {
        let gains: Vec<Gains> = xs
            .chunks_exact(2)
            .map(|k| Gains::state_feedback(k[0], k[1]))
            .collect();
        evaluate_batch(&self.setup, &self.cost, &gains, out);
    }
}

/// Swarm settings from the `[tune]` section.
pub fn swarm_settings(config: &Config, algorithm: Algorithm) -> (TableRow, SwarmSettings) {
    let t = &config.tune;
    let table = match algorithm {
        Algorithm::Pso => pedersen::PSO_TABLE,
        Algorithm::Mol => pedersen::MOL_TABLE,
    };
    let row = pedersen::choose(table, 2, t.evaluations, t.variant);
    let mut params = row.params;
    if let Some(s) = t.swarm_size {
        params.swarm_size = s;
    }
    let settings = SwarmSettings {
        algorithm,
        params,
        evaluations: t.evaluations,
        init_min: t.init_min.clone(),
        init_max: t.init_max.clone(),
        bounds: t.bounds_min.clone().zip(t.bounds_max.clone()),
        target_cost: t.target_cost,
        seed: t.seed,
    };
    (row, settings)
}

/// Runs the configured method. `observer` hears the swarm's progress.
pub fn tune(
    config: &Config,
    observer: &mut impl optim::Observer,
) -> Result<TuneOutcome, TuneError> {
    let started = Instant::now();
    let setup = SimSetup::from_config(config);
    let cost = Cost::from_config(config);
    let t = &config.tune;
    let mut outcome = TuneOutcome {
        method: t.method,
        cost_kind: t.cost,
        gains: Gains::default(),
        cost: f64::INFINITY,
        evaluations: 1,
        wall_s: 0.0,
        swarm: None,
        history: Vec::new(),
        termination: None,
        pid: None,
        riccati: None,
    };
    let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, setup.plant.a21, 0.0]);
    let b = DVector::from_vec(vec![0.0, setup.plant.b2]);
    match t.method {
        Method::Pso | Method::Mol => {
            let algorithm = if t.method == Method::Pso {
                Algorithm::Pso
            } else {
                Algorithm::Mol
            };
            let (row, settings) = swarm_settings(config, algorithm);
            let problem = SeedProblem { setup, cost };
            let result = optim::minimize(&problem, &settings, observer)?;
            outcome.gains = Gains::state_feedback(result.best[0], result.best[1]);
            outcome.cost = result.best_cost;
            outcome.evaluations = result.evaluations;
            outcome.swarm = Some((row, settings.params));
            outcome.history = result.history;
            outcome.termination = Some(result.termination);
        }
        Method::Zn => {
            let pid = ziegler_nichols(t.zn.rule, t.zn.ultimate_gain, t.zn.ultimate_period_s);
            outcome.gains = Gains {
                k1: pid.kp,
                k2: pid.kd,
                ki: pid.ki,
            };
            outcome.pid = Some(pid);
        }
        Method::Place => {
            let k = place_ackermann(&a, &b, &t.place.poles)?;
            outcome.gains = Gains::state_feedback(k[0], k[1]);
        }
        Method::Lqr => {
            let q = DMatrix::from_diagonal(&DVector::from_vec(t.lqr.q.clone()));
            let r = DMatrix::from_element(1, 1, t.lqr.r);
            let bm = DMatrix::from_column_slice(2, 1, b.as_slice());
            let (k, p) = lqr(&a, &bm, &q, &r)?;
            outcome.gains = Gains::state_feedback(k[(0, 0)], k[(0, 1)]);
            outcome.riccati = Some([p[(0, 0)], p[(0, 1)], p[(1, 0)], p[(1, 1)]]);
        }
    }
    if !matches!(t.method, Method::Pso | Method::Mol) {
        outcome.cost = evaluate(&setup, &cost, outcome.gains);
    }
    outcome.wall_s = started.elapsed().as_secs_f64();
    Ok(outcome)
}

/// Closed-loop poles of the linear (unsaturated) loop `A - B K`, as `[re, im]` pairs.
pub fn closed_loop_poles(setup: &SimSetup, gains: Gains) -> [[f64; 2]; 2] {
    // s^2 + b2 K2 s + (b2 K1 - a21) = 0
    let p = setup.plant;
    let (c1, c0) = (p.b2 * gains.k2, p.b2 * gains.k1 - p.a21);
    let disc = c1 * c1 / 4.0 - c0;
    if disc >= 0.0 {
        let r = disc.sqrt();
        [[-c1 / 2.0 - r, 0.0], [-c1 / 2.0 + r, 0.0]]
    } else {
        let i = (-disc).sqrt();
        [[-c1 / 2.0, i], [-c1 / 2.0, -i]]
    }
}
