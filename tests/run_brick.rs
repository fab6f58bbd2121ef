//! `run --brick` on the virtual brick: the host loop's timing, the deployed program's telemetry,
//! and stopping the motors and keeping the records whatever ends the run.

use nxtbal::config::Config;
use nxtbal::model::Gains;
use nxtbal::nxt::brick::Brick;
use nxtbal::nxt::clock::Clock;
use nxtbal::nxt::transport::{Transport, TransportError};
use nxtbal::virtual_brick::VirtualBrick;
use nxtbal::workflows::run::brick::{run_on_brick, BrickRunOptions, Mode};
use nxtbal::workflows::CaptureError;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

fn options(config: &Config, mode: Mode, duration_s: f64) -> BrickRunOptions {
    BrickRunOptions {
        mode,
        duration_s,
        period_s: f64::from(config.deploy.loop_period_ms) / 1000.0,
        gyro_port: 3,
        motor_ports: [1, 2],
        wheel_diameter_mm: config.physical.wheel_diameter_mm,
        program: config.deploy.clone(),
    }
}

#[test]
fn host_loop_keeps_its_period_and_stops_the_motors() {
    let config = Config::seed();
    let vb = VirtualBrick::new(&config.virtual_brick);
    let (clock, fw) = (vb.clock(), vb.shared());
    let mut brick = Brick::new(Box::new(vb));
    let mut rows = Vec::new();
    let opts = options(
        &config,
        Mode::HostLoop(Gains::state_feedback(3.0, 0.3)),
        2.0,
    );
    let report = run_on_brick(
        &mut brick,
        &clock,
        &opts,
        &AtomicBool::new(false),
        &mut |s| {
            rows.push(s.clone());
            Ok(())
        },
    )
    .unwrap();
    assert_eq!(report.samples, rows.len());
    assert_eq!(report.samples, 201, "2 s at 10 ms, both ends");
    assert!(report.within_tolerance, "{report:?}");
    assert!((report.period_ms_mean - 10.0).abs() <= report.period_tolerance_ms);
    assert!(rows
        .iter()
        .all(|r| r.program_state == "host-loop" && r.battery_mv == 8200));
    let fw = fw.lock().unwrap();
    assert_eq!(
        (fw.motor_power(1), fw.motor_power(2)),
        (0, 0),
        "motors stopped at the end"
    );
    drop(fw);
    assert!(clock.now_s() > 2.0);
}

#[test]
fn host_loop_over_tcp_in_real_time_reports_its_timing() {
    use std::net::TcpListener;
    let config = Config::seed();
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let firmware = std::sync::Arc::new(std::sync::Mutex::new(
        nxtbal::virtual_brick::Firmware::new(&config.virtual_brick),
    ));
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let (fw, st) = (firmware.clone(), stop.clone());
    let server = std::thread::spawn(move || {
        nxtbal::virtual_brick::server::serve(listener, fw, st, |_| {}).unwrap()
    });
    let addr = nxtbal::nxt::tcp::TcpAddr {
        host: "127.0.0.1".into(),
        port,
    };
    let transport = nxtbal::nxt::tcp::TcpTransport::connect(&addr, Duration::from_secs(2)).unwrap();
    let mut brick = Brick::new(Box::new(transport));
    let clock = nxtbal::nxt::clock::RealClock::new();
    let mut opts = options(
        &config,
        Mode::HostLoop(Gains::state_feedback(3.0, 0.3)),
        1.0,
    );
    opts.period_s = 0.02;
    let report = run_on_brick(
        &mut brick,
        &clock,
        &opts,
        &AtomicBool::new(false),
        &mut |_| Ok(()),
    )
    .unwrap();
    // Real time on a shared machine: the mean must hold; the report says how much it jittered.
    assert!(report.within_tolerance, "{report:?}");
    assert!(report.samples >= 45, "{report:?}");
    drop(brick);
    stop.store(true, Ordering::Relaxed);
    server.join().unwrap();
    assert_eq!(firmware.lock().unwrap().motor_power(1), 0);
}

