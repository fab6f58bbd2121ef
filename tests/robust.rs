//! Robust tuning of the NXTway-GS servo gains: robust PSO against nominal PSO on scenarios it
//! never saw, reproducibility across thread counts, the LQR baseline, and the CLI.

mod common;

use assert_cmd::Command;
use common::{load_robot, parse_robot};
use nxtbal::control::robust::RobotConfig;
use nxtbal::control::robust::{
    draw_scenarios, failed_criteria, margins, run_scenario, tune_robot, Aggregate, CostSetup,
    HeldOutFigures, RobotMethod, RobustProblem, Scenario,
};
use serde_json::Value;
use std::path::PathBuf;

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("data")
        .join(name)
}

/// The NXTway-GS robot with a small budget for tests.
fn small_config(evaluations: u64, scenarios: usize, seed: u64) -> RobotConfig {
    let mut c = load_robot(&data("nxtway-gs.toml")).unwrap();
    c.tune.evaluations = evaluations;
    c.tune.scenarios = scenarios;
    c.tune.seed = seed;
    c.tune.held_out_scenarios = 6;
    c.tune.margin_duration_s = 5.0;
    c.tune.margin_push_limit_deg_s = 1000.0;
    c
}

#[test]
fn robust_pso_beats_nominal_pso_on_unseen_worst_case_scenarios() {
    let mut config = small_config(600, 12, 7);
    config.tune.aggregate = Aggregate::Mean;
    let nominal = tune_robot(&config, RobotMethod::Pso, false, &mut ()).unwrap();
    let robust = tune_robot(&config, RobotMethod::Pso, true, &mut ()).unwrap();
    // A held-out set: another seed, more scenarios.
    let held_out = draw_scenarios(&config.params, &config.tune.spread, 40, 12345);
    let problem = RobustProblem::new(
        CostSetup::from_robot(&config),
        &held_out,
        Aggregate::Worst,
        1.0,
    );
    let worst_nominal = problem.cost(&nominal.gains());
    let worst_robust = problem.cost(&robust.gains());
    assert!(
        worst_robust < worst_nominal,
        "robust worst {worst_robust} vs nominal worst {worst_nominal}"
    );
    eprintln!(
        "held-out worst: robust {worst_robust:.1}, nominal {worst_nominal:.1}; nominal cost: robust {:.1}, nominal {:.1}",
        robust.nominal_cost, nominal.nominal_cost
    );
}

#[test]
fn robust_tuning_is_reproducible_for_a_seed_on_any_thread_count() {
    let config = small_config(150, 6, 3);
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| tune_robot(&config, RobotMethod::Pso, true, &mut ()).unwrap())
    };
    let one = run(1);
    let two = run(2);
    let bits = |g: [f64; 5]| g.map(f64::to_bits);
    assert_eq!(bits(one.gains()), bits(two.gains()));
    assert_eq!(one.cost.to_bits(), two.cost.to_bits());
    assert_eq!(one.history, two.history);
    let again = run(2);
    assert_eq!(bits(again.gains()), bits(one.gains()));
    // Another seed draws other scenarios and another swarm (its answer may still be the LQR
    // baseline when neither swarm beats it on the held-out set).
    let other = tune_robot(&small_config(150, 6, 4), RobotMethod::Pso, true, &mut ()).unwrap();
    assert_ne!(other.history, one.history);
}

#[test]
fn lqr_gain_has_a_finite_nominal_cost_and_survives_a_push() {
    let config = load_robot(&data("nxtway-gs.toml")).unwrap();
    let lqr = tune_robot(&config, RobotMethod::Lqr, false, &mut ()).unwrap();
    assert!(lqr.nominal_cost.is_finite() && lqr.nominal_cost > 0.0);
    assert!(lqr.nominal_cost < config.tune.fall_penalty);
    let setup = CostSetup::from_robot(&config);
    let push = Scenario {
        push_deg_s: 50.0,
        push_time_s: 1.0,
        ..Scenario::nominal(&config.params, 0.0)
    };
    let run = run_scenario(&setup, &push, &lqr.gains(), 5.0);
    assert_eq!(run.fall_s, None);
    let m = margins(&config.params, &setup, &config.tune, &lqr.gains());
    assert!(m.max_push_deg_s > 50.0, "{m:?}");
    assert!(m.max_drift_counts_per_min > 0.0, "{m:?}");
    // No gain at all falls, and costs more than any upright run.
    let none = run_scenario(&setup, &push, &[0.0; 5], 5.0);
    assert!(none.fall_s.is_some() && none.cost > lqr.nominal_cost);
}

