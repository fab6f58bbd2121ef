//! `nxtbal tune --config ROBOT.toml`: the servo gains of a `[robot]` file (the NXTway-GS model),
//! by the servo LQR or by (robust) particle swarm.

use super::out_dir;
use super::progress::SwarmBar;
use super::simulate::print_files;
use anyhow::Context;
use nxtbal::control::robust::{tune_with, RobotMethod, RobotTuneInputs, RobotTuneOutcome};
use nxtbal::io::config::Config;
use nxtbal::model::nxtway::RobotConfig;
use serde::Serialize;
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

/// The `result.toml` of a robot tuning.
#[derive(Serialize)]
struct RobotTuneRecord<'a> {
    method: &'static str,
    robust: bool,
    aggregate: &'static str,
    seed: u64,
    config: String,
    config_hash: String,
    k_f: [f64; 4],
    k_i: f64,
    lqr_gains: [f64; 5],
    cost: f64,
    nominal_cost: f64,
    robust_cost: f64,
    worst_cost: f64,
    falls: usize,
    scenarios: usize,
    evaluations: u64,
    max_push_deg_s: f64,
    max_drift_counts_per_min: f64,
    margin_duration_s: f64,
    wall_s: f64,
    loop_period_ms: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    swarm: Option<&'a nxtbal::optim::pedersen::TableRow>,
    #[serde(skip_serializing_if = "Option::is_none")]
    held_out: Option<&'a nxtbal::control::robust::HeldOut>,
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
        anyhow::bail!("--robust needs --method pso (the LQR design has nothing to search)");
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
    // The gains are tuned in the loop this config deploys: its period, overhead, EMA and gyro.
    let inputs = RobotTuneInputs {
        deployed: nxtbal::workflows::run_sim::deployed_loop(&args.config),
        ..RobotTuneInputs::from_robot(&config)
    };
    let outcome = tune_with(&inputs, method, args.robust, &mut bar);
    bar.finish();
    let outcome = outcome.context("tuning")?;
    let dir = out_dir(args.out, "tune")?;
    let files = write_outputs(&dir, origin, &hash, &outcome)?;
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
    println!(
        "cost         nominal {:.6e}; over {} scenarios: {} {:.6e}, worst {:.6e}, {} fell",
        outcome.nominal_cost,
        outcome.scenarios,
        outcome.aggregate.name(),
        outcome.robust_cost,
        outcome.worst_cost,
        outcome.falls
    );
    println!(
        "margins      survives a push of {:.1} deg/s and a gyro drift of {:.1} counts/min ({} s runs)",
        m.max_push_deg_s, m.max_drift_counts_per_min, m.duration_s
    );
    if outcome.flat_cost {
        println!(
            "flat cost    the best cost never improved after the first sweep: these are the best \
             particle of the initial swarm"
        );
    }
    if let Some(h) = &outcome.held_out {
        print_held_out(h);
    }
    println!(
        "evaluations  {} in {:.3} s, in a {} ms loop",
        outcome.evaluations, outcome.wall_s, outcome.loop_period_ms
    );
    print_files(&files);
    Ok(())
}

fn write_outputs(
    dir: &Path,
    origin: &str,
    hash: &str,
    outcome: &RobotTuneOutcome,
) -> anyhow::Result<Vec<PathBuf>> {
    let record = RobotTuneRecord {
        method: outcome.method.name(),
        robust: outcome.robust,
        aggregate: outcome.aggregate.name(),
        seed: outcome.seed,
        config: origin.to_string(),
        config_hash: hash.to_string(),
        k_f: outcome.k_f,
        k_i: outcome.k_i,
        lqr_gains: outcome.lqr_gains,
        cost: outcome.cost,
        nominal_cost: outcome.nominal_cost,
        robust_cost: outcome.robust_cost,
        worst_cost: outcome.worst_cost,
        falls: outcome.falls,
        scenarios: outcome.scenarios,
        evaluations: outcome.evaluations,
        max_push_deg_s: outcome.margins.max_push_deg_s,
        max_drift_counts_per_min: outcome.margins.max_drift_counts_per_min,
        margin_duration_s: outcome.margins.duration_s,
        wall_s: outcome.wall_s,
        loop_period_ms: outcome.loop_period_ms,
        swarm: outcome.swarm.as_ref(),
        held_out: outcome.held_out.as_ref(),
    };
    let text = toml::to_string(&record).context("formatting result.toml")?;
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
    files.extend(super::tune::write_convergence(
        dir,
        &outcome.history,
        &what,
    )?);
    Ok(files)
}

/// The held-out comparison, one line per gain set, then what the result keeps.
fn print_held_out(h: &nxtbal::control::robust::HeldOut) {
    println!(
        "held out     {} unseen scenarios (seed {}):",
        h.scenarios, h.seed
    );
    for (name, f) in [("tuned", &h.tuned), ("LQR", &h.lqr)] {
        println!(
            "  {name:<6}     {} fell; worst-case push survived {:.1} deg/s; drift survived {:.1} counts/min; \
             estimate drift up to {:.1} deg; battery down to {:.0} mV",
            f.falls,
            f.worst_max_push_deg_s,
            f.max_drift_counts_per_min,
            f.worst_estimate_drift_deg,
            f.min_battery_mv
        );
    }
    if h.kept_lqr {
        println!(
            "verdict      the swarm's gains did not beat the LQR baseline on the held-out set: \
             the result keeps the LQR gains (try more evaluations or scenarios in [robot.tune])"
        );
    } else {
        println!("verdict      the swarm's gains beat the LQR baseline on the held-out set");
    }
}
