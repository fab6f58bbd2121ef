//! `nxtbal tune`: find state-feedback gains by the configured method.

use super::plot::{Chart, Panel, Series};
use super::progress::SwarmBar;
use super::simulate::{print_files, write_response};
use super::{out_dir, ConfigArgs};
use anyhow::Context;
use clap::{Args, ValueEnum};
use nxtbal::config::result::{gains_of, Costs, TuneResult};
use nxtbal::config::TemplateKind;
use nxtbal::config::{Config, Method, ModelKind};
use nxtbal::control::program::ProgramGains;
use nxtbal::control::tune::{closed_loop_poles, TuneOutcome};
use nxtbal::model::{simulate, SimSetup};
use nxtbal::workflows::tune::tune;
use std::path::PathBuf;

/// Tuning methods on the command line.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum MethodArg {
    /// Particle swarm optimisation with Pedersen's parameters
    Pso,
    /// Many Optimizing Liaisons (PSO without the personal best)
    Mol,
    /// Ziegler-Nichols from [tune.zn]
    Zn,
    /// Pole placement (Ackermann) at [tune.place] poles
    Place,
    /// Linear-quadratic regulator with [tune.lqr] weights
    Lqr,
}

/// Tune state-feedback gains on the plant/actuator simulator.
#[derive(Debug, Args)]
pub struct TuneArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Seed of the optimiser (overrides tune.seed)
    #[arg(long)]
    seed: Option<u64>,
    /// Tuning method (overrides tune.method)
    #[arg(long, value_enum)]
    method: Option<MethodArg>,
    /// Output folder [default: ./nxtbal-out/tune-<timestamp>/]
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print one JSON object on stdout instead of text
    #[arg(long)]
    json: bool,
    /// No progress bar
    #[arg(long, short)]
    quiet: bool,
    /// Robot files: minimise the cost over the drawn scenarios of [robot.tune] (with --method pso)
    #[arg(long)]
    robust: bool,
}