#[test]
fn robot_files_without_a_tune_table_load_and_bad_values_name_their_key() {
    let text = std::fs::read_to_string(data("nxtway-gs.toml")).unwrap();
    let c = parse_robot(&text, "gs").unwrap();
    assert_eq!(c.tune, Default::default());
    let bad = format!("{text}\n[robot.tune]\nscenarios = 0\n");
    let err = parse_robot(&bad, "gs").unwrap_err().to_string();
    assert!(err.contains("robot.tune.scenarios"), "{err}");
    let bad = format!("{text}\n[robot.tune.spread]\nmass_rel = 2.0\n");
    let err = parse_robot(&bad, "gs").unwrap_err().to_string();
    assert!(err.contains("robot.tune.spread.mass_rel"), "{err}");
    let bad = format!("{text}\n[robot.tune]\nscenarioz = 3\n");
    let err = parse_robot(&bad, "gs").unwrap_err().to_string();
    assert!(err.contains("scenarioz"), "{err}");
}

#[test]
fn cli_tune_lqr_json_prints_the_published_gain() {
    let out = tempfile::tempdir().unwrap();
    let output = Command::cargo_bin("nxtbal")
        .unwrap()
        .args(["tune", "--config"])
        .arg(data("nxtway-gs.toml"))
        // The published design, on the published (documented alternative) rotor inertia.
        .args(["--set", "robot.motor_inertia_kg_m2=1.0e-5"])
        .args(["--method", "lqr", "--json", "--out"])
        .arg(out.path())
        .output()
        .unwrap();
    assert!(output.status.success(), "{output:?}");
    let json: Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(json["method"], "lqr");
    let gains: Vec<f64> = json["gains"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    // The published KK, with the wheel-speed gain scaled by 0.85 as NXTway-GS deploys it.
    let published = [-0.8351, -34.1896, -1.2935 * 0.85, -2.8141, -0.4472];
    for (g, p) in gains.iter().zip(published) {
        assert!((g - p).abs() <= 1e-4 * p.abs().max(1.0), "{gains:?}");
    }
    for key in [
        "cost",
        "nominal_cost",
        "worst_cost",
        "max_push_deg_s",
        "max_drift_counts_per_min",
        "evaluations",
        "seed",
        "wall_s",
    ] {
        assert!(json[key].is_number(), "{key}: {json}");
    }
    assert!(out.path().join("result.toml").exists());
}

/// `response.csv` and its plot in `out`: a run of `duration_s` in a `period_s` loop from a
/// `tilt_deg` tilt that stays up and comes back towards upright.
fn assert_response(out: &std::path::Path, duration_s: f64, period_s: f64, tilt_deg: f64) {
    let csv = std::fs::read_to_string(out.join("response.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "t_s,pitch_deg,pitch_est_deg,rate_deg_s,gyro_raw,offset_est_counts,power,wheel_speed_deg_s,encoder_deg"
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), (duration_s / period_s).round() as usize);
    for (i, r) in rows.iter().enumerate() {
        assert!((r[0] - i as f64 * period_s).abs() < 1e-9, "row {i}: {r:?}");
    }
    assert!((rows[0][1] - tilt_deg).abs() < 1e-9, "{:?}", rows[0]);
    let last = rows.last().unwrap();
    assert!(last[1].abs() < tilt_deg, "{last:?}");
    let png = std::fs::read(out.join("response.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG"));
    let svg = std::fs::read_to_string(out.join("response.svg")).unwrap();
    for label in ["pitch (deg)", "wheel angle (deg)", "power (%)", "stayed up"] {
        assert!(svg.contains(label), "{label}");
    }
}

#[test]
fn cli_tune_pso_on_the_seed_robot_writes_convergence() {
    let dir = tempfile::tempdir().unwrap();
    let robot = dir.path().join("robot.toml");
    let text = std::fs::read_to_string(data("simplebalance-full.toml")).unwrap();
    std::fs::write(
        &robot,
        format!(
            "{text}\n[robot.tune]\nevaluations = 120\nscenarios = 4\nduration_s = 2.0\nnominal_tilt_deg = 2.0\n"
        ),
    )
    .unwrap();
    let out = dir.path().join("out");
    let output = Command::cargo_bin("nxtbal")
        .unwrap()
        .args(["tune", "--config"])
        .arg(&robot)
        .args([
            "--method", "pso", "--robust", "--seed", "5", "--json", "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(output.status.success(), "{output:?}");
    let json: Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(json["seed"], 5);
    assert_eq!(json["robust"], true);
    assert!(out.join("convergence.csv").exists());
    // The response of the tuned gains: the nominal run of [robot.tune] (2 s from a 2 deg tilt)
    // in the file's 4 ms loop, one row a loop.
    assert_response(&out, 2.0, 0.004, 2.0);
    let record = std::fs::read_to_string(out.join("result.toml")).unwrap();
    assert!(record.contains("config_hash") && record.contains("max_push_deg_s"));
    // The text report: the objective (the worst case by default) once, with the JSON's value.
    let text = Command::cargo_bin("nxtbal")
        .unwrap()
        .args(["tune", "--config"])
        .arg(&robot)
        .args(["--robust", "--seed", "5", "--quiet", "--out"])
        .arg(dir.path().join("text"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&text.stdout);
    let cost = stdout
        .lines()
        .find(|l| l.starts_with("cost "))
        .unwrap_or_else(|| panic!("no cost line:\n{stdout}"));
    let worst = format!("worst {:.6e}", json["worst_cost"].as_f64().unwrap());
    assert_eq!(cost.matches("worst").count(), 1, "{cost}");
    assert!(cost.contains(&worst), "{cost} lacks {worst}");
    // A seed-model method is refused for a robot file, naming the method.
    let output = Command::cargo_bin("nxtbal")
        .unwrap()
        .args(["tune", "--config"])
        .arg(&robot)
        .args(["--method", "zn", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("--method zn"));
}

#[test]
fn a_robust_result_beats_or_equals_lqr_on_held_out_scenarios_on_any_thread_count() {
    use nxtbal::control::robust::{beats, held_out_figures, held_out_scenarios, RobotTuneInputs};
    let mut config = small_config(300, 8, 11);
    config.tune.held_out_scenarios = 8;
    config.tune.margin_duration_s = 6.0;
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| tune_robot(&config, RobotMethod::Pso, true, &mut ()).unwrap())
    };
    let one = run(1);
    let two = run(2);
    let bits = |g: [f64; 5]| g.map(f64::to_bits);
    assert_eq!(bits(one.gains()), bits(two.gains()));
    assert_eq!(one.held_out, two.held_out);
    let h = one
        .held_out
        .clone()
        .expect("a robust tune checks held-out scenarios");
    eprintln!("{h:#?}");
    assert_eq!(h.scenarios, 8);
    assert_ne!(h.seed, config.tune.seed);
    // Recompute, independently of the tuner's bookkeeping, the figures of the gains it returned
    // and of the LQR baseline on the same held-out set.
    let inputs = RobotTuneInputs::from_robot(&config);
    let setup = CostSetup::from_robot(&config);
    let unseen = held_out_scenarios(&config.params, &config.tune, h.seed);
    let kept = held_out_figures(&config.params, &setup, &config.tune, &unseen, &one.gains());
    let lqr = held_out_figures(
        &config.params,
        &setup,
        &config.tune,
        &unseen,
        &one.lqr_gains,
    );
    assert_eq!(lqr, h.lqr);
    assert!(kept.falls <= lqr.falls, "{kept:?} vs {lqr:?}");
    assert!(
        kept.worst_max_push_deg_s >= lqr.worst_max_push_deg_s,
        "{kept:?} vs {lqr:?}"
    );
    if h.kept_lqr {
        assert_eq!(bits(one.gains()), bits(one.lqr_gains));
    } else {
        assert!(beats(&kept, &lqr));
    }
    assert_eq!(inputs.held_out_seed(), h.seed);
}

/// Issue 17 item 3, on a robot file made as README's workflow makes one (`init`, then the three
/// bench commands on the in-process virtual brick, each `--write-config`), at the default
/// budget: the result beats LQR on the held-out set on at least one criterion and loses on none.
/// Here the swarm's own gains fell once where LQR's did not, and the result keeps a blend of the
/// two that passes; whichever gains it keeps, their figures are held to the criteria.
#[test]
fn on_a_readme_workflow_file_the_default_tune_beats_lqr_without_losing() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let nxtbal = |args: &[&str]| {
        common::nxtbal_in(dir).args(args).assert().success();
    };
    nxtbal(&["init", "--model", "nxtway"]);
    for bench in ["motor-test", "gyro-idle", "calibrate"] {
        nxtbal(&[bench, "--brick", "sim", "--write-config", "nxtbal.toml"]);
    }
    let json = common::run_json(dir, &["tune", "--robust", "--json", "-q", "--out", "t"]);
    let h = &json["held_out"];
    assert_eq!(h["kept_lqr"], false, "{json}");
    let kept = if h["blended"].is_null() {
        &h["tuned"]
    } else {
        &h["blended"]["figures"]
    };
    let figures = |v: &Value| -> HeldOutFigures {
        serde_json::from_value(v.clone()).unwrap_or_else(|e| panic!("{e}: {v}"))
    };
    let (kept, lqr) = (figures(kept), figures(&h["lqr"]));
    assert!(
        failed_criteria(&kept, &lqr).is_empty(),
        "{kept:?} vs {lqr:?}"
    );
    assert!(kept.falls <= lqr.falls && kept.worst_push_deg_s >= lqr.worst_push_deg_s);
    // The result's gains are the kept ones.
    let k_f: Vec<f64> = serde_json::from_value(json["k_f"].clone()).unwrap();
    let want: Vec<f64> = if h["blended"].is_null() {
        serde_json::from_value(h["swarm_gains"].clone()).unwrap()
    } else {
        serde_json::from_value(h["blended"]["gains"].clone()).unwrap()
    };
    assert_eq!(k_f[..], want[..4], "{json}");
    assert_eq!(json["k_i"].as_f64(), Some(want[4]), "{json}");
}
