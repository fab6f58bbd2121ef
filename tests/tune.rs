//! The seed's model, its tuning and the baselines, against independent expectations: the seed's
//! published gains, the linear stability bound, matrix exponentials, and python-control/SciPy
//! reference values stored in data/reference/ with the script that made them.

use nalgebra::Matrix2;
use nxtbal::config::{Config, CostKind, Integrator, Method, Pole};
use nxtbal::control::cost::{evaluate, Cost};
use nxtbal::control::tune::closed_loop_poles;
use nxtbal::model::{simulate, ActuatorLimits, Gains, SimSetup};
use nxtbal::workflows::tune::tune;
use serde_json::Value;

fn seed_with(overrides: &[&str]) -> Config {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Config::from_toml_str(nxtbal::config::SEED_CONFIG_TOML, "seed", &o).unwrap()
}

fn reference() -> Value {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/data/reference/design_reference.json"
    ))
    .unwrap();
    serde_json::from_str(&text).unwrap()
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1e-300)
}

#[test]
fn derived_plant_matches_the_reference_constants() {
    let r = reference();
    let setup = SimSetup::from_config(&Config::seed());
    assert!(close(setup.plant.a21, r["a21"].as_f64().unwrap(), 1e-14));
    assert!(close(setup.plant.b2, r["b2"].as_f64().unwrap(), 1e-14));
    // control-reference §0: deg2m = 7.120943e-4, velo_top = 0.6408849, accel_top = 0.1424189.
    let lim = ActuatorLimits::from_config(&Config::seed());
    assert!((lim.max_velocity_m_s - 0.6408849).abs() < 1e-7);
    assert!((lim.max_accel_m_s2 - 0.1424189).abs() < 1e-7);
    assert!((setup.plant.min_stabilising_k1() - 225.6).abs() < 0.05);
    assert_eq!(setup.logs + 1, 501, "the seed's 501 logged samples");
}

#[test]
fn seed_gains_balance_the_saturated_model() {
    let setup = SimSetup::from_config(&Config::seed());
    let r = simulate(&setup, Gains::state_feedback(19800.0, 630.0));
    assert!(r.final_abs_theta() < 1e-12, "{}", r.final_abs_theta());
    assert!(
        r.accel_saturated,
        "the seed's gains drive the actuator into saturation"
    );
}

#[test]
fn k1_below_the_stability_bound_diverges() {
    let setup = SimSetup::from_config(&Config::seed());
    let bound = setup.plant.min_stabilising_k1();
    let ideal = SimSetup::from_config(&seed_with(&["actuator.saturation=false"]));
    for k1 in [0.0, 200.0, bound * 0.99] {
        let gains = Gains::state_feedback(k1, 20.0);
        let r = simulate(&setup, gains);
        assert!(
            r.final_abs_theta() > 1e-4,
            "K1 = {k1}: |theta(10 s)| = {}",
            r.final_abs_theta()
        );
        // On the ideal actuator theta grows at the rate of the unstable closed-loop pole.
        let p = closed_loop_poles(&ideal, gains)[1][0];
        assert!(p > 0.0);
        let r = simulate(&ideal, gains);
        let n = r.samples.len();
        let (a, b) = (r.samples[n - 51], r.samples[n - 1]);
        let rate = (b.theta_rad / a.theta_rad).ln() / (b.t_s - a.t_s);
        assert!(
            (rate - p).abs() < 0.01 * p,
            "K1 = {k1}: growth {rate} vs pole {p}"
        );
    }
    // Just above it, the ideal loop converges.
    let r = simulate(&ideal, Gains::state_feedback(bound * 1.2, 20.0));
    assert!(r.final_abs_theta() < 1e-6);
}

