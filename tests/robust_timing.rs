//! Issue 17: the robust tuner's timing scenarios and margins. The delay margin the tuner bisects
//! in the deployed (nonlinear, quantised) loop is checked against an independent linear
//! sampled-loop model of the servo template: the closed-loop eigenvalues of the discretised
//! linearised NXTway-GS robot with the template's estimator and filters as states and the
//! output delay as extra states.

mod common;

use common::shipped_robot;
use nalgebra::DMatrix;
use nxtbal::control::deployed::SERVO_THETA_DOT_FILTER;
use nxtbal::control::robust::RobotConfig;
use nxtbal::control::robust::{
    beats, blend_toward_lqr, delay_margin_ms, draw_scenarios, failed_criteria, held_out_scenarios,
    tune_robot, CostSetup, HeldOutFigures, RobotMethod, Scenario, DELAY_MARGIN_STEP_MS,
};
use nxtbal::control::servo::LqrDesign;
use nxtbal::model::nxtway::{linear_model, NxtwayParams};
use std::path::PathBuf;

fn robot() -> RobotConfig {
    shipped_robot()
}

/// `Φ(h) = e^{Ah}` and `Γ(h) = ∫₀ʰ e^{As} ds b` from the exponential of `[[A, b], [0, 0]] h`.
fn discretise(a: &DMatrix<f64>, b: &DMatrix<f64>, h: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = a.nrows();
    let mut m = DMatrix::zeros(n + 1, n + 1);
    m.view_mut((0, 0), (n, n)).copy_from(a);
    m.view_mut((0, n), (n, 1)).copy_from(b);
    let e = (m * h).exp();
    (
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, 1)).into_owned(),
    )
}

/// The spectral radius of the linear sampled loop: the servo law `[k_f, k_i]` every `period_s`
/// (the template's gyro EMA of weight `ema`, its pitch integrated from the rate, its wheel-speed
/// low-pass, its integral of theta), its voltage (both motors) taking effect `delay_s` after the
/// sample, on the NXTway-GS robot linearised about upright.
fn spectral_radius(p: &NxtwayParams, g: &[f64; 5], period_s: f64, delay_s: f64, ema: f64) -> f64 {
    let (a, b2) = linear_model(p);
    let b = &b2 * DMatrix::from_column_slice(2, 1, &[1.0, 1.0]);
    let t = period_s;
    let m = (delay_s / t).floor() as usize;
    let tau = delay_s - m as f64 * t;
    // Over [t_k, t_k + tau) the input is u_{k-m-1}, then u_{k-m}.
    let (phi, _) = discretise(&a, &b, t);
    let (phi_rest, gamma_rest) = discretise(&a, &b, t - tau);
    let (_, gamma_tau) = discretise(&a, &b, tau);
    let gamma_early = &phi_rest * gamma_tau;
    let gamma_late = gamma_rest;
    // State: x (4), the previous pitch estimate, EMA offset, filtered wheel speed and theta, the
    // integral of theta, then u_{k-1} .. u_{k-m-1}.
    let q = m + 1;
    let n = 9 + q;
    let (psi_e, off, thdf, thm, z, past) = (4, 5, 6, 7, 8, 9);
    let unit = |i: usize| {
        let mut r = DMatrix::<f64>::zeros(1, n);
        r[(0, i)] = 1.0;
        r
    };
    let rate = (unit(3) - unit(off)) * (1.0 - ema);
    let off_k = unit(3) * ema + unit(off) * (1.0 - ema);
    let psi_k = unit(psi_e) + &rate * t;
    let thm_k = unit(0) - unit(1) + &psi_k;
    let a_f = SERVO_THETA_DOT_FILTER;
    let thdf_k = unit(thdf) * a_f + (&thm_k - unit(thm)) * ((1.0 - a_f) / t);
    let u_k = -(&thm_k * g[0] + &psi_k * g[1] + &thdf_k * g[2] + &rate * g[3] + unit(z) * g[4]);
    let u_late = if m == 0 {
        u_k.clone()
    } else {
        unit(past + m - 1)
    };
    let u_early = unit(past + m);
    let mut f = DMatrix::<f64>::zeros(n, n);
    let x_part = {
        let mut r = DMatrix::<f64>::zeros(4, n);
        r.view_mut((0, 0), (4, 4)).copy_from(&phi);
        r
    };
    let x_next = x_part + &gamma_early * &u_early + &gamma_late * &u_late;
    f.view_mut((0, 0), (4, n)).copy_from(&x_next);
    f.row_mut(psi_e).copy_from(&psi_k);
    f.row_mut(off).copy_from(&off_k);
    f.row_mut(thdf).copy_from(&thdf_k);
    f.row_mut(thm).copy_from(&thm_k);
    f.row_mut(z).copy_from(&(unit(z) + &thm_k * t));
    f.row_mut(past).copy_from(&u_k);
    for j in 1..q {
        f.row_mut(past + j).copy_from(&unit(past + j - 1));
    }
    // One eigenvalue is 1 whatever the gains: the pitch estimate's constant offset (the program
    // integrates its pitch from 0 and cannot observe its origin; the integral of theta then holds
    // the robot at another wheel angle). It is not a mode that grows, so it is left out.
    f.complex_eigenvalues()
        .iter()
        .filter(|l| (*l - nalgebra::Complex::new(1.0, 0.0)).norm() > 1e-7)
        .map(|l| l.norm())
        .fold(0.0, f64::max)
}

