//! The bench experiments on the virtual brick, with its parameters chosen here: each must recover
//! what the brick was built with.

use nxtbal::config::Config;
use nxtbal::nxt::brick::Brick;
use nxtbal::nxt::clock::Clock;
use nxtbal::nxt::transport::{Transport, TransportError};
use nxtbal::virtual_brick::VirtualBrick;
use nxtbal::workflows::calibrate::{calibrate, CalibrateError, CalibrateOptions};
use nxtbal::workflows::gyro_idle::{self, GyroIdleOptions};
use nxtbal::workflows::motor_test::{self, MotorTestOptions};
use nxtbal::workflows::CaptureError;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

fn virtual_brick(edit: impl FnOnce(&mut Config)) -> VirtualBrick {
    let mut config = Config::seed();
    edit(&mut config);
    config.validate().unwrap();
    VirtualBrick::new(&config.virtual_brick)
}

#[test]
fn motor_test_recovers_the_motor() {
    let vb = virtual_brick(|c| {
        c.virtual_brick.motor.no_load_speed_deg_s = 780.0;
        c.virtual_brick.motor.time_constant_s = 0.07;
    });
    let clock = vb.clock();
    let fw = vb.shared();
    let mut brick = Brick::new(Box::new(vb));
    let options = MotorTestOptions::default();
    let mut written = 0;
    let capture = motor_test::capture(
        &mut brick,
        &clock,
        &options,
        &AtomicBool::new(false),
        &mut |_| {
            written += 1;
            Ok(())
        },
    )
    .unwrap();
    assert_eq!(written, 1001, "every sample handed over as it came");
    let report = motor_test::analyse(&capture, &options);
    assert_eq!(report.samples, 1001);
    assert!(
        (report.period_ms_mean - 10.0).abs() < 0.01,
        "{}",
        report.period_ms_mean
    );
    assert!(
        (report.fitted_speed_deg_s - 780.0).abs() < 0.05 * 780.0,
        "{report:?}"
    );
    assert!(
        (report.fitted_time_constant_s - 0.07).abs() < 0.15 * 0.07,
        "{report:?}"
    );
    // The seed's method: the velocity maximum is near the speed, the differenced acceleration is
    // noisy but of the model's order (W / tau = 11 143 deg/s^2).
    assert!(
        report.max_velocity_deg_s > 700.0 && report.max_velocity_deg_s < 900.0,
        "{report:?}"
    );
    assert!(report.warnings.is_empty(), "{:?}", report.warnings);
    assert_eq!(
        fw.lock().unwrap().motor_power(0),
        0,
        "the motor is stopped at the end"
    );
    assert!((clock.now_s() - 10.0).abs() < 0.1, "ten simulated seconds");
}

#[test]
fn gyro_idle_recovers_offset_and_drift() {
    let vb = virtual_brick(|c| {
        c.virtual_brick.gyro.offset_counts = 612.3;
        c.virtual_brick.gyro.noise_std_counts = 0.6;
        c.virtual_brick.gyro.drift_counts_per_min = 4.0;
    });
    let clock = vb.clock();
    let mut brick = Brick::new(Box::new(vb));
    let options = GyroIdleOptions::default();
    let records = gyro_idle::capture(
        &mut brick,
        &clock,
        &options,
        &AtomicBool::new(false),
        &mut |_| Ok(()),
    )
    .unwrap();
    assert_eq!(records.len(), 513);
    let report = gyro_idle::analyse(&records, 0.01);
    assert!(
        (report.period_ms_mean - 20.0).abs() < 0.1,
        "{}",
        report.period_ms_mean
    );
    // The offset at the start of the log (the gyro was set up 20-odd ms after power-on).
    assert!(
        (report.offset_counts_at_start - 612.3).abs() < 1.5,
        "{report:?}"
    );
    assert!(
        (report.drift_counts_per_min - 4.0).abs() < 0.35 * 4.0,
        "{report:?}"
    );
    assert!(
        report.noise_std_counts > 0.3 && report.noise_std_counts < 1.0,
        "{report:?}"
    );
    assert!(!report.allan.is_empty() && report.recommended_ema_weight > 0.0);
}

