//! `nxtbal simulate`: one run of the seed's model with given gains.

use super::plot::{Chart, Panel, Series};
use super::{out_dir, parse_gains, ConfigArgs};
use anyhow::Context;
use clap::Args;
use nxtbal::model::{simulate, Gains, Response, SimSetup};
use std::path::{Path, PathBuf};

/// Simulate the seed's model with given gains.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Gains K1,K2 for u = -(K1 theta + K2 theta_dot), e.g. 19800,630
    #[arg(long, value_parser = parse_gains, allow_hyphen_values = true)]
    gains: Gains,
    /// Output folder [default: ./nxtbal-out/simulate-<timestamp>/]
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print one JSON object on stdout instead of text
    #[arg(long)]
    json: bool,
}

/// Runs the subcommand.
pub fn run(args: &SimulateArgs) -> anyhow::Result<()> {
    let config = args.config.load()?;
    let setup = SimSetup::from_config(&config);
    let response = simulate(&setup, args.gains);
    let dir = out_dir(&args.out, "simulate")?;
    let files = write_response(
        &dir,
        &response,
        &format!("Response with K = [{}, {}]", args.gains.k1, args.gains.k2),
    )?;
    let final_abs = response.final_abs_theta();
    if args.json {
        let json = serde_json::json!({
            "gains": [args.gains.k1, args.gains.k2],
            "integral_gain": args.gains.ki,
            "final_abs_theta_rad": final_abs,
            "accel_saturated": response.accel_saturated,
            "velocity_saturated": response.velocity_saturated,
            "samples": response.samples.len(),
            "out_dir": dir,
        });
        println!("{json}");
    } else {
        println!(
            "final |theta|       {final_abs:.6e} rad at t = {} s",
            setup.duration_s()
        );
        println!("accel saturated     {}", yes_no(response.accel_saturated));
        println!(
            "velocity saturated  {}",
            yes_no(response.velocity_saturated)
        );
        print_files(&files);
    }
    Ok(())
}

fn yes_no(b: bool) -> &'static str {
    if b {
        "yes"
    } else {
        "no"
    }
}

/// Prints the files written.
pub fn print_files(files: &[PathBuf]) {
    println!("wrote:");
    for f in files {
        println!("  {}", f.display());
    }
}

/// Writes `response.csv` and the `response` plot into `dir`.
pub fn write_response(
    dir: &Path,
    response: &Response,
    title: &str,
) -> anyhow::Result<Vec<PathBuf>> {
    let csv_path = dir.join("response.csv");
    nxtbal::io::write_csv(&csv_path, &response.samples)
        .with_context(|| format!("writing {}", csv_path.display()))?;
    let col = |f: fn(&nxtbal::model::Sample) -> f64| -> Vec<(f64, f64)> {
        response.samples.iter().map(|s| (s.t_s, f(s))).collect()
    };
    let chart = Chart {
        title: title.to_string(),
        x_label: "time (s)".into(),
        log_x: false,
        panels: vec![
            Panel {
                y_label: "theta (rad)".into(),
                series: vec![Series {
                    name: "theta".into(),
                    points: col(|s| s.theta_rad),
                }],
                log_y: false,
            },
            Panel {
                y_label: "theta_dot (rad/s)".into(),
                series: vec![Series {
                    name: "theta_dot".into(),
                    points: col(|s| s.theta_dot_rad_s),
                }],
                log_y: false,
            },
            Panel {
                y_label: "acceleration (m/s^2)".into(),
                series: vec![
                    Series {
                        name: "u commanded".into(),
                        points: col(|s| s.u_m_s2),
                    },
                    Series {
                        name: "applied".into(),
                        points: col(|s| s.accel_m_s2),
                    },
                ],
                log_y: false,
            },
            Panel {
                y_label: "base velocity (m/s)".into(),
                series: vec![Series {
                    name: "base velocity".into(),
                    points: col(|s| s.base_velocity_m_s),
                }],
                log_y: false,
            },
        ],
    };
    let [svg, png] = chart.write(dir, "response")?;
    Ok(vec![csv_path, png, svg])
}
