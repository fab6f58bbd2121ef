//! Cost functions over a simulated run, evaluated in batches for the tuner.
//!
//! Every cost is finite or `+inf`: a run that goes non-finite, or (for the settling time) never
//! settles, ranks worst and never produces NaN.

use crate::model::sim::{run_lanes, Lanes, Observer, Signals};
use crate::model::{Gains, SimSetup};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Runs simulated side by side in one batch on CPUs with AVX-512 (32 registers of 8 doubles).
pub const WIDE_LANES: usize = 32;
/// Runs simulated side by side in one batch elsewhere (fewer registers: more lanes would spill).
pub const LANES: usize = 16;

/// The batch width for this CPU. The cost of a particle does not depend on it.
pub fn lanes_for_this_cpu() -> usize {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        return WIDE_LANES;
    }
    LANES
}

/// A cost with its weights, ready to evaluate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cost {
    /// Which cost.
    pub kind: CostKind,
    /// Q's diagonal for `quadratic`.
    pub q: [f64; 2],
    /// R for `quadratic`.
    pub r: f64,
}

/// Makes any NaN or infinity rank worst.
#[inline]
pub fn rank_safe(cost: f64) -> f64 {
    if cost.is_finite() {
        cost
    } else {
        f64::INFINITY
    }
}

/// The cost of one gain set.
pub fn evaluate(setup: &SimSetup, cost: &Cost, gains: Gains) -> f64 {
    let mut out = [0.0];
    evaluate_batch(setup, cost, &[gains], &mut out);
    out[0]
}

/// Costs of many gain sets, in parallel on rayon's pool. `out[i]` is the cost of `gains[i]`; the
/// result does not depend on the number of threads.
pub fn evaluate_batch(setup: &SimSetup, cost: &Cost, gains: &[Gains], out: &mut [f64]) {
    assert_eq!(gains.len(), out.len(), "one output per gain set");
    if gains.len() == 1 {
        // One run: no point padding it to a full batch.
        return evaluate_chunk::<1>(setup, cost, gains, out);
    }
    let lanes = lanes_for_this_cpu();
    let chunks = out.par_chunks_mut(lanes).zip(gains.par_chunks(lanes));
    if lanes == WIDE_LANES {
        chunks.for_each(|(o, g)| evaluate_chunk::<WIDE_LANES>(setup, cost, g, o));
    } else {
        chunks.for_each(|(o, g)| evaluate_chunk::<LANES>(setup, cost, g, o));
    }
}

fn evaluate_chunk<const L: usize>(setup: &SimSetup, cost: &Cost, gains: &[Gains], out: &mut [f64]) {
    // Pad a short chunk with copies of its last member; the padding's costs are dropped.
    let mut lanes = [gains[gains.len() - 1]; L];
    lanes[..gains.len()].copy_from_slice(gains);
    let costs = match cost.kind {
        CostKind::FinalAbs => run(setup, &lanes, FinalAbs { last: [0.0; L] }),
        CostKind::Ise => run(
            setup,
            &lanes,
            Integral {
                acc: [0.0; L],
                f: |_t, th, _om, _u| th * th,
            },
        ),
        CostKind::Itae => run(
            setup,
            &lanes,
            Integral {
                acc: [0.0; L],
                f: |t, th: f64, _om, _u| t * th.abs(),
            },
        ),
        CostKind::Quadratic => {
            let (q1, q2, r) = (cost.q[0], cost.q[1], cost.r);
            run(
                setup,
                &lanes,
                Integral {
                    acc: [0.0; L],
                    f: move |_t, th, om, u| q1 * th * th + q2 * om * om + r * u * u,
                },
            )
        }
        CostKind::SettlingTime => run(setup, &lanes, Settling::new(setup.logs + 1)),
    };
    for (o, c) in out.iter_mut().zip(costs) {
        *o = rank_safe(c);
    }
}

trait Finish<const L: usize>: Observer<L> {
    fn finish(self, setup: &SimSetup) -> [f64; L];
}

fn run<const L: usize, O: Finish<L>>(setup: &SimSetup, gains: &[Gains; L], mut obs: O) -> [f64; L] {
    run_lanes::<L, O>(setup, gains, &mut obs);
    obs.finish(setup)
}

/// |theta| at the last logged sample (the seed's `abs(simout.Data(501,1))`).
struct FinalAbs<const L: usize> {
    last: [f64; L],
}

impl<const L: usize> Observer<L> for FinalAbs<L> {
    const WANTS_STEPS: bool = false;
    fn step(&mut self, _: f64, _: f64, _: &Lanes<L>, _: &Signals<L>) {}
    fn log(&mut self, _: usize, _: f64, s: &Lanes<L>, _: &Signals<L>) {
        self.last = s.theta.map(f64::abs);
    }
}

impl<const L: usize> Finish<L> for FinalAbs<L> {
    fn finish(self, _: &SimSetup) -> [f64; L] {
        self.last
    }
}

