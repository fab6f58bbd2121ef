//! `nxtbal motor-test`, `gyro-idle` and `calibrate`: the seed's bench experiments on any brick.

use super::brick::BrickArgs;
use super::plot::{Chart, Mark, Panel, Series};
use super::simulate::print_files;
use super::{out_dir, ConfigArgs, Exit};
use anyhow::Context;
use clap::{Args, ValueEnum};
use nxtbal::config::edit::{update_or_create_config, Setting};
use nxtbal::model::motor::DcMotorParams;
use nxtbal::model::nxtway::NxtwayParams;
use nxtbal::nxt::brick::Brick;
use nxtbal::nxt::transport::Unplugged;
use nxtbal::workflows::calibrate::{calibrate, CalibrateOptions};
use nxtbal::workflows::gyro_idle::{self, GyroIdleOptions, GyroRecord};
use nxtbal::workflows::motor_test::{self, IdentifyOptions, MotorRecord, MotorTestOptions};
use nxtbal::workflows::plausible::{self, Implausible};
use nxtbal::workflows::{parse_motor_port, parse_sensor_port, CaptureError};
use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

/// The signal that stopped the command (0: none yet).
static SIGNAL: AtomicUsize = AtomicUsize::new(0);

/// The stop flag: set by SIGINT (Ctrl-C), SIGTERM (`timeout`, systemd) or SIGHUP (a closing
/// terminal), checked before every sample. Calling it installs the handlers, so only commands that
/// check the flag catch these signals; the others end the default way.
pub fn stop_flag() -> &'static AtomicBool {
    static STOP: OnceLock<&'static AtomicBool> = OnceLock::new();
    STOP.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        for sig in [SIGINT, SIGTERM, SIGHUP] {
            // If a handler cannot be installed, that signal ends the process the default way.
            let _ = signal_hook::flag::register(sig, flag.clone());
            // SAFETY: the action only stores to an atomic, which is async-signal-safe.
            let _ = unsafe {
                signal_hook::low_level::register(sig, move || {
                    SIGNAL.store(sig as usize, Ordering::SeqCst)
                })
            };
        }
        let flag: &'static Arc<AtomicBool> = Box::leak(Box::new(flag));
        flag.as_ref()
    })
}

/// The exit status for a command stopped by a signal: 128 + its number (130 for SIGINT, 143 for
/// SIGTERM, 129 for SIGHUP); 130 when no signal was recorded (a stop flag set otherwise).
pub fn signal_exit_code() -> i32 {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => 128 + SIGINT,
        n => 128 + n as i32,
    }
}

/// The exit status of the signal caught so far (128 + its number), if one was.
pub fn signal_received() -> Option<i32> {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        n => Some(128 + n as i32),
    }
}

/// What set the stop flag without a signal (the live page's Stop button), if anything did.
static STOPPED_BY: OnceLock<&'static str> = OnceLock::new();

/// Stops the command as Ctrl-C does (the same flag, the same way out: brake, then coast), on
/// behalf of `by` (named in the command's message; its exit status is Ctrl-C's, 130).
pub fn request_stop(by: &'static str) {
    let _ = STOPPED_BY.set(by);
    stop_flag().store(true, Ordering::SeqCst);
}

/// What stopped the command, for its message.
pub fn stopped_by() -> &'static str {
    match SIGNAL.load(Ordering::SeqCst) as i32 {
        SIGTERM => "SIGTERM",
        SIGHUP => "SIGHUP",
        0 => STOPPED_BY.get().copied().unwrap_or("Ctrl-C (SIGINT)"),
        _ => "Ctrl-C (SIGINT)",
    }
}

/// A CSV file written record by record, each flushed whole, so a fault keeps what was captured
/// and a full disk never leaves a cut-off row.
pub struct CsvSink {
    /// Where it is.
    pub path: PathBuf,
    writer: nxtbal::io::CsvAppender<File>,
}

impl CsvSink {
    /// Creates the file.
    pub fn create(path: PathBuf) -> anyhow::Result<CsvSink> {
        let writer = nxtbal::io::CsvAppender::create(&path)
            .with_context(|| format!("creating {}", path.display()))?;
        Ok(CsvSink { path, writer })
    }

    /// Appends one record.
    pub fn push<T: serde::Serialize>(&mut self, record: &T) -> std::io::Result<()> {
        self.writer.push(record)
    }
}

