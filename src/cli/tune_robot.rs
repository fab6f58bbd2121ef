//! `nxtbal tune --config ROBOT.toml`: the servo gains of a `[robot]` file (the NXTway-GS model),
//! by the servo LQR or by (robust) particle swarm.

use super::out_dir;
use super::plot::{Chart, Panel, Series};
use super::progress::SwarmBar;
use super::run::{pitch_panel, power_panel, run_column, run_marks};
use super::simulate::print_files;
use anyhow::Context;
use nxtbal::config::result::{gains_of, Costs, Margins, TuneResult};
use nxtbal::config::{Aggregate, Config, RunSettings, TemplateKind};
use nxtbal::control::driver::Plant;
use nxtbal::control::program::ProgramGains;
use nxtbal::control::robust::RobotConfig;
use nxtbal::control::robust::{tune_with, RobotMethod, RobotTuneInputs, RobotTuneOutcome};
use nxtbal::workflows::run::sim::run_deployed;
use std::path::{Path, PathBuf};

/// What `tune` passes on for a robot file.
pub struct RobotArgs<'a> {
    /// The loaded robot file (`model.kind = "nxtway"`).
    pub config: Config,
    /// Where it came from.
    pub origin: String,
    /// `--method` (lqr when omitted, pso with `--robust`).
    pub method: Option<RobotMethod>,
    /// `--robust`.
    pub robust: bool,
    /// `--seed`.
    pub seed: Option<u64>,
    /// `--out`.
    pub out: &'a Option<PathBuf>,
    /// `--json`.
    pub json: bool,
    /// `--quiet`.
    pub quiet: bool,
}

