//! The robust tuner's lanes kernel (`control::robust::lanes`) against the scalar reference, the
//! servo template through the one closed-loop driver (`run_scenario`), run by run: on many
//! random scenarios (training and held-out spreads, delays beyond the training range) and
//! random gains around the LQR design (some of which fall, saturate or stop the program).

mod common;

use common::shipped_robot;
use nxtbal::control::robust::lanes::{
    outcomes, run_lanes, run_lanes_baseline, run_lanes_bounded, LANES,
};
use nxtbal::control::robust::{
    draw_scenarios, held_out_scenarios, run_scenario, CostSetup, RobotConfig, Scenario,
};
use nxtbal::control::servo::LqrDesign;
use rand_xoshiro::rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

fn robot() -> RobotConfig {
    shipped_robot()
}

/// Training and held-out scenarios (the latter wider, a third with delays beyond the training
/// range), and with a push early enough to matter in a 4 s run.
fn scenarios(config: &RobotConfig, count: usize) -> Vec<Scenario> {
    let mut all = draw_scenarios(&config.params, &config.tune.spread, count, 11);
    let mut settings = config.tune;
    settings.held_out_scenarios = count;
    all.extend(held_out_scenarios(&config.params, &settings, 12));
    all
}

/// `LANES` gain sets: the LQR gain, each gain scaled by a draw from [0, 2], and none at all.
fn gains(config: &RobotConfig, rng: &mut Xoshiro256PlusPlus) -> [[f64; 5]; LANES] {
    let lqr = config.lqr.design(&config.params).unwrap().vector();
    std::array::from_fn(|i| match i {
        0 => lqr,
        1 => [0.0; 5],
        _ => lqr.map(|g| g * 2.0 * (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64),
    })
}

#[test]
fn lanes_give_the_scalar_driver_s_outcomes_run_by_run() {
    let config = robot();
    let setup = CostSetup::from_robot(&config);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
    let (mut runs, mut fell, mut stopped) = (0, 0, 0);
    for (k, scenario) in scenarios(&config, 12).iter().enumerate() {
        let batch = gains(&config, &mut rng);
        let lanes = run_lanes(&setup, scenario, &batch, 4.0).expect("the delays fit the queue");
        for (i, g) in batch.iter().enumerate() {
            let scalar = run_scenario(&setup, scenario, g, 4.0);
            // Bit for bit: every float of the outcome, NaN included, prints the same.
            assert_eq!(
                format!("{:?}", lanes[i]),
                format!("{scalar:?}"),
                "scenario {k}, lane {i}, gains {g:?}"
            );
            runs += 1;
            fell += usize::from(scalar.fall_s.is_some());
            stopped += usize::from(scalar.saturated_s > 1.0);
        }
    }
    // The sample covers falls, long saturation and upright runs.
    assert!(fell > 0 && fell < runs, "{fell} of {runs} fell");
    assert!(stopped > 0, "no run saturated for long");
}

#[test]
fn a_batch_s_outcomes_do_not_depend_on_its_width_or_neighbours() {
    let config = robot();
    let setup = CostSetup::from_robot(&config);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(6);
    let scenario = scenarios(&config, 2)[1];
    let batch = gains(&config, &mut rng);
    // Eight at once, then each alone, then in another order: the same bits.
    let together = outcomes(&setup, &scenario, &batch, 4.0);
    for (i, g) in batch.iter().enumerate() {
        let alone = outcomes(&setup, &scenario, std::slice::from_ref(g), 4.0);
        assert_eq!(format!("{:?}", alone[0]), format!("{:?}", together[i]));
    }
    let mut reversed = batch;
    reversed.reverse();
    let back = outcomes(&setup, &scenario, &reversed, 4.0);
    for (i, o) in back.iter().rev().enumerate() {
        assert_eq!(format!("{o:?}"), format!("{:?}", together[i]));
    }
    // The baseline CPU's kernel (no AVX2) gives the same bits as the one dispatched here.
    let baseline = run_lanes_baseline(&setup, &scenario, &batch, 4.0).unwrap();
    for (i, o) in baseline.iter().enumerate() {
        assert_eq!(format!("{o:?}"), format!("{:?}", together[i]));
    }
    let one: [[f64; 5]; 1] = [batch[3]];
    let narrow = run_lanes(&setup, &scenario, &one, 4.0).unwrap();
    let wide = run_lanes(&setup, &scenario, &batch, 4.0).unwrap();
    assert_eq!(format!("{:?}", narrow[0]), format!("{:?}", wide[3]));
}

#[test]
fn the_lanes_left_when_the_others_stop_run_as_the_scalar_driver_does() {
    // All but three lanes stop at the first loop (a bound of 0), so the three go on in
    // narrower batches (16, 8, then 4 lanes): each must still be the scalar driver's run.
    let config = robot();
    let setup = CostSetup::from_robot(&config);
    let lqr = config.lqr.design(&config.params).unwrap().vector();
    let gains: [[f64; 5]; LANES] =
        std::array::from_fn(|i| lqr.map(|g| g * (0.5 + i as f64 / LANES as f64)));
    let kept = [5, 17, LANES - 1];
    let beat: [f64; LANES] = std::array::from_fn(|i| {
        if kept.contains(&i) {
            f64::INFINITY
        } else {
            0.0
        }
    });
    for scenario in &draw_scenarios(&config.params, &config.tune.spread, 4, 9) {
        let bounded = run_lanes_bounded(&setup, scenario, &gains, &beat, 4.0).unwrap();
        for (i, b) in bounded.iter().enumerate() {
            if kept.contains(&i) {
                assert_eq!(
                    *b,
                    run_scenario(&setup, scenario, &gains[i], 4.0),
                    "lane {i}"
                );
            } else {
                assert!(b.cost > 0.0 && b.physics_steps < 10, "lane {i}: {b:?}");
            }
        }
    }
}

/// The push bisections' lanes (`run_pushes`): one gain set, each lane its own push at the
/// scenario's push time, is the scalar driver on the scenario with that push, bit for bit: no
/// push, small and large pushes both ways (some fall), on training and held-out scenarios, with
/// padding lanes after the live ones.
#[test]
fn pushes_side_by_side_are_the_scalar_driver_s_runs() {
    use nxtbal::control::robust::lanes::run_pushes;
    let config = robot();
    let setup = CostSetup::from_robot(&config);
    let lqr = config.lqr.design(&config.params).unwrap().vector();
    let (mut runs, mut fell) = (0, 0);
    for (k, scenario) in scenarios(&config, 4).iter().enumerate() {
        let pushes = [0.0, 40.0, -40.0, 160.0, -160.0, 900.0, -0.5, 7.0];
        let live = 6 + k % 3;
        let lanes = run_pushes(&setup, scenario, &lqr, &pushes, live, 4.0).expect("fits");
        for i in 0..live {
            let pushed = Scenario {
                push_deg_s: pushes[i],
                ..*scenario
            };
            let scalar = run_scenario(&setup, &pushed, &lqr, 4.0);
            assert_eq!(
                format!("{:?}", lanes[i]),
                format!("{scalar:?}"),
                "scenario {k}, lane {i}, push {}",
                pushes[i]
            );
            runs += 1;
            fell += usize::from(scalar.fall_s.is_some());
        }
    }
    // Both kinds of run were compared.
    assert!(fell > 0 && fell < runs, "{fell} of {runs} fell");
}
