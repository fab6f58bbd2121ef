//! Speed of the NXT bytecode VM: the servo balancing template (compiled by nbc 1.2.1.r4, the
//! fixture `tests/vm/fixtures/servo.rxe`) run headless for 10 simulated seconds, calibration
//! and balance loop included. Throughput is in simulated milliseconds: criterion's
//! "elements/s" divided by 1000 is the real-time factor on one core.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use nxtbal::vm::io::{HeadlessIo, HeadlessSettings};
use nxtbal::vm::rxe::Program;
use nxtbal::vm::{Status, Vm, VmSettings};
use std::sync::Arc;

const SIM_MS: u32 = 10_000;

fn benches(c: &mut Criterion) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/vm/fixtures/servo.rxe");
    let program = Arc::new(Program::load(&std::fs::read(path).unwrap()).unwrap());
    let mut world = HeadlessSettings::default();
    world.sensors[3].raw = 600;
    let mut g = c.benchmark_group("vm");
    g.sample_size(10);
    g.throughput(Throughput::Elements(SIM_MS as u64));
    g.bench_function("servo_10s", |b| {
        b.iter(|| {
            let mut vm = Vm::new(
                program.clone(),
                HeadlessIo::new(world.clone()),
                VmSettings::default(),
            );
            vm.run_ms(SIM_MS);
            assert_eq!(*vm.status(), Status::Running);
            vm.instructions()
        })
    });
    g.finish();
}

criterion_group!(vm, benches);
criterion_main!(vm);
