//! `nxtbal identify FLIGHT`: the robot's parameters from a balancing run's `flight.csv`
//! ([`nxtbal::analysis::identify`]), with their confidence intervals, the prediction against the
//! record (`identify.png`/`.svg`) and, with `--write-config`, the determined ones stored.

use super::plot::{Chart, Panel, Series};
use super::{out_dir, ConfigArgs};
use anyhow::Context;
use clap::Args;
use nxtbal::analysis::identify::{self, Identification, IdentifySetup, PredictionSample};
use nxtbal::config::edit::{update_or_create_config, Setting};
use nxtbal::config::ModelKind;
use nxtbal::control::robust::RobotConfig;
use std::path::PathBuf;

/// `nxtbal identify`.
#[derive(Debug, Args)]
pub struct IdentifyArgs {
    /// The flight record: a `flight.csv` from `run --brick ... --result R`
    #[arg(value_name = "FLIGHT")]
    flight: PathBuf,
    #[command(flatten)]
    config: ConfigArgs,
    /// Output folder for identify.png/.svg [default: ./nxtbal-out/identify-<timestamp>/]
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print one JSON object on stdout
    #[arg(long)]
    json: bool,
    /// Store the parameters the record determines in this config, keeping its comments:
    /// body_mass_kg, com_to_axle_m, motor_inertia_kg_m2 and motor_resistance_ohm (for Kt/Rm) in
    /// [robot], and the output delay as run.overhead_ms
    #[arg(long, value_name = "FILE")]
    write_config: Option<PathBuf>,
    /// The prediction horizon, s: the model restarts from the logged state this often
    #[arg(long, default_value_t = 0.3, value_parser = super::parse_seconds)]
    window: f64,
}

