//! A blend's held-out check (issue 17): the blends of the swarm's gains toward LQR's are tried
//! only to be kept if they pass every criterion, so their check stops as soon as they are sure
//! to fail one. The reference is the full check (`held_out_figures`) with `failed_criteria`.
//!
//! `physics_steps_so_far` counts the whole process, so this binary holds one test.

mod common;

use common::shipped_robot;
use nxtbal::control::robust::{
    failed_criteria, held_out_figures, held_out_figures_against, held_out_scenarios,
    physics_steps_so_far, CostSetup, RobotConfig, RobotTuneInputs,
};
use nxtbal::control::servo::LqrDesign;

fn robot() -> RobotConfig {
    let mut c = shipped_robot();
    let t = &mut c.tune;
    t.held_out_scenarios = 4;
    t.margin_duration_s = 4.0;
    t.margin_push_limit_deg_s = 600.0;
    c
}

/// A blend's held-out check stops once the blend is sure to lose to LQR: for LQR's gains scaled
/// by 0.1 to 2.1, `held_out_figures_against` is `None` exactly when the full
/// figures fail a criterion that can only get worse as more scenarios are searched (falls,
/// chatter, worst push, delay margin), and otherwise the full figures to the bit, on one and two
/// threads, with the same physics steps on both.
#[test]
fn a_blend_s_held_out_check_stops_only_when_it_is_sure_to_lose() {
    let config = robot();
    let settings = &config.tune;
    let setup = CostSetup::from_robot(&config);
    let inputs = RobotTuneInputs::from_robot(&config);
    let unseen = held_out_scenarios(&config.params, settings, inputs.held_out_seed());
    let lqr = config.lqr.design(&config.params).unwrap().vector();
    let base = held_out_figures(&config.params, &setup, settings, &unseen, &lqr);
    let mut stopped = 0;
    let mut steps = Vec::new();
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let mut steps_here = Vec::new();
        for scale in [0.1, 0.6, 0.9, 1.0, 1.2, 2.1] {
            let gains = lqr.map(|g| g * scale);
            let full = pool
                .install(|| held_out_figures(&config.params, &setup, settings, &unseen, &gains));
            let before = physics_steps_so_far();
            let quick = pool.install(|| {
                held_out_figures_against(&config.params, &setup, settings, &unseen, &gains, &base)
            });
            steps_here.push(physics_steps_so_far() - before);
            let failed = failed_criteria(&full, &base);
            let sure_to_lose = failed.iter().any(|c| c != "no_better");
            match quick {
                None => {
                    assert!(sure_to_lose, "scale {scale}: stopped, but {failed:?}");
                    stopped += 1;
                }
                Some(figures) => {
                    assert!(!sure_to_lose, "scale {scale}: not stopped, but {failed:?}");
                    assert_eq!(figures, full, "scale {scale}, {threads} threads");
                }
            }
        }
        steps.push(steps_here);
    }
    // Some gains lose and some do not, so both branches ran.
    assert!(stopped > 0 && stopped < 12, "stopped {stopped} of 12");
    assert_eq!(steps[0], steps[1]);
}
