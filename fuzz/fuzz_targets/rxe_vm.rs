//! The `.rxe` loader, then a bounded run of what loads on the headless VM: an error or a
//! program that runs at most `MAX_INSTRUCTIONS` (plus one frame) without panicking.
#![no_main]

use libfuzzer_sys::fuzz_target;
use nxtbal::vm::io::{HeadlessIo, HeadlessSettings};
use nxtbal::vm::rxe::Program;
use nxtbal::vm::{Vm, VmSettings};
use std::sync::Arc;

const MAX_INSTRUCTIONS: u64 = 20_000;
const MAX_MS: u32 = 200;

fuzz_target!(|data: &[u8]| {
    let Ok(program) = Program::load(data) else {
        return;
    };
    let settings = VmSettings::default();
    let cheapest = settings
        .costs
        .costs_us
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let per_frame = (settings.costs.frame_budget_us() / cheapest).ceil() as u64 + 1;
    let mut vm = Vm::new(
        Arc::new(program),
        HeadlessIo::new(HeadlessSettings::default()),
        settings,
    );
    vm.run_bounded(MAX_MS, MAX_INSTRUCTIONS);
    assert!(vm.instructions() <= MAX_INSTRUCTIONS + per_frame);
    assert!(vm.elapsed_ms() <= MAX_MS);
});
