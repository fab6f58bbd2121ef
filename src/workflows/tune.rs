//! The seed's `tune` workflow: finds state-feedback gains for the seed's model by the method
//! `[tune]` names (the particle swarm with Pedersen's parameters, Ziegler–Nichols, pole placement
//! or LQR).

use crate::config::Config;
use crate::control::cost::{evaluate, Cost};
use crate::control::design::{lqr, place_ackermann, ziegler_nichols};
use crate::control::tune::{Method, SeedProblem, TuneError, TuneOutcome};
use crate::model::{Gains, SimSetup};
use crate::optim::pedersen::{self, TableRow};
use crate::optim::{self, Algorithm, SwarmSettings};
use nalgebra::{DMatrix, DVector};
use std::time::Instant;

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
            let problem = SeedProblem::new(setup, cost);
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
