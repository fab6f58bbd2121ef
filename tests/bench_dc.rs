//! The bench on a robot file: the virtual brick's motors are DC motors with constants hidden from
//! motor-test, which must identify them; an empty sensor port is refused.

use nxtbal::config::Config;
use nxtbal::model::motor::{DcMotorParams, MotorModel};
use nxtbal::model::nxtway::NxtwayParams;
use nxtbal::nxt::brick::Brick;
use nxtbal::virtual_brick::VirtualBrick;
use nxtbal::workflows::calibrate::{calibrate, CalibrateError, CalibrateOptions};
use nxtbal::workflows::gyro_idle::{self, GyroIdleOptions};
use nxtbal::workflows::motor_test::{self, IdentifyOptions};
use nxtbal::workflows::CaptureError;
use std::sync::atomic::AtomicBool;

/// The robot the user's file describes: the published NXTway-GS with a rotor inertia large enough
/// for the driven time constant to be sampled (the published 1e-5 kg m² gives about 1.4 ms).
fn robot_file() -> NxtwayParams {
    NxtwayParams {
        motor_inertia_kg_m2: 6e-4,
        ..NxtwayParams::nxtway_gs()
    }
}

/// The robot the brick really has: another motor, same inertia (which motor-test assumes).
fn hidden(kb_kt_scale: f64, rm_scale: f64, fm_scale: f64) -> NxtwayParams {
    let p = robot_file();
    NxtwayParams {
        back_emf_v_s_rad: p.back_emf_v_s_rad * kb_kt_scale,
        torque_constant_n_m_a: p.torque_constant_n_m_a * kb_kt_scale,
        motor_resistance_ohm: p.motor_resistance_ohm * rm_scale,
        friction_body_motor: p.friction_body_motor * fm_scale,
        ..p
    }
}

fn within(got: f64, want: f64, rel: f64) -> bool {
    (got - want).abs() <= rel * want.abs()
}

/// The tests of this file take turns: the TCP one runs in real time, and the in-process fits and
/// the on-brick VM run beside it (they take every core) delay many of the served brick's replies.
/// Before the fit left late reads out and fitted late commands' own times, that moved a 10 ms
/// time constant by 3-4 % (seen 3.7 % with builds running beside it); now within 1.8 % with two
/// busy loops beside it and 42 % of the reads late, as alone.
static TURNS: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// This test's turn (a test that failed in its turn does not hold the others up).
fn turn() -> std::sync::MutexGuard<'static, ()> {
    TURNS.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn motor_test_identifies_hidden_dc_motors_at_the_battery_it_reads() {
    let _turn = turn();
    // A stronger motor on a fuller battery, a weaker one on a flatter battery.
    for (scale, rm, fm, battery_mv) in [(1.15, 0.82, 1.3, 8100), (0.85, 1.12, 0.75, 7300)] {
        let truth = hidden(scale, rm, fm);
        let mut config = Config::seed();
        config.virtual_brick.battery_mv = battery_mv;
        let vb = VirtualBrick::with_motors(
            &config.virtual_brick,
            MotorModel::Dc(DcMotorParams::from_nxtway(&truth)),
        );
        let clock = vb.clock();
        let fw = vb.shared();
        let mut brick = Brick::new(Box::new(vb));
        let options = IdentifyOptions::default();
        let capture = motor_test::capture_identify(
            &mut brick,
            &clock,
            &options,
            &AtomicBool::new(false),
            &mut |_| Ok(()),
        )
        .unwrap();
        assert_eq!(capture.battery_mv, battery_mv as u16);
        let report = motor_test::identify(&capture, &DcMotorParams::from_nxtway(&robot_file()));
        let id = report.trusted().unwrap_or_else(|| panic!("{report:#?}"));
        assert!(
            within(id.back_emf_v_s_rad, truth.back_emf_v_s_rad, 0.10),
            "Kb {id:?} vs {truth:?}"
        );
        assert!(
            within(id.torque_constant_n_m_a, truth.torque_constant_n_m_a, 0.10),
            "Kt {id:?}"
        );
        assert!(
            within(id.motor_resistance_ohm, truth.motor_resistance_ohm, 0.10),
            "Rm {id:?} vs {}",
            truth.motor_resistance_ohm
        );
        assert!(
            within(id.friction_body_motor, truth.friction_body_motor, 0.10),
            "fm {id:?} vs {}",
            truth.friction_body_motor
        );
        let fit = report.fit.as_ref().unwrap();
        assert_eq!(fit.levels.len(), options.levels.len());
        assert!(fit.rms_residual_deg < 2.0, "{fit:?}");
        assert_eq!(fw.lock().unwrap().motor_power(0), 0, "motor stopped");
    }
}

