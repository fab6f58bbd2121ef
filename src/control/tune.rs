//! The `tune` workflow: finds state-feedback gains for the seed's model by the configured method.

use super::cost::CostKind;
use super::cost::{evaluate_batch, Cost};
use super::design::{DesignError, Pid};
use crate::model::{Gains, SimSetup};
use crate::optim::pedersen::TableRow;
use crate::optim::{self, HistoryPoint, Problem, SwarmError, Termination};
use serde::{Deserialize, Serialize};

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
    /// The problem of a simulation setup and a cost.
    pub fn new(setup: SimSetup, cost: Cost) -> SeedProblem {
        SeedProblem { setup, cost }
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

/// How gains are found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Particle swarm optimisation (Pedersen's parameters).
    Pso,
    /// Many Optimizing Liaisons (PSO without the personal best).
    Mol,
    /// Ziegler–Nichols from the ultimate gain and period.
    Zn,
    /// Pole placement (Ackermann).
    Place,
    /// Linear-quadratic regulator (continuous Riccati equation).
    Lqr,
}

impl Method {
    /// The name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Method::Pso => "pso",
            Method::Mol => "mol",
            Method::Zn => "zn",
            Method::Place => "place",
            Method::Lqr => "lqr",
        }
    }
}
