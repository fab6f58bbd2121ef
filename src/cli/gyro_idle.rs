//! `nxtbal gyro-idle`: raw gyro readings at rest, their drift, noise and Allan deviation.

use super::brick::BrickArgs;
use super::experiments::{
    capture_failed, capture_on_brick, refuse_implausible, stop_flag, CsvSink,
};
use super::plot::{Chart, Mark, Panel, Series};
use super::simulate::print_files;
use super::{out_dir, ConfigArgs};
use clap::Args;
use nxtbal::config::edit::{update_or_create_config, Setting};
use nxtbal::nxt::brick::Brick;
use nxtbal::nxt::transport::Unplugged;
use nxtbal::workflows::gyro_idle::{self, GyroIdleOptions, GyroRecord};
use nxtbal::workflows::parse_sensor_port;
use nxtbal::workflows::plausible;
use std::path::PathBuf;

/// Log raw gyro readings at rest to study its drift.
#[derive(Debug, Args)]
pub struct GyroIdleArgs {
    #[command(flatten)]
    config: ConfigArgs,
    #[command(flatten)]
    brick: BrickArgs,
    /// Gyro port
    #[arg(long, default_value = "S4", value_parser = parse_sensor_port)]
    port: u8,
    /// Readings to take [default: 513 on a seed file, as the seed logged; 3000 on a robot file
    /// (60 s at 20 ms, so that a typical drift moves the offset across a whole count, which the
    /// noise and drift estimates under the rounding need)]
    #[arg(long)]
    samples: Option<usize>,
    /// Time between readings, ms
    #[arg(long, default_value_t = 20.0)]
    period_ms: f64,
    /// Control-loop period the recommended EMA offset weight is for, ms [default: the config's
    /// deploy.loop_period_ms]
    #[arg(long)]
    loop_period_ms: Option<f64>,
    /// Output folder [default: ./nxtbal-out/gyro-idle-<timestamp>/]
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print one JSON object on stdout
    #[arg(long)]
    json: bool,
    /// Store the measured noise (of the signal under the rounding to whole counts) and drift in
    /// this config's [gyro] section and the recommended EMA weight in its [deploy]
    /// gyro_ema_weight (comments are kept)
    #[arg(long, value_name = "FILE")]
    write_config: Option<PathBuf>,
    /// Log on the brick itself (exact timing), as the seed did: generate, compile and run a program
    #[arg(long)]
    on_brick: bool,
    /// No progress bar
    #[arg(long, short)]
    quiet: bool,
}

/// Most readings `gyro-idle` takes.
pub const MAX_GYRO_SAMPLES: usize = gyro_idle::MAX_SAMPLES;
/// Longest `gyro-idle` run, s.
pub const MAX_GYRO_IDLE_S: f64 = 3600.0;

/// `gyro-idle`'s readings on a seed file: the seed's 513.
pub const SEED_GYRO_SAMPLES: usize = 513;
/// `gyro-idle`'s readings on a robot file: 60 s at 20 ms.
pub const ROBOT_GYRO_SAMPLES: usize = 3000;

