//! Speed of `nxtbal identify` on a 20 s flight record at 4 ms (5000 loops): the servo program
//! through the one closed-loop driver on a robot unlike the file's (body mass +20 %, centre of
//! mass +15 %, motor inertia ×2, output delay +2 ms, two pushes), fitted from the file's
//! defaults, every whole-ms delay from 0 to the loop period included.
//!
//! Run with `cargo bench --bench identify`.

use criterion::{criterion_group, criterion_main, Criterion};
use nxtbal::analysis::identify::{identify, FlightSample, IdentifySetup};
use nxtbal::config::Config;
use nxtbal::control::deployed::ProgramSettings;
use nxtbal::control::driver::{self, Disturbances, DriveSetup, LoopTiming, Plant, Push};
use nxtbal::control::robust::RobotConfig;
use nxtbal::control::servo::LqrDesign;
use nxtbal::model::gyro::GyroParams;
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/data/nxtway-gs.toml"));
    let config = Config::load(path, &[]).expect("data/nxtway-gs.toml loads");
    let robot = RobotConfig::from_config(&config).expect("an nxtway file");
    let belief = robot.params;
    let gains = robot.lqr.design(&belief).unwrap().vector();
    let mut truth = belief;
    truth.body_mass_kg *= 1.2;
    truth.com_to_axle_m = Some(belief.com_to_axle() * 1.15);
    truth.motor_inertia_kg_m2 *= 2.0;
    let mut samples = Vec::new();
    driver::drive_with_pushes(
        &Plant::Nxtway(truth),
        &nxtbal::control::program::ProgramGains::Servo(gains),
        &ProgramSettings::from_deploy(&config.deploy, config.wheel_diameter_mm()),
        &Disturbances {
            initial_pitch_deg: 1.0,
            push: None,
            gyro: GyroParams::for_run(&config).0,
            gyro_seed: 7,
            offset_shift_counts: 0.3,
        },
        &[
            Push {
                at_s: 6.0,
                pitch_rate_deg_s: 20.0,
            },
            Push {
                at_s: 13.0,
                pitch_rate_deg_s: -20.0,
            },
        ],
        &DriveSetup {
            timing: LoopTiming {
                period_ms: config.deploy.loop_period_ms,
                overhead_ms: config.run.overhead_ms + 2.0,
                fall_time_ms: config.deploy.fall_time_ms,
            },
            duration_s: 20.0,
            fall_angle_deg: 30.0,
        },
        &mut |l| {
            samples.push(FlightSample {
                tick_ms: (l.t_s * 1000.0).round() as i64,
                gyro_raw: f64::from(l.gyro_raw),
                enc_left_deg: l.encoder_deg as f64,
                enc_right_deg: l.encoder_deg as f64,
                power: f64::from(l.output.power),
                battery_mv: truth.battery_mv,
                pitch_deg: l.output.angle_est_deg,
                pitch_rate_deg_s: l.output.rate_est_deg_s,
                gyro_offset_counts: l.output.offset_counts,
                balancing: true,
            })
        },
    );
    let setup = IdentifySetup {
        motor_sign: f64::from(config.deploy.motor_sign),
        max_delay_ms: 2 * config.deploy.loop_period_ms,
        ..IdentifySetup::default()
    };
    let mut g = c.benchmark_group("identify");
    g.sample_size(10);
    g.bench_function("flight_20s_4ms", |b| {
        b.iter(|| identify(black_box(&samples), &belief, config.run.overhead_ms, &setup).unwrap())
    });
    g.finish();
}

criterion_group!(identify_benches, benches);
criterion_main!(identify_benches);