#[test]
fn calibrate_finds_the_offset_and_refuses_a_noisy_gyro() {
    let vb = virtual_brick(|c| {
        c.virtual_brick.gyro.offset_counts = 598.2;
        c.virtual_brick.gyro.noise_std_counts = 0.2;
        c.virtual_brick.gyro.drift_counts_per_min = 0.0;
    });
    let clock = vb.clock();
    let mut brick = Brick::new(Box::new(vb));
    let cal = calibrate(
        &mut brick,
        &clock,
        &CalibrateOptions::default(),
        &AtomicBool::new(false),
    )
    .unwrap();
    assert!((cal.offset_counts - 598.2).abs() < 0.5, "{cal:?}");
    assert!(cal.range_counts <= 1);

    let vb = virtual_brick(|c| c.virtual_brick.gyro.noise_std_counts = 3.0);
    let clock = vb.clock();
    let mut brick = Brick::new(Box::new(vb));
    match calibrate(
        &mut brick,
        &clock,
        &CalibrateOptions::default(),
        &AtomicBool::new(false),
    ) {
        Err(CalibrateError::TooNoisy {
            attempts: 10,
            min_range,
            ..
        }) => assert!(min_range > 1),
        other => panic!("expected a refusal, got {other:?}"),
    }
}

/// A link that dies after a number of telegrams.
struct Dying {
    inner: VirtualBrick,
    left: usize,
}

impl Transport for Dying {
    fn send(&mut self, telegram: &[u8]) -> Result<(), TransportError> {
        if self.left == 0 {
            return Err(TransportError::Disconnected);
        }
        self.left -= 1;
        self.inner.send(telegram)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Vec<u8>, TransportError> {
        self.inner.recv(timeout)
    }
    fn describe(&self) -> String {
        "dying".into()
    }
}

#[test]
fn a_link_that_dies_mid_capture_keeps_the_records() {
    let inner = virtual_brick(|_| {});
    let clock = inner.clock();
    let mut brick = Brick::new(Box::new(Dying { inner, left: 300 }));
    let mut kept = Vec::new();
    let err = motor_test::capture(
        &mut brick,
        &clock,
        &MotorTestOptions::default(),
        &AtomicBool::new(false),
        &mut |r| {
            kept.push(*r);
            Ok(())
        },
    )
    .unwrap_err();
    match &err {
        CaptureError::Link { samples, at_s, .. } => {
            assert_eq!(*samples, kept.len());
            assert!(kept.len() > 250 && *at_s > 2.5, "{err}");
        }
        other => panic!("{other:?}"),
    }
    assert!(err.to_string().contains("the link failed after"), "{err}");
}

#[test]
fn a_stop_request_stops_the_motor_and_keeps_the_records() {
    let vb = virtual_brick(|_| {});
    let clock = vb.clock();
    let fw = vb.shared();
    let mut brick = Brick::new(Box::new(vb));
    let stop = AtomicBool::new(false);
    let mut kept = 0;
    let err = motor_test::capture(
        &mut brick,
        &clock,
        &MotorTestOptions::default(),
        &stop,
        &mut |_| {
            kept += 1;
            if kept == 150 {
                stop.store(true, Ordering::Relaxed);
            }
            Ok(())
        },
    )
    .unwrap_err();
    assert!(
        matches!(err, CaptureError::Interrupted { samples: 150, .. }),
        "{err:?}"
    );
    assert_eq!(
        fw.lock().unwrap().motor_power(0),
        0,
        "motor A idle after the stop"
    );
    // A panic inside the capture stops it too.
    let vb = virtual_brick(|_| {});
    let clock = vb.clock();
    let fw = vb.shared();
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let mut brick = Brick::new(Box::new(vb));
        let _ = motor_test::capture(
            &mut brick,
            &clock,
            &MotorTestOptions::default(),
            &AtomicBool::new(false),
            &mut |r| {
                assert!(r.t_s < 1.0, "a bug in the record sink");
                Ok(())
            },
        );
    }));
    assert!(result.is_err());
    assert_eq!(
        fw.lock().unwrap().motor_power(0),
        0,
        "motor A idle after a panic"
    );
}
