//! `nxtbal run`: the balancing controller in closed loop, on a simulated robot.

use super::plot::{Chart, Panel, Series};
use super::simulate::print_files;
use super::{out_dir, parse_gains, ConfigArgs};
use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use nxtbal::io::result::TuneRecord;
use nxtbal::model::Gains;
use nxtbal::workflows::run_sim::{run_sim, RunSample, RunSimOptions};
use std::path::PathBuf;

/// Program templates.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum Template {
    /// The seed's controller: u = -K x from the gyro angle and rate
    Seed,
}

/// Run the controller on a simulated robot (--sim) and record what happens.
#[derive(Debug, Args)]
pub struct RunArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Run on the simulated robot (running on a brick is not built yet)
    #[arg(long)]
    sim: bool,
    /// Gains from a tune result
    #[arg(long, value_name = "FILE", conflicts_with = "gains")]
    result: Option<PathBuf>,
    /// Gains K1,K2 (e.g. the seed's 19800,630)
    #[arg(long, value_parser = parse_gains, allow_hyphen_values = true)]
    gains: Option<Gains>,
    /// Simulated time, s
    #[arg(long, default_value_t = 20.0)]
    duration: f64,
    /// Push the robot at this time, s (size: run.push_rate_deg_s)
    #[arg(long, value_name = "T")]
    push: Option<f64>,
    /// Hold the body upright by hand, as the blog did, and watch the wheels
    #[arg(long)]
    hold: bool,
    /// The deployed program
    #[arg(long, value_enum, default_value = "seed")]
    template: Template,
    /// Output folder [default: ./nxtbal-out/run-<timestamp>/]
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print one JSON object on stdout
    #[arg(long)]
    json: bool,
}

/// Runs the subcommand.
pub fn run(args: &RunArgs) -> anyhow::Result<()> {
    if !args.sim {
        bail!("running on a brick is not built yet (issue 7); use --sim for the simulated robot");
    }
    if !(args.duration.is_finite() && args.duration > 0.0 && args.duration <= 3600.0) {
        bail!("--duration {} must be in (0, 3600] s", args.duration);
    }
    let (config, gains, origin) = match (&args.result, args.gains) {
        (Some(path), _) => {
            let record =
                TuneRecord::load(path).with_context(|| format!("loading {}", path.display()))?;
            let mut config = record.config.clone();
            // Run settings and the virtual robot may be overridden; the model comes from the result.
            let overrides = args.config.load()?;
            config.run = overrides.run;
            config.deploy = overrides.deploy;
            config.virtual_brick = overrides.virtual_brick;
            (
                config,
                record.gains(),
                format!("{} ({})", path.display(), &record.config_hash[..12]),
            )
        }
        (None, Some(g)) => (args.config.load()?, g, "--gains".to_string()),
        (None, None) => {
            bail!("give the gains: --result result.toml (from nxtbal tune) or --gains K1,K2")
        }
    };
    let Template::Seed = args.template;
    let options = RunSimOptions {
        gains,
        duration_s: args.duration,
        settings: config.run.clone(),
        push_at_s: args.push,
        held: args.hold,
    };
    let dir = out_dir(&args.out, "run")?;
    let csv_path = dir.join("run.csv");
    let mut writer = csv::Writer::from_path(&csv_path)
        .with_context(|| format!("creating {}", csv_path.display()))?;
    let mut samples = Vec::new();
    let mut write_error = None;
    let report = run_sim(&config, &options, &mut |s: &RunSample| {
        if write_error.is_none() {
            if let Err(e) = writer.serialize(s) {
                write_error = Some(e);
            }
        }
        samples.push(*s);
    });
    writer.flush()?;
    if let Some(e) = write_error {
        return Err(e).with_context(|| format!("writing {}", csv_path.display()));
    }
    let col = |f: fn(&RunSample) -> f64| -> Vec<(f64, f64)> {
        samples.iter().map(|s| (s.t_s, f(s))).collect()
    };
    let chart = Chart {
        title: format!(
            "run --sim, K = [{}, {}]: {}",
            gains.k1,
            gains.k2,
            if report.stayed_up {
                "stayed up"
            } else {
                "fell"
            }
        ),
        x_label: "time (s)".into(),
        log_x: false,
        panels: vec![
            Panel {
                y_label: "pitch (deg)".into(),
                series: vec![
                    Series {
                        name: "true".into(),
                        points: col(|s| s.pitch_deg),
                    },
                    Series {
                        name: "estimated".into(),
                        points: col(|s| s.pitch_est_deg),
                    },
                ],
                log_y: false,
            },
            Panel {
                y_label: "power (%)".into(),
                series: vec![Series {
                    name: "power".into(),
                    points: col(|s| f64::from(s.power)),
                }],
                log_y: false,
            },
            Panel {
                y_label: "wheel speed (deg/s)".into(),
                series: vec![Series {
                    name: "wheels".into(),
                    points: col(|s| s.wheel_speed_deg_s),
                }],
                log_y: false,
            },
            Panel {
                y_label: "gyro offset (counts)".into(),
                series: vec![Series {
                    name: "EMA estimate".into(),
                    points: col(|s| s.offset_est_counts),
                }],
                log_y: false,
            },
        ],
    };
    let [svg, png] = chart.write(&dir, "run")?;
    if args.json {
        let mut j = serde_json::to_value(&report)?;
        j["gains"] = serde_json::json!([gains.k1, gains.k2]);
        j["out_dir"] = serde_json::json!(dir);
        println!("{j}");
        return Ok(());
    }
    println!(
        "gains         K = [{}, {}] from {origin}",
        gains.k1, gains.k2
    );
    println!(
        "loop          {:.1} ms (deploy.loop_period_ms {}, overhead {} ms), EMA weight {}",
        report.loop_period_ms,
        config.deploy.loop_period_ms,
        config.run.overhead_ms,
        config.deploy.gyro_ema_weight
    );
    match report.fell_at_s {
        Some(t) => println!("result        FELL at {t:.2} s"),
        None => println!("result        stayed up for {} s", report.duration_s),
    }
    println!(
        "rms pitch     {:.3} deg; max power {} ({:.0} % of loops at ±100, {:.1} reversals/s)",
        report.rms_pitch_deg,
        report.max_power,
        report.saturated_fraction * 100.0,
        report.power_reversals_per_s
    );
    println!(
        "angle drift   {:+.2} deg (estimate − truth at the end)",
        report.angle_drift_deg
    );
    println!("verdict       {}", report.verdict);
    print_files(&[csv_path, png, svg]);
    Ok(())
}
