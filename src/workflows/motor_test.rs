//! The seed's motor test: full forward and full reverse, 2 s each, twice, then stop, over 10 s,
//! sampling the encoder every 10 ms. Velocity and acceleration by differences (the seed's method)
//! and a first-order fit, whose speed and largest acceleration are robust to encoder quantisation.

use super::{CaptureError, MotorGuard};
use crate::analysis::{self, MotorFit, PowerStep};
use crate::nxt::brick::Brick;
use crate::nxt::clock::Clock;
use crate::nxt::protocol::OutputSettings;
use std::sync::atomic::{AtomicBool, Ordering};

/// How to run the test.
#[derive(Debug, Clone, PartialEq)]
pub struct MotorTestOptions {
    /// Motor port, 0..=2 for A..C.
    pub port: u8,
    /// Sampling period, s.
    pub period_s: f64,
    /// Length of each forward / reverse / stop segment, s.
    pub segment_s: f64,
    /// Power of the forward and reverse segments, % (100 = full).
    pub power_pct: i8,
}

impl Default for MotorTestOptions {
    fn default() -> Self {
        MotorTestOptions {
            port: 0,
            period_s: 0.010,
            segment_s: 2.0,
            power_pct: 100,
        }
    }
}

impl MotorTestOptions {
    /// The power schedule: forward, reverse, forward, reverse, stop.
    pub fn schedule(&self) -> [(f64, i8); 5] {
        let (p, s) = (self.power_pct, self.segment_s);
        [(0.0, p), (s, -p), (2.0 * s, p), (3.0 * s, -p), (4.0 * s, 0)]
    }

    /// Total length of the test, s.
    pub fn duration_s(&self) -> f64 {
        5.0 * self.segment_s
    }
}

/// One sample, as written to `motor_test.csv`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MotorRecord {
    /// Time since the start, s.
    pub t_s: f64,
    /// Encoder rotation count, deg.
    pub rotation_deg: f64,
    /// First difference of the rotation, deg/s.
    pub velocity_deg_s: f64,
    /// Second difference, deg/s².
    pub accel_deg_s2: f64,
    /// Power commanded at this time, %.
    pub power: i8,
}

/// What a test captured.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MotorCapture {
    /// The samples.
    pub records: Vec<MotorRecord>,
    /// The power commands, with the time each was sent.
    pub steps: Vec<PowerStep>,
}

/// The test's results.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MotorTestReport {
    /// Samples taken.
    pub samples: usize,
    /// Mean sampling period achieved, ms.
    pub period_ms_mean: f64,
    /// Its standard deviation, ms.
    pub period_ms_jitter: f64,
    /// Largest |velocity| by differences, deg/s (the seed's method).
    pub max_velocity_deg_s: f64,
    /// Largest |acceleration| by differences, deg/s².
    pub max_accel_deg_s2: f64,
    /// Speed at full power from the first-order fit, deg/s.
    pub fitted_speed_deg_s: f64,
    /// Time constant from the fit, s.
    pub fitted_time_constant_s: f64,
    /// Largest acceleration of the fitted model, deg/s².
    pub fitted_max_accel_deg_s2: f64,
    /// RMS residual of the fit, deg.
    pub fit_rms_residual_deg: f64,
    /// Things the user should know (e.g. a link too slow for the period).
    pub warnings: Vec<String>,
}

/// Runs the test, handing each record to `on_record` as it is captured. The motor is stopped on
/// every way out. `stop` is checked before every sample.
pub fn capture(
    brick: &mut Brick,
    clock: &dyn Clock,
    options: &MotorTestOptions,
    stop: &AtomicBool,
    on_record: &mut dyn FnMut(&MotorRecord) -> std::io::Result<()>,
) -> Result<MotorCapture, CaptureError> {
    let port = options.port;
    let mut brick = MotorGuard::with_clock(brick, &[port], clock);
    let mut out = MotorCapture::default();
    let t0 = clock.now_s();
    let fail = |out: &MotorCapture, source| CaptureError::Link {
        samples: out.records.len(),
        at_s: clock.now_s() - t0,
        source,
    };
    brick
        .reset_motor_position(port, false)
        .map_err(|e| fail(&out, e))?;
    let schedule = options.schedule();
    let mut next_segment = 0;
    let mut power = 0i8;
    let samples = (options.duration_s() / options.period_s).round() as usize + 1;
    for k in 0..samples {
        if stop.load(Ordering::Relaxed) {
            return Err(CaptureError::Interrupted {
                samples: out.records.len(),
                at_s: clock.now_s() - t0,
            });
        }
        let due = k as f64 * options.period_s;
        clock.sleep_until_s(t0 + due);
        while next_segment < schedule.len() && schedule[next_segment].0 <= due + 1e-9 {
            power = schedule[next_segment].1;
            // Power 0 with the brake on is the seed's "stopped"; the guard coasts at the end.
            let settings = OutputSettings::run(port, power);
            let sent_at = clock.now_s() - t0;
            brick
                .set_output_state(&settings)
                .map_err(|e| fail(&out, e))?;
            out.steps.push(PowerStep {
                t_s: sent_at,
                power_pct: f64::from(power),
            });
            next_segment += 1;
        }
        let t = clock.now_s() - t0;
        let state = brick.get_output_state(port).map_err(|e| fail(&out, e))?;
        let rotation = f64::from(state.rotation_count_deg);
        let record = next_record(&out.records, t, rotation, power);
        on_record(&record).map_err(|source| CaptureError::Record {
            samples: out.records.len(),
            source,
        })?;
        out.records.push(record);
    }
    Ok(out)
}

