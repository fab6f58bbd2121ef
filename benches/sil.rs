//! Speed of software in the loop: the servo template as nbc compiled it
//! (`tests/vm/fixtures/servo.rxe`) on the virtual brick's VM, standing in the NXTway-GS robot
//! (`virtual.world = "robot"`), 10 simulated seconds after the start (calibration and balance
//! loop included). Throughput is in simulated milliseconds: criterion's "elements/s" divided by
//! 1000 is the real-time factor on one core.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use nxtbal::config::{Config, TemplateKind};
use nxtbal::virtual_brick::Firmware;

const SIM_MS: u64 = 10_000;

fn benches(c: &mut Criterion) {
    let rxe = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/vm/fixtures/servo.rxe"
    ))
    .unwrap();
    let config = Config::load(
        std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml")),
        &[
            "virtual.world=\"robot\"".into(),
            // The fixture's own loop period and motor mount.
            "deploy.loop_period_ms=10".into(),
            "deploy.motor_sign=-1".into(),
        ],
    )
    .unwrap();
    let mut start = vec![0x80, 0x00];
    start.extend(b"nxtbal.rxe");
    start.resize(22, 0);
    let mut g = c.benchmark_group("sil");
    g.sample_size(10);
    g.throughput(Throughput::Elements(SIM_MS));
    g.bench_function("servo_robot_10s", |b| {
        b.iter(|| {
            let mut fw = Firmware::from_config(&config);
            nxtbal::workflows::world::apply(&mut fw, &config, TemplateKind::Servo, None).unwrap();
            fw.flash_mut().put("nxtbal.rxe", &rxe).unwrap();
            fw.handle(&start);
            fw.advance_to(SIM_MS as f64 / 1000.0);
            let state = fw.robot_state().unwrap();
            assert!(state.released_at_s.is_some() && state.fell_at_s.is_none());
            state.rms_pitch_deg
        })
    });
    g.finish();
}

criterion_group!(sil, benches);
criterion_main!(sil);