#[test]
fn program_mode_streams_telemetry_and_stops_the_program() {
    let config = Config::seed();
    let vb = VirtualBrick::new(&config.virtual_brick);
    let (clock, fw) = (vb.clock(), vb.shared());
    fw.lock()
        .unwrap()
        .flash_mut()
        .put("nxtbal.rxe", include_bytes!("vm/fixtures/echo.rxe"))
        .unwrap();
    let mut brick = Brick::new(Box::new(vb));
    let mut rows = Vec::new();
    let report = run_on_brick(
        &mut brick,
        &clock,
        &options(&config, Mode::Program("nxtbal.rxe".into()), 1.0),
        &AtomicBool::new(false),
        &mut |s| {
            rows.push(s.clone());
            Ok(())
        },
    )
    .unwrap();
    assert!(!report.program_ended);
    assert!(
        rows.iter().all(|r| r.program_state == "nxtbal.rxe"),
        "{:?}",
        rows.first()
    );
    assert_eq!(fw.lock().unwrap().program(), None, "stopped at the end");
    // A program that is not on the brick: a clear error from the brick.
    let vb = VirtualBrick::new(&config.virtual_brick);
    let clock = vb.clock();
    let mut brick = Brick::new(Box::new(vb));
    let e = run_on_brick(
        &mut brick,
        &clock,
        &options(&config, Mode::Program("missing.rxe".into()), 1.0),
        &AtomicBool::new(false),
        &mut |_| Ok(()),
    )
    .unwrap_err();
    assert!(matches!(e, CaptureError::Link { samples: 0, .. }), "{e:?}");
}

struct Dying {
    inner: VirtualBrick,
    left: usize,
}

impl Transport for Dying {
    fn send(&mut self, t: &[u8]) -> Result<(), TransportError> {
        if self.left == 0 {
            return Err(TransportError::Disconnected);
        }
        self.left -= 1;
        self.inner.send(t)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Vec<u8>, TransportError> {
        self.inner.recv(timeout)
    }
    fn describe(&self) -> String {
        "dying".into()
    }
}

#[test]
fn ctrl_c_and_link_faults_stop_the_motors_and_keep_the_records() {
    let config = Config::seed();
    let vb = VirtualBrick::new(&config.virtual_brick);
    let (clock, fw) = (vb.clock(), vb.shared());
    let mut brick = Brick::new(Box::new(vb));
    let stop = AtomicBool::new(false);
    let mut kept = 0;
    let e = run_on_brick(
        &mut brick,
        &clock,
        &options(
            &config,
            Mode::HostLoop(Gains::state_feedback(3.0, 0.3)),
            10.0,
        ),
        &stop,
        &mut |_| {
            kept += 1;
            if kept == 50 {
                stop.store(true, Ordering::Relaxed);
            }
            Ok(())
        },
    )
    .unwrap_err();
    assert!(
        matches!(e, CaptureError::Interrupted { samples: 50, .. }),
        "{e:?}"
    );
    assert_eq!(fw.lock().unwrap().motor_power(1), 0);

    let inner = VirtualBrick::new(&config.virtual_brick);
    let clock = inner.clock();
    let mut brick = Brick::new(Box::new(Dying { inner, left: 600 }));
    let mut kept = 0;
    let e = run_on_brick(
        &mut brick,
        &clock,
        &options(
            &config,
            Mode::HostLoop(Gains::state_feedback(3.0, 0.3)),
            10.0,
        ),
        &AtomicBool::new(false),
        &mut |_| {
            kept += 1;
            Ok(())
        },
    )
    .unwrap_err();
    match e {
        CaptureError::Link { samples, .. } => assert!(samples == kept && kept > 50, "{kept}"),
        other => panic!("{other:?}"),
    }
}