/// A capture from a log of `(t_s, rotation_deg)` pairs taken on the brick itself, which applied
/// the schedule at its exact times: differences as [`capture`] computes them.
pub fn from_log(log: &[(f64, f64)], options: &MotorTestOptions) -> MotorCapture {
    let schedule = options.schedule();
    let mut out = MotorCapture {
        records: Vec::with_capacity(log.len()),
        steps: schedule
            .iter()
            .map(|&(t_s, p)| PowerStep {
                t_s,
                power_pct: f64::from(p),
            })
            .collect(),
    };
    for &(t, rotation) in log {
        let power = schedule
            .iter()
            .rev()
            .find(|(start, _)| *start <= t)
            .map_or(0, |s| s.1);
        let record = next_record(&out.records, t, rotation, power);
        out.records.push(record);
    }
    out
}

/// The record after `previous`: velocity and acceleration by first and second differences over
/// the real timestamps (0 until there are enough samples).
fn next_record(previous: &[MotorRecord], t_s: f64, rotation_deg: f64, power: i8) -> MotorRecord {
    let (velocity, accel) = match previous.last() {
        Some(prev) if t_s > prev.t_s => {
            let v = (rotation_deg - prev.rotation_deg) / (t_s - prev.t_s);
            (v, (v - prev.velocity_deg_s) / (t_s - prev.t_s))
        }
        _ => (0.0, 0.0),
    };
    MotorRecord {
        t_s,
        rotation_deg,
        velocity_deg_s: velocity,
        accel_deg_s2: if previous.len() >= 2 { accel } else { 0.0 },
        power,
    }
}

/// Analyses a capture: differences and maxima, the first-order fit, the timing achieved.
pub fn analyse(capture: &MotorCapture, options: &MotorTestOptions) -> MotorTestReport {
    let t: Vec<f64> = capture.records.iter().map(|r| r.t_s).collect();
    let angle: Vec<f64> = capture.records.iter().map(|r| r.rotation_deg).collect();
    let v: Vec<f64> = capture.records.iter().map(|r| r.velocity_deg_s).collect();
    let a: Vec<f64> = capture.records.iter().map(|r| r.accel_deg_s2).collect();
    let (period_ms_mean, period_ms_jitter) = analysis::period_stats_ms(&t);
    // The commands carry their power, so the fitted speed is the speed at power 100.
    let fit = analysis::fit_first_order(&t, &angle, &capture.steps).unwrap_or(MotorFit {
        speed_deg_s: f64::NAN,
        time_constant_s: f64::NAN,
        rms_residual_deg: f64::NAN,
    });
    let mut warnings = Vec::new();
    let wanted_ms = options.period_s * 1000.0;
    if period_ms_mean > wanted_ms * 1.1 {
        warnings.push(format!(
            "the link could not keep {wanted_ms:.0} ms: the mean period was {period_ms_mean:.1} ms \
             (Bluetooth takes about 30 ms a command; use USB or --on-brick); velocities use the real timestamps"
        ));
    }
    if period_ms_jitter > wanted_ms * 0.2 {
        warnings.push(format!(
            "the sample timing jittered by {period_ms_jitter:.1} ms; differences amplify it, trust the fit"
        ));
    }
    MotorTestReport {
        samples: capture.records.len(),
        period_ms_mean,
        period_ms_jitter,
        max_velocity_deg_s: analysis::max_abs(&v),
        max_accel_deg_s2: analysis::max_abs(&a),
        fitted_speed_deg_s: fit.speed_deg_s,
        fitted_time_constant_s: fit.time_constant_s,
        fitted_max_accel_deg_s2: fit.max_accel_deg_s2(),
        fit_rms_residual_deg: fit.rms_residual_deg,
        warnings,
    }
}