/// Runs the subcommand.
pub fn run(args: &TuneArgs) -> anyhow::Result<()> {
    let mut config = args.config.load()?;
    if config.kind() == ModelKind::Nxtway {
        return run_robot(args, config);
    }
    if args.robust {
        usage_bail!(
            "--robust tunes the NXTway-GS robot: give a robot file (model.kind = \"nxtway\"; \
             `nxtbal init --model nxtway` writes one)"
        );
    }
    if let Some(seed) = args.seed {
        config.tune.seed = seed;
    }
    if let Some(m) = args.method {
        config.tune.method = match m {
            MethodArg::Pso => Method::Pso,
            MethodArg::Mol => Method::Mol,
            MethodArg::Zn => Method::Zn,
            MethodArg::Place => Method::Place,
            MethodArg::Lqr => Method::Lqr,
        };
    }
    if !args.json {
        println!(
            "nxtbal tune: method {}, cost {}, seed {}, config {} (sha256 {})",
            config.tune.method.name(),
            config.tune.cost.name(),
            config.tune.seed,
            args.config.origin(),
            &config.hash_hex()[..12]
        );
    }
    let mut bar = SwarmBar::new(config.tune.evaluations, args.quiet || args.json);
    let outcome = tune(&config, &mut bar);
    bar.finish();
    let outcome = outcome.context("tuning")?;
    let dir = out_dir(&args.out, "tune")?;
    let files = write_outputs(&dir, &config, &outcome)?;
    let setup = SimSetup::from_config(&config);
    let poles = closed_loop_poles(&setup, outcome.gains);
    let stable = poles.iter().all(|p| p[0] < 0.0);
    let flat = nxtbal::control::tune::cost_is_flat(&outcome.history);
    let check = nxtbal::workflows::run::sim::deployed_check(&config, outcome.gains, 10.0);
    let check_message = super::hints::with_hint(&check.message, check.hint);
    if args.json {
        let mut deployed_check = serde_json::to_value(&check)?;
        deployed_check["message"] = check_message.into();
        let json = serde_json::json!({
            "method": outcome.method.name(),
            "cost_kind": outcome.cost_kind.name(),
            "gains": [outcome.gains.k1, outcome.gains.k2],
            "integral_gain": outcome.gains.ki,
            "cost": outcome.cost,
            "evaluations": outcome.evaluations,
            "seed": config.tune.seed,
            "wall_s": outcome.wall_s,
            "config_hash": config.hash_hex(),
            "closed_loop_poles": poles,
            "linear_loop_stable": stable,
            "pid": outcome.pid,
            "swarm": outcome.swarm.map(|(row, p)| serde_json::json!({"table_row": row, "params": p})),
            "termination": outcome.termination,
            "flat_cost": flat,
            "deployed_check": deployed_check,
            "out_dir": dir,
        });
        println!("{json}");
        return Ok(());
    }
    if let Some((row, p)) = outcome.swarm {
        println!(
            "swarm        Pedersen's {}-dim/{}-evaluation set {}: S = {}, omega = {}, phi_p = {}, phi_g = {}",
            row.dims, row.evaluations, row.variant, p.swarm_size, p.omega, p.phi_p, p.phi_g
        );
    }
    if let Some(pid) = outcome.pid {
        println!(
            "pid          Kp = {}, Ki = {} 1/s, Kd = {} s",
            pid.kp, pid.ki, pid.kd
        );
    }
    println!(
        "gains        K = [{}, {}]",
        outcome.gains.k1, outcome.gains.k2
    );
    if outcome.gains.ki != 0.0 {
        println!("             integral gain on theta: {}", outcome.gains.ki);
    }
    println!(
        "cost         {} = {:.6e}",
        outcome.cost_kind.name(),
        outcome.cost
    );
    println!(
        "evaluations  {} in {:.3} s",
        outcome.evaluations, outcome.wall_s
    );
    if flat {
        println!(
            "flat cost    the best cost never improved after the first sweep: the cost is flat \
             here, and these are the first stabilising particle's gains (one of many equally good)"
        );
    }
    println!("deployed     {check_message}");
    println!(
        "linear loop  poles {} ({})",
        poles
            .iter()
            .map(|p| if p[1] == 0.0 {
                format!("{:.4}", p[0])
            } else {
                format!("{:.4}{:+.4}j", p[0], p[1])
            })
            .collect::<Vec<_>>()
            .join(", "),
        if stable {
            "stable"
        } else {
            "UNSTABLE: K1 must exceed a21/b2"
        }
    );
    print_files(&files);
    Ok(())
}

fn run_robot(args: &TuneArgs, config: Config) -> anyhow::Result<()> {
    use nxtbal::control::robust::RobotMethod;
    let method = match args.method {
        None => None,
        Some(MethodArg::Lqr) => Some(RobotMethod::Lqr),
        Some(MethodArg::Pso) => Some(RobotMethod::Pso),
        Some(other) => usage_bail!(
            "--method {} is not available for robot files; use --method lqr or --method pso",
            format!("{other:?}").to_lowercase()
        ),
    };
    super::tune_robot::run(&super::tune_robot::RobotArgs {
        config,
        origin: args.config.origin(),
        method,
        robust: args.robust,
        seed: args.seed,
        out: &args.out,
        json: args.json,
        quiet: args.quiet,
    })
}