#[test]
fn the_published_inertia_is_too_small_to_sample_and_motor_test_says_so() {
    let _turn = turn();
    let truth = NxtwayParams::nxtway_gs();
    let config = Config::seed();
    let vb = VirtualBrick::with_motors(
        &config.virtual_brick,
        MotorModel::Dc(DcMotorParams::from_nxtway(&truth)),
    );
    let clock = vb.clock();
    let mut brick = Brick::new(Box::new(vb));
    let capture = motor_test::capture_identify(
        &mut brick,
        &clock,
        &IdentifyOptions::default(),
        &AtomicBool::new(false),
        &mut |_| Ok(()),
    )
    .unwrap();
    let report = motor_test::identify(&capture, &DcMotorParams::from_nxtway(&truth));
    assert!(report.trusted().is_none(), "{report:#?}");
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.text.contains("motor_inertia_kg_m2")),
        "{:?}",
        report.warnings
    );
}

#[test]
fn the_brick_reports_the_battery_its_dc_motors_run_on() {
    let _turn = turn();
    let truth = robot_file();
    let dc = DcMotorParams::from_nxtway(&truth);
    let mut config = Config::seed();
    config.virtual_brick.battery_mv = 8000;
    let vb = VirtualBrick::with_motors(&config.virtual_brick, MotorModel::Dc(dc));
    let fw = vb.shared();
    let clock = vb.clock();
    let mut brick = Brick::new(Box::new(vb));
    let speed_at = |brick: &mut Brick, mv: u16| {
        fw.lock().unwrap().set_battery_mv(mv);
        assert_eq!(brick.get_battery_level_mv().unwrap(), mv);
        brick
            .set_output_state(&nxtbal::nxt::protocol::OutputSettings::run(0, 100))
            .unwrap();
        let t = nxtbal::nxt::clock::Clock::now_s(&clock);
        nxtbal::nxt::clock::Clock::sleep_until_s(&clock, t + 1.0);
        fw.lock().unwrap().motor_speed_deg_s(0)
    };
    let full = speed_at(&mut brick, 8000);
    let flat = speed_at(&mut brick, 6500);
    // Steady speed alpha V / beta with V = 0.001089 mV - 0.625 (the robot's PWM mapping).
    let v = |mv: f64| 0.001089 * mv - 0.625;
    let alpha = truth.torque_constant_n_m_a / truth.motor_resistance_ohm;
    let beta = alpha * truth.back_emf_v_s_rad + truth.friction_body_motor;
    let want = (alpha * v(8000.0) / beta).to_degrees();
    assert!(within(full, want, 0.001), "{full} vs {want}");
    assert!(within(flat / full, v(6500.0) / v(8000.0), 0.001));
}

#[test]
fn calibrate_and_gyro_idle_refuse_an_empty_port() {
    let _turn = turn();
    // The gyro is on S2; S4 has nothing on it.
    let mut config = Config::seed();
    config.virtual_brick.gyro_port = 2;
    config.validate().unwrap();
    let vb = VirtualBrick::new(&config.virtual_brick);
    let clock = vb.clock();
    let mut brick = Brick::new(Box::new(vb));
    let err = calibrate(
        &mut brick,
        &clock,
        &CalibrateOptions::default(),
        &AtomicBool::new(false),
    )
    .unwrap_err();
    assert!(
        matches!(
            err,
            CalibrateError::Capture(CaptureError::NothingPlugged {
                port: 4,
                raw: 1023,
                ..
            })
        ),
        "{err:?}"
    );
    let text = err.to_string();
    assert!(
        text.contains("nothing seems plugged into S4: every reading is 1023"),
        "{text}"
    );
    let mut kept = 0;
    let err = gyro_idle::capture(
        &mut brick,
        &clock,
        &GyroIdleOptions::default(),
        &AtomicBool::new(false),
        &mut |_| {
            kept += 1;
            Ok(())
        },
    )
    .unwrap_err();
    assert!(
        matches!(err, CaptureError::NothingPlugged { port: 4, .. }),
        "{err:?}"
    );
    assert_eq!(kept, 0, "refused before logging");
    // The port the gyro is on still calibrates.
    let options = CalibrateOptions {
        port: 1,
        ..CalibrateOptions::default()
    };
    let cal = calibrate(&mut brick, &clock, &options, &AtomicBool::new(false)).unwrap();
    assert!((cal.offset_counts - 599.6).abs() < 1.0, "{cal:?}");
}

