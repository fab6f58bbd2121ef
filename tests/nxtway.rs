//! The NXTway-GS model and its servo LQR against the published numbers (control-reference §3):
//! the gain KK, the linearised A and B, the yaw subsystem, small-angle agreement of the nonlinear
//! and linear models, falls, the deployed servo loop (the one closed-loop driver), and the robot
//! config files.

mod common;

use common::{load_robot, parse_robot};
use nxtbal::config::ConfigError;
use nxtbal::control::deployed::ProgramSettings;
use nxtbal::control::driver::{drive, Disturbances, DriveOutcome, DriveSetup, LoopTiming, Plant};
use nxtbal::control::program::ProgramGains;
use nxtbal::control::servo::{
    closed_loop_eigenvalues, servo_lqr, LqrDesign, ServoLqrSettings, NXTWAY_GS_Q, NXTWAY_GS_R,
};
use nxtbal::model::gyro::GyroParams;
use nxtbal::model::nxtway::{
    coefficients, derivatives, is_fallen, linear_model, step, yaw_model, NxtwayParams,
};

fn data(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data")
        .join(name)
}

/// |got - want| within half a unit of the last printed digit of `want` with `decimals` decimals.
fn printed(got: f64, want: f64, decimals: i32) -> bool {
    (got - want).abs() <= 0.5 * 10f64.powi(-decimals) + 1e-12
}

/// Same to `sig` significant figures.
fn sig_figs(got: f64, want: f64, sig: i32) -> bool {
    let exponent = want.abs().log10().floor() as i32;
    printed(got, want, sig - 1 - exponent)
}

#[test]
fn the_published_servo_gain_is_reproduced_to_4_significant_figures() {
    let p = NxtwayParams::nxtway_gs();
    let gains = servo_lqr(&p, &NXTWAY_GS_Q, NXTWAY_GS_R).unwrap();
    // Published for u = -KK [x; ∫theta] (MATLAB / python-control convention), before the 0.85.
    let published = [-0.8351, -34.1896, -1.2935, -2.8141, -0.4472];
    let got = gains.vector();
    for (g, w) in got.iter().zip(published) {
        assert!(sig_figs(*g, w, 4), "KK = {got:?}, published {published:?}");
        // In fact to the printed 4 decimals.
        assert!(printed(*g, w, 4), "KK = {got:?}, published {published:?}");
    }
    // Both motors get the same law: the rows of KK are equal.
    assert_eq!(gains.kk.shape(), (2, 5));
    for j in 0..5 {
        assert!((gains.kk[(0, j)] - gains.kk[(1, j)]).abs() < 1e-9 * gains.kk[(0, j)].abs());
    }
    // The published closed-loop eigenvalues: -241.07, -14.34, -3.39, -0.649 ± 0.667j.
    let eig = closed_loop_eigenvalues(&p, &gains);
    assert_eq!(eig.len(), 5);
    // Each to its printed decimals: (re, im, half a unit of the last printed digit).
    let want = [
        (-241.07, 0.0, 5e-3),
        (-14.34, 0.0, 5e-3),
        (-3.39, 0.0, 5e-3),
        (-0.649, -0.667, 5e-4),
        (-0.649, 0.667, 5e-4),
    ];
    for (e, (re, im, tol)) in eig.iter().zip(want) {
        assert!(
            (e.re - re).abs() <= tol && (e.im - im).abs() <= tol,
            "{eig:?}"
        );
    }
    // The 0.85 scaling is a separate step on the wheel-speed gain only.
    let scaled = gains.clone().with_speed_gain_scale(0.85);
    assert_eq!(scaled.k_f[2], gains.k_f[2] * 0.85);
    assert_eq!(
        [scaled.k_f[0], scaled.k_f[1], scaled.k_f[3]],
        [gains.k_f[0], gains.k_f[1], gains.k_f[3]]
    );
    assert_eq!(scaled.k_i, gains.k_i);
    assert_eq!(scaled.kk, gains.kk);
}