/// The smallest delay, ms, at which the linear loop is unstable, by a fine scan (0.01 ms).
fn linear_critical_delay_ms(p: &NxtwayParams, g: &[f64; 5], period_s: f64, ema: f64) -> f64 {
    let mut d = 0.0;
    while d < 60.0 {
        if spectral_radius(p, g, period_s, d / 1000.0, ema) > 1.0 {
            return d;
        }
        d += 0.01;
    }
    f64::INFINITY
}

#[test]
fn delay_margin_by_bisection_agrees_with_the_linear_sampled_loop() {
    let config = robot();
    let settings = config.tune;
    let setup = CostSetup::from_robot(&config);
    let d = &setup.deployed;
    let period_s = d.timing.simulated_period_ms() / 1000.0;
    let lqr = config.lqr.design(&config.params).unwrap().vector();
    let base = Scenario::nominal(&config.params, settings.nominal_tilt_deg);
    let scaled = |speed: f64, all: f64| {
        let mut g = lqr.map(|k| k * all);
        g[2] *= speed;
        g[3] *= speed;
        g
    };
    let mut finite = 0;
    for (name, gains) in [
        ("LQR", lqr),
        ("LQR, speed gains x1.6", scaled(1.6, 1.0)),
        ("LQR, speed gains x2", scaled(2.0, 1.0)),
        ("LQR x1.5", scaled(1.0, 1.5)),
    ] {
        let linear =
            linear_critical_delay_ms(&config.params, &gains, period_s, d.program.gyro_ema_weight);
        let found = delay_margin_ms(&setup, &settings, &base, &gains);
        eprintln!("{name}: bisection {found:.3} ms, linear loop unstable from {linear:.2} ms");
        if linear < settings.delay_margin_limit_ms - DELAY_MARGIN_STEP_MS {
            finite += 1;
            assert!(
                (found - linear).abs() <= DELAY_MARGIN_STEP_MS,
                "{name}: bisection {found} ms, linear {linear} ms"
            );
        } else {
            // Stable to the search's limit: the bisection reports the limit.
            assert!(
                found >= settings.delay_margin_limit_ms - DELAY_MARGIN_STEP_MS,
                "{name}: {found}"
            );
        }
    }
    assert!(finite >= 2, "the check needs gains the delay destabilises");
}