/// Turns a capture that ended early into the message and exit code a user needs.
/// `motors` is what to say about the motors ([`super::brick::motors_note`]).
pub fn capture_failed(err: CaptureError, csv: &Path, motors: &str) -> anyhow::Error {
    let kept = err.samples();
    let interrupted = matches!(err, CaptureError::Interrupted { .. });
    let code = if interrupted { signal_exit_code() } else { 1 };
    let mut message = super::hints::with_hint(&err.to_string(), err.hint());
    if interrupted {
        message.push_str(&format!(" ({})", stopped_by()));
    }
    if let Some(source) = std::error::Error::source(&err) {
        message.push_str(&format!(": {source}"));
    }
    anyhow::Error::new(Exit {
        code,
        message: format!(
            "{message}. {motors}; {kept} records are kept in {}",
            csv.display()
        ),
    })
}

/// What a measurement past its plausibility limit ([`plausible`]) means: with `--write-config`
/// (`store`), an error (exit 1) saying that nothing was stored, which value broke which limit
/// and where the captured record is kept (`kept`); without it, a warning.
fn refuse_implausible(
    err: &Implausible,
    store: Option<&Path>,
    kept: Option<&Path>,
) -> anyhow::Result<()> {
    let kept = kept.map_or(String::new(), |p| {
        format!("; the record is kept in {}", p.display())
    });
    match store {
        Some(path) => anyhow::bail!(
            "nothing was stored in {}: {err}. The brick or its link is misbehaving{kept}",
            path.display()
        ),
        None => {
            eprintln!("warning: {err}. The brick or its link is misbehaving{kept}");
            Ok(())
        }
    }
}

/// The on-brick name of a logging program of `kind` (`motor_test` -> `nxtbal_motor.rxe`): its
/// first word, so that it fits the NXT's 19 characters.
fn on_brick_program_name(kind: &str) -> String {
    format!("nxtbal_{}.rxe", kind.split('_').next().unwrap_or(kind))
}

/// Runs a logging program on the brick (generated, compiled with nbc, uploaded), waits for it,
/// downloads its CSV and cleans the brick up.
fn capture_on_brick(
    config: &nxtbal::config::Config,
    conn: &nxtbal::workflows::connect::Connection,
    brick: &mut Brick,
    program: nxtbal::nxc::generate::Program,
    csv_name: &str,
    timeout_s: f64,
    brick_args: &BrickArgs,
) -> anyhow::Result<Vec<u8>> {
    let name = on_brick_program_name(program.kind);
    nxtbal::nxc::check_program_name(&name).map_err(anyhow::Error::msg)?;
    let compiled = nxtbal::workflows::deploy::build(
        &program,
        &format!("nxtbal_{}.nxc", program.kind),
        &config.deploy.nbc_path,
    )
    .context("compiling the logging program")?;
    let bar = indicatif::ProgressBar::new(0);
    let capture = nxtbal::nxc::upload::Capture {
        program: &name,
        rxe: &compiled.rxe,
        csv_name,
        timeout_s,
        poll_period_s: 0.25,
        stop: Some(stop_flag()),
    };
    let csv = nxtbal::nxc::upload::run_capture(
        brick,
        conn.clock.as_ref(),
        &capture,
        &mut |phase, done, total| {
            bar.set_message(format!("{phase:?}"));
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        },
    );
    bar.finish_and_clear();
    let Err(e) = csv else {
        return csv.map_err(anyhow::Error::from);
    };
    // Whatever ended the capture early, the program is stopped (by run_capture) and, for a
    // program that drives motors, they are braked, then left to coast. (The gyro's logger moves
    // none, so its errors say nothing of motors.)
    let motors = if program.kind.starts_with("motor") {
        match nxtbal::workflows::stop_motors(brick, &[0, 1, 2], Some(conn.clock.as_ref())) {
            Ok(()) => "; the motors were stopped".to_string(),
            Err(err) => format!(
                "; {err}; could not confirm the motors stopped: run `{}`",
                super::brick::stop_command(brick_args)
            ),
        }
    } else {
        String::new()
    };
    if matches!(e, nxtbal::nxc::upload::InstallError::Interrupted { .. }) {
        return Err(anyhow::Error::new(Exit {
            code: signal_exit_code(),
            message: format!("{e} ({}){motors}", stopped_by()),
        }));
    }
    Err(anyhow::Error::new(e).context(format!("running {name} on the brick{motors}")))
}

/// Which measurement `--write-config` stores.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum SaturationFrom {
    /// The first-order fit (robust to encoder quantisation)
    Fit,
    /// The maxima of the differences (the seed's method)
    Differences,
}