/// A motor unlike the file's whose driven time constant `J / β` is `tau_s` (the inertia varied).
fn motor_with_tau(tau_s: f64, kb_scale: f64, rm_scale: f64, fm_scale: f64) -> DcMotorParams {
    let p = robot_file();
    let mut dc = DcMotorParams::from_nxtway(&hidden(kb_scale, rm_scale, fm_scale));
    dc.inertia_kg_m2 = tau_s * dc.beta();
    let _ = p;
    dc
}

/// Relative errors (%) of Kb, α, β and fm derived from the identified constants.
fn errors_pct(id: &nxtbal::analysis::dc_motor::DcIdentified, truth: &DcMotorParams) -> [f64; 4] {
    let alpha = truth.gear_ratio * id.torque_constant_n_m_a / id.motor_resistance_ohm;
    let beta = alpha * id.back_emf_v_s_rad + id.friction_body_motor;
    let e = |got: f64, want: f64| 100.0 * (got / want - 1.0);
    [
        e(id.back_emf_v_s_rad, truth.back_emf_v_s_rad),
        e(alpha, truth.alpha()),
        e(beta, truth.beta()),
        e(id.friction_body_motor, truth.friction_n_m_s_rad),
    ]
}

fn assert_within(errors: [f64; 4], pct: f64, what: &str) {
    assert!(
        errors.iter().all(|e| e.abs() <= pct),
        "{what}: Kb, alpha, beta, fm off by {errors:.2?} %"
    );
}

#[test]
fn the_fit_is_unbiased_in_process_from_10_to_150_ms() {
    let _turn = turn();
    for (tau, kb, rm, fm) in [
        (0.010, 1.1, 0.9, 1.2),
        (0.040, 0.9, 1.1, 0.8),
        (0.150, 1.0, 1.0, 1.0),
    ] {
        let truth = motor_with_tau(tau, kb, rm, fm);
        let config = Config::seed();
        let vb = VirtualBrick::with_motors(&config.virtual_brick, MotorModel::Dc(truth));
        let clock = vb.clock();
        let mut brick = Brick::new(Box::new(vb));
        let capture = motor_test::capture_identify(
            &mut brick,
            &clock,
            &IdentifyOptions::default(),
            &AtomicBool::new(false),
            &mut |_| Ok(()),
        )
        .unwrap();
        // The file assumes the right J and Kt/Kb: the fit's bias is all that is left.
        let report = motor_test::identify(&capture, &truth);
        let id = report.trusted().unwrap_or_else(|| panic!("{report:#?}"));
        let errors = errors_pct(id, &truth);
        eprintln!(
            "in process, tau {tau}: dead time {:.2} ms, errors {errors:.2?} %",
            report.fit.as_ref().unwrap().dead_time_s * 1000.0
        );
        assert_within(errors, 3.0, &format!("in process, tau {tau}"));
    }
}

#[test]
fn the_fit_is_unbiased_over_tcp() {
    let _turn = turn();
    use nxtbal::nxt::tcp::{TcpAddr, TcpTransport};
    use nxtbal::virtual_brick::{server, Firmware};
    use std::sync::atomic::Ordering;
    use std::sync::{Arc, Mutex};
    for (tau, kb, rm, fm) in [(0.010, 1.1, 0.9, 1.2), (0.150, 0.9, 1.1, 0.8)] {
        let truth = motor_with_tau(tau, kb, rm, fm);
        let config = Config::seed();
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let fw = Arc::new(Mutex::new(Firmware::with_motors(
            &config.virtual_brick,
            MotorModel::Dc(truth),
        )));
        let stop = Arc::new(AtomicBool::new(false));
        let (f, s) = (fw.clone(), stop.clone());
        let thread = std::thread::spawn(move || server::serve(listener, f, s, |_| {}).unwrap());
        let tcp = TcpTransport::connect(
            &TcpAddr {
                host: "127.0.0.1".into(),
                port: addr.port(),
            },
            std::time::Duration::from_secs(2),
        )
        .unwrap();
        let mut brick = Brick::new(Box::new(tcp));
        let clock = nxtbal::nxt::clock::RealClock::new();
        let capture = motor_test::capture_identify(
            &mut brick,
            &clock,
            &IdentifyOptions::default(),
            &AtomicBool::new(false),
            &mut |_| Ok(()),
        )
        .unwrap();
        drop(brick);
        stop.store(true, Ordering::Relaxed);
        thread.join().unwrap();
        let report = motor_test::identify(&capture, &truth);
        let id = report.identified.unwrap_or_else(|| panic!("{report:#?}"));
        let errors = errors_pct(&id, &truth);
        eprintln!(
            "over TCP, tau {tau}: dead time {:.2} ms, period {:.2?} ms, errors {errors:.2?} %, warnings {:?}",
            report.fit.as_ref().unwrap().dead_time_s * 1000.0,
            nxtbal::analysis::period_stats_ms(
                &capture.records.iter().map(|r| r.t_s).collect::<Vec<_>>()
            ),
            report.warnings
        );
        assert_within(errors, 3.0, &format!("over TCP, tau {tau}"));
    }
}