#[test]
fn scenario_draws_are_seeded_and_cover_the_spreads_the_file_gives() {
    let config = robot();
    let p = config.params;
    let mut settings = config.tune;
    // Spreads the code does not default to, so the draws must read them.
    let s = &mut settings.spread;
    s.com_height_rel = 0.07;
    s.pitch_inertia_rel = 0.3;
    s.output_delay_max_ms = 3.0;
    s.loop_jitter_ms = 0.6;
    s.overrun_probability = 0.05;
    s.overrun_max_ms = 5.0;
    let spread = settings.spread;
    let n = 300;
    let a = draw_scenarios(&p, &spread, n, 7);
    assert_eq!(
        a,
        draw_scenarios(&p, &spread, n, 7),
        "a seed gives the same draws"
    );
    assert_ne!(a, draw_scenarios(&p, &spread, n, 8));
    let l = p.com_to_axle();
    // The largest |value| of each drawn quantity.
    let rel = |f: &dyn Fn(&Scenario) -> f64| a.iter().map(|x| f(x).abs()).fold(0.0, f64::max);
    let com = rel(&|x| x.params.com_to_axle() / l - 1.0);
    let jpsi = rel(&|x| x.params.pitch_inertia_scale - 1.0);
    let delay = rel(&|x| x.timing.extra_delay_ms);
    let jitter = rel(&|x| x.timing.jitter_ms);
    let overrun_p = rel(&|x| x.timing.overrun_probability);
    let overrun = rel(&|x| x.timing.overrun_ms);
    // Within the spread, and (300 uniform draws) reaching past 90 % of it.
    for (name, got, half) in [
        ("com", com, 0.07),
        ("pitch inertia", jpsi, 0.3),
        ("delay", delay, 3.0),
        ("jitter", jitter, 0.6),
        ("overrun chance", overrun_p, 0.05),
        ("overrun", overrun, 5.0),
    ] {
        assert!(got <= half && got > 0.9 * half, "{name}: {got} of {half}");
    }
    assert!(a.iter().all(|x| x.timing.extra_delay_ms >= 0.0));
    // Each scenario's timing stream has its own seed.
    assert_ne!(a[0].timing.seed, a[1].timing.seed);

    // The held-out set: 1.5 times as wide, every third delay beyond the training range.
    settings.held_out_scenarios = 300;
    assert_eq!(settings.held_out_spread, 1.5, "the documented default");
    let h = held_out_scenarios(&p, &settings, 99);
    assert_eq!(h.len(), 300);
    for (i, x) in h.iter().enumerate() {
        let d = x.timing.extra_delay_ms;
        assert!(d <= 4.5 + 1e-12, "{i}: {d}");
        if i % 3 == 0 {
            assert!(
                d > 3.0,
                "held-out scenario {i} has a delay of {d} ms, inside training's"
            );
        }
    }
    let wide_com = h
        .iter()
        .map(|x| (x.params.com_to_axle() / l - 1.0).abs())
        .fold(0.0, f64::max);
    assert!(wide_com > 0.07 && wide_com <= 0.105, "{wide_com}");
    // At 1 the held-out set is drawn as training is.
    settings.held_out_spread = 1.0;
    let same = held_out_scenarios(&p, &settings, 99);
    assert_eq!(same, draw_scenarios(&p, &settings.spread, 300, 99));
}

#[test]
fn tune_with_timing_scenarios_is_bit_identical_on_one_and_two_threads() {
    let mut config = robot();
    let t = &mut config.tune;
    t.evaluations = 60;
    t.scenarios = 4;
    t.held_out_scenarios = 3;
    t.margin_duration_s = 4.0;
    t.margin_push_limit_deg_s = 600.0;
    t.spread.overrun_probability = 0.05;
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| tune_robot(&config, RobotMethod::Pso, true, &mut ()).unwrap())
    };
    let (one, two) = (run(1), run(2));
    let bits = |g: [f64; 5]| g.map(f64::to_bits);
    assert_eq!(bits(one.gains()), bits(two.gains()));
    assert_eq!(one.history, two.history);
    assert_eq!(one.margins, two.margins);
    let (h1, h2) = (one.held_out.clone().unwrap(), two.held_out.clone().unwrap());
    assert_eq!(h1, h2);
    for f in [&h1.tuned, &h1.lqr] {
        assert_eq!(f.worst_push_deg_s, f.worst_max_push_deg_s);
        let limit = config.tune.delay_margin_limit_ms;
        assert!((0.0..=limit).contains(&f.delay_margin_ms), "{f:?}");
        assert!(f.reversals_per_s > 0.0 && f.peak_power_pct > 0.0, "{f:?}");
    }
    // The verdict is the rule's, and a lost criterion keeps the LQR gains.
    assert_eq!(h1.failed_criteria, failed_criteria(&h1.tuned, &h1.lqr));
    assert_eq!(
        h1.kept_lqr,
        !h1.failed_criteria.is_empty() && h1.blended.is_none()
    );
    if h1.kept_lqr {
        assert_eq!(bits(one.gains()), bits(one.lqr_gains));
    }
    // A blend is kept only where the swarm's gains lost, and only if it passes every criterion.
    if let Some(b) = &h1.blended {
        assert!(!h1.failed_criteria.is_empty());
        assert_eq!(bits(one.gains()), bits(b.gains));
        assert!(failed_criteria(&b.figures, &h1.lqr).is_empty(), "{b:?}");
    }
    // At least the swarm's own runs: evaluations x scenarios x 4 s of 1 ms steps.
    assert!(one.physics_steps >= 60 * 4 * 4000, "{}", one.physics_steps);
}

