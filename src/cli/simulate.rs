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
    let (shown, note) = match zoom_s(&response.samples) {
        Some((t, end)) => (
            t,
            format!(" (first {t:.3} s of {end:.3} s: afterwards it stays within 1 % of its peak)"),
        ),
        None => (f64::INFINITY, String::new()),
    };
    let col = |f: fn(&nxtbal::model::Sample) -> f64| -> Vec<(f64, f64)> {
        response
            .samples
            .iter()
            .filter(|s| s.t_s <= shown)
            .map(|s| (s.t_s, f(s)))
            .collect()
    };
    let chart = Chart {
        title: format!("{title}{note}"),
        x_label: "time (s)".into(),
        log_x: false,
        panels: vec![
            Panel::one("theta (rad)", "theta", col(|s| s.theta_rad)),
            Panel::one("theta_dot (rad/s)", "theta_dot", col(|s| s.theta_dot_rad_s)),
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
                ..Default::default()
            },
            Panel::one(
                "base velocity (m/s)",
                "base velocity",
                col(|s| s.base_velocity_m_s),
            ),
        ],
    };
    let [svg, png] = chart.write(dir, "response")?;
    Ok(vec![csv_path, png, svg])
}

/// Where a response is worth looking at: if the pendulum's angle and rate have settled (within
/// 1 % of their peaks for good) before a fifth of the run, three times that settling time (and the
/// run's length); `None` when the motion fills the run.
fn zoom_s(samples: &[nxtbal::model::Sample]) -> Option<(f64, f64)> {
    let end = samples.last()?.t_s;
    let peak = |f: fn(&nxtbal::model::Sample) -> f64| {
        samples.iter().map(|s| f(s).abs()).fold(0.0, f64::max)
    };
    let (theta_peak, rate_peak) = (peak(|s| s.theta_rad), peak(|s| s.theta_dot_rad_s));
    if !(theta_peak.is_finite() && rate_peak.is_finite()) {
        return None;
    }
    let moving = |s: &&nxtbal::model::Sample| {
        s.theta_rad.abs() > 0.01 * theta_peak || s.theta_dot_rad_s.abs() > 0.01 * rate_peak
    };
    let settled = samples.iter().rev().find(moving).map_or(0.0, |s| s.t_s);
    let shown = (3.0 * settled).max(samples.get(10).map_or(0.0, |s| s.t_s));
    (shown < 0.2 * end).then_some((shown, end))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nxtbal::model::Sample;

    fn decay(tau_s: f64) -> Vec<Sample> {
        (0..=10_000)
            .map(|i| {
                let t = i as f64 * 1e-3;
                Sample {
                    t_s: t,
                    theta_rad: (-t / tau_s).exp(),
                    theta_dot_rad_s: -(-t / tau_s).exp() / tau_s,
                    u_m_s2: 0.0,
                    accel_m_s2: 0.0,
                    base_velocity_m_s: 0.0,
                }
            })
            .collect()
    }

    #[test]
    fn a_fast_decay_is_zoomed_to_three_settling_times() {
        // exp(-t/tau) falls to 1 % at tau ln 100.
        let (shown, end) = zoom_s(&decay(0.02)).unwrap();
        let settle = 0.02 * 100f64.ln();
        assert!((shown - 3.0 * settle).abs() < 3.0 * 1e-3, "{shown}");
        assert_eq!(end, 10.0);
        // A slow one fills the run and is not zoomed.
        assert!(zoom_s(&decay(1.0)).is_none());
    }
}