/// Runs `tune` on a robot file.
pub fn run(args: &RobotArgs<'_>) -> anyhow::Result<()> {
    let origin = args.origin.as_str();
    let mut config = RobotConfig::from_config(&args.config)?;
    if let Some(seed) = args.seed {
        config.tune.seed = seed;
    }
    // `--robust` alone means the robust swarm; otherwise the LQR design is the default.
    let method = args.method.unwrap_or(if args.robust {
        RobotMethod::Pso
    } else {
        RobotMethod::Lqr
    });
    if args.robust && method != RobotMethod::Pso {
        usage_bail!("--robust needs --method pso (the LQR design has nothing to search)");
    }
    let hash = args.config.hash_hex();
    if !args.json {
        println!(
            "nxtbal tune: method {}{}, seed {}, robot {} (sha256 {})",
            method.name(),
            if args.robust {
                format!(
                    ", robust ({} over {} scenarios)",
                    config.tune.aggregate.name(),
                    config.tune.scenarios
                )
            } else {
                String::new()
            },
            config.tune.seed,
            origin,
            &hash[..12]
        );
    }
    let budget = if method == RobotMethod::Pso {
        config.tune.evaluations
    } else {
        1
    };
    let mut bar = SwarmBar::new(
        budget,
        args.quiet || args.json || method == RobotMethod::Lqr,
    );
    // The gains are tuned in the loop this config deploys (RobotConfig::deployed): its period,
    // overhead, EMA and gyro.
    let inputs = RobotTuneInputs {
        ..RobotTuneInputs::from_robot(&config)
    };
    let outcome = tune_with(&inputs, method, args.robust, &mut bar);
    bar.finish();
    let outcome = outcome.context("tuning")?;
    let dir = out_dir(args.out, "tune")?;
    let files = write_outputs(&dir, &args.config, &config, &outcome)?;
    let m = &outcome.margins;
    if args.json {
        let json = serde_json::json!({
            "method": method.name(),
            "robust": outcome.robust,
            "aggregate": outcome.aggregate.name(),
            "gains": outcome.gains(),
            "k_f": outcome.k_f,
            "k_i": outcome.k_i,
            "lqr_gains": outcome.lqr_gains,
            "cost": outcome.cost,
            "nominal_cost": outcome.nominal_cost,
            "robust_cost": outcome.robust_cost,
            "worst_cost": outcome.worst_cost,
            "falls": outcome.falls,
            "scenarios": outcome.scenarios,
            "max_push_deg_s": m.max_push_deg_s,
            "max_drift_counts_per_min": m.max_drift_counts_per_min,
            "margin_duration_s": m.duration_s,
            "delay_margin_ms": m.delay_margin_ms,
            "reversals_per_s": m.reversals_per_s,
            "peak_power_pct": m.peak_power_pct,
            "physics_steps": outcome.physics_steps,
            "evaluations": outcome.evaluations,
            "seed": outcome.seed,
            "wall_s": outcome.wall_s,
            "config_hash": hash,
            "swarm": outcome.swarm,
            "held_out": outcome.held_out,
            "flat_cost": outcome.flat_cost,
            "loop_period_ms": outcome.loop_period_ms,
            "out_dir": dir,
        });
        println!("{json}");
        return Ok(());
    }
    if let Some(row) = outcome.swarm {
        let p = row.params;
        println!(
            "swarm        Pedersen's {}-dim/{}-evaluation set {}: S = {}, omega = {}, phi_p = {}, phi_g = {}",
            row.dims, row.evaluations, row.variant, p.swarm_size, p.omega, p.phi_p, p.phi_g
        );
    }
    let g = outcome.gains();
    println!(
        "gains        k_f = [{:.4}, {:.4}, {:.4}, {:.4}], k_i = {:.4} (u = -(k_f x + k_i ∫theta), V)",
        g[0], g[1], g[2], g[3], g[4]
    );
    // The objective, then the worst case unless the objective is the worst case.
    let worst = if matches!(outcome.aggregate, Aggregate::Worst) {
        String::new()
    } else {
        format!(", worst {:.6e}", outcome.worst_cost)
    };
    println!(
        "cost         nominal {:.6e}; over {} scenarios: {} {:.6e}{worst}, {} fell",
        outcome.nominal_cost,
        outcome.scenarios,
        outcome.aggregate.name(),
        outcome.robust_cost,
        outcome.falls
    );
    println!(
        "margins      survives a push of {} and a gyro drift of {} ({} s runs)",
        margin(
            m.max_push_deg_s,
            config.tune.margin_push_limit_deg_s,
            "deg/s",
            "margin_push_limit_deg_s"
        ),
        margin(
            m.max_drift_counts_per_min,
            config.tune.margin_drift_limit_counts_per_min,
            "counts/min",
            "margin_drift_limit_counts_per_min"
        ),
        m.duration_s
    );
    println!(
        "timing       holds an output delay of {}; {:.1} power reversals/s, peak power {:.0} % \
         (nominal, {} deg tilt)",
        margin(
            m.delay_margin_ms,
            config.tune.delay_margin_limit_ms,
            "ms",
            "delay_margin_limit_ms"
        ),
        m.reversals_per_s,
        m.peak_power_pct,
        config.tune.nominal_tilt_deg
    );
    if outcome.flat_cost {
        println!(
            "flat cost    the best cost never improved after the first sweep: these are the best \
             particle of the initial swarm"
        );
    }
    if let Some(h) = &outcome.held_out {
        print_held_out(h, &config.tune);
    }
    println!(
        "evaluations  {} in {:.3} s ({} physics steps of 1 ms), in a {} ms loop",
        outcome.evaluations, outcome.wall_s, outcome.physics_steps, outcome.loop_period_ms
    );
    print_files(&files);
    Ok(())
}