fn figures(push: f64, delay: f64, reversals: f64) -> HeldOutFigures {
    HeldOutFigures {
        falls: 0,
        worst_max_push_deg_s: push,
        worst_estimate_drift_deg: 0.5,
        max_drift_counts_per_min: 100.0,
        min_battery_mv: 6000.0,
        worst_cost: 1e5,
        worst_push_deg_s: push,
        delay_margin_ms: delay,
        reversals_per_s: reversals,
        peak_power_pct: 30.0,
    }
}

#[test]
fn the_swarm_that_loses_on_one_criterion_gives_way_to_lqr_and_says_which() {
    let lqr = figures(200.0, 16.0, 18.0);
    // Better on push and chatter, but a smaller delay margin (the robust gains).
    let short = figures(210.0, 12.0, 15.0);
    assert_eq!(failed_criteria(&short, &lqr), ["delay_margin_ms"]);
    assert!(!beats(&short, &lqr));
    // Better on push and delay, but chattering more.
    let chatter = figures(230.0, 17.0, 39.6);
    assert_eq!(failed_criteria(&chatter, &lqr), ["reversals_per_s"]);
    // Better on delay margin, a worse worst-case push.
    let weak = figures(199.0, 20.0, 18.0);
    assert_eq!(failed_criteria(&weak, &lqr), ["worst_push_deg_s"]);
    // As good on all three and better on one: kept.
    let better = figures(200.0, 16.0, 10.0);
    assert!(failed_criteria(&better, &lqr).is_empty() && beats(&better, &lqr));
    // A tie is no reason to leave the LQR gains.
    assert_eq!(failed_criteria(&lqr, &lqr), ["no_better"]);
}

/// Swarm gains that lose on a criterion: the blends toward LQR are tried from the swarm's side,
/// and the first that passes every criterion is the one kept, with its own figures; none, when
/// none passes. Figures here are made up as a function of the blend's first gain, so the test
/// knows which share passes.
#[test]
fn a_losing_swarm_gives_way_to_the_first_blend_that_passes_else_to_lqr() {
    let lqr_gains = [1.0, 2.0, 3.0, 4.0, 5.0];
    let swarm_gains = [5.0, 6.0, 7.0, 8.0, 9.0];
    let lqr = figures(200.0, 16.0, 18.0);
    // Share s gives first gain 1 + 4 s: a fall above s = 0.6, better than LQR below it.
    let by_share = |g: &[f64; 5]| {
        let share = (g[0] - 1.0) / 4.0;
        HeldOutFigures {
            falls: usize::from(share > 0.6),
            ..figures(200.0 + 20.0 * share, 17.0, 15.0)
        }
    };
    let tried = std::cell::RefCell::new(Vec::new());
    let b = blend_toward_lqr(&lqr_gains, &swarm_gains, &lqr, |g| {
        tried.borrow_mut().push(g[0]);
        Some(by_share(g))
    })
    .expect("a share of 0.5 passes");
    assert_eq!(b.swarm_share, 0.5);
    assert_eq!(b.gains, [3.0, 4.0, 5.0, 6.0, 7.0]);
    assert_eq!(b.figures, by_share(&b.gains));
    // 0.75 was tried first (and fell), and nothing after 0.5.
    assert_eq!(*tried.borrow(), [4.0, 3.0]);
    // A blend whose check stopped early (sure to lose) is passed over like one that lost.
    let stopped_early = |g: &[f64; 5]| Some(by_share(g)).filter(|f| f.falls == 0);
    let c = blend_toward_lqr(&lqr_gains, &swarm_gains, &lqr, stopped_early);
    assert_eq!(c, Some(b));
    // Every blend falls: none.
    let all_fall = |_: &[f64; 5]| Some(HeldOutFigures { falls: 1, ..lqr });
    assert_eq!(
        blend_toward_lqr(&lqr_gains, &swarm_gains, &lqr, all_fall),
        None
    );
}