/// Runs `gyro-idle`.
pub fn gyro_idle(args: &GyroIdleArgs) -> anyhow::Result<()> {
    let config = args.config.load()?;
    super::init::prepare_write_config(args.write_config.as_deref(), config.kind())?;
    let template = Some(config.model.kind.template());
    let samples = args.samples.unwrap_or(match config.kind() {
        nxtbal::config::ModelKind::Seed => SEED_GYRO_SAMPLES,
        nxtbal::config::ModelKind::Nxtway => ROBOT_GYRO_SAMPLES,
    });
    let loop_period_ms = args
        .loop_period_ms
        .unwrap_or(f64::from(config.deploy.loop_period_ms));
    if !(3..=MAX_GYRO_SAMPLES).contains(&samples) {
        usage_bail!("--samples {} is outside 3..={MAX_GYRO_SAMPLES}", samples);
    }
    if !(args.period_ms.is_finite() && args.period_ms > 0.0 && args.period_ms <= 60_000.0) {
        usage_bail!("--period-ms {} is outside (0, 60000] ms", args.period_ms);
    }
    if !(loop_period_ms.is_finite() && loop_period_ms > 0.0 && loop_period_ms <= 1000.0) {
        usage_bail!(
            "--loop-period-ms {loop_period_ms} is outside (0, 1000] ms (it defaults to \
             deploy.loop_period_ms)"
        );
    }
    let planned_s = samples as f64 * args.period_ms / 1000.0;
    if planned_s > MAX_GYRO_IDLE_S {
        usage_bail!(
            "--samples {} at --period-ms {} would take {planned_s:.0} s, more than the limit of \
             {MAX_GYRO_IDLE_S} s; take fewer readings or shorten the period",
            samples,
            args.period_ms
        );
    }
    let dir = out_dir(&args.out, "gyro-idle")?;
    let csv_path = dir.join("gyro_idle.csv");
    let mut sink = CsvSink::create(csv_path.clone())?;
    let mut conn = args.brick.open(&config)?;
    let mut brick = Brick::new(std::mem::replace(
        &mut conn.transport,
        Box::new(Unplugged("none".into())),
    ));
    let options = GyroIdleOptions {
        port: args.port,
        samples,
        period_s: args.period_ms / 1000.0,
    };
    if !args.json {
        eprintln!(
            "gyro-idle on S{} of {}: {} readings {} ms apart; keep the gyro still; Ctrl-C stops",
            args.port + 1,
            brick.describe(),
            samples,
            args.period_ms
        );
    }
    // When the record started on the brick's clock (unknown for --on-brick: the brick timed it).
    let mut start_s: Option<f64> = None;
    let records = if args.on_brick {
        if !args.json {
            eprintln!(
                "--on-brick: the brick logs the readings itself (nxtbal_gyro.rxe writes \
                 gyro_idle.csv); nxtbal pulls the file when the program ends"
            );
        }
        let spec = nxtbal::nxc::generate::GyroIdleSpec {
            samples: samples as u32,
            period_ms: args.period_ms.round() as u32,
            gyro_port: args.port + 1,
            csv_name: "gyro_idle.csv".into(),
        };
        let program = nxtbal::nxc::generate::gyro_idle_program(&spec, &nxtbal::io::utc_now_iso())?;
        let timeout_s = 30.0 + samples as f64 * args.period_ms / 1000.0 * 2.0;
        let csv = capture_on_brick(
            &config,
            &conn,
            &mut brick,
            program,
            &spec.csv_name,
            timeout_s,
            &args.brick,
        )?;
        let mut records = Vec::new();
        for r in nxtbal::nxc::upload::parse_gyro_idle_csv(&csv)? {
            let (Ok(tick_ms), Ok(raw_counts)) =
                (u64::try_from(r.tick_ms), u16::try_from(r.raw_counts))
            else {
                anyhow::bail!(
                    "the brick's gyro_idle.csv has an impossible row: {} ms, {} counts",
                    r.tick_ms,
                    r.raw_counts
                );
            };
            let record = GyroRecord {
                tick_ms,
                raw_counts,
            };
            sink.push(&record)?;
            records.push(record);
        }
        records
    } else {
        let bar = super::progress::capture_bar(samples as u64, args.quiet || args.json);
        let clock = conn.clock.as_ref();
        let records = gyro_idle::capture(
            &mut brick,
            clock,
            &options,
            stop_flag(),
            &mut |r: &GyroRecord| {
                // The record's t = 0 on the brick's clock (late by at most a command's latency).
                start_s.get_or_insert(clock.now_s() - r.tick_ms as f64 / 1000.0);
                bar.inc(1);
                sink.push(r)
            },
        );
        bar.finish_and_clear();
        // The gyro's capture moves no motor: nothing to say about motors.
        records.map_err(|e| capture_failed(e, &sink.path, ""))?
    };
    if let Err(e) = plausible::gyro(
        records
            .iter()
            .map(|r| (r.tick_ms as f64 / 1000.0, r.raw_counts)),
    ) {
        refuse_implausible(&e, args.write_config.as_deref(), Some(&csv_path))?;
    }
    let report = gyro_idle::analyse(&records, loop_period_ms / 1000.0);
    // Measured first; only then the in-process virtual brick's own gyro, beside it.
    let truth =
        super::truth::virtual_gyro(&conn.virtual_brick).map(|g| super::truth::GyroIdleTruth {
            offset_counts_at_start: start_s
                .map(|t| g.offset_counts + g.drift_counts_per_min * t / 60.0),
            start_s,
            noise_std_counts: g.noise_std_counts,
            drift_counts_per_min: g.drift_counts_per_min,
        });
    let window = ((1000.0 / args.period_ms).round() as usize).clamp(1, records.len().max(1));
    let raw = Chart {
        title: format!("Raw gyro at rest, S{}", args.port + 1),
        x_label: "time (s)".into(),
        log_x: false,
        panels: vec![Panel {
            y_label: "raw (counts)".into(),
            series: vec![
                Series {
                    name: "raw".into(),
                    points: records
                        .iter()
                        .map(|r| (r.tick_ms as f64 / 1000.0, f64::from(r.raw_counts)))
                        .collect(),
                },
                Series {
                    name: format!("1 s moving average ({} samples)", window),
                    points: moving_average(&records, window),
                },
                Series {
                    name: format!("drift {:+.2} counts/min", report.drift_counts_per_min),
                    points: records
                        .iter()
                        .map(|r| {
                            let t = r.tick_ms as f64 / 1000.0;
                            (
                                t,
                                report.offset_counts_at_start
                                    + report.drift_counts_per_min / 60.0 * t,
                            )
                        })
                        .collect(),
                },
            ],
            log_y: false,
            ..Default::default()
        }],
    };
    let allan = Chart {
        title: "Overlapping Allan deviation".into(),
        x_label: "averaging time tau (s)".into(),
        log_x: true,
        panels: vec![Panel {
            y_label: "Allan deviation (counts)".into(),
            series: vec![Series {
                name: "ADEV".into(),
                points: report
                    .allan
                    .iter()
                    .map(|p| (p.tau_s, p.adev_counts))
                    .collect(),
            }],
            log_y: true,
            marks: allan_marks(&report),
            ..Default::default()
        }],
    };
    let [svg1, png1] = raw.write(&dir, "gyro_idle")?;
    let [svg2, png2] = allan.write(&dir, "allan")?;
    // What is printed is what is stored.
    let noise = (report.noise_std_counts * 1000.0).round() / 1000.0;
    let drift = (report.drift_counts_per_min * 1000.0).round() / 1000.0;
    let ema: f64 = format!("{:.4e}", report.recommended_ema_weight).parse()?;
    if let Some(path) = &args.write_config {
        // A drift the record cannot determine is not stored: the file's stays. The noise's upper
        // bound is (a simulation given it is no kinder than the gyro), and the EMA weight, which
        // depends only on noise / drift, what the record does tell.
        let mut settings = vec![Setting {
            section: "gyro",
            key: "noise_std_counts",
            value: noise,
        }];
        if !report.drift_is_uncertain {
            settings.push(Setting {
                section: "gyro",
                key: "drift_counts_per_min",
                value: drift,
            });
        }
        settings.push(Setting {
            section: "deploy",
            key: "gyro_ema_weight",
            value: ema,
        });
        update_or_create_config(path, template, &settings)?;
    }
    if args.json {
        let mut j = serde_json::to_value(&report)?;
        j["warnings"] = serde_json::json!(super::hints::warnings(&report.warnings));
        j["out_dir"] = serde_json::json!(dir);
        if let Some(truth) = &truth {
            j["truth"] = serde_json::to_value(truth)?;
        }
        println!("{j}");
        return Ok(());
    }
    for w in super::hints::warnings(&report.warnings) {
        eprintln!("warning: {w}");
    }
    let wanted = args.period_ms;
    if report.period_ms_mean > wanted * 1.1 {
        eprintln!(
            "warning: the link could not keep {wanted} ms: the mean period was {:.1} ms",
            report.period_ms_mean
        );
    }
    println!(
        "samples        {} at {:.2} ms (jitter {:.2} ms)",
        report.samples, report.period_ms_mean, report.period_ms_jitter
    );
    println!(
        "mean           {:.3} counts, std {:.3} counts",
        report.mean_counts, report.std_counts
    );
    println!(
        "drift          {drift:+} counts/min from {:.2} counts; noise around it {noise} counts \
         ({}the signal's before the rounding to whole counts; the readings' own spread {:.3})",
        report.offset_counts_at_start,
        if report.noise_std_is_upper_bound {
            "an upper bound on "
        } else {
            ""
        },
        report.quantized_noise_std_counts
    );
    let fmt_end = |v: Option<f64>| v.map_or("unbounded".to_string(), |v| format!("{v:+.3}"));
    println!(
        "drift error    {} counts/min standard error; 95 % {} to {}{}",
        report
            .drift_std_error_counts_per_min
            .map_or("unbounded".to_string(), |v| format!("{v:.3}")),
        fmt_end(report.drift_range_counts_per_min[0]),
        fmt_end(report.drift_range_counts_per_min[1]),
        if report.drift_is_uncertain {
            format!(
                " (UNCERTAIN: the record tells only drift/noise = {:.2} per min{})",
                report.drift_over_noise_per_min,
                report.suggested_samples.map_or(String::new(), |n| format!(
                    "; --samples {n} or more to determine it"
                ))
            )
        } else {
            String::new()
        }
    );
    if let Some(t) = &truth {
        let offset = t
            .offset_counts_at_start
            .map_or(String::new(), |o| format!(" from {o:.2} counts"));
        println!(
            "truth          drift {:+} counts/min{offset}; noise {} counts (the virtual brick's \
             gyro)",
            t.drift_counts_per_min, t.noise_std_counts
        );
    }
    if let (Some(arw), Some(b)) = (report.angle_random_walk, report.bias_instability_counts) {
        println!("allan          angle random walk {arw:.4} counts*sqrt(s), bias instability {b:.4} counts");
    }
    println!(
        "ema weight     {ema} per {loop_period_ms} ms loop (HTWay's EMAOFFSET; HTWay ships 0.0005)"
    );
    if let Some(path) = &args.write_config {
        println!(
            "stored them in {} ([gyro] noise_std_counts, the noise under the rounding{}, {}; \
             [deploy] gyro_ema_weight{})",
            path.display(),
            if report.noise_std_is_upper_bound {
                " (its upper bound)"
            } else {
                ""
            },
            if report.drift_is_uncertain {
                "not drift_counts_per_min: the record does not determine it, the file's is kept"
            } else {
                "drift_counts_per_min"
            },
            if report.drift_is_uncertain {
                ", from drift/noise, which the record does tell"
            } else {
                ""
            }
        );
    }
    print_files(&[csv_path, png1, svg1, png2, svg2]);
    Ok(())
}