/// A trapezoid integral over every integration step of `f(t, theta, theta_dot, u)`.
struct Integral<const L: usize, F> {
    acc: [f64; L],
    f: F,
}

impl<const L: usize, F: Fn(f64, f64, f64, f64) -> f64> Observer<L> for Integral<L, F> {
    const WANTS_STEPS: bool = true;
    #[inline(always)]
    fn step(&mut self, t: f64, w: f64, s: &Lanes<L>, sig: &Signals<L>) {
        for i in 0..L {
            self.acc[i] += w * (self.f)(t, s.theta[i], s.theta_dot[i], sig.u[i]);
        }
    }
    fn log(&mut self, _: usize, _: f64, _: &Lanes<L>, _: &Signals<L>) {}
}

impl<const L: usize, F: Fn(f64, f64, f64, f64) -> f64> Finish<L> for Integral<L, F> {
    fn finish(self, _: &SimSetup) -> [f64; L] {
        self.acc
    }
}

/// Settling time as MATLAB's stepinfo defines it, on the logged theta.
struct Settling<const L: usize> {
    theta: Vec<[f64; L]>,
}

impl<const L: usize> Settling<L> {
    fn new(samples: usize) -> Settling<L> {
        Settling {
            theta: Vec::with_capacity(samples),
        }
    }
}

impl<const L: usize> Observer<L> for Settling<L> {
    const WANTS_STEPS: bool = false;
    fn step(&mut self, _: f64, _: f64, _: &Lanes<L>, _: &Signals<L>) {}
    fn log(&mut self, _: usize, _: f64, s: &Lanes<L>, _: &Signals<L>) {
        self.theta.push(s.theta);
    }
}

impl<const L: usize> Finish<L> for Settling<L> {
    fn finish(self, setup: &SimSetup) -> [f64; L] {
        let period = setup.log_period_s();
        std::array::from_fn(|lane| {
            let y: Vec<f64> = self.theta.iter().map(|row| row[lane]).collect();
            settling_time(&y, period).unwrap_or(f64::INFINITY)
        })
    }
}

/// Settling time of a sampled response `y` (sample `k` at `k·period_s`), MATLAB stepinfo style:
/// the first time after which `|y - y_final|` stays within 2 % of its peak. `y_final` is the last
/// sample. Returns `None` when the response is not finite or has not converged (its last sample is
/// no smaller than its first, or the error is still outside the band one sample before the end).
pub fn settling_time(y: &[f64], period_s: f64) -> Option<f64> {
    let (first, last) = (*y.first()?, *y.last()?);
    if y.iter().any(|v| !v.is_finite()) {
        return None;
    }
    if first != 0.0 && last.abs() >= first.abs() {
        return None;
    }
    let peak = y.iter().map(|v| (v - last).abs()).fold(0.0, f64::max);
    if peak == 0.0 {
        return Some(0.0);
    }
    let band = 0.02 * peak;
    let last_outside = y.iter().rposition(|v| (v - last).abs() > band)?;
    if last_outside + 1 >= y.len() - 1 {
        return None;
    }
    Some((last_outside + 1) as f64 * period_s)
}

/// The cost a tuner minimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CostKind {
    /// |theta| at the end of the run (the seed's cost).
    FinalAbs,
    /// Settling time to 2 % of the peak error (MATLAB stepinfo), s.
    SettlingTime,
    /// Integral of theta², rad²·s.
    Ise,
    /// Integral of t·|theta|, rad·s².
    Itae,
    /// Integral of x'Qx + u'Ru with `[tune.lqr]` Q and R.
    Quadratic,
}

impl CostKind {
    /// The name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            CostKind::FinalAbs => "final-abs",
            CostKind::SettlingTime => "settling-time",
            CostKind::Ise => "ise",
            CostKind::Itae => "itae",
            CostKind::Quadratic => "quadratic",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settling_time_of_a_sampled_exponential() {
        // y = e^{-t}: the error to y_final ~ 0 falls below 2 % of its peak (1) at t = ln 50.
        let period = 0.001;
        let y: Vec<f64> = (0..=20_000).map(|k| (-(k as f64) * period).exp()).collect();
        let ts = settling_time(&y, period).unwrap();
        let band_crossing = (50.0f64).ln();
        assert!((ts - band_crossing).abs() < 2.0 * period, "{ts}");
    }

    #[test]
    fn settling_time_rejects_growth_and_nan() {
        let grow: Vec<f64> = (0..100).map(|k| (k as f64 * 0.1).exp()).collect();
        assert_eq!(settling_time(&grow, 0.1), None);
        assert_eq!(settling_time(&[1.0, f64::NAN, 0.0], 0.1), None);
    }

    #[test]
    fn rank_safe_maps_nan_to_infinity() {
        assert_eq!(rank_safe(f64::NAN), f64::INFINITY);
        assert_eq!(rank_safe(f64::NEG_INFINITY), f64::INFINITY);
        assert_eq!(rank_safe(2.0), 2.0);
    }
}
