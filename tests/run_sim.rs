//! `run --sim` on the seed's robot: the deployed loop against independent expectations.

use nxtbal::config::Config;
use nxtbal::model::{Gains, SeedPlant};
use nxtbal::workflows::run::sim::{run_sim, RunSimOptions};

fn options(config: &Config, gains: Gains, duration_s: f64) -> RunSimOptions {
    RunSimOptions {
        gains,
        duration_s,
        settings: config.run.clone(),
        push_at_s: None,
        held: false,
    }
}

#[test]
fn without_control_it_falls_when_the_pendulum_equation_says() {
    let mut config = Config::seed();
    config.virtual_brick.gyro.noise_std_counts = 0.0;
    config.virtual_brick.gyro.drift_counts_per_min = 0.0;
    let report = run_sim(
        &config,
        &options(&config, Gains::default(), 10.0),
        &mut |_| {},
    );
    assert!(!report.stayed_up);
    // From rest at theta0, theta'' = a21 sin(theta): t = ∫ dθ / sqrt(2 a21 (cos θ0 − cos θ)),
    // integrated here by the midpoint rule after the substitution θ = θ0 cosh(s) near the start.
    let a21 = SeedPlant::from_config(&config).a21;
    let (th0, thf) = (
        config.run.initial_pitch_deg.to_radians(),
        config.run.fall_angle_deg.to_radians(),
    );
    let n = 200_000;
    let (s_max, mut t) = ((thf / th0).acosh(), 0.0);
    for i in 0..n {
        let s = (i as f64 + 0.5) * s_max / n as f64;
        let th = th0 * s.cosh();
        let dth_ds = th0 * s.sinh();
        t += dth_ds / (2.0 * a21 * (th0.cos() - th.cos())).sqrt() * s_max / n as f64;
    }
    let fell = report.fell_at_s.unwrap();
    assert!(
        (fell - t).abs() < 0.02 * t,
        "fell at {fell} s, the pendulum equation says {t} s"
    );
}

#[test]
fn held_upright_with_drift_the_estimate_walks_off_as_the_integrated_drift() {
    let mut config = Config::seed();
    // run --sim simulates the gyro the file believes in ([gyro], as measured).
    config.gyro = Some(nxtbal::config::MeasuredGyro {
        offset_counts: Some(600.0),
        noise_std_counts: Some(0.6),
        drift_counts_per_min: Some(6.0),
    });
    config.deploy.gyro_ema_weight = 0.0;
    // The deployed program stops the motors after fall_time_ms at full power, which the seed's
    // gains reach at once; held by hand, keep it running for the whole run.
    config.deploy.fall_time_ms = 60_000;
    let mut opts = options(&config, Gains::state_feedback(19800.0, 630.0), 20.0);
    opts.held = true;
    let mut last = None;
    let report = run_sim(&config, &opts, &mut |s| last = Some(*s));
    // Calibrated over the 0.5 s before the start, the offset estimate is the offset at 0.25 s; the
    // error rate then grows as r (0.25 + t), so the angle error is r (0.25 t + t^2 / 2), r in
    // counts/s = deg/s.
    let r = 6.0 / 60.0;
    let t = last.unwrap().t_s;
    let expected = r * (0.25 * t + t * t / 2.0);
    assert!(report.stayed_up, "held");
    assert!(
        (report.angle_drift_deg - expected).abs() < 0.1 * expected,
        "{} vs {expected}",
        report.angle_drift_deg
    );
    // The blog: held in the air, the wheels "slowly accelerate to full speed in some direction".
    assert!(
        report.final_wheel_speed_deg_s.abs() > 800.0,
        "{}",
        report.final_wheel_speed_deg_s
    );
    assert!(report.verdict.contains("drift"), "{}", report.verdict);
}

#[test]
fn the_seeds_gains_on_the_seeds_robot_are_jerky_then_lost() {
    let config = Config::seed();
    let report = run_sim(
        &config,
        &options(&config, Gains::state_feedback(19800.0, 630.0), 20.0),
        &mut |_| {},
    );
    assert!(!report.stayed_up, "{report:?}");
    assert!(report.saturated_fraction > 0.5, "bang-bang: {report:?}");
    assert!(report.verdict.contains("jerky"), "{}", report.verdict);
}

#[test]
fn run_sim_believes_the_measured_gyro_never_the_virtual_brick_one() {
    let mut config = Config::seed();
    // The virtual brick's own gyro (its truth) drifts wildly; run --sim must not see it.
    config.virtual_brick.gyro.drift_counts_per_min = 30.0;
    config.virtual_brick.gyro.offset_counts = 612.0;
    config.deploy.gyro_ema_weight = 0.0;
    config.deploy.fall_time_ms = 60_000; // held: the program's fall detection stays out of it
    let mut opts = options(&config, Gains::state_feedback(19800.0, 630.0), 20.0);
    opts.held = true;
    let still = run_sim(&config, &opts, &mut |_| {});
    assert!(
        still.gyro_source.starts_with("a typical HiTechnic gyro"),
        "{}",
        still.gyro_source
    );
    // The typical gyro drifts 1 count/min: over 20 s at most a few degrees of integrated angle.
    assert!(still.angle_drift_deg.abs() < 5.0, "{still:?}");
    config.gyro = Some(nxtbal::config::MeasuredGyro {
        drift_counts_per_min: Some(6.0),
        ..Default::default()
    });
    let measured = run_sim(&config, &opts, &mut |_| {});
    assert!(measured.gyro_source.starts_with("[gyro] as measured"));
    assert!(measured.angle_drift_deg > 15.0, "{measured:?}");
}
