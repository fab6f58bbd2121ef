//! A particle swarm optimiser with SwarmOps semantics, and its MOL variant.
//!
//! Per particle and move, two scalars `rP, rG ~ U(0,1)` are drawn (one, `rG`, for MOL), and
//! `v <- omega v + phi_p rP (p - x) + phi_g rG (g - x)`; denormals are flushed, `v` is clamped to
//! `[-d, d]` (d = the width of the bounds, or of the init range when unbounded) and `x <- x + v`,
//! clipped to the bounds when there are any. Negative coefficients are allowed, as Pedersen's sets
//! need.
//!
//! Moves are synchronous per sweep (as SwarmOps' parallel PSO): all particles of a sweep move,
//! the whole sweep is evaluated at once by [`Problem::evaluate`] (which may run in parallel), and
//! then the bests are updated in particle order. All random draws happen on one thread in a fixed
//! order, so a seed gives bit-identical results whatever the thread count.
//!
//! MOL drops the personal best; since `g` only changes between sweeps, moving every particle once
//! per sweep is equivalent to Pedersen's random pick order.

pub mod pedersen;

pub use pedersen::SwarmParams;
use rand_xoshiro::rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

/// A problem the swarm minimises.
pub trait Problem: Sync {
    /// Number of parameters.
    fn dim(&self) -> usize;
    /// Costs of `out.len()` points stored row by row in `xs` (`out.len() * dim()` values).
    /// Lower is better; NaN is treated as +inf.
    fn evaluate(&self, xs: &[f64], out: &mut [f64]);
    /// As [`Problem::evaluate`], told for each point the cost it must beat to change anything
    /// (`bounds[i]` for point `i`: the swarm compares the cost only with it). Where the cost of
    /// point `i` is sure to be above `bounds[i]`, `out[i]` may be any value above `bounds[i]`
    /// instead of the cost (the work can stop early); where it is not, `out[i]` is the cost. The
    /// default evaluates every point in full.
    fn evaluate_bounded(&self, xs: &[f64], bounds: &[f64], out: &mut [f64]) {
        let _ = bounds;
        self.evaluate(xs, out);
    }
}

/// A [`Problem`] from a function of one point, evaluated point by point on rayon's pool.
pub struct FnProblem<F> {
    dim: usize,
    f: F,
}

impl<F: Fn(&[f64]) -> f64 + Sync> FnProblem<F> {
    /// Wraps `f` over `dim` parameters.
    pub fn new(dim: usize, f: F) -> FnProblem<F> {
        FnProblem { dim, f }
    }
}

impl<F: Fn(&[f64]) -> f64 + Sync> Problem for FnProblem<F> {
    fn dim(&self) -> usize {
        self.dim
    }
    fn evaluate(&self, xs: &[f64], out: &mut [f64]) {
        use rayon::prelude::*;
        out.par_iter_mut()
            .zip(xs.par_chunks(self.dim))
            .for_each(|(o, x)| *o = (self.f)(x));
    }
}

/// Which swarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Algorithm {
    /// Particle swarm optimisation.
    Pso,
    /// Many Optimizing Liaisons (no personal best).
    Mol,
}

/// Settings of one optimisation.
#[derive(Debug, Clone, PartialEq)]
pub struct SwarmSettings {
    /// PSO or MOL.
    pub algorithm: Algorithm,
    /// Swarm parameters.
    pub params: SwarmParams,
    /// Evaluation budget, counting the initial swarm.
    pub evaluations: u64,
    /// Lower corner of the initial swarm.
    pub init_min: Vec<f64>,
    /// Upper corner of the initial swarm.
    pub init_max: Vec<f64>,
    /// Optional search bounds `(lower, upper)`.
    pub bounds: Option<(Vec<f64>, Vec<f64>)>,
    /// Stop when the best cost is at or below this.
    pub target_cost: Option<f64>,
    /// Seed of the random stream.
    pub seed: u64,
}

/// Settings the swarm cannot run with.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SwarmError {
    /// A vector's length differs from the problem's dimension.
    #[error("{what} has {got} entries but the problem has {dim} parameters")]
    Dimension {
        /// Which setting.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The problem's dimension.
        dim: usize,
    },
    /// A setting out of range.
    #[error("{what} = {value} is invalid: {rule}")]
    Invalid {
        /// Which setting.
        what: &'static str,
        /// The value.
        value: String,
        /// The rule.
        rule: &'static str,
    },
}

/// Why the swarm stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Termination {
    /// The evaluation budget is spent.
    Budget,
    /// The best cost reached the target.
    TargetCost,
}

/// The best cost after a number of evaluations.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct HistoryPoint {
    /// Sweep number (0 = the initial swarm).
    pub iteration: usize,
    /// Evaluations so far.
    pub evaluations: u64,
    /// Best cost so far.
    pub best_cost: f64,
}

