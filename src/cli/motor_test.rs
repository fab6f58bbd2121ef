//! `nxtbal motor-test`: the actuator's saturations and the DC motor's constants, on any brick.

use super::brick::BrickArgs;
use super::experiments::{
    capture_failed, capture_on_brick, refuse_implausible, stop_flag, CsvSink,
};
use super::plot::{Chart, Panel, Series};
use super::simulate::print_files;
use super::{out_dir, ConfigArgs};
use anyhow::Context;
use clap::{Args, ValueEnum};
use nxtbal::config::edit::{update_or_create_config, Setting};
use nxtbal::model::motor::DcMotorParams;
use nxtbal::model::nxtway::NxtwayParams;
use nxtbal::nxt::brick::Brick;
use nxtbal::nxt::transport::Unplugged;
use nxtbal::workflows::motor_test::{self, IdentifyOptions, MotorRecord, MotorTestOptions};
use nxtbal::workflows::parse_motor_port;
use nxtbal::workflows::plausible;
use std::path::{Path, PathBuf};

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
    // The report's hints in the CLI's words.
    j["dc"]["warnings"] = serde_json::json!(super::hints::warnings(&report.warnings));
    j["dc"]["error"] = serde_json::json!(dc_error(&report));
    j["dc"]["not_measurable"] = serde_json::json!(not_measurable(&report));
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
        for w in super::hints::warnings(&report.warnings) {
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
        if report.late_reads > 0 {
            println!(
                "late reads        {} of {} took over {:.1} ms longer than most (a busy computer or link) and are left out of the fit",
                report.late_reads,
                capture.records.len(),
                motor_test::LATE_READ_S * 1000.0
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
        println!("cannot measure     {}", not_measurable(&report));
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
        let why = dc_error(&report)
            .or_else(|| super::hints::warnings(&report.warnings).into_iter().next())
            .unwrap_or_default();
        anyhow::bail!(
            "the motor constants were not stored in {}: {why}",
            path.display()
        );
    }
    if let Some(e) = dc_error(&report) {
        anyhow::bail!("no motor constants: {e}");
    }
    Ok(())
}

/// Why a motor test gives no constants, and what to do, in words.
fn dc_error(report: &nxtbal::workflows::motor_test::DcReport) -> Option<String> {
    let e = report.error.as_ref()?;
    Some(super::hints::with_hint(e, report.error_hint))
}

/// What no encoder record can tell, and the flag that gives the inertia.
fn not_measurable(report: &nxtbal::workflows::motor_test::DcReport) -> String {
    super::hints::with_hint(
        &report.not_measurable,
        Some(nxtbal::workflows::Hint::AddedInertiaRun),
    )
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
        j["warnings"] = serde_json::json!(super::hints::warnings(&report.warnings));
        j["out_dir"] = serde_json::json!(dir);
        if let Some(t) = truth {
            j["truth"] = t;
        }
        println!("{j}");
        return Ok(());
    }
    for w in super::hints::warnings(&report.warnings) {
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