/// Measure a motor: the seed's saturations, or on a robot file its DC motor constants.
///
/// On a seed file: full forward and reverse, 2 s each, twice, then stop; the saturations go to
/// [actuator]. On a robot file (model.kind = "nxtway"): power steps at six levels, each followed
/// by a coast-down, at the battery level the brick reports; it identifies the back-EMF, torque
/// constant, resistance and friction, assuming the file's rotor inertia and Kt/Kb, and they go to
/// [robot].
#[derive(Debug, Args)]
pub struct MotorTestArgs {
    #[command(flatten)]
    config: ConfigArgs,
    #[command(flatten)]
    brick: BrickArgs,
    /// Motor port
    #[arg(long, default_value = "A", value_parser = parse_motor_port)]
    port: u8,
    /// Output folder [default: ./nxtbal-out/motor-test-<timestamp>/]
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print one JSON object on stdout
    #[arg(long)]
    json: bool,
    /// Store what was measured in this config, keeping its comments: the saturations in [actuator]
    /// (seed file) or back_emf_v_s_rad, torque_constant_n_m_a, motor_resistance_ohm and
    /// friction_body_motor in [robot] (robot file)
    #[arg(long, value_name = "FILE")]
    write_config: Option<PathBuf>,
    /// Which measurement --write-config stores
    #[arg(long, value_enum, default_value = "fit")]
    saturation_from: SaturationFrom,
    /// Log on the brick itself (exact timing, no link in the record): generate, compile and run a
    /// logging program (the seed's schedule every 10 ms, or on a robot file the DC schedule every
    /// 2 ms)
    #[arg(long)]
    on_brick: bool,
    /// Robot file: this run has a known inertia (kg m^2) added to the motor's shaft; combined with
    /// the bare run of --baseline it measures the inertia J instead of assuming it
    #[arg(long, value_name = "KG_M2", requires = "baseline")]
    added_inertia_kg_m2: Option<f64>,
    /// Robot file: the bare run's output folder (or its motor_test.json), for
    /// --added-inertia-kg-m2
    #[arg(long, value_name = "DIR_OR_FILE", requires = "added_inertia_kg_m2")]
    baseline: Option<PathBuf>,
    /// No progress bar
    #[arg(long, short)]
    quiet: bool,
}

/// The robot's parameters on a robot (`nxtway`) file; `None` on a seed file.
fn robot_of(config: &nxtbal::config::Config) -> Option<NxtwayParams> {
    config.robot.as_ref().map(NxtwayParams::from_robot)
}

/// Significant digits the identified motor constants are stored with.
fn four_digits(x: f64) -> f64 {
    format!("{x:.3e}").parse().unwrap_or(x)
}

/// A fitted model's angles (from 0 at the first sample) to draw over the measurement.
struct Fitted {
    name: String,
    angles_deg: Vec<f64>,
}

/// The chart of a motor test's records with a fitted model drawn over the angle and velocity
/// (its velocity by the same differences as the measured one).
fn motor_chart(records: &[MotorRecord], port: u8, fit: &Fitted, accel: bool) -> Chart {
    let t: Vec<f64> = records.iter().map(|r| r.t_s).collect();
    let series = |name: &str, f: fn(&MotorRecord) -> f64| Series {
        name: name.into(),
        points: t.iter().copied().zip(records.iter().map(f)).collect(),
    };
    let start_deg = records.first().map_or(0.0, |r| r.rotation_deg);
    let fitted: Vec<(f64, f64)> = t
        .iter()
        .copied()
        .zip(fit.angles_deg.iter().map(|a| a + start_deg))
        .collect();
    let fitted_velocity: Vec<(f64, f64)> = fitted
        .windows(2)
        .map(|w| (w[1].0, (w[1].1 - w[0].1) / (w[1].0 - w[0].0)))
        .collect();
    let mut panels = vec![
        Panel {
            y_label: "rotation (deg)".into(),
            series: vec![
                series("rotation", |r| r.rotation_deg),
                Series {
                    name: fit.name.clone(),
                    points: fitted,
                },
            ],
            ..Default::default()
        },
        Panel {
            y_label: "velocity (deg/s)".into(),
            series: vec![
                series("velocity", |r| r.velocity_deg_s),
                Series {
                    name: fit.name.clone(),
                    points: fitted_velocity,
                },
            ],
            ..Default::default()
        },
        Panel {
            y_label: "commanded power (%)".into(),
            series: vec![series("power", |r| f64::from(r.power))],
            ..Default::default()
        },
    ];
    if accel {
        panels.push(Panel {
            y_label: "acceleration (deg/s^2)".into(),
            series: vec![series("acceleration", |r| r.accel_deg_s2)],
            ..Default::default()
        });
    }
    Chart {
        title: format!("Motor test, port {}", (b'A' + port) as char),
        x_label: "time (s)".into(),
        log_x: false,
        panels,
    }
}