/// The centred moving average of the raw readings over `window` samples, at each reading's time.
fn moving_average(records: &[GyroRecord], window: usize) -> Vec<(f64, f64)> {
    let half = window / 2;
    let mut prefix = vec![0.0];
    for r in records {
        prefix.push(prefix.last().copied().unwrap_or(0.0) + f64::from(r.raw_counts));
    }
    (0..records.len())
        .map(|i| {
            let (lo, hi) = (i.saturating_sub(half), (i + half + 1).min(records.len()));
            (
                records[i].tick_ms as f64 / 1000.0,
                (prefix[hi] - prefix[lo]) / (hi - lo) as f64,
            )
        })
        .collect()
}

/// Marks on the Allan plot: the angle random walk read at tau = 1 s and the bias instability at
/// the curve's minimum.
fn allan_marks(report: &gyro_idle::GyroIdleReport) -> Vec<Mark> {
    let arw = report.angle_random_walk.map(|arw| Mark {
        x: 1.0,
        label: format!("angle random walk {arw:.3} counts·√s (at τ = 1 s)"),
    });
    let floor = report
        .allan
        .iter()
        .min_by(|a, b| a.adev_counts.total_cmp(&b.adev_counts));
    let bias = report
        .bias_instability_counts
        .zip(floor)
        .map(|(b, p)| Mark {
            x: p.tau_s,
            label: format!("bias instability {b:.3} counts (τ = {:.3} s)", p.tau_s),
        });
    arw.into_iter().chain(bias).collect()
}