#[test]
fn unsaturated_response_matches_the_matrix_exponential() {
    let r = reference();
    let case = &r["expm"];
    let k: Vec<f64> = f64s(&case["gains"]);
    let config = seed_with(&[
        "actuator.saturation=false",
        "sim.integrator=\"rk4\"",
        "sim.step_s=0.0001",
        "sim.log_period_s=0.01",
        "sim.duration_s=2.0",
        "sim.initial_state=[0.1, 0.0]",
    ]);
    let setup = SimSetup::from_config(&config);
    let gains = Gains::state_feedback(k[0], k[1]);
    let resp = simulate(&setup, gains);
    let (a21, b2) = (setup.plant.a21, setup.plant.b2);
    let closed = Matrix2::new(0.0, 1.0, a21 - b2 * k[0], -b2 * k[1]);
    for s in &resp.samples {
        // nalgebra's matrix exponential, an analytic solution independent of the integrator.
        let x = (closed * s.t_s).exp() * nalgebra::Vector2::new(0.1, 0.0);
        assert!(
            (s.theta_rad - x[0]).abs() < 1e-9,
            "t = {}: {} vs {}",
            s.t_s,
            s.theta_rad,
            x[0]
        );
        assert!((s.theta_dot_rad_s - x[1]).abs() < 1e-9);
    }
    // And SciPy's expm at the stored instants.
    for row in case["samples"].as_array().unwrap() {
        let row: Vec<f64> = f64s(row);
        let idx = (row[0] / 0.01).round() as usize;
        assert!(
            (resp.samples[idx].theta_rad - row[1]).abs() < 1e-9,
            "t = {}",
            row[0]
        );
        assert!((resp.samples[idx].theta_dot_rad_s - row[2]).abs() < 1e-9);
    }
}

#[test]
fn logged_acceleration_and_velocity_respect_the_limits() {
    let config = Config::seed();
    let setup = SimSetup::from_config(&config);
    let lim = setup.limits;
    for gains in [
        (19800.0, 630.0),
        (300.0, 20.0),
        (226.0, 1.0),
        (5000.0, 10.0),
        (50000.0, 3000.0),
    ] {
        let r = simulate(&setup, Gains::state_feedback(gains.0, gains.1));
        for s in &r.samples {
            assert!(
                s.accel_m_s2.abs() <= lim.max_accel_m_s2,
                "{gains:?} at {}",
                s.t_s
            );
            assert!(
                s.base_velocity_m_s.abs() <= lim.max_velocity_m_s,
                "{gains:?} at {}",
                s.t_s
            );
            // While the velocity is at its limit, nothing more is passed on.
            if s.base_velocity_m_s.abs() >= lim.max_velocity_m_s {
                assert_eq!(s.accel_m_s2, 0.0);
            }
        }
    }
}

#[test]
fn seed_tune_reaches_the_seeds_cost() {
    let config = Config::seed();
    let outcome = tune(&config, &mut ()).unwrap();
    assert_eq!(outcome.method, Method::Pso);
    assert_eq!(outcome.evaluations, 4000);
    assert!(outcome.cost < 1e-12, "{}", outcome.cost);
    let setup = SimSetup::from_config(&config);
    assert!(outcome.gains.k1 > setup.plant.min_stabilising_k1());
    // The history is the best cost after each sweep and never worsens.
    assert!(outcome
        .history
        .windows(2)
        .all(|w| w[1].best_cost <= w[0].best_cost));
    assert_eq!(outcome.history.last().unwrap().evaluations, 4000);
}

#[test]
fn same_seed_same_gains_with_one_and_two_threads() {
    let config = seed_with(&["tune.cost=\"ise\"", "sim.step_s=0.001"]);
    let run = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| tune(&config, &mut ()).unwrap())
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one.gains.k1.to_bits(), two.gains.k1.to_bits());
    assert_eq!(one.gains.k2.to_bits(), two.gains.k2.to_bits());
    assert_eq!(one.cost.to_bits(), two.cost.to_bits());
    assert_eq!(one.history, two.history);
    let other = tune(
        &seed_with(&["tune.cost=\"ise\"", "sim.step_s=0.001", "tune.seed=7"]),
        &mut (),
    )
    .unwrap();
    assert_ne!(one.gains, other.gains, "another seed explores differently");
}

#[test]
fn lqr_matches_python_control() {
    let r = reference();
    for case in r["lqr"].as_array().unwrap() {
        let q: Vec<f64> = f64s(&case["q"]);
        let rr = case["r"].as_f64().unwrap();
        let config = seed_with(&[
            "tune.method=\"lqr\"",
            &format!("tune.lqr.q=[{:?}, {:?}]", q[0], q[1]),
            &format!("tune.lqr.r={rr:?}"),
        ]);
        let out = tune(&config, &mut ()).unwrap();
        let k: Vec<f64> = f64s(&case["gains"]);
        assert!(
            close(out.gains.k1, k[0], 1e-8),
            "{q:?} {rr}: {} vs {}",
            out.gains.k1,
            k[0]
        );
        assert!(
            close(out.gains.k2, k[1], 1e-8),
            "{q:?} {rr}: {} vs {}",
            out.gains.k2,
            k[1]
        );
        let p: Vec<f64> = f64s(&case["riccati"]);
        for (mine, theirs) in out.riccati.unwrap().iter().zip(&p) {
            assert!(close(*mine, *theirs, 1e-8), "P: {mine} vs {theirs}");
        }
    }
}