/// The outcome of an optimisation.
#[derive(Debug, Clone, PartialEq)]
pub struct SwarmResult {
    /// The best point found.
    pub best: Vec<f64>,
    /// Its cost.
    pub best_cost: f64,
    /// Evaluations made.
    pub evaluations: u64,
    /// Best cost after each sweep.
    pub history: Vec<HistoryPoint>,
    /// Why it stopped.
    pub termination: Termination,
}

/// Hears about progress after every sweep.
pub trait Observer {
    /// Called after the initial swarm and after every sweep.
    fn on_iter(&mut self, point: &HistoryPoint, budget: u64);
}

impl Observer for () {
    fn on_iter(&mut self, _: &HistoryPoint, _: u64) {}
}

impl<F: FnMut(&HistoryPoint, u64)> Observer for F {
    fn on_iter(&mut self, point: &HistoryPoint, budget: u64) {
        self(point, budget)
    }
}

/// Uniform in [0, 1) from the top 53 bits.
#[inline]
fn uniform(rng: &mut Xoshiro256PlusPlus) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

fn nan_worst(c: f64) -> f64 {
    if c.is_nan() {
        f64::INFINITY
    } else {
        c
    }
}

impl SwarmSettings {
    fn check(&self, dim: usize) -> Result<(), SwarmError> {
        let dim_check = |what, v: &Vec<f64>| {
            if v.len() == dim {
                Ok(())
            } else {
                Err(SwarmError::Dimension {
                    what,
                    got: v.len(),
                    dim,
                })
            }
        };
        dim_check("init_min", &self.init_min)?;
        dim_check("init_max", &self.init_max)?;
        if let Some((lo, hi)) = &self.bounds {
            dim_check("bounds_min", lo)?;
            dim_check("bounds_max", hi)?;
            if lo
                .iter()
                .zip(hi)
                .any(|(l, h)| !l.is_finite() || !h.is_finite() || h <= l)
            {
                return Err(SwarmError::Invalid {
                    what: "bounds",
                    value: format!("{lo:?}..{hi:?}"),
                    rule: "each lower bound must be finite and below its upper bound",
                });
            }
        }
        if self
            .init_min
            .iter()
            .zip(&self.init_max)
            .any(|(l, h)| !l.is_finite() || !h.is_finite() || h <= l)
        {
            return Err(SwarmError::Invalid {
                what: "init range",
                value: format!("{:?}..{:?}", self.init_min, self.init_max),
                rule: "each lower corner must be finite and below its upper corner",
            });
        }
        if self.params.swarm_size == 0 {
            return Err(SwarmError::Invalid {
                what: "swarm_size",
                value: "0".into(),
                rule: "must be at least 1",
            });
        }
        let p = &self.params;
        if ![p.omega, p.phi_p, p.phi_g].iter().all(|v| v.is_finite()) {
            return Err(SwarmError::Invalid {
                what: "swarm coefficients",
                value: format!("{p:?}"),
                rule: "omega, phi_p and phi_g must be finite",
            });
        }
        if self.evaluations == 0 {
            return Err(SwarmError::Invalid {
                what: "evaluations",
                value: "0".into(),
                rule: "must be at least 1",
            });
        }
        Ok(())
    }
}

