//! Software in the loop (issue 11, items 5–7): the programs `deploy` ships, compiled by nbc,
//! running on the virtual brick's VM with `virtual.world = "robot"`, against `run --sim`'s
//! model of the same program on the same robot. The independent side of each comparison is the
//! other simulation: the VM runs nbc's bytecode with the firmware's timing and IO latencies,
//! the driver runs the Rust re-implementation of the template (`control::deployed`).

use nxtbal::config::{Config, TemplateKind};
use nxtbal::control::program::ProgramGains;
use nxtbal::control::robust::RobotConfig;
use nxtbal::control::servo::LqrDesign;
use nxtbal::model::nxtway::NxtwayParams;
use nxtbal::model::Gains;
use nxtbal::nxc::generate::{balance_program, GainSource};
use nxtbal::nxc::nbc::Nbc;
use nxtbal::virtual_brick::{Firmware, ProgramEnd};
use nxtbal::workflows::run::robot::{run_robot, RobotRunOptions};
use nxtbal::workflows::run::sim::{run_sim, RunReport, RunSample, RunSimOptions};
use nxtbal::workflows::world;

fn data(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data")
        .join(name)
}

/// A config file with `overrides`, in the robot world.
/// `data/<file>` standing in the robot world, with the virtual brick's robot (its truth) made the
/// file's own belief, so that the VM and `run --sim` simulate one robot.
fn config(file: &str, overrides: &[&str]) -> Config {
    let mut o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    o.push("virtual.world=\"robot\"".into());
    let mut c = Config::load(&data(file), &o).unwrap();
    if let Some(robot) = &c.robot {
        c.virtual_brick.robot = nxtbal::config::VirtualRobot::of(robot);
    }
    c
}

/// The noise-free gyro of the agreement tests: no white noise, no drift, a whole-count offset,
/// in the virtual brick (its truth) and in what run --sim believes ([gyro]) alike.
const QUIET_GYRO: [&str; 7] = [
    "virtual.gyro.noise_std_counts=0.0",
    "virtual.gyro.drift_counts_per_min=0.0",
    "virtual.gyro.offset_counts=600.0",
    "virtual.gyro.counts_per_deg_s=1.0",
    "gyro.noise_std_counts=0.0",
    "gyro.drift_counts_per_min=0.0",
    "gyro.offset_counts=600.0",
];

fn compile(config: &Config, kind: TemplateKind, gains: &[f64]) -> Vec<u8> {
    let program = balance_program(
        kind,
        gains,
        &GainSource::CommandLine,
        &nxtbal::nxc::generate::ProgramSpec::from_config(config),
        "test",
    )
    .unwrap();
    Nbc::locate("")
        .expect("nbc is installed")
        .compile(&program.source, "sil.nxc")
        .expect("nbc compiles the template")
        .rxe
}

/// What the program did in the robot world.
struct SilRun {
    /// Pitch (deg) every 1 ms after the release, with its time since the release (s).
    trace: Vec<(f64, f64)>,
    state: nxtbal::virtual_brick::RobotWorldState,
    end: Option<ProgramEnd>,
}

/// Runs `rxe` on a virtual brick standing in the config's robot for `duration_s` after the
/// release (or until the program ends), pushed as `push` says.
fn run_in_world(
    config: &Config,
    kind: TemplateKind,
    rxe: &[u8],
    duration_s: f64,
    push: Option<(f64, f64)>,
) -> SilRun {
    let mut fw = Firmware::from_config(config);
    world::apply(&mut fw, config, kind, push).unwrap();
    fw.flash_mut().put("nxtbal.rxe", rxe).unwrap();
    let mut start = vec![0x80, 0x00];
    start.extend(b"nxtbal.rxe");
    start.resize(22, 0);
    fw.handle(&start);
    assert_eq!(fw.program(), Some("nxtbal.rxe"), "{:?}", fw.last_outcome());
    let mut trace = Vec::new();
    for ms in 1..((duration_s + 30.0) * 1000.0) as u64 {
        fw.advance_to(ms as f64 / 1000.0);
        let s = fw.robot_state().unwrap();
        if let Some(r) = s.released_at_s {
            let t = fw.now_s() - r;
            trace.push((t, s.state[1].to_degrees()));
            if t >= duration_s {
                break;
            }
        }
        if fw.program().is_none() {
            break;
        }
    }
    SilRun {
        trace,
        state: fw.robot_state().unwrap(),
        end: fw.last_outcome().map(|o| o.end.clone()),
    }
}

