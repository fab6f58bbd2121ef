//! The seed's gyro drift study: raw HiTechnic gyro readings at rest (513 of them, 20 ms apart),
//! then their mean, spread, linear drift, Allan deviation and the EMA offset weight that suits a
//! control loop.
//!
//! The readings are whole counts, so their spread is the gyro's noise plus the rounding (about
//! 0.29 count in quadrature). The drift line and the noise are fitted to the rounded readings as
//! such ([`analysis::quantized::fit_rounded_line`]): `noise_std_counts` is the noise of the signal
//! before the ADC rounded it (what a simulation that rounds once should be given), and
//! `quantized_noise_std_counts` the plain spread of the readings around their drift line.

use super::{setup_gyro, CaptureError};
use crate::analysis::{self, AllanPoint};
use crate::nxt::brick::Brick;
use crate::nxt::clock::Clock;
use std::sync::atomic::{AtomicBool, Ordering};

/// How to log.
#[derive(Debug, Clone, PartialEq)]
pub struct GyroIdleOptions {
    /// Sensor port, 0..=3 for S1..S4.
    pub port: u8,
    /// Readings to take (the seed: 513).
    pub samples: usize,
    /// Time between readings, s (the seed: 20 ms).
    pub period_s: f64,
}

impl Default for GyroIdleOptions {
    fn default() -> Self {
        GyroIdleOptions {
            port: 3,
            samples: 513,
            period_s: 0.020,
        }
    }
}

/// One reading, as in the seed's gyro_idle.csv.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct GyroRecord {
    /// Milliseconds since the start.
    pub tick_ms: u64,
    /// Raw ADC value, counts.
    pub raw_counts: u16,
}

/// The analysis.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GyroIdleReport {
    /// Readings.
    pub samples: usize,
    /// Mean period achieved, ms.
    pub period_ms_mean: f64,
    /// Its standard deviation, ms.
    pub period_ms_jitter: f64,
    /// Mean raw value, counts.
    pub mean_counts: f64,
    /// Standard deviation, counts.
    pub std_counts: f64,
    /// The drift line's value at the start, counts (the offset the gyro started from).
    pub offset_counts_at_start: f64,
    /// Slope of the drift line, counts per minute; when `drift_is_uncertain`, the drift that goes
    /// with `noise_std_counts` (its upper bound), one point of `drift_range_counts_per_min`.
    pub drift_counts_per_min: f64,
    /// The drift's standard error, counts per minute: from the fit's observed information; when
    /// `drift_is_uncertain`, the 95 % range's width over 3.92 (null when unbounded).
    pub drift_std_error_counts_per_min: Option<f64>,
    /// Whether this record cannot determine the drift: it cannot tell the noise, and sees the
    /// drift only in units of the noise (`drift_over_noise_per_min`).
    pub drift_is_uncertain: bool,
    /// The drift's 95 % interval, counts per minute (null ends: unbounded): ± 1.96 standard errors,
    /// or when `drift_is_uncertain` its range over every noise from 0.01 count to the upper bound.
    pub drift_range_counts_per_min: [Option<f64>; 2],
    /// Drift / noise, per minute: what the record tells even when it cannot tell either.
    pub drift_over_noise_per_min: f64,
    /// Its standard error, per minute.
    pub drift_over_noise_std_error_per_min: Option<f64>,
    /// When `drift_is_uncertain`: readings (at this record's period) over which the drift
    /// reported would carry the offset across a whole count, the least that could tell it.
    pub suggested_samples: Option<usize>,
    /// The white noise of the signal before the ADC rounded it, counts: the maximum-likelihood
    /// estimate under the rounding, or, when `noise_std_is_upper_bound`, the 95 % upper bound.
    pub noise_std_counts: f64,
    /// Whether `noise_std_counts` is only an upper bound (the rounding hides a smaller noise in
    /// this record).
    pub noise_std_is_upper_bound: bool,
    /// Standard deviation of the readings around the least-squares drift line, counts (the noise
    /// with the rounding in it).
    pub quantized_noise_std_counts: f64,
    /// Overlapping Allan deviation.
    pub allan: Vec<AllanPoint>,
    /// Angle random walk, counts·√s (≈ deg/√s).
    pub angle_random_walk: Option<f64>,
    /// Bias instability, counts (≈ deg/s).
    pub bias_instability_counts: Option<f64>,
    /// Control-loop period the EMA weight is for, ms.
    pub loop_period_ms: f64,
    /// Recommended EMA offset weight (HTWay's EMAOFFSET) for that loop (from the underlying
    /// noise).
    pub recommended_ema_weight: f64,
    /// What the figures cannot tell.
    pub warnings: Vec<super::Warning>,
}