/// Minimises `problem` with a seeded swarm.
pub fn minimize(
    problem: &impl Problem,
    settings: &SwarmSettings,
    observer: &mut impl Observer,
) -> Result<SwarmResult, SwarmError> {
    let n = problem.dim();
    settings.check(n)?;
    let params = settings.params;
    let s = params.swarm_size;
    let budget = settings.evaluations;
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(settings.seed);

    let (lo_init, hi_init) = (&settings.init_min, &settings.init_max);
    let d: Vec<f64> = match &settings.bounds {
        Some((lo, hi)) => lo.iter().zip(hi).map(|(l, h)| (h - l).abs()).collect(),
        None => lo_init
            .iter()
            .zip(hi_init)
            .map(|(l, h)| (h - l).abs())
            .collect(),
    };

    let mut x = vec![0.0; s * n];
    let mut v = vec![0.0; s * n];
    for i in 0..s {
        for j in 0..n {
            x[i * n + j] = lo_init[j] + uniform(&mut rng) * (hi_init[j] - lo_init[j]);
        }
        for j in 0..n {
            v[i * n + j] = -d[j] + uniform(&mut rng) * 2.0 * d[j];
        }
    }
    if let Some((lo, hi)) = &settings.bounds {
        clip(&mut x, n, lo, hi);
    }

    // The initial swarm (all of it, or as much as the budget allows).
    let first = s.min(budget as usize);
    let mut f = vec![0.0; s];
    problem.evaluate(&x[..first * n], &mut f[..first]);
    let mut evaluations = first as u64;
    let mut p = x.clone();
    let mut fp: Vec<f64> = f.iter().map(|c| nan_worst(*c)).collect();
    for c in &mut fp[first..] {
        *c = f64::INFINITY;
    }
    let mut best_i = 0;
    for i in 1..first {
        if fp[i] < fp[best_i] {
            best_i = i;
        }
    }
    let mut g = p[best_i * n..(best_i + 1) * n].to_vec();
    let mut fg = fp[best_i];

    let mut history = vec![HistoryPoint {
        iteration: 0,
        evaluations,
        best_cost: fg,
    }];
    observer.on_iter(&history[0], budget);
    let reached = |fg: f64| settings.target_cost.is_some_and(|t| fg <= t);

    let mut to_beat = vec![f64::INFINITY; s];
    let mut iteration = 0;
    while evaluations < budget && !reached(fg) {
        iteration += 1;
        let m = s.min((budget - evaluations) as usize);
        for i in 0..m {
            let (rp, rg) = match settings.algorithm {
                Algorithm::Pso => (uniform(&mut rng), uniform(&mut rng)),
                Algorithm::Mol => (0.0, uniform(&mut rng)),
            };
            for j in 0..n {
                let k = i * n + j;
                let mut vk = params.omega * v[k] + params.phi_g * rg * (g[j] - x[k]);
                if settings.algorithm == Algorithm::Pso {
                    vk += params.phi_p * rp * (p[k] - x[k]);
                }
                if vk.abs() < f64::MIN_POSITIVE {
                    vk = 0.0;
                }
                vk = vk.max(-d[j]).min(d[j]);
                v[k] = vk;
                x[k] += vk;
            }
        }
        if let Some((lo, hi)) = &settings.bounds {
            clip(&mut x[..m * n], n, lo, hi);
        }
        // A cost only counts if it beats what it is compared with: PSO's personal best (which is
        // never below the swarm's), MOL's swarm best. Nothing else reads it (the history holds
        // the swarm's best), so a cost sure to be above its bound need not be known exactly.
        for (i, b) in to_beat[..m].iter_mut().enumerate() {
            *b = match settings.algorithm {
                Algorithm::Pso => fp[i],
                Algorithm::Mol => fg,
            };
        }
        problem.evaluate_bounded(&x[..m * n], &to_beat[..m], &mut f[..m]);
        evaluations += m as u64;
        for i in 0..m {
            let fi = nan_worst(f[i]);
            let xi = &x[i * n..(i + 1) * n];
            if settings.algorithm == Algorithm::Pso && fi < fp[i] {
                p[i * n..(i + 1) * n].copy_from_slice(xi);
                fp[i] = fi;
            }
            if fi < fg {
                g.copy_from_slice(xi);
                fg = fi;
            }
        }
        let point = HistoryPoint {
            iteration,
            evaluations,
            best_cost: fg,
        };
        observer.on_iter(&point, budget);
        history.push(point);
    }
    Ok(SwarmResult {
        best: g,
        best_cost: fg,
        evaluations,
        history,
        termination: if reached(fg) {
            Termination::TargetCost
        } else {
            Termination::Budget
        },
    })
}