/// `run --sim` of the same program: its report and its loops.
fn run_model(
    config: &Config,
    program: ProgramGains,
    duration_s: f64,
    push_at_s: Option<f64>,
) -> (RunReport, Vec<RunSample>) {
    let mut samples = Vec::new();
    let report = match (&program, &config.robot) {
        (ProgramGains::Seed(g), None) => run_sim(
            config,
            &RunSimOptions {
                gains: *g,
                duration_s,
                settings: config.run.clone(),
                push_at_s,
                held: false,
            },
            &mut |s: &RunSample| samples.push(*s),
        ),
        _ => run_robot(
            &NxtwayParams::from_robot(config.robot.as_ref().unwrap()),
            config,
            &RobotRunOptions {
                program,
                duration_s,
                push_at_s,
            },
            &mut |s: &RunSample| samples.push(*s),
        ),
    };
    (report, samples)
}

/// The largest |difference| of the pitch traces at the model's loop times, deg, the model's
/// largest |pitch|, and the RMS of the difference, deg.
fn trace_difference(sil: &SilRun, model: &[RunSample]) -> (f64, f64, f64) {
    let mut worst: f64 = 0.0;
    let mut peak: f64 = 0.0;
    let (mut sum_sq, mut n) = (0.0, 0usize);
    for s in model {
        // The VM's sample at the same time since the release (the trace has one a ms).
        let at = sil
            .trace
            .binary_search_by(|(t, _)| t.total_cmp(&s.t_s))
            .unwrap_or_else(|i| i);
        let near = [at.saturating_sub(1), at]
            .into_iter()
            .filter_map(|i| sil.trace.get(i))
            .min_by(|a, b| (a.0 - s.t_s).abs().total_cmp(&(b.0 - s.t_s).abs()));
        if let Some(&(t, pitch)) = near {
            assert!((t - s.t_s).abs() < 1e-6, "the VM has a sample at {}", s.t_s);
            worst = worst.max((pitch - s.pitch_deg).abs());
            peak = peak.max(s.pitch_deg.abs());
            sum_sq += (pitch - s.pitch_deg).powi(2);
            n += 1;
        }
    }
    (worst, peak, (sum_sq / n.max(1) as f64).sqrt())
}