/// Logs the readings, handing each to `on_record` as it is taken.
pub fn capture(
    brick: &mut Brick,
    clock: &dyn Clock,
    options: &GyroIdleOptions,
    stop: &AtomicBool,
    on_record: &mut dyn FnMut(&GyroRecord) -> std::io::Result<()>,
) -> Result<Vec<GyroRecord>, CaptureError> {
    setup_gyro(brick, clock, options.port)?;
    let t0 = clock.now_s();
    let mut out: Vec<GyroRecord> = Vec::with_capacity(options.samples);
    for k in 0..options.samples {
        if stop.load(Ordering::Relaxed) {
            return Err(CaptureError::Interrupted {
                samples: out.len(),
                at_s: clock.now_s() - t0,
            });
        }
        clock.sleep_until_s(t0 + k as f64 * options.period_s);
        let tick_ms = ((clock.now_s() - t0) * 1000.0).round() as u64;
        let v = brick
            .get_input_values(options.port)
            .map_err(|source| CaptureError::Link {
                samples: out.len(),
                at_s: clock.now_s() - t0,
                source,
            })?;
        let record = GyroRecord {
            tick_ms,
            raw_counts: v.raw_adc,
        };
        on_record(&record).map_err(|source| CaptureError::Record {
            samples: out.len(),
            source,
        })?;
        out.push(record);
    }
    Ok(out)
}

/// The most readings `gyro-idle` takes.
pub const MAX_SAMPLES: usize = 100_000;

/// The drift's uncertainty, as reported.
struct DriftFigures {
    std_error: Option<f64>,
    uncertain: bool,
    range: [Option<f64>; 2],
    over_noise: f64,
    over_noise_se: Option<f64>,
}

