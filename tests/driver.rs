//! The one closed-loop driver against independent expectations: the linearised closed loop, the
//! impulse-momentum balance of a push, and the program's pitch starting from 0.

use nxtbal::control::deployed::ProgramSettings;
use nxtbal::control::driver::{drive, Disturbances, DriveSetup, LoopSample, LoopTiming, Plant};
use nxtbal::control::program::ProgramGains;
use nxtbal::control::servo::{servo_plant, LqrDesign, ServoLqrSettings};
use nxtbal::model::gyro::GyroParams;
use nxtbal::model::nxtway::{FastModel, NxtwayParams};

fn quiet_gyro() -> GyroParams {
    GyroParams {
        offset_counts: 600.0,
        noise_std_counts: 0.0,
        drift_counts_per_min: 0.0,
        counts_per_deg_s: 1.0,
    }
}

fn program() -> ProgramSettings {
    ProgramSettings {
        gyro_ema_weight: 0.0,
        motor_sign: 1.0,
        wheel_diameter_mm: 80.0,
        power_per_deg_s: 1.0 / 9.0,
    }
}

fn run(
    p: &NxtwayParams,
    gains: [f64; 5],
    tilt_deg: f64,
    period_ms: u32,
    overhead_ms: f64,
    duration_s: f64,
) -> Vec<LoopSample> {
    let mut samples = Vec::new();
    drive(
        &Plant::Nxtway(*p),
        &ProgramGains::Servo(gains),
        &program(),
        &Disturbances {
            initial_pitch_deg: tilt_deg,
            push: None,
            gyro: quiet_gyro(),
            gyro_seed: 1,
            offset_shift_counts: 0.0,
        },
        &DriveSetup {
            timing: LoopTiming {
                period_ms,
                overhead_ms,
                fall_time_ms: 60_000,
            },
            duration_s,
            fall_angle_deg: 60.0,
        },
        &mut |s| samples.push(*s),
    );
    samples
}

/// The continuous linear closed loop `[x; z]' = (A_BAR − B_BAR K) [x; z] + B_BAR K b`, where the
/// program's estimates are the truth less `b = [psi0, psi0, 0, 0, 0]` (its pitch integral starts
/// at 0 while the robot starts at psi0, and theta = encoder + psi inherits the same error), by
/// RK4 at 0.1 ms. Returns psi at every ms.
fn linear_reference(p: &NxtwayParams, gains: [f64; 5], psi0: f64, duration_s: f64) -> Vec<f64> {
    let (a, b) = servo_plant(p);
    let k = nalgebra::DMatrix::from_fn(2, 5, |_, j| gains[j]);
    let acl = &a - &b * &k;
    let bias = nalgebra::DVector::from_column_slice(&[psi0, psi0, 0.0, 0.0, 0.0]);
    let forcing = &b * &k * &bias;
    // The integral integrates the estimated theta: z' = theta − psi0.
    let mut forcing = forcing;
    forcing[4] -= psi0;
    let f = |x: &nalgebra::DVector<f64>| &acl * x + &forcing;
    let mut x = nalgebra::DVector::from_column_slice(&[0.0, psi0, 0.0, 0.0, 0.0]);
    let h = 1e-4;
    let mut out = vec![psi0];
    for step in 1..=(duration_s / h).round() as usize {
        let k1 = f(&x);
        let k2 = f(&(&x + &k1 * (h / 2.0)));
        let k3 = f(&(&x + &k2 * (h / 2.0)));
        let k4 = f(&(&x + &k3 * h));
        x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        if step % 10 == 0 {
            out.push(x[1]);
        }
    }
    out
}

#[test]
fn a_fast_ideal_servo_loop_tracks_the_continuous_lqr_closed_loop() {
    let p = NxtwayParams::nxtway_gs();
    let gains = ServoLqrSettings::default().design(&p).unwrap().vector();
    let tilt_deg: f64 = 4.0;
    let reference = linear_reference(&p, gains, tilt_deg.to_radians(), 3.0);
    // A 1 ms loop with no output delay: the closest the deployed loop gets to continuous time.
    let samples = run(&p, gains, tilt_deg, 1, 0.0, 3.0);
    let mut worst: f64 = 0.0;
    for s in &samples {
        let i = (s.t_s * 1000.0).round() as usize;
        worst = worst.max((s.state[1] - reference[i]).abs().to_degrees());
    }
    // The rest is the deployed loop's quantisation (whole gyro counts, whole encoder degrees,
    // whole percent of PWM) and the nonlinear model: within 0.4 deg of a 4 deg start.
    assert!(worst < 0.4, "largest pitch difference {worst} deg");
    // The slow tail: both settle back upright (the integral removes the estimate's bias).
    let last = samples.last().unwrap().state[1].to_degrees();
    assert!(last.abs() < 0.5, "{last}");
}

