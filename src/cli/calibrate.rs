//! `nxtbal calibrate`: the gyro offset as HTWay finds it.

use super::brick::BrickArgs;
use super::experiments::{refuse_implausible, signal_exit_code, stop_flag, stopped_by};
use super::{ConfigArgs, Exit};
use clap::Args;
use nxtbal::config::edit::{update_or_create_config, Setting};
use nxtbal::nxt::brick::Brick;
use nxtbal::workflows::calibrate::{calibrate, CalibrateOptions};
use nxtbal::workflows::plausible;
use nxtbal::workflows::{parse_sensor_port, CaptureError};
use std::path::PathBuf;

/// Most calibration attempts.
pub const MAX_CALIBRATE_ATTEMPTS: usize = 1000;

/// Find the gyro offset as HTWay does.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    #[command(flatten)]
    config: ConfigArgs,
    #[command(flatten)]
    brick: BrickArgs,
    /// Gyro port
    #[arg(long, default_value = "S4", value_parser = parse_sensor_port)]
    port: u8,
    /// Attempts before giving up
    #[arg(long, default_value_t = nxtbal::control::deployed::CALIBRATION_MAX_ATTEMPTS as usize)]
    max_attempts: usize,
    /// Print one JSON object on stdout
    #[arg(long)]
    json: bool,
    /// Store the offset in this config's [gyro] section
    #[arg(long, value_name = "FILE")]
    write_config: Option<PathBuf>,
}

/// Runs `calibrate`.
pub fn calibrate_cmd(args: &CalibrateArgs) -> anyhow::Result<()> {
    if !(1..=MAX_CALIBRATE_ATTEMPTS).contains(&args.max_attempts) {
        usage_bail!(
            "--max-attempts {} is outside 1..={MAX_CALIBRATE_ATTEMPTS}",
            args.max_attempts
        );
    }
    let config = args.config.load()?;
    super::init::prepare_write_config(args.write_config.as_deref(), config.kind())?;
    let template = Some(config.model.kind.template());
    let conn = args.brick.open(&config)?;
    let mut brick = Brick::new(conn.transport);
    let options = CalibrateOptions {
        port: args.port,
        max_attempts: args.max_attempts.max(1),
        ..CalibrateOptions::default()
    };
    let cal =
        calibrate(&mut brick, conn.clock.as_ref(), &options, stop_flag()).map_err(|e| match e {
            nxtbal::workflows::calibrate::CalibrateError::Capture(
                c @ CaptureError::Interrupted { .. },
            ) => anyhow::Error::new(Exit {
                code: signal_exit_code(),
                message: format!("{c} ({})", stopped_by()),
            }),
            nxtbal::workflows::calibrate::CalibrateError::Capture(c) if c.hint().is_some() => {
                anyhow::anyhow!(super::hints::with_hint(&c.to_string(), c.hint()))
            }
            other => anyhow::Error::new(other),
        })?;
    // The accepted batch was the last: it ended as calibrate returned (within a command's
    // latency), and its mean is the offset at its middle.
    let batch_mid_s =
        conn.clock.now_s() - (options.samples.max(1) - 1) as f64 * options.period_s / 2.0;
    let truth =
        super::truth::virtual_gyro(&conn.virtual_brick).map(|g| super::truth::CalibrateTruth {
            offset_counts: g.offset_counts + g.drift_counts_per_min * batch_mid_s / 60.0,
            at_s: batch_mid_s,
            noise_std_counts: g.noise_std_counts,
            drift_counts_per_min: g.drift_counts_per_min,
        });
    if let Err(e) = plausible::gyro_offset(cal.offset_counts) {
        refuse_implausible(&e, args.write_config.as_deref(), None)?;
    }
    if let Some(path) = &args.write_config {
        update_or_create_config(
            path,
            template,
            &[Setting {
                section: "gyro",
                key: "offset_counts",
                value: cal.offset_counts,
            }],
        )?;
    }
    if args.json {
        let mut j = serde_json::to_value(cal)?;
        if let Some(truth) = &truth {
            j["truth"] = serde_json::to_value(truth)?;
        }
        println!("{j}");
    } else {
        println!(
            "offset {:.2} counts (range {} count, attempt {} of at most {})",
            cal.offset_counts, cal.range_counts, cal.attempts, options.max_attempts
        );
        if let Some(t) = &truth {
            println!(
                "truth  {:.2} counts at {:.2} s; noise {} counts, drift {:+} counts/min (the \
                 virtual brick's gyro)",
                t.offset_counts, t.at_s, t.noise_std_counts, t.drift_counts_per_min
            );
        }
        if let Some(path) = &args.write_config {
            println!("stored it in {} [gyro] offset_counts", path.display());
        }
    }
    Ok(())
}