/// Runs `nxtbal identify`.
pub fn run(args: &IdentifyArgs) -> anyhow::Result<()> {
    let config = args.config.load()?;
    if config.kind() != ModelKind::Nxtway {
        anyhow::bail!(
            "identify fits the NXTway-GS robot: it needs a robot file (model.kind = \"nxtway\")"
        );
    }
    super::init::prepare_write_config(args.write_config.as_deref(), config.kind())?;
    let text = std::fs::read_to_string(&args.flight)
        .with_context(|| format!("reading {}", args.flight.display()))?;
    let samples = identify::read_flight_csv(&text)
        .with_context(|| format!("reading {}", args.flight.display()))?;
    let start = RobotConfig::from_config(&config)?.params;
    let setup = IdentifySetup {
        motor_sign: f64::from(config.deploy.motor_sign),
        window_s: args.window,
        max_delay_ms: 2 * config.deploy.loop_period_ms,
        ..IdentifySetup::default()
    };
    let fit = identify::identify(&samples, &start, config.run.overhead_ms, &setup)
        .with_context(|| format!("identifying from {}", args.flight.display()))?;
    let dir = out_dir(&args.out, "identify")?;
    let [svg, png] = chart(&fit).write(&dir, "identify")?;
    let (settings, capped) = settings_of(&fit, config.deploy.loop_period_ms);
    if let Some(path) = &args.write_config
        && !settings.is_empty()
    {
        update_or_create_config(path, Some(config.model.kind.template()), &settings)?;
    }
    if args.json {
        let j = serde_json::json!({
            "flight": args.flight,
            "delay_ms": fit.delay_ms,
            "estimates": fit.estimates,
            "rms_encoder_deg": fit.rms_encoder_deg,
            "rms_gyro_deg_s": fit.rms_gyro_deg_s,
            "windows_used": fit.windows_used,
            "windows_dropped": fit.windows_dropped,
            "notes": capped.iter().collect::<Vec<_>>(),
            "agrees_with_file": agreed(&fit, config.deploy.loop_period_ms),
            "written": args.write_config.as_ref().map(|p| serde_json::json!({
                "config": p,
                "keys": settings
                    .iter()
                    .map(|s| format!("{}.{}", s.section, s.key))
                    .collect::<Vec<_>>(),
            })),
            "out_dir": dir,
            "plot": [png, svg],
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    println!(
        "identify {}: {} windows of {:.2} s fitted ({} dropped: a push, a fall or the model \
         failing), RMS prediction error {:.2} deg (wheels), {:.2} deg/s (gyro)",
        args.flight.display(),
        fit.windows_used,
        args.window,
        fit.windows_dropped,
        fit.rms_encoder_deg,
        fit.rms_gyro_deg_s
    );
    println!(
        "  {:34} {:>11} {:>11}   {:>25}  determined",
        "parameter", "file", "fit", "95 % interval"
    );
    for e in &fit.estimates {
        println!(
            "  {:34} {:>11.4e} {:>11.4e}   [{:>11.4e}, {:>11.4e}]  {}",
            e.name,
            e.start,
            e.value,
            e.ci_low,
            e.ci_high,
            if e.determined { "yes" } else { "no" }
        );
    }
    println!(
        "  (determined: the 95 % interval's half-width is at most {:.0} % of the value; for \
         the gyro, at most 0.5 count. Parameters not determined are left as the file has them.)",
        100.0 * identify::DETERMINED_RELATIVE
    );
    let agree = agreed(&fit, config.deploy.loop_period_ms);
    if !agree.is_empty() {
        println!(
            "  (the file's value is within the interval, so it stays: {})",
            agree.join("; ")
        );
    }
    if let Some(note) = &capped {
        println!("note: {note}");
    }
    if let Some(path) = &args.write_config {
        if settings.is_empty() {
            let why = if fit.estimates.iter().any(|e| e.determined) {
                "nothing the record determines differs from it"
            } else {
                "the record determines nothing"
            };
            println!("{} was left as it was: {why}", path.display());
        } else {
            println!("stored in {}:", path.display());
            for s in &settings {
                println!("  {}.{} = {}", s.section, s.key, s.value);
            }
        }
    }
    super::simulate::print_files(&[png, svg]);
    Ok(())
}

/// The config keys of the determined parameters, and a note when the output delay is longer
/// than the `period_ms` loop and so stored as one period: the loop model (`control::driver`)
/// reads `run.overhead_ms` as the loop's own time, and a longer one would make the simulated loop
/// run late, slower than the program's `deploy.loop_period_ms`. (On the VM the firmware's own
/// output path, the AVR's 2 ms exchange among it, makes 3-5 ms at 4 ms; the robust tune's
/// `robot.tune.output_delay_max_ms` draws delays beyond the stored one.)
///
/// A determined parameter whose 95 % interval holds the file's value is not stored either: the
/// record agrees with the file, whose value may be a sharper bench measurement (motor-test's
/// Kt/Rm is within 0.1 % of the virtual brick's; a balancing record's, 5-8 %).
fn settings_of(fit: &Identification, period_ms: u32) -> (Vec<Setting<'static>>, Option<String>) {
    let determined = |name: &str| {
        fit.estimate(name)
            .is_some_and(|e| e.determined && !agrees(e, period_ms))
    };
    let mut out = Vec::new();
    let p = &fit.params;
    for (name, key, value) in [
        (identify::M_NAME, "body_mass_kg", p.body_mass_kg),
        (identify::L_NAME, "com_to_axle_m", p.com_to_axle()),
        (
            identify::JM_NAME,
            "motor_inertia_kg_m2",
            p.motor_inertia_kg_m2,
        ),
        (
            identify::ALPHA_NAME,
            "motor_resistance_ohm",
            p.motor_resistance_ohm,
        ),
    ] {
        if determined(name) {
            out.push(Setting {
                section: "robot",
                key,
                value: round_sig(value, 4),
            });
        }
    }
    let delay = fit.estimate(identify::DELAY_NAME);
    let note = delay
        .filter(|e| e.determined && e.value > f64::from(period_ms))
        .map(|e| {
            format!(
                "the output delay, {:.1} ms, is longer than the {period_ms} ms loop \
                 (deploy.loop_period_ms); run.overhead_ms takes it as one period, {period_ms}.0 \
                 ms, since nxtbal's loop model reads it as the loop's own time and a longer one \
                 would simulate a loop slower than the program's; robot.tune.output_delay_max_ms \
                 draws delays beyond it in the robust tune",
                e.value
            )
        });
    if determined(identify::DELAY_NAME) {
        out.push(Setting {
            section: "run",
            key: "overhead_ms",
            value: stored_delay_ms(fit.delay_ms, period_ms),
        });
    }
    (out, note)
}

/// The delay as `run.overhead_ms` stores it: to the tenth of a ms (the driver and the tuners
/// take no finer), at most one `period_ms`.
fn stored_delay_ms(delay_ms: f64, period_ms: u32) -> f64 {
    ((delay_ms * 10.0).round() / 10.0).min(f64::from(period_ms))
}

/// Whether the file's value lies within the estimate's 95 % interval; for the output delay,
/// within it as stored (a delay longer than the `period_ms` loop is stored as one period, so a
/// file holding that period agrees, and one holding more does not).
fn agrees(e: &identify::ParamEstimate, period_ms: u32) -> bool {
    if e.name == identify::DELAY_NAME && e.value > f64::from(period_ms) {
        return (e.start - stored_delay_ms(e.value, period_ms)).abs() < 0.05;
    }
    (e.ci_low..=e.ci_high).contains(&e.start)
}

/// The determined parameters the record agrees with the file on (left as the file has them).
fn agreed(fit: &Identification, period_ms: u32) -> Vec<&'static str> {
    let stored = [
        identify::M_NAME,
        identify::L_NAME,
        identify::JM_NAME,
        identify::ALPHA_NAME,
        identify::DELAY_NAME,
    ];
    fit.estimates
        .iter()
        .filter(|e| e.determined && agrees(e, period_ms) && stored.contains(&e.name))
        .map(|e| e.name)
        .collect()
}

fn round_sig(v: f64, digits: i32) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let scale = 10f64.powi(digits - 1 - v.abs().log10().floor() as i32);
    (v * scale).round() / scale
}

/// The prediction against the record: pitch, gyro rate, wheels, power.
fn chart(fit: &Identification) -> Chart {
    let p = &fit.prediction;
    let recorded = |f: fn(&PredictionSample) -> f64| -> Vec<(f64, f64)> {
        p.iter().map(|s| (s.t_s, f(s))).collect()
    };
    // The prediction restarts every window: a break between them.
    let predicted = |f: fn(&PredictionSample) -> f64| -> Vec<(f64, f64)> {
        let mut out = Vec::with_capacity(p.len() + p.len() / 8);
        for (i, s) in p.iter().enumerate() {
            if i > 0 && p[i - 1].window != s.window {
                out.push((s.t_s, f64::NAN));
            }
            out.push((s.t_s, if s.used { f(s) } else { f64::NAN }));
        }
        out
    };
    let panel = |label: &str, rec: &str, f: fn(&PredictionSample) -> f64, g| Panel {
        y_label: label.into(),
        series: vec![
            Series {
                name: rec.into(),
                points: recorded(f),
            },
            Series {
                name: "identified model, from the logged state each window".into(),
                points: predicted(g),
            },
        ],
        ..Default::default()
    };
    Chart {
        title: format!(
            "identify: the identified model against the flight record (delay {:.1} ms)",
            fit.delay_ms
        ),
        x_label: "time (s)".into(),
        log_x: false,
        panels: vec![
            panel(
                "pitch (deg)",
                "program's estimate, corrected",
                |s| s.pitch_deg,
                |s: &PredictionSample| s.pitch_pred_deg,
            ),
            panel(
                "pitch rate (deg/s)",
                "gyro",
                |s| s.gyro_deg_s,
                |s: &PredictionSample| s.gyro_pred_deg_s,
            ),
            panel(
                "wheels rel. body (deg)",
                "encoders",
                |s| s.encoder_deg,
                |s: &PredictionSample| s.encoder_pred_deg,
            ),
            Panel {
                y_label: "power (%)".into(),
                series: vec![Series {
                    name: "power logged".into(),
                    points: recorded(|s| s.power),
                }],
                ..Default::default()
            },
        ],
    }
}

/// The command that learns the robot from a run's flight record: what `run --brick` suggests
/// next, with the robot file in force (`--config`, else `./nxtbal.toml`) as the one to update.
pub(super) fn next_command(flight_csv: &std::path::Path, config: &super::ConfigArgs) -> String {
    let quote = |p: &std::path::Path| {
        let s = p.display().to_string();
        if s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./+:@".contains(c))
        {
            s
        } else {
            format!("'{}'", s.replace('\'', r"'\''"))
        }
    };
    match config.path() {
        Some(robot) if robot == std::path::Path::new(super::DEFAULT_CONFIG_FILE) => format!(
            "nxtbal identify {} --write-config {}",
            quote(flight_csv),
            quote(&robot)
        ),
        Some(robot) => format!(
            "nxtbal identify {} --config {} --write-config {}",
            quote(flight_csv),
            quote(&robot),
            quote(&robot)
        ),
        None => format!(
            "nxtbal identify {} --config ROBOT.toml --write-config ROBOT.toml",
            quote(flight_csv)
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn delay(start: f64, value: f64) -> identify::ParamEstimate {
        identify::ParamEstimate {
            name: identify::DELAY_NAME,
            start,
            value,
            ci_low: value - 0.1,
            ci_high: value + 0.1,
            relative_ci: 0.1 / value,
            determined: true,
        }
    }

    /// A delay longer than the 4 ms loop is stored as 4.0: a file holding 4.0 agrees (nothing
    /// to write again), one holding the delay itself (7.0, within the interval) does not (it
    /// is brought down to the period); within the period the interval decides.
    #[test]
    fn the_output_delay_agrees_with_the_file_as_stored() {
        assert_eq!(stored_delay_ms(7.04, 4), 4.0);
        assert_eq!(stored_delay_ms(3.04, 4), 3.0);
        assert!(agrees(&delay(4.0, 7.0), 4));
        assert!(!agrees(&delay(7.0, 7.0), 4));
        assert!(!agrees(&delay(1.0, 7.0), 4));
        assert!(agrees(&delay(3.05, 3.0), 4));
        assert!(!agrees(&delay(1.0, 3.0), 4));
    }
}