fn servo_gains(config: &Config) -> [f64; 5] {
    let robot = RobotConfig::from_config(config).unwrap();
    robot.lqr.design(&robot.params).unwrap().vector()
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn the_servo_program_stays_up_for_60_s_and_after_a_push_as_run_sim_predicts() {
    let config = config("nxtway-gs.toml", &[]);
    let gains = servo_gains(&config);
    let rxe = compile(&config, TemplateKind::Servo, &gains);
    let push_rate = config.run.push_rate_deg_s;
    let sil = run_in_world(
        &config,
        TemplateKind::Servo,
        &rxe,
        60.0,
        Some((30.0, push_rate)),
    );
    let (model, _) = run_model(&config, ProgramGains::Servo(gains), 60.0, Some(30.0));
    assert!(model.stayed_up, "run --sim: {model:?}");
    assert_eq!(sil.state.fell_at_s, None, "{:?}", sil.state);
    assert!(sil.trace.last().unwrap().0 >= 60.0 - 1e-9);
    assert!(sil.end.is_none(), "still running: {:?}", sil.end);
    // The push at 30 s shows in the trace, and the robot recovers from it.
    let peak = |from: f64, to: f64| {
        sil.trace
            .iter()
            .filter(|(t, _)| (from..to).contains(t))
            .fold(0.0f64, |m, (_, p)| m.max(p.abs()))
    };
    assert!(
        peak(30.0, 31.0) > 2.0 * peak(29.0, 30.0),
        "pushed: {} vs {}",
        peak(30.0, 31.0),
        peak(29.0, 30.0)
    );
    assert!(peak(55.0, 60.0) < peak(30.0, 31.0) / 2.0);
    // Balancing, not just standing: both keep the pitch within a degree RMS.
    assert!(sil.state.rms_pitch_deg < 1.0, "{:?}", sil.state);
    assert!(model.rms_pitch_deg < 1.0, "{model:?}");
    let period = sil.state.loop_period_ms.unwrap();
    assert!(
        (period - f64::from(config.deploy.loop_period_ms)).abs() < 0.05,
        "the VM runs the 4 ms loop at {period} ms"
    );
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn the_seed_program_falls_on_the_seed_pendulum_as_run_sim_predicts() {
    let config = config("simplebalance.toml", &[]);
    let gains = Gains::state_feedback(19_800.0, 630.0);
    let rxe = compile(&config, TemplateKind::Seed, &[gains.k1, gains.k2]);
    let sil = run_in_world(&config, TemplateKind::Seed, &rxe, 10.0, None);
    let (model, _) = run_model(&config, ProgramGains::Seed(gains), 10.0, None);
    let (Some(fell_model), Some(fell_vm)) = (model.fell_at_s, sil.state.fell_at_s) else {
        panic!("both fall: run --sim {model:?}, VM {:?}", sil.state);
    };
    let fell_vm = fell_vm - sil.state.released_at_s.unwrap();
    assert!(
        (fell_vm - fell_model).abs() < 0.1,
        "fell at {fell_vm:.3} s on the VM, {fell_model:.3} s in run --sim"
    );
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn the_htway_program_gives_the_verdict_run_sim_predicts() {
    let config = config("nxtway-gs.toml", &[]);
    let k = config.deploy.htway_gains;
    let rxe = compile(&config, TemplateKind::Htway, &k);
    let sil = run_in_world(&config, TemplateKind::Htway, &rxe, 10.0, None);
    let (model, _) = run_model(&config, ProgramGains::Htway(k), 10.0, None);
    assert_eq!(
        sil.state.fell_at_s.is_none(),
        model.stayed_up,
        "VM {:?}, run --sim {model:?}",
        sil.state
    );
}

/// On a noise-free gyro the two simulations of each template agree on the pitch trace.
#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn bytecode_and_model_agree_on_the_pitch_trace_for_every_template() {
    let mut report = Vec::new();
    for kind in [TemplateKind::Servo, TemplateKind::Htway, TemplateKind::Seed] {
        let (config, program, gains) = match kind {
            TemplateKind::Servo => {
                let c = config("nxtway-gs.toml", &QUIET_GYRO);
                let g = servo_gains(&c);
                (c, ProgramGains::Servo(g), g.to_vec())
            }
            TemplateKind::Htway => {
                let c = config("nxtway-gs.toml", &QUIET_GYRO);
                let k = c.deploy.htway_gains;
                (c, ProgramGains::Htway(k), k.to_vec())
            }
            TemplateKind::Seed => {
                let c = config("simplebalance.toml", &QUIET_GYRO);
                let g = Gains::state_feedback(19_800.0, 630.0);
                (c, ProgramGains::Seed(g), vec![g.k1, g.k2])
            }
        };
        let rxe = compile(&config, kind, &gains);
        let duration = 5.0;
        let sil = run_in_world(&config, kind, &rxe, duration, None);
        let (model, samples) = run_model(&config, program, duration, None);
        let (worst, peak, rms) = trace_difference(&sil, &samples);
        report.push(format!(
            "{}: max |pitch difference| {worst:.4} deg, RMS {rms:.4} deg (peak {peak:.3} deg), VM loop {:?} ms, \
             run --sim stayed up {}, VM fell {:?}",
            kind.name(),
            sil.state.loop_period_ms,
            model.stayed_up,
            sil.state.fell_at_s
        ));
        assert_eq!(model.stayed_up, sil.state.fell_at_s.is_none(), "{report:?}");
        // The stated tolerance. Balancing: at most 0.45 deg apart and 0.15 deg RMS over 5 s
        // (seen: servo 0.35 / 0.11, htway 0.27 / 0.08 deg from a 1 deg start; the same at 0.5
        // and 2 deg starts, so it does not scale with the tilt). Both robots settle into a
        // limit cycle of a few tenths of a degree that the whole-count gyro and whole-percent
        // power make, and the VM's 1-3 ms IO latencies (the AVR exchange, which the driver
        // models as run.overhead_ms) put the two cycles out of step. Falling: within 3 % of the
        // fall's span (seen: 0.00 deg of 28 deg at a 1 deg start, 0.66 of 27 at 2 deg).
        let (max_tolerance, rms_tolerance) = if model.stayed_up {
            (0.45, 0.15)
        } else {
            (0.03 * peak, 0.03 * peak)
        };
        assert!(
            worst <= max_tolerance && rms <= rms_tolerance,
            "{worst} > {max_tolerance:.3} or {rms} > {rms_tolerance:.3}: {report:?}"
        );
    }
    eprintln!("{}", report.join("\n"));
}

/// Without nbc: the servo template as nbc compiled it (tests/vm/fixtures/servo.rxe, 10 ms loop,
/// motors mounted backwards, the published NXTway-GS LQR gains) keeps the NXTway-GS robot up on
/// the virtual brick for 20 s, as `run --sim` predicts for the same program. At 10 ms these gains
/// are marginal (issue 10: at full power most of the time): with another noise realization
/// either simulation may drive off at full power without falling, so only the verdict is
/// compared here; the agreement of the traces is the 4 ms tests' above.
#[test]
fn the_committed_servo_program_balances_the_robot_on_the_virtual_brick() {
    let config = config(
        "nxtway-gs.toml",
        &["deploy.loop_period_ms=10", "deploy.motor_sign=-1"],
    );
    let rxe = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/vm/fixtures/servo.rxe"
    ))
    .unwrap();
    let sil = run_in_world(&config, TemplateKind::Servo, &rxe, 20.0, None);
    // The gains the fixture's header states.
    let gains = [
        -0.835_081_877_961_307_8,
        -34.189_581_097_788_28,
        -1.099_512_515_686_814_4,
        -2.814_090_052_290_439,
        -0.447_213_595_500_375_76,
    ];
    let (model, _) = run_model(&config, ProgramGains::Servo(gains), 20.0, None);
    assert!(model.stayed_up, "run --sim: {model:?}");
    assert_eq!(sil.state.fell_at_s, None, "{:?}", sil.state);
    assert!(sil.end.is_none(), "{:?}", sil.end);
    assert!(sil.trace.last().unwrap().0 >= 20.0 - 1e-9);
    let period = sil.state.loop_period_ms.unwrap();
    assert!((period - 10.0).abs() < 0.05, "loop period {period} ms");
}