/// An identification run in process on a brick whose motors are `truth` with `load` kg m² clamped
/// on the shafts.
fn run_in_process(truth: &DcMotorParams, load: f64) -> motor_test::MotorCapture {
    let mut config = Config::seed();
    config.virtual_brick.bench_load_inertia_kg_m2 = load;
    config.validate().unwrap();
    let vb = VirtualBrick::with_motors(&config.virtual_brick, MotorModel::Dc(*truth));
    let clock = vb.clock();
    let mut brick = Brick::new(Box::new(vb));
    motor_test::capture_identify(
        &mut brick,
        &clock,
        &IdentifyOptions::default(),
        &AtomicBool::new(false),
        &mut |_| Ok(()),
    )
    .unwrap()
}

#[test]
fn an_added_inertia_run_finds_twice_the_assumed_inertia() {
    let _turn = turn();
    let file = DcMotorParams::from_nxtway(&robot_file());
    let truth = DcMotorParams {
        inertia_kg_m2: 2.0 * file.inertia_kg_m2,
        ..DcMotorParams::from_nxtway(&hidden(1.1, 0.9, 1.2))
    };
    // Without the second run: the J-dependent constants are flagged, not measured.
    let bare = motor_test::identify(&run_in_process(&truth, 0.0), &file);
    assert_eq!(bare.assumptions.inertia_from, "config");
    assert_eq!(
        bare.resting_on("J"),
        ["motor_resistance_ohm", "friction_body_motor"],
        "{bare:#?}"
    );
    assert!(bare
        .not_measurable
        .contains("a second run with a known added inertia"));
    let m = bare.measured.unwrap();
    assert!(
        within(m.back_emf_v_s_rad, truth.back_emf_v_s_rad, 0.03),
        "{m:?}"
    );
    assert!(within(
        m.beta_per_inertia,
        truth.beta() / truth.inertia_kg_m2,
        0.03
    ));
    // A beam of known inertia on the shaft, then both runs together.
    let added = 1.5e-3;
    let loaded = run_in_process(&truth, added);
    let report = motor_test::identify_with(
        &loaded,
        &file,
        Some(&motor_test::AddedInertia {
            added_inertia_kg_m2: added,
            bare: bare.fit.as_ref().unwrap().into(),
            wheel_inertia_kg_m2: robot_file().wheel_inertia_kg_m2(),
        }),
    );
    let run = report.inertia_run.unwrap_or_else(|| panic!("{report:#?}"));
    eprintln!(
        "J {:.4e} vs {:.4e}; coast {:.4e}; warnings {:?}",
        run.inertia_kg_m2, truth.inertia_kg_m2, run.coast_inertia_kg_m2, report.warnings
    );
    assert!(
        within(run.inertia_kg_m2, truth.inertia_kg_m2, 0.05),
        "{run:?}"
    );
    assert!(within(run.alpha_n_m_v, truth.alpha(), 0.05), "{run:?}");
    assert!(within(run.beta_n_m_s_rad, truth.beta(), 0.05), "{run:?}");
    assert!(report.warnings.is_empty(), "{:?}", report.warnings);
    assert_eq!(report.assumptions.inertia_from, "added-inertia run");
    assert!(report.resting_on("J").is_empty(), "{report:#?}");
    let id = report.trusted().unwrap();
    assert!(within(
        id.friction_body_motor,
        truth.friction_n_m_s_rad,
        0.05
    ));
    let rotor = report.motor_inertia_kg_m2.unwrap();
    let want = truth.inertia_kg_m2 - robot_file().wheel_inertia_kg_m2();
    assert!(within(rotor, want, 0.06), "{rotor} vs {want}");
    // A load that slips on the coast-downs contradicts the driven runs: warned.
    let bad = motor_test::identify_with(
        &loaded,
        &file,
        Some(&motor_test::AddedInertia {
            added_inertia_kg_m2: added,
            bare: nxtbal::analysis::dc_motor::DcNumbers {
                coast_time_constant_s: 1.3 * bare.fit.as_ref().unwrap().coast_time_constant_s,
                ..bare.fit.as_ref().unwrap().into()
            },
            wheel_inertia_kg_m2: robot_file().wheel_inertia_kg_m2(),
        }),
    );
    assert!(
        bad.warnings
            .iter()
            .any(|w| w.text.contains("disagree about J")),
        "{:?}",
        bad.warnings
    );
}