#[test]
fn run_sim_shifts_the_gyro_offset_by_run_gyro_offset_error_counts() {
    use nxtbal::config::Config;
    use nxtbal::control::driver::Plant;
    use nxtbal::control::program::ProgramGains;
    use nxtbal::workflows::run::sim::run_deployed;
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/nxtway-gs.toml");
    let config = Config::load(&path, &[]).unwrap();
    let robot = RobotConfig::from_config(&config).unwrap();
    let gains = robot.lqr.design(&robot.params).unwrap().vector();
    let program = ProgramGains::Servo(gains);
    let run = |shift: f64| {
        let settings = nxtbal::config::RunSettings {
            gyro_offset_error_counts: shift,
            ..config.run.clone()
        };
        let mut last = None;
        run_deployed(
            &config,
            &settings,
            &Plant::Nxtway(robot.params),
            &program,
            4.0,
            None,
            &mut |s| last = Some(*s),
        );
        last.unwrap()
    };
    let (calm, shifted) = (run(0.0), run(1.0));
    // The program's EMA (weight w per loop) follows a 1-count step of the offset:
    // after N loops its offset is up by 1 - (1 - w)^N counts.
    let w = config.deploy.gyro_ema_weight;
    let loops = (shifted.t_s / 0.004).round() + 1.0;
    let expected = 1.0 - (1.0 - w).powf(loops);
    let got = shifted.offset_est_counts - calm.offset_est_counts;
    assert!(
        (got - expected).abs() < 0.15 * expected,
        "offset followed by {got} counts, expected {expected}"
    );
    let bad = Config::load(&path, &["run.gyro_offset_error_counts=nan".to_string()]);
    let err = format!("{:#}", bad.unwrap_err());
    assert!(err.contains("run.gyro_offset_error_counts"), "{err}");
}

#[test]
fn bad_timing_spreads_name_their_key() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/nxtway-gs.toml");
    for (key, value) in [
        ("robot.tune.held_out_spread", "0.5"),
        ("robot.tune.spread.overrun_probability", "2.0"),
        ("robot.tune.spread.com_height_rel", "0.95"),
        ("robot.tune.spread.output_delay_max_ms", "-1.0"),
        ("robot.tune.reversal_penalty_per_reversal_per_s", "-3.0"),
    ] {
        let config = nxtbal::config::Config::load(&path, &[format!("{key}={value}")]);
        let err = match config.map(|c| RobotConfig::from_config(&c)) {
            Ok(Ok(_)) => panic!("{key} = {value} was accepted"),
            Ok(Err(e)) => format!("{e:#}"),
            Err(e) => format!("{e:#}"),
        };
        assert!(err.contains(key), "{key}: {err}");
    }
}

#[test]
fn cli_tune_robust_states_the_criteria_in_json_and_result_toml() {
    let dir = tempfile::tempdir().unwrap();
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/nxtway-gs.toml");
    let config = path.to_str().unwrap();
    let mut args = vec![
        "tune", "--robust", "--config", config, "--json", "--out", "t",
    ];
    for set in [
        "robot.tune.evaluations=30",
        "robot.tune.scenarios=3",
        "robot.tune.held_out_scenarios=2",
        "robot.tune.margin_duration_s=2.0",
        "robot.tune.margin_push_limit_deg_s=400.0",
    ] {
        args.extend(["--set", set]);
    }
    let json = common::run_json(dir.path(), &args);
    assert!(
        json["physics_steps"].as_u64().unwrap() >= 30 * 3 * 4000,
        "{json}"
    );
    assert!(json["wall_s"].as_f64().unwrap() > 0.0);
    let h = &json["held_out"];
    for side in ["tuned", "lqr"] {
        for key in [
            "worst_push_deg_s",
            "delay_margin_ms",
            "reversals_per_s",
            "peak_power_pct",
        ] {
            assert!(h[side][key].is_number(), "held_out.{side}.{key}: {json}");
        }
    }
    let failed = h["failed_criteria"].as_array().unwrap();
    assert_eq!(
        h["kept_lqr"].as_bool().unwrap(),
        !failed.is_empty() && h["blended"].is_null(),
        "{json}"
    );
    let text = std::fs::read_to_string(dir.path().join("t/result.toml")).unwrap();
    let result: toml::Table = toml::from_str(&text).unwrap();
    let held = result["held_out"]
        .as_table()
        .expect("result.toml has [held_out]");
    assert_eq!(
        held["tuned"]["delay_margin_ms"].as_float(),
        h["tuned"]["delay_margin_ms"].as_f64()
    );
    assert_eq!(
        held["failed_criteria"].as_array().unwrap().len(),
        failed.len()
    );
    assert_eq!(
        held["seed"].to_string().trim_matches('"'),
        h["seed"].to_string()
    );
    assert!(result["margins"]["delay_margin_ms"].as_float().is_some());
}
