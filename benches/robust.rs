//! Speed of the robust tune on `data/nxtway-gs.toml`, the main job on a robot file: every
//! evaluation runs the servo template through the one closed-loop driver on every scenario.
//!
//! - `scenario`: one 4 s scenario in the deployed loop (4000 physics steps of 1 ms, RK4).
//! - `robust_tune`: a test-sized `tune --robust` (200 evaluations × 8 scenarios, 4 held-out
//!   scenarios, 5 s margin runs), swarm, held-out check and margins included.
//!
//! - `lanes`: the same scenario for 8 particles at once in the lanes kernel
//!   (`control::robust::lanes`, what the swarm runs), bit for bit the scalar driver's outcomes.
//! - `seed_kernel`: the seed's laned kernel on one sweep of 156 particles (the unit: one
//!   particle advanced one 0.1 ms Euler step), in the same run for comparison with the
//!   NXTway-GS driver's ns per 1 ms physics step (`scenario`: criterion's elements/s are
//!   physics steps there, particle-steps here).
//!
//! Run on 1 and 2 threads with `RAYON_NUM_THREADS=1 cargo bench --bench robust`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use nxtbal::config::Config;
use nxtbal::control::cost::{evaluate_batch, Cost};
use nxtbal::control::robust::lanes::{run_lanes, LANES};
use nxtbal::control::robust::RobotConfig;
use nxtbal::control::robust::{
    draw_scenarios, run_scenario, tune_with, CostSetup, RobotMethod, RobotTuneInputs, Scenario,
};
use nxtbal::control::servo::LqrDesign;
use nxtbal::model::{Gains, SimSetup};
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml"));
    let config = Config::load(path, &[]).expect("data/nxtway-gs.toml loads");
    let robot = RobotConfig::from_config(&config).expect("an nxtway file");
    let mut inputs = RobotTuneInputs::from_robot(&robot);
    let s = &mut inputs.settings;
    s.evaluations = 200;
    s.scenarios = 8;
    s.held_out_scenarios = 4;
    s.margin_duration_s = 5.0;
    s.margin_push_limit_deg_s = 1000.0;
    let setup = CostSetup::new(&inputs.lqr, &inputs.settings, &inputs.deployed);
    let lqr = inputs.lqr.design(&inputs.params).unwrap().vector();
    let scenario = draw_scenarios(&inputs.params, &inputs.settings.spread, 1, 1)[0];
    let steps = (inputs.settings.duration_s * 1000.0).round() as u64;

    let mut g = c.benchmark_group("scenario");
    g.throughput(Throughput::Elements(steps));
    g.bench_function("servo_4s", |b| {
        b.iter(|| run_scenario(&setup, &scenario, black_box(&lqr), 4.0))
    });
    // The same robot without the timing errors (delay, jitter, overruns) a scenario draws.
    let plain = Scenario {
        timing: Default::default(),
        ..scenario
    };
    g.bench_function("servo_4s_no_timing_error", |b| {
        b.iter(|| run_scenario(&setup, &plain, black_box(&lqr), 4.0))
    });
    g.finish();

    // The same scenario for a batch of particles in the lanes kernel: criterion's elements are
    // physics steps here too (one lane advanced 1 ms), for ns per physics step beside the scalar
    // driver's.
    let batch: [[f64; 5]; LANES] =
        std::array::from_fn(|i| lqr.map(|g| g * (0.9 + 0.025 * i as f64)));
    let mut g = c.benchmark_group("lanes");
    g.throughput(Throughput::Elements(steps * LANES as u64));
    g.bench_function("servo_4s_8_particles", |b| {
        b.iter(|| run_lanes(&setup, &scenario, black_box(&batch), 4.0))
    });
    g.finish();

    let seed = Config::seed();
    let seed_setup = SimSetup::from_config(&seed);
    let seed_cost = Cost::from_config(&seed);
    let swarm: Vec<Gains> = (0..156)
        .map(|i| {
            let f = i as f64 / 155.0;
            Gains::state_feedback(25000.0 * f, 1000.0 * (1.0 - f))
        })
        .collect();
    let mut out = vec![0.0; swarm.len()];
    let mut g = c.benchmark_group("seed_kernel");
    g.throughput(Throughput::Elements(
        seed_setup.steps() as u64 * swarm.len() as u64,
    ));
    g.bench_function("sweep_156_particle_steps", |b| {
        b.iter(|| evaluate_batch(&seed_setup, &seed_cost, black_box(&swarm), &mut out))
    });
    g.finish();

    let mut g = c.benchmark_group("robust_tune");
    g.sample_size(10);
    // The swarm's share of the physics steps (the bisections add their own).
    g.throughput(Throughput::Elements(
        inputs.settings.evaluations * inputs.settings.scenarios as u64 * steps,
    ));
    g.bench_function("200x8", |b| {
        b.iter(|| tune_with(black_box(&inputs), RobotMethod::Pso, true, &mut ()).unwrap())
    });
    g.finish();
}

criterion_group!(robust, benches);
criterion_main!(robust);