/// The loop period the program achieves follows the VM's cost table
/// (`virtual.vm_costs_file`): with floats 40 times dearer than the default, the committed servo
/// program's 10 ms loop (about 60 float instructions) cannot keep its period.
#[test]
fn a_slower_cost_table_makes_the_deployed_loop_run_late() {
    let dir = tempfile::tempdir().unwrap();
    let costs = dir.path().join("costs.toml");
    std::fs::write(&costs, "float_us = 280.0\n").unwrap();
    let rxe = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/vm/fixtures/servo.rxe"
    ))
    .unwrap();
    let run = |extra: &[&str]| {
        let mut o = vec!["deploy.loop_period_ms=10", "deploy.motor_sign=-1"];
        o.extend_from_slice(extra);
        let config = config("nxtway-gs.toml", &o);
        run_in_world(&config, TemplateKind::Servo, &rxe, 3.0, None)
            .state
            .loop_period_ms
            .unwrap()
    };
    let fast = run(&[]);
    let set = format!("virtual.vm_costs_file={:?}", costs.display().to_string());
    let slow = run(&[&set]);
    assert!((fast - 10.0).abs() < 0.05, "default table: {fast} ms");
    assert!(slow > 12.0, "dear floats: {slow} ms");
}

/// The files a program left open when it is stopped are closed (the firmware closes them when
/// it ends) and keep what was written: the on-brick gyro logger as `gyro-idle --on-brick`
/// generates it, stopped after about 0.8 s of its 20 ms records.
#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn the_files_a_stopped_program_left_open_are_closed_and_keep_what_was_written() {
    let spec = nxtbal::nxc::generate::GyroIdleSpec {
        gyro_port: 4,
        samples: 1000,
        period_ms: 20,
        csv_name: "gyro_idle.csv".into(),
    };
    let program = nxtbal::nxc::generate::gyro_idle_program(&spec, "test").unwrap();
    let rxe = Nbc::locate("")
        .expect("nbc is installed")
        .compile(&program.source, "g.nxc")
        .unwrap()
        .rxe;
    let mut fw = Firmware::from_config(&Config::seed());
    fw.flash_mut().put("g.rxe", &rxe).unwrap();
    let mut start = vec![0x80, 0x00];
    start.extend(b"g.rxe");
    start.resize(22, 0);
    fw.handle(&start);
    fw.advance_to(1.0);
    // The program's own file (held open while it runs, c_cmd.c cCmdActivateProgram) and its log.
    assert_eq!(fw.flash().open_handles(), 2, "the program and its log");
    // STOP PROGRAM sets Command.mod's DeactivateFlag and answers at once (c_cmd.c,
    // cCmdHandleRemoteCommands RC_STOP_PROGRAM); the next frame's cCmdCtrl ends the program,
    // and with it its files.
    fw.handle(&[0x80, 0x01]);
    assert_eq!(
        fw.flash().open_handles(),
        2,
        "still running until the next frame"
    );
    fw.advance_to(1.001);
    assert_eq!(
        fw.flash().open_handles(),
        0,
        "STOP closed the program's file at the next frame"
    );
    let csv = fw.flash().contents("gyro_idle.csv").unwrap();
    let lines = csv.split(|b| *b == b'\n').filter(|l| !l.is_empty()).count();
    assert!(
        (30..=50).contains(&lines),
        "{lines} records of 20 ms in about 0.8 s"
    );
}