#[test]
fn pole_placement_matches_python_control() {
    let r = reference();
    for case in r["place"].as_array().unwrap() {
        let poles: Vec<Pole> = case["poles"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| {
                let re = p[0].as_f64().unwrap();
                let im = p[1].as_f64().unwrap();
                if im == 0.0 {
                    Pole::Real(re)
                } else {
                    Pole::Complex([re, im])
                }
            })
            .collect();
        let mut config = seed_with(&["tune.method=\"place\""]);
        config.tune.place.poles = poles.clone();
        let out = tune(&config, &mut ()).unwrap();
        for key in ["gains_acker", "gains_place"] {
            let k: Vec<f64> = f64s(&case[key]);
            assert!(close(out.gains.k1, k[0], 1e-9), "{poles:?} {key}");
            assert!(close(out.gains.k2, k[1], 1e-9), "{poles:?} {key}");
        }
        // The closed loop has the requested poles.
        let setup = SimSetup::from_config(&config);
        let got = closed_loop_poles(&setup, out.gains);
        let want_re: f64 = poles.iter().map(|p| p.parts().0).sum();
        assert!(close(got[0][0] + got[1][0], want_re, 1e-9));
    }
}

#[test]
fn ziegler_nichols_reproduces_the_seeds_pi_gains_and_fails_on_the_model() {
    // The seed: Kc = 1.25, Pc = 200 ms, PI: Kp = 0.45 Kc, Ki = 1.2 Kp / Pc. On this plant, as
    // on the seed's robot, they come nowhere near balancing (K1 << a21/b2).
    let out = tune(&seed_with(&["tune.method=\"zn\""]), &mut ()).unwrap();
    let pid = out.pid.unwrap();
    assert!(close(pid.kp, 0.5625, 1e-15));
    assert!(close(pid.ki, 3.375, 1e-12));
    assert!(out.cost > 1e-3, "diverges: {}", out.cost);
}

#[test]
fn pso_lands_on_the_lqr_optimum_of_the_unsaturated_plant() {
    // With the quadratic cost on the ideal plant, the best possible cost is x0' P x0.
    let base = [
        "actuator.saturation=false",
        "sim.integrator=\"rk4\"",
        "sim.step_s=0.001",
        "sim.log_period_s=0.01",
        "sim.duration_s=10.0",
        "sim.initial_state=[0.1, 0.0]",
        "tune.cost=\"quadratic\"",
        "tune.lqr.q=[1.0, 0.01]",
        "tune.lqr.r=1e-6",
        "tune.init_min=[0.0, 0.0]",
        "tune.init_max=[5000.0, 500.0]",
    ];
    let lqr = tune(
        &seed_with(&[&base[..], &["tune.method=\"lqr\""]].concat()),
        &mut (),
    )
    .unwrap();
    let p = lqr.riccati.unwrap();
    let x0 = [0.1, 0.0];
    let optimum = x0[0] * x0[0] * p[0] + 2.0 * x0[0] * x0[1] * p[1] + x0[1] * x0[1] * p[3];
    let pso = tune(&seed_with(&base), &mut ()).unwrap();
    let gap = (pso.cost - optimum) / optimum;
    assert!(
        gap.abs() < 1e-3,
        "PSO {} vs LQR optimum {optimum}: {gap:e}",
        pso.cost
    );
    // The LQR gains themselves score the optimum on the simulator (a check of the cost).
    let config = seed_with(&base);
    let at_lqr = evaluate(
        &SimSetup::from_config(&config),
        &Cost::from_config(&config),
        lqr.gains,
    );
    assert!(
        ((at_lqr - optimum) / optimum).abs() < 1e-4,
        "{at_lqr} vs {optimum}"
    );
}