/// Analyses readings for a control loop of `loop_period_s`. When the record cannot tell the noise
/// the drift is reported at the noise's upper bound, so the EMA weight (which depends on the
/// noise only through noise / drift, what the record does tell) is the record's either way.
pub fn analyse(records: &[GyroRecord], loop_period_s: f64) -> GyroIdleReport {
    let t: Vec<f64> = records.iter().map(|r| r.tick_ms as f64 / 1000.0).collect();
    let counts: Vec<u16> = records.iter().map(|r| r.raw_counts).collect();
    let raw: Vec<f64> = counts.iter().map(|v| f64::from(*v)).collect();
    let (mean, std) = analysis::mean_std(&raw);
    let (intercept, slope_per_s) = analysis::linear_fit(&t, &raw);
    let detrended: Vec<f64> = t
        .iter()
        .zip(&raw)
        .map(|(t, y)| y - (intercept + slope_per_s * t))
        .collect();
    let (_, quantized_noise) = analysis::mean_std(&detrended);
    let mut warnings: Vec<super::Warning> = Vec::new();
    let finite = |v: f64| v.is_finite().then_some(v);
    let (period_ms_mean, period_ms_jitter) = analysis::period_stats_ms(&t);
    let fit = analysis::quantized::fit_rounded_line(&t, &counts);
    let (offset, drift_per_s, noise, upper_bound) = match &fit {
        Some(fit) => {
            if !fit.identified {
                warnings.push(super::Warning::new(format!(
                    "the readings' spread is mostly the rounding to whole counts: this record \
                         cannot tell the gyro's noise from a smaller one, so noise_std_counts is \
                         its 95 % upper bound ({:.3} counts); a longer record, or one over which \
                         the offset drifts across whole counts, can tell more",
                    fit.noise_std_counts
                )));
            }
            (
                fit.offset_counts,
                fit.drift_counts_per_s,
                fit.noise_std_counts,
                !fit.identified,
            )
        }
        None => {
            warnings.push(super::Warning::new(
                "no fit under the rounding (fewer than two readings, or every reading on a \
                     rail): noise_std_counts is the readings' own spread, an upper bound"
                    .to_string(),
            ));
            (intercept, slope_per_s, quantized_noise, true)
        }
    };
    let mut drift = match &fit {
        Some(fit) => DriftFigures {
            std_error: finite(fit.drift_se_counts_per_s * 60.0),
            uncertain: !fit.drift_identified,
            range: [
                finite(fit.drift_interval_counts_per_s.0 * 60.0),
                finite(fit.drift_interval_counts_per_s.1 * 60.0),
            ],
            over_noise: fit.drift_over_noise_per_s * 60.0,
            over_noise_se: finite(fit.drift_over_noise_se_per_s * 60.0),
        },
        None => DriftFigures {
            std_error: None,
            uncertain: true,
            range: [None, None],
            over_noise: 0.0,
            over_noise_se: None,
        },
    };
    if drift.uncertain {
        // Whatever the noise, a mean that moved more than the readings' range, a count and
        // ±2 noises over the record would have left them: a bound where the fit's is not.
        let span_s = t.last().copied().unwrap_or(0.0) - t.first().copied().unwrap_or(0.0);
        let (k_min, k_max) = counts
            .iter()
            .fold((u16::MAX, 0), |(lo, hi), k| (lo.min(*k), hi.max(*k)));
        if span_s > 0.0 && k_max >= k_min {
            let reach = (f64::from(k_max - k_min) + 1.0 + 4.0 * noise) / span_s * 60.0;
            drift.range = [
                Some(drift.range[0].map_or(-reach, |v| v.max(-reach))),
                Some(drift.range[1].map_or(reach, |v| v.min(reach))),
            ];
            if let [Some(lo), Some(hi)] = drift.range {
                drift.std_error = Some((hi - lo) / 3.92);
            }
        }
    }
    // A drift r crosses a count in 1/|r|; the drift reported is at the largest noise the record
    // allows, so (up to its error) the true one is no larger and needs at least that long.
    let needed = (60.0 / (drift_per_s * 60.0).abs() / (period_ms_mean / 1000.0).max(1e-6)).ceil();
    let suggested_samples = (drift.uncertain && needed <= MAX_SAMPLES as f64)
        .then(|| (needed as usize).max(records.len() + 1));
    if drift.uncertain {
        let range = match drift.range {
            [Some(lo), Some(hi)] => format!("between {lo:+.2} and {hi:+.2} counts/min (95 %)"),
            _ => "unbounded".to_string(),
        };
        let ratio = match drift.over_noise_se {
            Some(se) if se < 1e3 => {
                format!(" (drift/noise {:.2} ± {se:.2} per min)", drift.over_noise)
            }
            _ => String::new(),
        };
        warnings.push(super::Warning::with_hint(
            format!(
                "this record cannot determine the drift: it tells the drift only in units of the \
                 noise{ratio}, and the noise only up to its bound, so the drift is {range}; \
                 drift_counts_per_min ({:+.3}) is the one at the noise's bound. Take a longer \
                 record, over which the offset drifts across a whole count",
                drift_per_s * 60.0,
            ),
            super::Hint::LongerGyroRecord {
                samples: suggested_samples,
                max_samples: MAX_SAMPLES,
            },
        ));
    }
    let zero_if_nan = |v: f64| if v.is_finite() { v } else { 0.0 };
    // A constant does not change the Allan deviation; removing the mean keeps the integral small.
    let centred: Vec<f64> = raw.iter().map(|v| v - mean).collect();
    let allan = analysis::allan_deviation(&centred, period_ms_mean / 1000.0);
    GyroIdleReport {
        samples: records.len(),
        period_ms_mean,
        period_ms_jitter,
        mean_counts: mean,
        std_counts: std,
        offset_counts_at_start: offset,
        drift_counts_per_min: drift_per_s * 60.0,
        drift_std_error_counts_per_min: drift.std_error,
        drift_is_uncertain: drift.uncertain,
        drift_range_counts_per_min: drift.range,
        drift_over_noise_per_min: drift.over_noise,
        drift_over_noise_std_error_per_min: drift.over_noise_se,
        suggested_samples,
        noise_std_counts: zero_if_nan(noise),
        noise_std_is_upper_bound: upper_bound,
        quantized_noise_std_counts: zero_if_nan(quantized_noise),
        angle_random_walk: analysis::angle_random_walk(&allan),
        bias_instability_counts: analysis::bias_instability(&allan),
        allan,
        loop_period_ms: loop_period_s * 1000.0,
        recommended_ema_weight: analysis::recommended_ema_weight(
            zero_if_nan(noise),
            drift_per_s,
            loop_period_s,
        ),
        warnings,
    }
}