#[test]
fn the_programs_pitch_starts_at_zero_while_the_robot_is_tilted() {
    let p = NxtwayParams::nxtway_gs();
    let gains = ServoLqrSettings::default().design(&p).unwrap().vector();
    let samples = run(&p, gains, 4.0, 4, 1.0, 0.1);
    let first = samples[0];
    assert!((first.state[1].to_degrees() - 4.0).abs() < 1e-12);
    // At rest the gyro reads the offset: the program's pitch is 0, its error minus the tilt.
    assert_eq!(first.output.angle_est_deg, 0.0);
}

#[test]
fn the_loop_runs_at_the_period_asked_and_the_overhead_delays_the_output() {
    let p = NxtwayParams::nxtway_gs();
    let gains = ServoLqrSettings::default().design(&p).unwrap().vector();
    for period in [4u32, 10] {
        let samples = run(&p, gains, 2.0, period, 1.0, 1.0);
        let dt = samples[1].t_s - samples[0].t_s;
        assert!((dt * 1000.0 - f64::from(period)).abs() < 1e-9, "{dt}");
        assert_eq!(samples.len(), (1000 / period) as usize);
    }
    // A loop slower than the period runs late, as on the brick.
    let t = LoopTiming {
        period_ms: 4,
        overhead_ms: 16.0,
        fall_time_ms: 1000,
    };
    assert_eq!(t.simulated_period_ms(), 16.0);
    assert!(t.runs_late());
}

/// The mass matrix of `[theta, psi]`, written out from the parameters (Yamamoto's Lagrangian).
fn mass_matrix_by_hand(p: &NxtwayParams, psi: f64) -> nalgebra::Matrix2<f64> {
    let (m, r, big_m, jm, n) = (
        p.wheel_mass_kg,
        p.wheel_radius_m,
        p.body_mass_kg,
        p.motor_inertia_kg_m2,
        p.gear_ratio,
    );
    let l = p.body_height_m / 2.0;
    let jw = m * r * r / 2.0;
    let jpsi = big_m * l * l / 3.0;
    let e11 = (2.0 * m + big_m) * r * r + 2.0 * jw + 2.0 * n * n * jm;
    let e12 = big_m * l * r * psi.cos() - 2.0 * n * n * jm;
    let e22 = big_m * l * l + jpsi + 2.0 * n * n * jm;
    nalgebra::Matrix2::new(e11, e12, e12, e22)
}

#[test]
fn a_push_changes_the_velocities_by_the_inverse_mass_matrix_times_the_impulse() {
    let p = NxtwayParams::nxtway_gs();
    let model = FastModel::new(&p);
    for psi in [0.0f64, 0.2, -0.4] {
        let impulse = 0.05; // N s, forward, at the centre of mass
        let dq = model.impulse_velocity_change(psi, impulse);
        let m = mass_matrix_by_hand(&p, psi);
        let l = p.body_height_m / 2.0;
        let jt = nalgebra::Vector2::new(p.wheel_radius_m, l * psi.cos()) * impulse;
        let expected = m.try_inverse().unwrap() * jt;
        for i in 0..2 {
            assert!(
                (dq[i] - expected[i]).abs() < 1e-9 * expected[i].abs().max(1.0),
                "{dq:?} vs {expected}"
            );
        }
        // The floor's impulsive force acts at the contact point, so the angular momentum about
        // it (p_theta + p_psi) changes by the push's moment arm times the impulse.
        let momentum = m * nalgebra::Vector2::new(dq[0], dq[1]);
        let arm = p.wheel_radius_m + l * psi.cos();
        assert!(((momentum[0] + momentum[1]) - arm * impulse).abs() < 1e-12);
        // Sized by the pitch rate: the same direction, scaled.
        let (pushed, dq2) = model.push(psi, 1.0);
        assert!((dq2[1] - 1.0).abs() < 1e-12);
        assert!((dq2[0] - dq[0] / dq[1]).abs() < 1e-9 * dq2[0].abs());
        assert!((pushed - impulse / dq[1]).abs() < 1e-9 * pushed.abs());
    }
    // A forward push turns the wheels forward too.
    assert!(model.impulse_velocity_change(0.0, 1.0)[0] > 0.0);
}