#[test]
fn another_kt_over_kb_keeps_alpha_and_beta_and_flags_kt_and_rm() {
    let _turn = turn();
    let file = DcMotorParams::from_nxtway(&robot_file());
    // Kt 30 % larger for the same Kb: the file's ratio is wrong.
    let truth = DcMotorParams {
        torque_constant_n_m_a: 1.3 * file.torque_constant_n_m_a,
        resistance_ohm: 1.2 * file.resistance_ohm,
        ..file
    };
    let report = motor_test::identify(&run_in_process(&truth, 0.0), &file);
    let id = report.trusted().unwrap_or_else(|| panic!("{report:#?}"));
    let errors = errors_pct(id, &truth);
    assert_within(errors, 3.0, "alpha and beta from the stored constants");
    // Kt and Rm individually are off, and said to rest on Kt/Kb.
    assert!(!within(
        id.torque_constant_n_m_a,
        truth.torque_constant_n_m_a,
        0.1
    ));
    assert_eq!(
        report.resting_on("Kt/Kb"),
        ["torque_constant_n_m_a", "motor_resistance_ohm"]
    );
    assert!(report
        .not_measurable
        .contains("never be measured from the encoder"));
}

#[test]
#[ignore = "needs nbc (apt-get install nbc)"]
fn on_brick_capture_identifies_the_motor_without_the_link() {
    let _turn = turn();
    use nxtbal::nxc::generate::{motor_test_dc_program, MotorTestDcSpec};
    let nbc = nxtbal::nxc::nbc::Nbc::locate("").unwrap();
    for (tau, kb, rm, fm) in [(0.010, 1.1, 0.9, 1.2), (0.150, 0.9, 1.1, 0.8)] {
        let truth = motor_with_tau(tau, kb, rm, fm);
        let config = Config::seed();
        let vb = VirtualBrick::with_motors(&config.virtual_brick, MotorModel::Dc(truth));
        let clock = vb.clock();
        let mut brick = Brick::new(Box::new(vb));
        let spec = MotorTestDcSpec::default();
        let program = motor_test_dc_program(&spec, "2024-01-01T00:00:00Z").unwrap();
        let rxe = nbc
            .compile(&program.source, "motor_test_dc.nxc")
            .unwrap()
            .rxe;
        let battery_mv = brick.get_battery_level_mv().unwrap();
        let csv = nxtbal::nxc::upload::run_capture(
            &mut brick,
            &clock,
            &nxtbal::nxc::upload::Capture {
                program: "nxtbal_motor.rxe",
                rxe: &rxe,
                csv_name: &spec.csv_name,
                timeout_s: 60.0,
                poll_period_s: 0.25,
                stop: None,
            },
            &mut |_, _, _| {},
        )
        .unwrap();
        let rows = nxtbal::nxc::upload::parse_motor_test_dc_csv(&csv).unwrap();
        assert_eq!(rows.len() as u32, spec.samples());
        let log: Vec<(f64, f64)> = rows
            .iter()
            .map(|r| (r.tick_ms as f64 / 1000.0, r.rotation_deg as f64))
            .collect();
        let capture = motor_test::from_dc_log(&log, &IdentifyOptions::default(), battery_mv);
        let report = motor_test::identify(&capture, &truth);
        let id = report.trusted().unwrap_or_else(|| panic!("{report:#?}"));
        let errors = errors_pct(id, &truth);
        eprintln!(
            "on the brick, tau {tau}: dead time {:.2} ms, {} readings over {:.2} s, {} bytes, errors {errors:.2?} %",
            report.fit.as_ref().unwrap().dead_time_s * 1000.0,
            rows.len(),
            log.last().unwrap().0,
            csv.len()
        );
        assert_within(errors, 2.0, &format!("on the brick, tau {tau}"));
    }
}