/// The robot tune's `result.toml`: the servo template's five gains.
fn robot_result(config: &Config, outcome: &RobotTuneOutcome) -> TuneResult {
    let gains = gains_of(&ProgramGains::Servo(outcome.gains()));
    let mut r = TuneResult::on(config, outcome.method.name(), TemplateKind::Servo, gains);
    r.robust = outcome.robust;
    r.seed = outcome.seed;
    r.evaluations = outcome.evaluations;
    r.wall_s = outcome.wall_s;
    r.cost = Costs {
        kind: "quadratic".into(),
        nominal: outcome.nominal_cost,
        aggregate: Some(outcome.aggregate.name().into()),
        over_scenarios: Some(outcome.robust_cost),
        worst: Some(outcome.worst_cost),
        scenarios: Some(outcome.scenarios),
        falls: Some(outcome.falls),
    };
    r.margins = Some(Margins {
        max_push_deg_s: outcome.margins.max_push_deg_s,
        max_drift_counts_per_min: outcome.margins.max_drift_counts_per_min,
        duration_s: outcome.margins.duration_s,
        delay_margin_ms: Some(outcome.margins.delay_margin_ms),
        reversals_per_s: Some(outcome.margins.reversals_per_s),
        peak_power_pct: Some(outcome.margins.peak_power_pct),
    });
    let mut details = toml::Table::new();
    details.insert(
        "lqr_gains".into(),
        outcome
            .lqr_gains
            .iter()
            .map(|g| toml::Value::from(*g))
            .collect::<Vec<_>>()
            .into(),
    );
    if let Some(row) = &outcome.swarm {
        super::tune::swarm_details(&mut details, row, row.params.swarm_size);
    }
    r.method_details = Some(details);
    r.held_out = outcome.held_out.as_ref().map(held_out_table);
    r
}

/// The held-out check as a `result.toml` table. TOML's integers are i64: a held-out seed above
/// `i64::MAX` (the one derived from `seed` usually is) is written as a decimal string.
fn held_out_table(h: &nxtbal::control::robust::HeldOut) -> toml::Table {
    let mut table = toml::Table::try_from(nxtbal::control::robust::HeldOut {
        seed: 0,
        ..h.clone()
    })
    .unwrap_or_default();
    let seed = match i64::try_from(h.seed) {
        Ok(v) => toml::Value::Integer(v),
        Err(_) => toml::Value::String(h.seed.to_string()),
    };
    table.insert("seed".into(), seed);
    table
}

fn write_outputs(
    dir: &Path,
    config: &Config,
    robot: &RobotConfig,
    outcome: &RobotTuneOutcome,
) -> anyhow::Result<Vec<PathBuf>> {
    let text = robot_result(config, outcome).to_toml_string();
    let result_path = dir.join("result.toml");
    nxtbal::io::write_atomic(&result_path, text.as_bytes())
        .with_context(|| format!("writing {}", result_path.display()))?;
    let mut files = vec![result_path];
    let what = format!(
        "{} cost, seed {}",
        if outcome.robust {
            outcome.aggregate.name()
        } else {
            "nominal"
        },
        outcome.seed
    );
    files.extend(write_response(dir, config, robot, outcome)?);
    files.extend(super::tune::write_convergence(
        dir,
        &outcome.history,
        &what,
    )?);
    Ok(files)
}