fn clip(x: &mut [f64], n: usize, lo: &[f64], hi: &[f64]) {
    for row in x.chunks_mut(n) {
        for j in 0..n {
            row[j] = row[j].max(lo[j]).min(hi[j]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(algorithm: Algorithm, params: SwarmParams, evaluations: u64) -> SwarmSettings {
        SwarmSettings {
            algorithm,
            params,
            evaluations,
            init_min: vec![-5.0, -5.0],
            init_max: vec![10.0, 10.0],
            bounds: None,
            target_cost: None,
            seed: 7,
        }
    }

    fn rosenbrock(x: &[f64]) -> f64 {
        100.0 * (x[1] - x[0] * x[0]).powi(2) + (1.0 - x[0]).powi(2)
    }

    #[test]
    fn finds_the_minimum_of_a_shifted_sphere() {
        let problem = FnProblem::new(2, |x: &[f64]| (x[0] - 3.0).powi(2) + (x[1] + 1.0).powi(2));
        let row = pedersen::choose(pedersen::PSO_TABLE, 2, 4000, pedersen::Variant::A);
        let r = minimize(
            &problem,
            &settings(Algorithm::Pso, row.params, 4000),
            &mut (),
        )
        .unwrap();
        assert_eq!(r.evaluations, 4000);
        assert!(
            (r.best[0] - 3.0).abs() < 1e-4 && (r.best[1] + 1.0).abs() < 1e-4,
            "{r:?}"
        );
        let costs: Vec<f64> = r.history.iter().map(|h| h.best_cost).collect();
        assert!(
            costs.windows(2).all(|w| w[1] <= w[0]),
            "history never worsens"
        );
    }

    #[test]
    fn mol_and_pso_solve_rosenbrock_with_negative_coefficients() {
        // Pedersen's 2-dim/4000 B set has a negative omega.
        let problem = FnProblem::new(2, rosenbrock);
        for (alg, table) in [
            (Algorithm::Pso, pedersen::PSO_TABLE),
            (Algorithm::Mol, pedersen::MOL_TABLE),
        ] {
            let row = pedersen::choose(table, 2, 4000, pedersen::Variant::B);
            let mut s = settings(alg, row.params, 20_000);
            s.params.swarm_size = row.params.swarm_size;
            let r = minimize(&problem, &s, &mut ()).unwrap();
            assert!(r.best_cost < 1e-3, "{alg:?}: {r:?}");
        }
    }

    #[test]
    fn bounds_clip_and_target_stops() {
        // The minimum (3, -1) lies outside the bounds; the answer is the nearest corner.
        let problem = FnProblem::new(2, |x: &[f64]| (x[0] - 3.0).powi(2) + (x[1] + 1.0).powi(2));
        let row = pedersen::choose(pedersen::PSO_TABLE, 2, 4000, pedersen::Variant::A);
        let mut s = settings(Algorithm::Pso, row.params, 4000);
        s.init_min = vec![0.0, 0.0];
        s.init_max = vec![1.0, 1.0];
        s.bounds = Some((vec![0.0, 0.0], vec![1.0, 1.0]));
        let r = minimize(&problem, &s, &mut ()).unwrap();
        assert_eq!(r.best, vec![1.0, 0.0]);
        s.bounds = None;
        s.target_cost = Some(0.5);
        let r = minimize(&problem, &s, &mut ()).unwrap();
        assert_eq!(r.termination, Termination::TargetCost);
        assert!(r.best_cost <= 0.5 && r.evaluations < 4000);
    }

    #[test]
    fn invalid_settings_are_errors() {
        let problem = FnProblem::new(2, rosenbrock);
        let row = pedersen::choose(pedersen::PSO_TABLE, 2, 400, pedersen::Variant::A);
        let mut s = settings(Algorithm::Pso, row.params, 400);
        s.init_max = vec![1.0];
        assert!(matches!(
            minimize(&problem, &s, &mut ()),
            Err(SwarmError::Dimension {
                what: "init_max",
                ..
            })
        ));
        let mut s = settings(Algorithm::Pso, row.params, 400);
        s.init_max = vec![-10.0, 10.0];
        assert!(minimize(&problem, &s, &mut ()).is_err());
        let mut s = settings(Algorithm::Pso, row.params, 400);
        s.params.swarm_size = 0;
        assert!(minimize(&problem, &s, &mut ()).is_err());
    }

    /// Rosenbrock that answers any point whose cost is above its bound with a value further
    /// above it (as a problem that stops such evaluations early may).
    struct Truncated;

    impl Problem for Truncated {
        fn dim(&self) -> usize {
            2
        }
        fn evaluate(&self, xs: &[f64], out: &mut [f64]) {
            for (o, x) in out.iter_mut().zip(xs.chunks(2)) {
                *o = rosenbrock(x);
            }
        }
        fn evaluate_bounded(&self, xs: &[f64], bounds: &[f64], out: &mut [f64]) {
            self.evaluate(xs, out);
            for (o, b) in out.iter_mut().zip(bounds) {
                if *o > *b {
                    *o = 2.0 * *b + 1.0;
                }
            }
        }
    }

    #[test]
    fn a_cost_above_its_bound_may_be_any_value_above_it() {
        let plain = FnProblem::new(2, rosenbrock);
        for (alg, table) in [
            (Algorithm::Pso, pedersen::PSO_TABLE),
            (Algorithm::Mol, pedersen::MOL_TABLE),
        ] {
            let row = pedersen::choose(table, 2, 4000, pedersen::Variant::A);
            let s = settings(alg, row.params, 4000);
            let exact = minimize(&plain, &s, &mut ()).unwrap();
            let truncated = minimize(&Truncated, &s, &mut ()).unwrap();
            assert_eq!(exact, truncated, "{alg:?}");
        }
    }

    #[test]
    fn nan_costs_rank_worst() {
        let problem = FnProblem::new(2, |x: &[f64]| {
            if x[0] > 0.0 {
                f64::NAN
            } else {
                x[0] * x[0] + x[1] * x[1]
            }
        });
        let row = pedersen::choose(pedersen::PSO_TABLE, 2, 4000, pedersen::Variant::A);
        let r = minimize(
            &problem,
            &settings(Algorithm::Pso, row.params, 4000),
            &mut (),
        )
        .unwrap();
        assert!(r.best_cost.is_finite() && r.best[0] <= 0.0);
    }
}
