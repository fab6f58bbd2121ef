//! Speed of the tuner's hot path, in particle-steps (one particle advanced one integration step).
//!
//! - `one_run`: a single 10 s run of the seed's model (100 000 Euler steps), logged and as a cost.
//! - `swarm`: one sweep of Pedersen's 2-dim/4000 swarm (156 particles), evaluated in parallel.
//! - `tune`: the whole seed tune (4000 evaluations), as `nxtbal tune` runs it.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use nxtbal::config::Config;
use nxtbal::control::cost::{evaluate, evaluate_batch, Cost};
use nxtbal::model::{simulate, Gains, SimSetup};
use nxtbal::workflows::tune::tune;
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let config = Config::seed();
    let setup = SimSetup::from_config(&config);
    let cost = Cost::from_config(&config);
    let steps = setup.steps() as u64;
    let seed_gains = Gains::state_feedback(19800.0, 630.0);

    let mut g = c.benchmark_group("one_run");
    g.throughput(Throughput::Elements(steps));
    g.bench_function("simulate_logged", |b| {
        b.iter(|| simulate(&setup, black_box(seed_gains)))
    });
    g.bench_function("cost_final_abs", |b| {
        b.iter(|| evaluate(&setup, &cost, black_box(seed_gains)))
    });
    g.finish();

    // A swarm-like spread of gains: stable, unstable and saturating ones.
    let swarm: Vec<Gains> = (0..156)
        .map(|i| {
            let f = i as f64 / 155.0;
            Gains::state_feedback(25000.0 * f, 1000.0 * (1.0 - f))
        })
        .collect();
    let mut out = vec![0.0; swarm.len()];
    let mut g = c.benchmark_group("swarm");
    g.throughput(Throughput::Elements(steps * swarm.len() as u64));
    g.bench_function("sweep_156_final_abs", |b| {
        b.iter(|| evaluate_batch(&setup, &cost, black_box(&swarm), &mut out))
    });
    g.finish();

    let mut g = c.benchmark_group("tune");
    g.sample_size(10);
    g.throughput(Throughput::Elements(steps * config.tune.evaluations));
    g.bench_function("seed_pso_4000", |b| {
        b.iter(|| tune(black_box(&config), &mut ()).unwrap())
    });
    g.finish();
}

criterion_group!(group, benches);
criterion_main!(group);