/// `response.csv` and the `response` plot: the tuned gains on the nominal robot in the loop this
/// config deploys (the driver of `run --sim`), from the tuning's nominal tilt, for a tuning run's
/// length and with its fall angle.
fn write_response(
    dir: &Path,
    config: &Config,
    robot: &RobotConfig,
    outcome: &RobotTuneOutcome,
) -> anyhow::Result<Vec<PathBuf>> {
    let t = &robot.tune;
    let settings = RunSettings {
        initial_pitch_deg: t.nominal_tilt_deg,
        fall_angle_deg: t.fallen_pitch_rad.to_degrees(),
        ..config.run.clone()
    };
    let program = ProgramGains::Servo(outcome.gains());
    let mut samples = Vec::new();
    let report = run_deployed(
        config,
        &settings,
        &Plant::Nxtway(robot.params),
        &program,
        t.duration_s,
        None,
        &mut |s| samples.push(*s),
    );
    let csv_path = dir.join("response.csv");
    nxtbal::io::write_csv(&csv_path, &samples)
        .with_context(|| format!("writing {}", csv_path.display()))?;
    let ended = match report.fell_at_s {
        Some(fell) => format!("fell at {fell:.2} s"),
        None => format!("stayed up for {} s", t.duration_s),
    };
    let marks = || run_marks(None, report.fell_at_s);
    // Which gains the result kept: after the held-out check, the swarm's, a blend, or LQR's.
    let kept = match &outcome.held_out {
        Some(h) if h.kept_lqr => "LQR (kept: the swarm's lost on the held-out set)".to_string(),
        Some(h) => match &h.blended {
            Some(b) => format!("{:.0} % swarm, LQR blend", 100.0 * b.swarm_share),
            None => outcome.method.name().to_string(),
        },
        None => outcome.method.name().to_string(),
    };
    let chart = Chart {
        title: format!(
            "{kept} gains on the nominal robot, {} deg tilt, {:.0} ms deployed loop: {ended}",
            t.nominal_tilt_deg, report.loop_period_ms
        ),
        x_label: "time (s)".into(),
        log_x: false,
        panels: vec![
            pitch_panel(&samples, marks()),
            Panel {
                y_label: "wheel angle (deg)".into(),
                series: vec![Series {
                    name: "encoder".into(),
                    points: run_column(&samples, |s| s.encoder_deg as f64),
                }],
                marks: marks(),
                ..Default::default()
            },
            power_panel(&samples, marks()),
        ],
    };
    let [svg, png] = chart.write(dir, "response")?;
    Ok(vec![csv_path, png, svg])
}

/// A margin in words: its value, or "at least" the search's limit when the search never found
/// the edge (the value is then the limit, not a measurement).
fn margin(value: f64, limit: f64, unit: &str, key: &str) -> String {
    if value >= limit {
        format!("at least {value:.1} {unit} (the search's limit, robot.tune.{key})")
    } else {
        format!("{value:.1} {unit}")
    }
}

/// The held-out comparison, one line per gain set, then what the result keeps.
fn print_held_out(h: &nxtbal::control::robust::HeldOut, limits: &nxtbal::config::RobustSettings) {
    println!(
        "held out     {} unseen scenarios (seed {}, the spread times robot.tune.held_out_spread = {}):",
        h.scenarios, h.seed, limits.held_out_spread
    );
    let blend_row = h.blended.as_ref().map(|b| ("blend", &b.figures));
    for (name, f) in [("tuned", &h.tuned), ("LQR", &h.lqr)]
        .into_iter()
        .chain(blend_row)
    {
        println!(
            "  {name:<6}     {} fell; worst-case push survived {}; drift survived {}; \
             estimate drift up to {:.1} deg; battery down to {:.0} mV",
            f.falls,
            margin(
                f.worst_max_push_deg_s,
                limits.margin_push_limit_deg_s,
                "deg/s",
                "margin_push_limit_deg_s"
            ),
            margin(
                f.max_drift_counts_per_min,
                limits.margin_drift_limit_counts_per_min,
                "counts/min",
                "margin_drift_limit_counts_per_min"
            ),
            f.worst_estimate_drift_deg,
            f.min_battery_mv
        );
        println!(
            "             delay margin {}; up to {:.1} power reversals/s; peak power {:.0} %",
            margin(
                f.delay_margin_ms,
                limits.delay_margin_limit_ms,
                "ms",
                "delay_margin_limit_ms"
            ),
            f.reversals_per_s,
            f.peak_power_pct
        );
    }
    if h.kept_lqr {
        println!(
            "verdict      the swarm's gains did not beat the LQR baseline on the held-out set \
             (failed: {}), nor did a blend of the two: the result keeps the LQR gains (try more \
             evaluations or scenarios in [robot.tune])",
            h.failed_criteria.join(", ")
        );
    } else if let Some(b) = &h.blended {
        println!(
            "verdict      the swarm's gains did not beat the LQR baseline on the held-out set \
             (failed: {}); {:.0} % of their step from the LQR gains does (the blend row): the \
             result keeps that blend",
            h.failed_criteria.join(", "),
            100.0 * b.swarm_share
        );
    } else {
        println!("verdict      the swarm's gains beat the LQR baseline on the held-out set");
    }
}