/// `motor-test` on a robot file: identify the DC motor's constants.
/// What `--on-brick` needs to compile, upload and run the logging program.
struct OnBrick<'a> {
    config: &'a nxtbal::config::Config,
    conn: &'a nxtbal::workflows::connect::Connection,
}

/// The bare run's fit from its output folder or `motor_test.json`.
fn read_baseline(path: &Path, port: u8) -> anyhow::Result<nxtbal::analysis::dc_motor::DcNumbers> {
    let file = if path.is_dir() {
        path.join("motor_test.json")
    } else {
        path.to_path_buf()
    };
    let bytes = nxtbal::io::read_input_file(&file, nxtbal::io::MAX_INPUT_FILE_BYTES)
        .with_context(|| format!("reading the --baseline run {}", file.display()))?;
    let j: serde_json::Value = serde_json::from_slice(&bytes)
        .with_context(|| format!("{} is not a motor-test JSON", file.display()))?;
    if !j["dc"]["inertia_run"].is_null() {
        anyhow::bail!(
            "{} is an added-inertia run: --baseline needs the bare run (without --added-inertia-kg-m2)",
            file.display()
        );
    }
    let name = |p: u8| char::from(b'A' + p);
    match &j["port"] {
        serde_json::Value::Null => {}
        v => match v.as_u64() {
            // The output ports A, B, C are 0, 1, 2.
            Some(p) if p < 3 => {
                if p != u64::from(port) {
                    anyhow::bail!(
                        "{} tested port {}, this run port {}: both runs must test the same motor",
                        file.display(),
                        name(p as u8),
                        name(port)
                    );
                }
            }
            _ => anyhow::bail!(
                "{} names port {v}, not an output port (0, 1 or 2 for A, B, C): it is not a motor-test JSON",
                file.display()
            ),
        },
    }
    serde_json::from_value(j["dc"]["fit"].clone()).with_context(|| {
        format!(
            "{} has no DC fit (dc.fit with speed_per_volt_rad_s_v, drive_time_constant_s, coast_time_constant_s)",
            file.display()
        )
    })
}