#[test]
fn the_linearised_model_matches_the_published_a_and_b() {
    let p = NxtwayParams::nxtway_gs();
    let c = coefficients(&p);
    assert!(printed(c.alpha, 0.047384, 6), "{}", c.alpha);
    assert!(printed(c.beta, 0.024376, 6), "{}", c.beta);
    assert!(sig_figs(c.e[(0, 0)], 1.124e-3, 4));
    assert!(sig_figs(c.e[(0, 1)], 1.708e-3, 4));
    assert!(sig_figs(c.e[(1, 1)], 4.1672e-3, 5));
    // I = 1.56225e-3 exactly: the published 1.5623e-3 rounds the half up.
    assert!(sig_figs(c.yaw_i, 1.5623e-3, 5), "{}", c.yaw_i);
    assert!(sig_figs(c.yaw_j, 0.14930, 5), "{}", c.yaw_j);
    assert!(sig_figs(c.yaw_k, 0.082922, 5), "{}", c.yaw_k);

    let (a, b) = linear_model(&p);
    assert_eq!(a.shape(), (4, 4));
    assert_eq!(b.shape(), (4, 2));
    let a_top = [[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    let a_bottom = [
        [0.0, -409.718, -162.127, 162.127],
        [0.0, 269.627, 78.150, -78.150],
    ];
    let b_bottom = [[157.580, 157.580], [-75.958, -75.958]];
    for i in 0..2 {
        for j in 0..4 {
            assert_eq!(a[(i, j)], a_top[i][j]);
            assert!(printed(a[(2 + i, j)], a_bottom[i][j], 3), "A =\n{a}");
        }
        for j in 0..2 {
            assert_eq!(b[(i, j)], 0.0);
            assert!(printed(b[(2 + i, j)], b_bottom[i][j], 3), "B =\n{b}");
        }
    }
    let (a2, b2) = yaw_model(&p);
    assert!(printed(a2[(1, 1)], -95.568, 3), "A2 =\n{a2}");
    assert_eq!((a2[(0, 0)], a2[(0, 1)], a2[(1, 0)]), (0.0, 1.0, 0.0));
    assert!(
        printed(b2[(1, 0)], -53.079, 3) && printed(b2[(1, 1)], 53.079, 3),
        "B2 =\n{b2}"
    );
}

fn linear_rk4(
    a: &nalgebra::DMatrix<f64>,
    b: &nalgebra::DMatrix<f64>,
    x: [f64; 4],
    u: [f64; 2],
    h: f64,
) -> [f64; 4] {
    let f = |x: &[f64; 4]| -> [f64; 4] {
        let mut d = [0.0; 4];
        for (i, di) in d.iter_mut().enumerate() {
            *di = (0..4).map(|j| a[(i, j)] * x[j]).sum::<f64>()
                + (0..2).map(|j| b[(i, j)] * u[j]).sum::<f64>();
        }
        d
    };
    let add =
        |x: &[f64; 4], k: &[f64; 4], s: f64| std::array::from_fn::<f64, 4, _>(|i| x[i] + s * k[i]);
    let k1 = f(&x);
    let k2 = f(&add(&x, &k1, h / 2.0));
    let k3 = f(&add(&x, &k2, h / 2.0));
    let k4 = f(&add(&x, &k3, h));
    std::array::from_fn(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
}

#[test]
fn the_nonlinear_model_agrees_with_the_linear_one_for_small_angles() {
    let p = NxtwayParams::nxtway_gs();
    let (a, b) = linear_model(&p);
    let h = 0.001;
    let u = [0.05, 0.05];
    let mut nl = [0.0, 0.01, 0.0, 0.0];
    let mut lin = nl;
    let mut largest_psi: f64 = 0.0;
    let mut largest_gap: f64 = 0.0;
    for _ in 0..200 {
        nl = step(&p, &nl, u, h);
        lin = linear_rk4(&a, &b, lin, u, h);
        largest_psi = largest_psi.max(lin[1].abs());
        largest_gap = largest_gap
            .max((nl[1] - lin[1]).abs())
            .max((nl[0] - lin[0]).abs() * 0.1);
    }
    // The pitch has moved (the robot is falling), and the two models agree to well under 1 %.
    assert!(largest_psi > 0.015, "psi stayed near 0.01: {largest_psi}");
    assert!(
        largest_gap < 1e-3 * largest_psi,
        "gap {largest_gap} vs psi {largest_psi}"
    );
}

/// The servo template's law with `gains` in the one closed-loop driver, as the program runs it
/// on the brick, on `p` released at `tilt_rad`: a 4 ms loop (NXTway-GS's), the power taking
/// effect `output_delay_ms` after the loop read its sensors, a gyro without noise or drift, no
/// offset EMA, the motors mounted forwards, fallen past 1 rad. Returns the outcome, the largest
/// |power| (%) and the largest |state| over the last second.
fn servo_loop(
    p: &NxtwayParams,
    gains: [f64; 5],
    tilt_rad: f64,
    duration_s: f64,
    output_delay_ms: f64,
) -> (DriveOutcome, i32, [f64; 4]) {
    let (mut peak_power, mut late) = (0, [0.0f64; 4]);
    let outcome = drive(
        &Plant::Nxtway(*p),
        &ProgramGains::Servo(gains),
        &ProgramSettings {
            gyro_ema_weight: 0.0,
            motor_sign: 1.0,
            wheel_diameter_mm: 2000.0 * p.wheel_radius_m,
            power_per_deg_s: 1.0 / 9.0,
        },
        &Disturbances {
            initial_pitch_deg: tilt_rad.to_degrees(),
            push: None,
            gyro: GyroParams {
                offset_counts: 600.0,
                noise_std_counts: 0.0,
                drift_counts_per_min: 0.0,
                counts_per_deg_s: 1.0,
            },
            gyro_seed: 1,
            offset_shift_counts: 0.0,
        },
        &DriveSetup {
            timing: LoopTiming {
                period_ms: 4,
                overhead_ms: output_delay_ms,
                fall_time_ms: 600_000,
            },
            duration_s,
            fall_angle_deg: 1.0f64.to_degrees(),
        },
        &mut |s| {
            peak_power = peak_power.max(s.output.power.abs());
            if s.t_s >= duration_s - 1.0 {
                for (l, x) in late.iter_mut().zip(s.state) {
                    *l = l.max(x.abs());
                }
            }
        },
    );
    (outcome, peak_power, late)
}

/// What the deployed law cannot resolve, against the ideal sampled law of the reference: it sets
/// whole percents of power, one step of which is 1 % of the published full-scale voltage at
/// 8000 mV (0.001089 V/mV x 8000 mV - 0.625 V = 8.087 V), 0.0809 V; a state whose part of the law
/// is less than that, `step / |gain|`, is below its resolution. By the published KK: pitch
/// 0.0809 / 34.1896 = 2.37e-3 rad, pitch rate 0.0809 / 2.8141 = 0.0287 rad/s.
const ONE_POWER_STEP_V: f64 = (0.001089 * 8000.0 - 0.625) / 100.0;

#[test]
fn the_robot_falls_open_loop_from_a_small_tilt() {
    let p = NxtwayParams::nxtway_gs();
    // The servo program with every gain 0 sets no power.
    let (run, peak_power, _) = servo_loop(&p, [0.0; 5], 0.01, 5.0, 0.0);
    assert_eq!(peak_power, 0);
    let fell_at = run.fell_at_s.expect("an unpowered robot falls");
    let psi = run.final_state[1];
    assert!(psi > 1.0, "{run:?}"); // forward, the way it leaned
    assert!(fell_at > 0.1 && fell_at < 5.0, "{run:?}");
    assert!(is_fallen(&run.final_state, 1.0));
    // Without the threshold the pendulum passes π/2: the nonlinear model is not the linear one.
    let mut x = [0.0, 0.01, 0.0, 0.0];
    let mut max_psi: f64 = 0.0;
    for _ in 0..5000 {
        x = step(&p, &x, [0.0, 0.0], 0.001);
        max_psi = max_psi.max(x[1]);
    }
    assert!(max_psi > std::f64::consts::FRAC_PI_2, "{max_psi}");
    assert!(x.iter().all(|v| v.is_finite()));
}

#[test]
fn the_lqr_loop_returns_the_nonlinear_robot_upright_from_0_05_rad() {
    let p = NxtwayParams::nxtway_gs();
    let gains = ServoLqrSettings::default().design(&p).unwrap().vector();
    let (run, peak_power, late) = servo_loop(&p, gains, 0.05, 10.0, 0.0);
    assert!(run.fell_at_s.is_none(), "fell: {run:?}");
    let end = run.final_state;
    // The ideal law's reference: |psi| < 1e-3 rad and |psi_dot| < 1e-2 rad/s at 10 s. Whole
    // percents of power cannot resolve less than one step (ONE_POWER_STEP_V): the loop ends in
    // a small limit cycle, 1.8e-3 rad of pitch at 10 s (2.7e-3 at most over the last second),
    // so each reference widens by the state's one-step resolution.
    let psi_tol = 1e-3 + ONE_POWER_STEP_V / 34.1896;
    let psi_dot_tol = 1e-2 + ONE_POWER_STEP_V / 2.8141;
    assert!(
        end[1].abs() < psi_tol && end[3].abs() < psi_dot_tol,
        "not upright at 10 s: {end:?}"
    );
    assert!(late[1] < psi_tol, "pitch over the last second {late:?}");
    assert!(
        end[0].abs() < 0.05 && end[2].abs() < 0.05,
        "wheels not back: {end:?}"
    );
    assert!(peak_power > 10 && peak_power <= 100, "{peak_power}");
    // With a 4 ms delay in the loop as well (the reference's one period of sensor delay; here
    // the output's, which the loop cannot tell apart), it still recovers: no fall, and nearer
    // upright than it started. The ideal law settled below 1e-3 rad; with the template's
    // wheel-speed filter (its lag on top of the delay) and whole percents the loop rocks in a
    // limit cycle instead, 1.1e-2 rad at 10 s and 2.5e-2 rad at most over the last second.
    let (run, _, late) = servo_loop(&p, gains, 0.05, 10.0, 4.0);
    assert!(run.fell_at_s.is_none(), "fell: {run:?}");
    assert!(late[1] < 0.05, "pitch over the last second {late:?}");
}

#[test]
fn both_robot_files_load_and_design() {
    let gs = load_robot(&data("nxtway-gs.toml")).unwrap();
    let mut published = NxtwayParams::nxtway_gs();
    published.com_to_axle_m = Some(0.072);
    // The file's Jm is the measured-time-constant one; the published 1e-5 is its alternative.
    published.motor_inertia_kg_m2 = 8.8e-4;
    assert_eq!(gs.params, published);
    assert_eq!(gs.lqr, ServoLqrSettings::default());
    let seed = load_robot(&data("simplebalance-full.toml")).unwrap();
    assert_eq!(seed.params.body_mass_kg, 0.652039032);
    assert_eq!(seed.params.com_to_axle(), 0.11125);
    for robot in [gs, seed] {
        let gains = robot.lqr.design(&robot.params).unwrap();
        assert!(closed_loop_eigenvalues(&robot.params, &gains)
            .iter()
            .all(|e| e.re < 0.0));
        // The design balances its own robot in the deployed servo loop.
        let (run, _, _) = servo_loop(&robot.params, gains.vector(), 0.05, 5.0, 0.0);
        assert!(run.fell_at_s.is_none() && run.final_state[1].abs() < 1e-2);
    }
}

fn gs_text() -> String {
    std::fs::read_to_string(data("nxtway-gs.toml")).unwrap()
}

#[test]
fn robot_config_rejects_an_unknown_key_naming_it() {
    let text = gs_text().replace(
        "wheel_mass_kg = 0.03",
        "wheel_mass_kg = 0.03\nwheel_mas_kg = 0.03",
    );
    match parse_robot(&text, "test") {
        Err(ConfigError::Schema { key, .. }) => assert_eq!(key, "robot.wheel_mas_kg"),
        other => panic!("unexpected {other:?}"),
    }
    let text = gs_text().replace("r = 1000.0", "r = 1000.0\nrr = 1.0");
    match parse_robot(&text, "test") {
        Err(ConfigError::Schema { key, .. }) => assert_eq!(key, "robot.lqr.rr"),
        other => panic!("unexpected {other:?}"),
    }
    match parse_robot(&format!("{}\n[extra]\na = 1\n", gs_text()), "test") {
        Err(ConfigError::Schema { key, .. }) => assert_eq!(key, "extra"),
        other => panic!("unexpected {other:?}"),
    }
    let text = gs_text().replace("body_mass_kg = 0.6 ", "");
    match parse_robot(&text, "test") {
        Err(ConfigError::Schema { key, .. }) => assert_eq!(key, "robot.body_mass_kg"),
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn robot_config_rejects_a_negative_mass_naming_the_key() {
    let text = gs_text().replace("body_mass_kg = 0.6 ", "body_mass_kg = -0.6 ");
    let err = parse_robot(&text, "test").unwrap_err();
    match &err {
        ConfigError::Invalid { key, value, .. } => {
            assert_eq!(key, "robot.body_mass_kg");
            assert_eq!(value, "-0.6");
        }
        other => panic!("unexpected {other:?}"),
    }
    assert!(err.to_string().contains("robot.body_mass_kg"), "{err}");
    let text = gs_text().replace("q = [1.0, 6.0e5,", "q = [-1.0, 6.0e5,");
    match parse_robot(&text, "test") {
        Err(ConfigError::Invalid { key, .. }) => assert_eq!(key, "robot.lqr.q"),
        other => panic!("unexpected {other:?}"),
    }
    let text = gs_text().replace("battery_mv = 8000.0", "battery_mv = 500.0");
    match parse_robot(&text, "test") {
        Err(ConfigError::Invalid { key, .. }) => assert_eq!(key, "robot.battery_mv"),
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn the_jacobian_of_the_nonlinear_model_at_upright_is_the_linear_model() {
    for p in [
        NxtwayParams::nxtway_gs(),
        load_robot(&data("simplebalance-full.toml")).unwrap().params,
    ] {
        let (a, b) = linear_model(&p);
        let h = 1e-6;
        for j in 0..6 {
            let (mut xp, mut xm) = ([0.0; 4], [0.0; 4]);
            let (mut up, mut um) = ([0.0; 2], [0.0; 2]);
            if j < 4 {
                xp[j] = h;
                xm[j] = -h;
            } else {
                up[j - 4] = h;
                um[j - 4] = -h;
            }
            let dp = derivatives(&p, &xp, up);
            let dm = derivatives(&p, &xm, um);
            for i in 0..4 {
                let fd = (dp[i] - dm[i]) / (2.0 * h);
                let want = if j < 4 { a[(i, j)] } else { b[(i, j - 4)] };
                assert!(
                    (fd - want).abs() < 1e-5 * (1.0 + want.abs()),
                    "({i},{j}): {fd} vs {want}"
                );
            }
        }
    }
}