#[test]
fn every_cost_ranks_a_diverging_run_worse_than_a_stabilising_one() {
    for kind in [
        CostKind::FinalAbs,
        CostKind::SettlingTime,
        CostKind::Ise,
        CostKind::Itae,
        CostKind::Quadratic,
    ] {
        let config = Config::seed();
        let setup = SimSetup::from_config(&config);
        let cost = Cost::with_kind(&config, kind);
        let good = evaluate(&setup, &cost, Gains::state_feedback(19800.0, 630.0));
        let bad = evaluate(&setup, &cost, Gains::state_feedback(100.0, 10.0));
        assert!(good.is_finite() && good < bad, "{kind:?}: {good} vs {bad}");
        // Gains so large that the ideal loop overflows: the run goes non-finite and ranks worst.
        let ideal = seed_with(&["actuator.saturation=false"]);
        let blown = evaluate(
            &SimSetup::from_config(&ideal),
            &Cost::with_kind(&ideal, kind),
            Gains::state_feedback(1e300, 1e300),
        );
        assert_eq!(blown, f64::INFINITY, "{kind:?}");
    }
}

#[test]
fn ise_of_a_first_order_decay_matches_the_integral() {
    // With K2 chosen so the loop has a double pole... use an exact case instead: theta stays at
    // theta0 when K1 = a21/b2 and K2 = 0 (u cancels gravity), so ISE = theta0² T and
    // ITAE = theta0 T²/2.
    let config = seed_with(&["actuator.saturation=false", "sim.integrator=\"rk4\""]);
    let setup = SimSetup::from_config(&config);
    let k1 = setup.plant.a21 / setup.plant.b2;
    let gains = Gains::state_feedback(k1, 0.0);
    let ise = evaluate(&setup, &Cost::with_kind(&config, CostKind::Ise), gains);
    let itae = evaluate(&setup, &Cost::with_kind(&config, CostKind::Itae), gains);
    let (th0, t) = (1e-4, 10.0);
    assert!(close(ise, th0 * th0 * t, 1e-9), "{ise}");
    assert!(close(itae, th0 * t * t / 2.0, 1e-9), "{itae}");
}

#[test]
fn euler_and_rk4_agree_on_the_seed_model() {
    let euler = SimSetup::from_config(&Config::seed());
    let rk4 = SimSetup::from_config(&seed_with(&["sim.integrator=\"rk4\""]));
    assert_eq!(rk4.integrator, Integrator::Rk4);
    let g = Gains::state_feedback(1000.0, 100.0);
    let (a, b) = (simulate(&euler, g), simulate(&rk4, g));
    let peak = a
        .samples
        .iter()
        .map(|s| s.theta_rad.abs())
        .fold(0.0, f64::max);
    for (x, y) in a.samples.iter().zip(&b.samples) {
        assert!((x.theta_rad - y.theta_rad).abs() < 1e-2 * peak);
    }
}

#[test]
fn seed_tune_says_its_gains_fall_in_the_deployed_loop_and_that_the_cost_is_flat() {
    let out = tempfile::tempdir().unwrap();
    let output = assert_cmd::Command::cargo_bin("nxtbal")
        .unwrap()
        .args(["tune", "--json", "--out"])
        .arg(out.path())
        .output()
        .unwrap();
    assert!(output.status.success(), "{output:?}");
    let j: Value = serde_json::from_slice(&output.stdout).unwrap();
    // Control reference §0: the seed's cost is effectively zero over a large stabilising region,
    // so no sweep after the first improves on it.
    assert_eq!(j["flat_cost"], true, "{j}");
    // The issue's independent check: no gain on the seed's model catches the deployed robot.
    let check = &j["deployed_check"];
    assert_eq!(check["report"]["stayed_up"], false, "{check}");
    let message = check["message"].as_str().unwrap();
    assert!(message.contains("in the deployed loop"), "{message}");
    assert!(message.contains("nxtbal init --model nxtway"), "{message}");
    let text = assert_cmd::Command::cargo_bin("nxtbal")
        .unwrap()
        .args(["tune", "--quiet", "--out"])
        .arg(out.path().join("text"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&text.stdout);
    assert!(stdout.contains("flat cost") && stdout.contains("first stabilising particle"));
    assert!(stdout.contains("deployed     fell at"), "{stdout}");
}