#[allow(clippy::too_many_arguments)]
fn motor_test_dc(
    args: &MotorTestArgs,
    template: &str,
    robot: &NxtwayParams,
    brick: &mut Brick,
    clock: &dyn nxtbal::nxt::clock::Clock,
    dir: &Path,
    truth: Option<serde_json::Value>,
    on_brick: Option<OnBrick>,
) -> anyhow::Result<()> {
    let added = match (args.added_inertia_kg_m2, &args.baseline) {
        (Some(x), Some(path)) => {
            if !(x.is_finite() && x > 0.0) {
                usage_bail!(
                    "--added-inertia-kg-m2 is {x}: it must be a positive inertia in kg m^2"
                );
            }
            Some(motor_test::AddedInertia {
                added_inertia_kg_m2: x,
                bare: read_baseline(path, args.port)?,
                wheel_inertia_kg_m2: robot.wheel_inertia_kg_m2(),
            })
        }
        _ => None,
    };
    let csv_path = dir.join("motor_test.csv");
    let mut sink = CsvSink::create(csv_path.clone())?;
    let options = IdentifyOptions {
        port: args.port,
        ..IdentifyOptions::default()
    };
    if !args.json {
        eprintln!(
            "motor-test on port {} of {}: power steps at {:?} %, {} s each, each followed by a {} s coast-down ({:.1} s); keep the wheel off the floor; Ctrl-C stops",
            (b'A' + args.port) as char,
            brick.describe(),
            options.levels,
            options.drive_s,
            options.coast_s,
            options.duration_s()
        );
    }
    let capture = if let Some(on_brick) = on_brick {
        if !args.json {
            eprintln!(
                "--on-brick: the brick runs the schedule and reads the encoder every 2 ms itself \
                 (nxtbal_motor.rxe); nxtbal pulls the log when the program ends"
            );
        }
        // The battery the motor runs on, read before the program starts.
        let battery_mv = brick.get_battery_level_mv()?;
        let spec = nxtbal::nxc::generate::MotorTestDcSpec {
            port: ((b'A' + args.port) as char).to_string(),
            levels: options.levels.clone(),
            drive_ms: (options.drive_s * 1000.0).round() as u32,
            coast_ms: (options.coast_s * 1000.0).round() as u32,
            ..Default::default()
        };
        let program =
            nxtbal::nxc::generate::motor_test_dc_program(&spec, &nxtbal::io::utc_now_iso())?;
        let csv = capture_on_brick(
            on_brick.config,
            on_brick.conn,
            brick,
            program,
            &spec.csv_name,
            60.0 + options.duration_s(),
            &args.brick,
        )?;
        let rows = nxtbal::nxc::upload::parse_motor_test_dc_csv(&csv)?;
        let log: Vec<(f64, f64)> = rows
            .iter()
            .map(|r| (r.tick_ms as f64 / 1000.0, r.rotation_deg as f64))
            .collect();
        let capture = motor_test::from_dc_log(&log, &options, battery_mv);
        for r in &capture.records {
            sink.push(r)?;
        }
        capture
    } else {
        motor_test::capture_identify(
            brick,
            clock,
            &options,
            stop_flag(),
            &mut |r: &MotorRecord| sink.push(r),
        )
        .map_err(|e| {
            capture_failed(
                e,
                &sink.path,
                &super::brick::motors_note(brick, &args.brick),
            )
        })?
    };
    let config_motor = DcMotorParams::from_nxtway(robot);
    let report = motor_test::identify_with(&capture, &config_motor, added.as_ref());
    // What the brick reported, against what an NXT can: the battery, every encoder step, and
    // the speed the stored constants give at full power.
    let implausible = plausible::motor_capture(&capture)
        .and_then(|()| match report.trusted() {
            Some(_) => plausible::speed(
                "the DC fit's steady speed at full power",
                report.saturations.fitted_speed_deg_s,
            ),
            None => Ok(()),
        })
        .err();
    let t: Vec<f64> = capture.records.iter().map(|r| r.t_s).collect();
    let (period_ms_mean, period_ms_jitter) = nxtbal::analysis::period_stats_ms(&t);
    let fitted = Fitted {
        name: report.fit.as_ref().map_or("no DC fit".into(), |f| {
            format!(
                "DC fit: tau {:.1} ms driven, {:.2} s coasting",
                f.drive_time_constant_s * 1000.0,
                f.coast_time_constant_s
            )
        }),
        angles_deg: report.fit.as_ref().map_or(Vec::new(), |f| {
            f.angles_deg(&t, &capture.steps, report.max_voltage_v)
        }),
    };
    let [svg, png] =
        motor_chart(&capture.records, args.port, &fitted, false).write(dir, "motor_test")?;
    let stored = match (&args.write_config, report.trusted()) {
        (Some(path), Some(id)) if implausible.is_none() => {
            let settings: Vec<Setting> = [
                ("back_emf_v_s_rad", id.back_emf_v_s_rad),
                ("torque_constant_n_m_a", id.torque_constant_n_m_a),
                ("motor_resistance_ohm", id.motor_resistance_ohm),
                ("friction_body_motor", id.friction_body_motor),
            ]
            .into_iter()
            .chain(
                report
                    .motor_inertia_kg_m2
                    .map(|j| ("motor_inertia_kg_m2", j)),
            )
            .map(|(key, value)| Setting {
                section: "robot",
                key,
                value: four_digits(value),
            })
            .collect();
            update_or_create_config(path, Some(template), &settings)?;
            Some(path)
        }
        _ => None,
    };
    let mut j = serde_json::json!({
        "model": "nxtway",
        "samples": capture.records.len(),
        "period_ms_mean": period_ms_mean,
        "period_ms_jitter": period_ms_jitter,
        "dc": report,
        "out_dir": dir,
        "port": args.port,
        "on_brick": args.on_brick,
    });
    if let Some(path) = stored {
        j["stored_in"] = serde_json::json!(path);
    }
    // Kept for a later --baseline.
    let json_path = dir.join("motor_test.json");
    nxtbal::io::write_atomic(&json_path, format!("{j:#}\n").as_bytes())
        .with_context(|| format!("writing {}", json_path.display()))?;
    if args.json {
        if let Some(t) = &truth {
            j["truth"] = t.clone();
        }
        println!("{j}");
    } else {
        for w in &report.warnings {
            eprintln!("warning: {w}");
        }
        println!(
            "samples           {} at {period_ms_mean:.2} ms (jitter {period_ms_jitter:.2} ms)",
            capture.records.len()
        );
        println!(
            "battery           {} mV: {:.2} V at full power (robot.pwm_scale_v_per_mv, robot.pwm_offset_v)",
            report.battery_mv, report.max_voltage_v
        );
        if let Some(fit) = &report.fit {
            println!(
                "fit               {:.4} rad/s per V, driven time constant {:.1} ms, coast-down {:.3} s (rms residual {:.2} deg; steady speeds {:.2} % off the line)",
                fit.speed_per_volt_rad_s_v,
                fit.drive_time_constant_s * 1000.0,
                fit.coast_time_constant_s,
                fit.rms_residual_deg,
                fit.steady_rms_pct
            );
            for l in &fit.levels {
                println!(
                    "  power {:+4.0} %   {:5.2} V   measured {:7.1} deg/s   fitted {:7.1} deg/s",
                    l.power_pct, l.voltage_v, l.measured_deg_s, l.fitted_deg_s
                );
            }
        }
        let sat = &report.saturations;
        println!(
            "seed saturations  {:.0} deg/s, {:.0} deg/s^2 by differences; {:.0} deg/s, {:.0} deg/s^2 by the fit (a robot file has no [actuator]: they are reported, not stored)",
            sat.max_velocity_deg_s,
            sat.max_accel_deg_s2,
            sat.fitted_speed_deg_s,
            sat.fitted_max_accel_deg_s2
        );
        let a = &report.assumptions;
        if a.inertia_from == "config" {
            println!(
                "assumed           J = {:.3e} kg m^2 (n^2 robot.motor_inertia_kg_m2 + the wheel's), Kt/Kb = {:.4}, n = {} (the config's)",
                a.inertia_kg_m2, a.torque_per_back_emf, a.gear_ratio
            );
        } else {
            println!(
                "assumed           Kt/Kb = {:.4}, n = {} (the config's); J = {:.3e} kg m^2 is measured ({})",
                a.torque_per_back_emf, a.gear_ratio, a.inertia_kg_m2, a.inertia_from
            );
        }
        if let Some(fit) = &report.fit {
            println!(
                "dead time         {:.2} ms between a command's recorded time and its effect (fitted)",
                fit.dead_time_s * 1000.0
            );
        }
        if let Some(m) = &report.measured {
            println!(
                "measured          Kb {:.4} V s/rad, alpha/J {:.1} rad/s^2 per V, beta/J {:.2} 1/s, fm/J {:.3} 1/s (no assumption)",
                m.back_emf_v_s_rad, m.alpha_per_inertia, m.beta_per_inertia, m.friction_per_inertia
            );
        }
        if let Some(run) = &report.inertia_run {
            println!(
                "added inertia     {:.3e} kg m^2: J {:.3e} kg m^2 (coast-downs: {:.3e}), alpha {:.4e} N m/V, beta {:.4e} N m s/rad, fm {:.3e} N m s/rad (measured; the file's J is {:.3e})",
                run.added_inertia_kg_m2,
                run.inertia_kg_m2,
                run.coast_inertia_kg_m2,
                run.alpha_n_m_v,
                run.beta_n_m_s_rad,
                run.friction_n_m_s_rad,
                config_motor.inertia_kg_m2
            );
        }
        if let Some(id) = &report.identified {
            println!(
                "identified        Kb {:.4} V s/rad, Kt {:.4} N m/A, Rm {:.3} ohm, fm {:.3e} N m s/rad (config: {:.4}, {:.4}, {:.3}, {:.3e})",
                id.back_emf_v_s_rad,
                id.torque_constant_n_m_a,
                id.motor_resistance_ohm,
                id.friction_body_motor,
                robot.back_emf_v_s_rad,
                robot.torque_constant_n_m_a,
                robot.motor_resistance_ohm,
                robot.friction_body_motor
            );
        }
        if let Some(t) = &truth {
            println!("{}", super::truth::dc_motor_line(t));
        }
        if let Some(rotor) = report.motor_inertia_kg_m2 {
            println!(
                "rotor inertia     {rotor:.3e} kg m^2 through the gears ((J - Jw)/n^2; config: {:.3e})",
                robot.motor_inertia_kg_m2
            );
        }
        for (assumption, what) in [
            ("J", "the file's inertia J"),
            ("Kt/Kb", "the file's Kt/Kb"),
            ("Jw", "the file's wheel inertia Jw"),
        ] {
            let keys = report.resting_on(assumption);
            if !keys.is_empty() {
                println!("rest on {what:<28} {}", keys.join(", "));
            }
        }
        println!("cannot measure     {}", report.not_measurable);
        if let Some(path) = stored {
            println!(
                "stored them in {} [robot] {}",
                path.display(),
                report
                    .rests_on
                    .iter()
                    .map(|r| r.key)
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        print_files(&[csv_path.clone(), json_path, png, svg]);
    }
    if let Some(e) = &implausible {
        refuse_implausible(e, args.write_config.as_deref(), Some(&csv_path))?;
    }
    if let (Some(path), None) = (&args.write_config, stored) {
        let why = report
            .error
            .clone()
            .or_else(|| report.warnings.first().cloned())
            .unwrap_or_default();
        anyhow::bail!(
            "the motor constants were not stored in {}: {why}",
            path.display()
        );
    }
    if let Some(e) = &report.error {
        anyhow::bail!("no motor constants: {e}");
    }
    Ok(())
}

/// Runs `motor-test`.
pub fn motor_test(args: &MotorTestArgs) -> anyhow::Result<()> {
    let config = args.config.load()?;
    super::init::prepare_write_config(args.write_config.as_deref(), config.kind())?;
    let template = Some(config.model.kind.template());
    let dir = out_dir(&args.out, "motor-test")?;
    let mut conn = args.brick.open(&config)?;
    let mut brick = Brick::new(std::mem::replace(
        &mut conn.transport,
        Box::new(Unplugged("none".into())),
    ));
    if let Some(robot) = robot_of(&config) {
        // The in-process brick's truth, for the report only (the measurement never reads it).
        let truth = super::truth::dc_motor(&conn.virtual_brick, &config);
        let on_brick = args.on_brick.then_some(OnBrick {
            config: &config,
            conn: &conn,
        });
        return motor_test_dc(
            args,
            config.model.kind.template(),
            &robot,
            &mut brick,
            conn.clock.as_ref(),
            &dir,
            truth,
            on_brick,
        );
    }
    if args.added_inertia_kg_m2.is_some() {
        usage_bail!(
            "--added-inertia-kg-m2 measures a DC motor's inertia: it needs a robot file (model.kind = \"nxtway\")"
        );
    }
    let csv_path = dir.join("motor_test.csv");
    let mut sink = CsvSink::create(csv_path.clone())?;
    let stop = stop_flag();
    let options = MotorTestOptions {
        port: args.port,
        ..MotorTestOptions::default()
    };
    if !args.json {
        eprintln!(
            "motor-test on port {} of {}: full forward / reverse, 2 s each, twice, then stop ({} s); {}",
            (b'A' + args.port) as char,
            brick.describe(),
            options.duration_s(),
            super::brick::stop_hint(&args.brick)
        );
    }
    let capture = if args.on_brick {
        if !args.json {
            eprintln!(
                "--on-brick: the brick runs the schedule and logs it itself (nxtbal_motor.rxe); \
                 nxtbal pulls the log when the program ends"
            );
        }
        let spec = nxtbal::nxc::generate::MotorTestSpec {
            port: ((b'A' + args.port) as char).to_string(),
            ..Default::default()
        };
        let program = nxtbal::nxc::generate::motor_test_program(&spec, &nxtbal::io::utc_now_iso())?;
        let csv = capture_on_brick(
            &config,
            &conn,
            &mut brick,
            program,
            &spec.csv_name,
            60.0,
            &args.brick,
        )?;
        let rows = nxtbal::nxc::upload::parse_motor_test_csv(&csv)?;
        let log: Vec<(f64, f64)> = rows
            .iter()
            .map(|r| (r.tick_ms as f64 / 1000.0, r.rotation_deg as f64))
            .collect();
        let capture = motor_test::from_log(&log, &options);
        for r in &capture.records {
            sink.push(r)?;
        }
        capture
    } else {
        let samples = (options.duration_s() / options.period_s).round() as u64;
        let bar = super::progress::capture_bar(samples, args.quiet || args.json);
        let capture = motor_test::capture(
            &mut brick,
            conn.clock.as_ref(),
            &options,
            stop,
            &mut |r: &MotorRecord| {
                bar.inc(1);
                sink.push(r)
            },
        );
        bar.finish_and_clear();
        let capture = capture.map_err(|e| {
            capture_failed(
                e,
                &sink.path,
                &super::brick::motors_note(&brick, &args.brick),
            )
        })?;
        super::brick::warn_if_unconfirmed(&brick, &args.brick);
        capture
    };
    let report = motor_test::analyse(&capture, &options);
    // The fitted first-order motor, drawn over the measurement.
    let fit = nxtbal::analysis::MotorFit {
        speed_deg_s: report.fitted_speed_deg_s,
        time_constant_s: report.fitted_time_constant_s,
        rms_residual_deg: report.fit_rms_residual_deg,
    };
    let t: Vec<f64> = capture.records.iter().map(|r| r.t_s).collect();
    let fitted = Fitted {
        name: format!(
            "first-order fit: {:.0} deg/s, tau {:.0} ms",
            fit.speed_deg_s,
            fit.time_constant_s * 1000.0
        ),
        angles_deg: fit.angles_deg(&t, &capture.steps),
    };
    let [svg, png] =
        motor_chart(&capture.records, args.port, &fitted, true).write(&dir, "motor_test")?;
    let (speed, accel) = match args.saturation_from {
        SaturationFrom::Fit => (report.fitted_speed_deg_s, report.fitted_max_accel_deg_s2),
        SaturationFrom::Differences => (report.max_velocity_deg_s, report.max_accel_deg_s2),
    };
    // What the brick reported, against what an NXT can: the battery, every encoder step, and
    // the speed that would be stored.
    if let Err(e) = plausible::motor_capture(&capture)
        .and_then(|()| plausible::speed("actuator.max_velocity_deg_s", speed))
    {
        refuse_implausible(&e, args.write_config.as_deref(), Some(&csv_path))?;
    }
    if let Some(path) = &args.write_config {
        update_or_create_config(
            path,
            template,
            &[
                Setting {
                    section: "actuator",
                    key: "max_velocity_deg_s",
                    value: speed.round(),
                },
                Setting {
                    section: "actuator",
                    key: "max_accel_deg_s2",
                    value: accel.round(),
                },
            ],
        )?;
    }
    // The in-process brick's first-order motor, for the report only.
    let truth = conn
        .virtual_brick
        .as_ref()
        .map(|_| super::truth::first_order_motor(&config));
    if args.json {
        let mut j = serde_json::to_value(&report)?;
        j["out_dir"] = serde_json::json!(dir);
        if let Some(t) = truth {
            j["truth"] = t;
        }
        println!("{j}");
        return Ok(());
    }
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    println!(
        "samples           {} at {:.2} ms (jitter {:.2} ms)",
        report.samples, report.period_ms_mean, report.period_ms_jitter
    );
    if let Some(t) = &truth {
        println!(
            "truth (virtual)   speed {} deg/s, time constant {} s ([virtual.motor], which the measurement never reads)",
            t["no_load_speed_deg_s"], t["time_constant_s"]
        );
    }
    println!(
        "by differences    max velocity {:.0} deg/s, max acceleration {:.0} deg/s^2",
        report.max_velocity_deg_s, report.max_accel_deg_s2
    );
    println!(
        "first-order fit   speed {:.1} deg/s, time constant {:.4} s, max acceleration {:.0} deg/s^2 (rms residual {:.2} deg)",
        report.fitted_speed_deg_s, report.fitted_time_constant_s, report.fitted_max_accel_deg_s2, report.fit_rms_residual_deg
    );
    if let Some(path) = &args.write_config {
        println!("stored the saturations in {} [actuator]", path.display());
    }
    print_files(&[csv_path, png, svg]);
    Ok(())
}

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
/// Most calibration attempts.
pub const MAX_CALIBRATE_ATTEMPTS: usize = 1000;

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
        records.map_err(|e| {
            capture_failed(
                e,
                &sink.path,
                &super::brick::motors_note(&brick, &args.brick),
            )
        })?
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
        j["out_dir"] = serde_json::json!(dir);
        if let Some(truth) = &truth {
            j["truth"] = serde_json::to_value(truth)?;
        }
        println!("{j}");
        return Ok(());
    }
    for w in &report.warnings {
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

#[cfg(test)]
mod tests {
    #[test]
    fn on_brick_program_names_fit_the_nxt() {
        for kind in ["motor_test", "gyro_idle"] {
            let name = super::on_brick_program_name(kind);
            assert!(name.len() <= nxtbal::nxc::MAX_BRICK_NAME_LEN, "{name}");
            assert!(nxtbal::nxc::check_program_name(&name).is_ok(), "{name}");
        }
        assert_eq!(
            super::on_brick_program_name("motor_test"),
            "nxtbal_motor.rxe"
        );
    }
}