fn write_outputs(
    dir: &std::path::Path,
    config: &Config,
    outcome: &TuneOutcome,
) -> anyhow::Result<Vec<PathBuf>> {
    let record = seed_result(outcome, config);
    let result_path = dir.join("result.toml");
    nxtbal::io::write_atomic(&result_path, record.to_toml_string().as_bytes())
        .with_context(|| format!("writing {}", result_path.display()))?;
    let mut files = vec![result_path];
    let setup = SimSetup::from_config(config);
    let response = simulate(&setup, outcome.gains);
    files.extend(write_response(
        dir,
        &response,
        &format!(
            "{} gains K = [{:.6}, {:.6}]",
            outcome.method.name(),
            outcome.gains.k1,
            outcome.gains.k2
        ),
    )?);
    files.extend(write_convergence(
        dir,
        &outcome.history,
        &format!(
            "{} cost, seed {}",
            outcome.cost_kind.name(),
            config.tune.seed
        ),
    )?);
    Ok(files)
}

/// The seed tune's `result.toml`: the seed template's K1, K2 (and KI when a Ziegler–Nichols row
/// has one), for `u = -K x` in m/s².
fn seed_result(outcome: &TuneOutcome, config: &Config) -> TuneResult {
    let gains = gains_of(&ProgramGains::Seed(outcome.gains));
    let mut r = TuneResult::on(config, outcome.method.name(), TemplateKind::Seed, gains);
    r.seed = config.tune.seed;
    r.evaluations = outcome.evaluations;
    r.wall_s = outcome.wall_s;
    r.cost = Costs {
        kind: outcome.cost_kind.name().into(),
        nominal: outcome.cost,
        ..Costs::default()
    };
    let mut details = toml::Table::new();
    if let Some((row, p)) = outcome.swarm {
        swarm_details(&mut details, &row, p.swarm_size);
        details.insert("omega".into(), p.omega.into());
        details.insert("phi_p".into(), p.phi_p.into());
        details.insert("phi_g".into(), p.phi_g.into());
        let termination = match outcome.termination {
            Some(nxtbal::optim::Termination::TargetCost) => "target-cost",
            _ => "budget",
        };
        details.insert("termination".into(), termination.into());
    }
    if let Some(pid) = outcome.pid {
        details.insert("pid_kp".into(), pid.kp.into());
        details.insert("pid_ki_per_s".into(), pid.ki.into());
        details.insert("pid_kd_s".into(), pid.kd.into());
    }
    r.method_details = (!details.is_empty()).then_some(details);
    r
}

/// Records Pedersen's row and the swarm size in a result's `method_details`.
pub fn swarm_details(
    details: &mut toml::Table,
    row: &nxtbal::optim::pedersen::TableRow,
    swarm_size: usize,
) {
    let text = format!(
        "{} dims / {} evaluations / {}",
        row.dims, row.evaluations, row.variant
    );
    details.insert("table_row".into(), text.into());
    details.insert("swarm_size".into(), (swarm_size as i64).into());
}

/// Writes `convergence.csv` and its plot (nothing for a method without a history).
pub fn write_convergence(
    dir: &std::path::Path,
    history: &[nxtbal::optim::HistoryPoint],
    what: &str,
) -> anyhow::Result<Vec<PathBuf>> {
    if history.is_empty() {
        return Ok(Vec::new());
    }
    let conv = dir.join("convergence.csv");
    nxtbal::io::write_csv(&conv, history).with_context(|| format!("writing {}", conv.display()))?;
    let flat = history
        .iter()
        .all(|h| h.best_cost.to_bits() == history[0].best_cost.to_bits());
    let chart = Chart {
        title: format!("Convergence ({what})"),
        x_label: "evaluations".into(),
        log_x: false,
        panels: vec![Panel {
            y_label: if flat { "best cost" } else { "best cost (log)" }.into(),
            series: vec![Series {
                name: "best cost".into(),
                points: history
                    .iter()
                    .map(|h| (h.evaluations as f64, h.best_cost))
                    .collect(),
            }],
            log_y: !flat,
            note: flat.then(|| {
                format!(
                    "flat: the best cost is {:e} from the first evaluation on, nothing to converge",
                    history[0].best_cost
                )
            }),
            ..Default::default()
        }],
    };
    let [svg, png] = chart.write(dir, "convergence")?;
    Ok(vec![conv, png, svg])
}
