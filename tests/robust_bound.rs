//! The robust tune's early stop (issue 17): a particle's run on one scenario stops once its cost
//! there is sure to end above the particle's personal best. The reference is the same swarm with
//! every run simulated in full (a problem that ignores the bounds): the tune's gains, history,
//! held-out figures and verdict must be the same bits, on one and two threads, with fewer
//! physics steps simulated.
//!
//! One test per concern; `physics_steps_so_far` counts the whole process, so the test that
//! compares step counts is the only one here that counts any.

mod common;

use common::shipped_robot;
use nxtbal::control::robust::lanes::{run_lanes, run_lanes_bounded, LANES};
use nxtbal::control::robust::{
    draw_scenarios, failed_criteria, held_out_figures, held_out_scenarios, physics_steps_so_far,
    robot_swarm_settings, tune_robot, CostSetup, RobotConfig, RobotMethod, RobotTuneInputs,
    RobustProblem,
};
use nxtbal::control::servo::LqrDesign;
use nxtbal::optim::{self, Problem};

fn robot() -> RobotConfig {
    let mut c = shipped_robot();
    let t = &mut c.tune;
    t.evaluations = 320;
    t.scenarios = 6;
    t.held_out_scenarios = 3;
    t.margin_duration_s = 4.0;
    t.margin_push_limit_deg_s = 600.0;
    c
}

/// The problem with every run in full: it has no `evaluate_bounded` of its own.
struct Unbounded<'a>(&'a RobustProblem);

impl Problem for Unbounded<'_> {
    fn dim(&self) -> usize {
        self.0.dim()
    }
    fn evaluate(&self, xs: &[f64], out: &mut [f64]) {
        self.0.evaluate(xs, out)
    }
}

#[test]
fn the_early_stop_changes_no_bit_of_the_tune_and_saves_steps() {
    let config = robot();
    let inputs = RobotTuneInputs::from_robot(&config);
    let settings = &config.tune;
    let setup = CostSetup::from_robot(&config);
    let drawn = draw_scenarios(
        &config.params,
        &settings.spread,
        settings.scenarios,
        settings.seed,
    );
    let problem = RobustProblem::new(setup, &drawn, settings.aggregate, settings.quantile);
    let lqr = config.lqr.design(&config.params).unwrap().vector();
    let (_, swarm) = robot_swarm_settings(settings, &lqr);
    let bits = |g: &[f64]| g.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    let mut steps = Vec::new();
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let (full, full_steps, bounded, bounded_steps, tuned) = pool.install(|| {
            let before = physics_steps_so_far();
            let full = optim::minimize(&Unbounded(&problem), &swarm, &mut ()).unwrap();
            let full_steps = physics_steps_so_far() - before;
            let before = physics_steps_so_far();
            let bounded = optim::minimize(&problem, &swarm, &mut ()).unwrap();
            let bounded_steps = physics_steps_so_far() - before;
            let tuned = tune_robot(&config, RobotMethod::Pso, true, &mut ()).unwrap();
            (full, full_steps, bounded, bounded_steps, tuned)
        });
        assert_eq!(bits(&full.best), bits(&bounded.best), "{threads} threads");
        assert_eq!(full.best_cost.to_bits(), bounded.best_cost.to_bits());
        assert_eq!(full.history, bounded.history, "{threads} threads");
        assert!(
            bounded_steps < full_steps,
            "{threads} threads: {bounded_steps} steps bounded, {full_steps} in full"
        );
        eprintln!("{threads} threads: {bounded_steps} physics steps bounded, {full_steps} in full");
        steps.push((full_steps, bounded_steps, tuned.physics_steps));
        // The tune (bounded) against the full swarm's answer, checked as the tune checks it.
        assert_eq!(tuned.history, full.history);
        let held = tuned.held_out.clone().unwrap();
        assert_eq!(bits(&held.swarm_gains), bits(&full.best));
        let unseen = held_out_scenarios(&config.params, settings, inputs.held_out_seed());
        let gains = [
            full.best[0],
            full.best[1],
            full.best[2],
            full.best[3],
            full.best[4],
        ];
        let figures =
            pool.install(|| held_out_figures(&config.params, &setup, settings, &unseen, &gains));
        assert_eq!(figures, held.tuned, "{threads} threads");
        assert_eq!(held.failed_criteria, failed_criteria(&figures, &held.lqr));
        let kept = if held.kept_lqr { lqr } else { gains };
        assert_eq!(bits(&tuned.gains()), bits(&kept));
    }
    // The same work on any thread count.
    assert_eq!(steps[0], steps[1]);
}

#[test]
fn a_stopped_lane_s_cost_is_above_its_bound_and_the_others_are_untouched() {
    let config = robot();
    let setup = CostSetup::from_robot(&config);
    let lqr = config.lqr.design(&config.params).unwrap().vector();
    let scenarios = draw_scenarios(&config.params, &config.tune.spread, 6, 5);
    // Gains from none to twice the LQR gain; bounds from 0 to above the fall penalty, and none.
    let gains: [[f64; 5]; LANES] =
        std::array::from_fn(|i| lqr.map(|g| g * 2.0 * i as f64 / LANES as f64));
    let mut stopped = 0;
    for scenario in &scenarios {
        let full = run_lanes(&setup, scenario, &gains, 4.0).unwrap();
        let beat: [f64; LANES] = std::array::from_fn(|i| match i % 4 {
            0 => f64::INFINITY,
            1 => 0.0,
            2 => full[i].cost * 0.5,
            _ => full[i].cost,
        });
        let bounded = run_lanes_bounded(&setup, scenario, &gains, &beat, 4.0).unwrap();
        for i in 0..LANES {
            let (f, b) = (&full[i], &bounded[i]);
            if b.physics_steps == f.physics_steps {
                // Ran to the end (or to its fall): the full run's outcome, bit for bit.
                assert_eq!(f.cost.to_bits(), b.cost.to_bits(), "lane {i}");
                assert_eq!(f.fall_s, b.fall_s);
            } else {
                stopped += 1;
                assert!(b.physics_steps < f.physics_steps, "lane {i}");
                // Stopped only where the full run ends above the bound, with a value above
                // the bound and not above the full run's cost.
                assert!(
                    f.cost > beat[i] && b.cost > beat[i],
                    "lane {i}: {b:?} {f:?}"
                );
                assert!(b.cost <= f.cost * (1.0 + 1e-12), "lane {i}: {b:?} {f:?}");
                assert_eq!(b.fall_s, None);
            }
            if i % 4 == 0 || i % 4 == 3 {
                // No bound, or the run's own cost as its bound: never stopped.
                assert_eq!(b.physics_steps, f.physics_steps, "lane {i}");
            }
        }
    }
    assert!(stopped > 0, "some lanes stop early");
}
