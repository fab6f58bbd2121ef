//! `nxtbal identify`: the robot's parameters from a balancing run's flight record
//! (docs/flight-recorder.md), by a prediction-error fit.
//!
//! The open-loop robot is unstable, so the record is cut into short windows (0.3 s by default).
//! In each window the NXTway-GS plant ([`crate::model::nxtway::FastModel`], nonlinear, 1 ms RK4)
//! starts from the logged state — the wheel angle from the encoders, the pitch from the program's
//! own estimate corrected for the gyro offset error — and is driven by the logged power (through
//! the PWM mapping at the logged battery, `output delay` ms late). The predicted encoder angle
//! (shaft relative to body) and gyro rate are compared with the logged ones.
//!
//! The global parameters: M L (body mass × centre-of-mass height), L (which sets the pitch
//! inertia `M L²/3`), the motor inertia Jm, alpha = Kt/Rm (through Rm), the gyro offset error
//! (the true offset minus the program's mean estimate, counts, at the record's middle), the
//! gyro's drift (counts/min, a nuisance) and the pitch at the record's start (a nuisance: the
//! program starts its integral at 0). The pitch itself is the program's gyro integrated, whole
//! counts and all, which errs slowly by far more than the gyro's noise (a small rate can read as
//! one count for a second): taken as exact, that error made M L come out low (errors in
//! variables: 8 % on average over 12 virtual-brick records, 11 % at a 0.5 s window on the
//! closed-loop driver's own model). So the fit also takes a *pitch walk*, a correction linear
//! between knots a second apart (0 at the record's start), each knot's step held by a prior
//! [`WALK_PRIOR_WIDTH`] times wider than the gyro's white error integrated over it; the knots are
//! globals whose columns are the start pitch's, weighted. Each window adds three nuisance
//! parameters: its wheel-angle offset (the encoders' whole degrees), wheel rate and pitch rate at
//! its start. The output delay is a global too, of any fraction of a ms (the 1 ms step a loop's
//! voltage arrives in is integrated in two parts), in 0..=[`IdentifySetup::max_delay_ms`]; its
//! cost is not convex, so the full fit starts from the whole ms whose cost (the locals refitted,
//! the other globals held) is least.
//!
//! The solver is the `levenberg-marquardt` crate's (MINPACK's trust-region method), on the
//! globals alone: the windows' nuisances are eliminated by variable projection. Setting the
//! globals fits each window's three locals to them (a small least-squares problem per window,
//! solved by the same crate, the windows in parallel), and the globals' Jacobian is the one at
//! fixed locals with its projection on the locals' columns taken off (Kaufman's), by forward
//! differences. So the crate's QR works on 8 columns and a knot a second, whatever the windows.
//! Windows with a push or a fall in them predict badly; after a first fit, windows whose RMS
//! residual is over 4× the median are dropped and the fit repeated. A parameter's 95 % interval
//! comes from the wider of the white-residual covariance (`J̃ᵀJ̃`, the globals' and knots' block
//! of the full normal matrix with the locals eliminated, plus the walk's prior) and the windows'
//! sandwich (residuals correlated within a window; the windows' disagreement as the measure),
//! each with the walk's own width added; it is *determined* when the interval's
//! half-width is at most [`DETERMINED_RELATIVE`] of its value (the delay: that or 0.5 ms, and
//! not reaching the search's end; the gyro offset error: at most 0.5 count). Where the model
//! errs the intervals are still optimistic: on the virtual brick a 95 % interval of the motor
//! inertia (±6 %) was seen to miss the truth by 3 %; M L's interval (12–32 % on the virtual
//! brick) is wider than 10 %, so a balancing record reports it and does not write it
//! (docs/flight-recorder.md).

use crate::model::nxtway::{FastModel, NxtwayParams};
use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{DMatrix, DVector, Dyn, Owned};
use rayon::prelude::*;
use serde::Serialize;

/// One loop of a flight record (a `flight.csv` row).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlightSample {
    /// CurrentTick at the loop's start, ms.
    pub tick_ms: i64,
    /// The gyro as the program read it, counts (SensorHTGyro: in the same units as the offset).
    pub gyro_raw: f64,
    /// Left motor rotation count, deg (motor frame).
    pub enc_left_deg: f64,
    /// Right motor rotation count, deg (motor frame).
    pub enc_right_deg: f64,
    /// The power applied, % (motor frame, after the motor sign).
    pub power: f64,
    /// Battery, mV.
    pub battery_mv: f64,
    /// The program's pitch estimate, deg.
    pub pitch_deg: f64,
    /// Its pitch rate, deg/s.
    pub pitch_rate_deg_s: f64,
    /// Its gyro offset, counts.
    pub gyro_offset_counts: f64,
    /// Whether the program was balancing (phase `balancing`).
    pub balancing: bool,
}

/// Why a record could not be identified.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// The CSV is not a flight.csv.
    #[error("not a flight.csv: {0}")]
    Csv(String),
    /// Too little balancing to fit.
    #[error("the record has {0} balancing loops; identify needs at least 2 s of balancing")]
    TooShort(usize),
}

/// The columns of `flight.csv` (docs/flight-recorder.md).
pub const FLIGHT_CSV_COLUMNS: [&str; 11] = [
    "tick_ms",
    "t_s",
    "gyro_raw",
    "enc_left_deg",
    "enc_right_deg",
    "power",
    "battery_mv",
    "pitch_deg",
    "pitch_rate_deg_s",
    "gyro_offset_counts",
    "phase",
];

/// Reads `flight.csv` (its header names the columns; their order does not matter).
pub fn read_flight_csv(text: &str) -> Result<Vec<FlightSample>, IdentifyError> {
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let headers = reader
        .headers()
        .map_err(|e| IdentifyError::Csv(e.to_string()))?
        .clone();
    let col = |name: &str| {
        headers
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| IdentifyError::Csv(format!("no column `{name}`")))
    };
    let idx: Vec<usize> = FLIGHT_CSV_COLUMNS
        .iter()
        .filter(|c| **c != "t_s")
        .map(|c| col(c))
        .collect::<Result<_, _>>()?;
    let mut out = Vec::new();
    for (line, record) in reader.records().enumerate() {
        let record = record.map_err(|e| IdentifyError::Csv(e.to_string()))?;
        let num = |i: usize| -> Result<f64, IdentifyError> {
            let field = record.get(idx[i]).unwrap_or("");
            field.parse::<f64>().map_err(|_| {
                IdentifyError::Csv(format!(
                    "row {}: `{field}` in `{}` is not a number",
                    line + 2,
                    headers.get(idx[i]).unwrap_or("")
                ))
            })
        };
        // The programs log SensorHTGyro (the reading less 600, so often negative) in a u16
        // column: values past 32767 are negative ones wrapped.
        let gyro = num(1)?;
        out.push(FlightSample {
            tick_ms: num(0)? as i64,
            gyro_raw: if gyro >= 32768.0 {
                gyro - 65536.0
            } else {
                gyro
            },
            enc_left_deg: num(2)?,
            enc_right_deg: num(3)?,
            power: num(4)?,
            battery_mv: num(5)?,
            pitch_deg: num(6)?,
            pitch_rate_deg_s: num(7)?,
            gyro_offset_counts: num(8)?,
            balancing: record.get(idx[9]).unwrap_or("") == "balancing",
        });
    }
    Ok(out)
}

/// How to fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentifySetup {
    /// `deploy.motor_sign`.
    pub motor_sign: f64,
    /// The prediction horizon, s.
    pub window_s: f64,
    /// The largest output delay tried, ms (0..=this).
    pub max_delay_ms: u32,
    /// The Levenberg–Marquardt budget per fit: the crate's patience (at most this × (the
    /// parameters + 1) evaluations of the residuals; the fits usually end well before it).
    pub max_iterations: usize,
}

impl Default for IdentifySetup {
    fn default() -> IdentifySetup {
        IdentifySetup {
            motor_sign: 1.0,
            window_s: 0.3,
            max_delay_ms: 8,
            max_iterations: 16,
        }
    }
}

/// One identified parameter.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamEstimate {
    /// Its name, with the unit.
    pub name: &'static str,
    /// The fit's start (the file's value).
    pub start: f64,
    /// The fitted value.
    pub value: f64,
    /// The 95 % interval's low end.
    pub ci_low: f64,
    /// Its high end.
    pub ci_high: f64,
    /// The interval's half-width over |value| (for the gyro offset error: the half-width in
    /// counts).
    pub relative_ci: f64,
    /// Whether the record determines it.
    pub determined: bool,
}

/// One loop's prediction beside the record.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PredictionSample {
    /// s from the first balancing loop.
    pub t_s: f64,
    /// The window's number (windows restart the prediction).
    pub window: usize,
    /// Whether the window took part in the final fit.
    pub used: bool,
    /// The wheel angle (shaft relative to the body, robot frame) logged, deg.
    pub encoder_deg: f64,
    /// Predicted, deg.
    pub encoder_pred_deg: f64,
    /// The gyro rate logged (raw minus the fitted offset), deg/s.
    pub gyro_deg_s: f64,
    /// Predicted, deg/s.
    pub gyro_pred_deg_s: f64,
    /// The pitch from the program's estimate with the fitted correction, deg.
    pub pitch_deg: f64,
    /// Predicted, deg.
    pub pitch_pred_deg: f64,
    /// The power logged, % (robot frame).
    pub power: f64,
}

/// The result of [`identify`].
#[derive(Debug, Clone, PartialEq)]
pub struct Identification {
    /// The file's parameters with the identified ones in.
    pub params: NxtwayParams,
    /// The output delay: from a loop's tick to its voltage at the wheels, ms.
    pub delay_ms: f64,
    /// Each parameter with its interval: M L, L, M, Jm, alpha, the output delay, the gyro offset
    /// error, the start pitch, the gyro's drift (in that order).
    pub estimates: Vec<ParamEstimate>,
    /// RMS prediction error of the encoder angle over the windows used, deg.
    pub rms_encoder_deg: f64,
    /// RMS prediction error of the gyro rate, deg/s.
    pub rms_gyro_deg_s: f64,
    /// Windows fitted.
    pub windows_used: usize,
    /// Windows dropped (a push, a fall, the model failing).
    pub windows_dropped: usize,
    /// Each balancing loop's prediction and record.
    pub prediction: Vec<PredictionSample>,
}

impl Identification {
    /// The estimate called `name`.
    pub fn estimate(&self, name: &str) -> Option<&ParamEstimate> {
        self.estimates.iter().find(|e| e.name == name)
    }
}

/// Names of the estimates.
pub const ML_NAME: &str = "body mass x COM height (kg m)";
/// L.
pub const L_NAME: &str = "com_to_axle_m";
/// M.
pub const M_NAME: &str = "body_mass_kg";
/// Jm.
pub const JM_NAME: &str = "motor_inertia_kg_m2";
/// alpha.
pub const ALPHA_NAME: &str = "alpha = Kt/Rm (N m/V)";
/// The output delay.
pub const DELAY_NAME: &str = "output delay (ms)";
/// The gyro offset error.
pub const GYRO_NAME: &str = "gyro offset error (counts)";
/// The gyro's drift.
pub const DRIFT_NAME: &str = "gyro drift (counts/min, nuisance)";
/// The start pitch.
pub const PITCH0_NAME: &str = "start pitch (deg, nuisance)";

/// A parameter is determined when its 95 % interval's half-width is at most this share of its
/// value: the record then pins it to about ±10 %, close enough to write into the robot file.
/// A wider interval is reported but not written.
pub const DETERMINED_RELATIVE: f64 = 0.10;
/// The globals: ln(M L), ln L, ln Jm, ln(Kt/Rm) relative to the file, the gyro offset error
/// (counts), the start pitch (deg), the drift (counts/min) and the output delay (ms).
const N_GLOBAL: usize = 8;
const N_LOCAL: usize = 3;
/// The spacing of the pitch walk's knots, s (see the module's notes).
pub const KNOT_SPACING_S: f64 = 1.0;
/// How much wider the walk's prior is than the gyro's white error integrated alone would make
/// it: the whole counts are not white where the rate is small (a reading can stay on one count
/// for a second), so the integrated pitch errs by far more than `σ √Σ dt²` (see
/// docs/flight-recorder.md).
pub const WALK_PRIOR_WIDTH: f64 = 10.0;
const SIGMA_ENC_DEG: f64 = 0.5;
const SIGMA_GYRO_DEG_S: f64 = 0.5;

/// The prepared record: robot-frame measurements per balancing loop.
struct Data {
    tick: Vec<i64>,
    /// Encoder (shaft relative to body), robot frame, deg (the floor's half degree added).
    enc: Vec<f64>,
    raw: Vec<f64>,
    /// Robot-frame voltage of each loop's power, V.
    volts: Vec<f64>,
    power: Vec<f64>,
    /// The program's pitch at the loop's start, before the correction, deg.
    pitch_base: Vec<f64>,
    /// Σ_{j<k} (offset_j − mean offset) dt_j, deg.
    offset_integral: Vec<f64>,
    /// Σ_{j<k} dt_j, s.
    elapsed: Vec<f64>,
    mean_offset: f64,
    /// The record's middle, s (the drift's zero).
    mid_s: f64,
    windows: Vec<(usize, usize)>,
    /// The pitch walk's knots: times, s, from the record's start (one a spacing, the last at
    /// the record's end; the walk is 0 at the start, where the start pitch takes over), and
    /// each knot's prior weight `1 / (WALK_PRIOR_WIDTH σ √Σ dt²)` over its interval, per deg.
    knots: Vec<(f64, f64)>,
}

impl Data {
    fn new(samples: &[FlightSample], start: &NxtwayParams, setup: &IdentifySetup) -> Data {
        let first = samples.iter().position(|s| s.balancing).unwrap_or(0);
        let mut last = first;
        while last < samples.len() && samples[last].balancing {
            last += 1;
        }
        let s = &samples[first..last];
        let n = s.len();
        let sign = if setup.motor_sign < 0.0 { -1.0 } else { 1.0 };
        let mean_offset = s.iter().map(|r| r.gyro_offset_counts).sum::<f64>() / n.max(1) as f64;
        let mut intervals: Vec<i64> = s.windows(2).map(|w| w[1].tick_ms - w[0].tick_ms).collect();
        intervals.sort_unstable();
        let period_ms = intervals
            .get(intervals.len() / 2)
            .copied()
            .unwrap_or(1)
            .max(1);
        let dt_prog = period_ms as f64 / 1000.0;
        let (mut acc, mut el) = (0.0, 0.0);
        let (mut offset_integral, mut elapsed) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for (k, r) in s.iter().enumerate() {
            offset_integral.push(acc);
            elapsed.push(el);
            let dt = s
                .get(k + 1)
                .map_or(dt_prog, |nx| (nx.tick_ms - r.tick_ms) as f64 / 1000.0);
            acc += (r.gyro_offset_counts - mean_offset) * dt;
            el += dt;
        }
        let max_v = |mv: f64| (start.pwm_scale_v_per_mv * mv - start.pwm_offset_v).max(0.0);
        let window_ticks = (setup.window_s * 1000.0).round().max(10.0) as i64;
        let mut windows = Vec::new();
        // The first window starts a little in (the wheel rate's first guess looks back).
        let mut a = 4.min(n);
        while a < n {
            let mut b = a + 1;
            while b < n && s[b].tick_ms - s[a].tick_ms < window_ticks {
                b += 1;
            }
            if b - a >= 8 {
                windows.push((a, b));
            }
            a = b;
        }
        let spacing = KNOT_SPACING_S;
        let mut knots = Vec::new();
        let (mut sum_dt2, mut next_knot) = (0.0, spacing);
        for k in 0..n {
            let dt = s
                .get(k + 1)
                .map_or(dt_prog, |nx| (nx.tick_ms - s[k].tick_ms) as f64 / 1000.0);
            sum_dt2 += dt * dt;
            let t = elapsed[k] + dt;
            if t >= next_knot - 1e-9 || k + 1 == n {
                // The last knot is at the record's end, its prior over the time since the one
                // before; a gap in the ticks makes one knot, not one per spacing it spans.
                let weight = 1.0
                    / (WALK_PRIOR_WIDTH * SIGMA_GYRO_DEG_S * sum_dt2.max(dt_prog * dt_prog).sqrt());
                knots.push((t, weight));
                sum_dt2 = 0.0;
                while next_knot <= t + 1e-9 {
                    next_knot += spacing;
                }
            }
        }
        Data {
            knots,
            tick: s.iter().map(|r| r.tick_ms).collect(),
            enc: s
                .iter()
                .map(|r| sign * ((r.enc_left_deg + r.enc_right_deg) / 2.0 + 0.5))
                .collect(),
            raw: s.iter().map(|r| r.gyro_raw).collect(),
            volts: s
                .iter()
                .map(|r| sign * r.power.clamp(-100.0, 100.0) / 100.0 * max_v(r.battery_mv))
                .collect(),
            power: s.iter().map(|r| sign * r.power).collect(),
            pitch_base: s
                .iter()
                .map(|r| r.pitch_deg - r.pitch_rate_deg_s * dt_prog)
                .collect(),
            mid_s: el / 2.0,
            offset_integral,
            elapsed,
            mean_offset,
            windows,
        }
    }

    fn len(&self) -> usize {
        self.tick.len()
    }

    /// The corrected pitch at loop k, deg.
    fn pitch_deg(&self, k: usize, g: &[f64]) -> f64 {
        let t = self.elapsed[k];
        let drift = g[6] / 60.0 * (t * t / 2.0 - self.mid_s * t);
        let walk: f64 = self
            .knot_weights(t)
            .map(|(i, w)| w * g.get(N_GLOBAL + i).copied().unwrap_or(0.0))
            .sum();
        self.pitch_base[k] + g[5] + self.offset_integral[k] - g[4] * t - drift + walk
    }

    /// The pitch walk at `t` s as weights of its knots: linear between them, from 0 at the
    /// record's start (at most two knots).
    fn knot_weights(&self, t: f64) -> impl Iterator<Item = (usize, f64)> + '_ {
        let last = self.knots.len().saturating_sub(1);
        let i = self.knots.partition_point(|&(kt, _)| kt < t).min(last);
        if self.knots.is_empty() {
            return None.into_iter().chain(None);
        }
        let t0 = if i == 0 { 0.0 } else { self.knots[i - 1].0 };
        let t1 = self.knots[i].0;
        let f = if t1 > t0 {
            ((t - t0) / (t1 - t0)).clamp(0.0, 1.0)
        } else {
            1.0
        };
        let before = (i > 0).then(|| (i - 1, 1.0 - f));
        before.into_iter().chain(Some((i, f)))
    }

    /// The walk's prior: each knot's step from the one before (the first from 0), in units
    /// of [`WALK_PRIOR_WIDTH`] times the gyro's white error integrated over the step, appended
    /// to `out`.
    fn walk_prior(&self, g: &[f64], out: &mut Vec<f64>) {
        let mut before = 0.0;
        for (i, &(_, weight)) in self.knots.iter().enumerate() {
            let c = g[N_GLOBAL + i];
            out.push((c - before) * weight);
            before = c;
        }
    }

    fn gyro_deg_s(&self, k: usize, g: &[f64]) -> f64 {
        self.raw[k] - self.mean_offset - g[4] - g[6] / 60.0 * (self.elapsed[k] - self.mid_s)
    }
}

/// The parameters of the global vector `g` over `start`.
fn params_of(start: &NxtwayParams, g: &[f64]) -> NxtwayParams {
    let ml = start.body_mass_kg * start.com_to_axle() * g[0].exp();
    let l = start.com_to_axle() * g[1].exp();
    NxtwayParams {
        body_mass_kg: ml / l,
        com_to_axle_m: Some(l),
        motor_inertia_kg_m2: start.motor_inertia_kg_m2 * g[2].exp(),
        motor_resistance_ohm: start.motor_resistance_ohm / g[3].exp(),
        ..*start
    }
}

/// One window's prediction at its loops: (encoder deg, gyro deg/s, pitch deg). Loop j's
/// voltage reaches the wheels at `tick_j + g[7]` ms (any fraction of a ms: the step it falls in
/// is integrated in two parts).
fn predict_window(
    data: &Data,
    model: &FastModel,
    w: (usize, usize),
    g: &[f64],
    local: &[f64],
    out: &mut Vec<[f64; 3]>,
) {
    out.clear();
    let (a, b) = w;
    let delay = g[7].max(0.0);
    let psi0 = data.pitch_deg(a, g).to_radians();
    let mut x = [
        (data.enc[a] + local[0]).to_radians() + psi0,
        psi0,
        local[1],
        local[2],
    ];
    let arrives = |j: usize| data.tick[j] as f64 + delay;
    // The voltage in force at the window's start: the last loop j that has arrived.
    let mut t = data.tick[a] as f64;
    let mut j = a;
    while j > 0 && arrives(j) > t {
        j -= 1;
    }
    let mut v = if arrives(j) <= t { data.volts[j] } else { 0.0 };
    let mut next = j + 1;
    for k in a..b {
        let sample = data.tick[k] as f64;
        while t < sample {
            let end = (t + 1.0).min(sample);
            while next < data.len() && arrives(next) <= end {
                let at = arrives(next);
                if at > t {
                    x = model.rk4(&x, 2.0 * v, (at - t) / 1000.0);
                    t = at;
                }
                v = data.volts[next];
                next += 1;
            }
            if end > t {
                x = model.rk4(&x, 2.0 * v, (end - t) / 1000.0);
            }
            t = end;
        }
        out.push([
            (x[0] - x[1]).to_degrees(),
            x[3].to_degrees(),
            x[1].to_degrees(),
        ]);
    }
}

/// One window's residuals at the globals `g` and its locals: the encoder and the gyro rate of
/// each loop, in units of their noise.
fn window_residuals(
    data: &Data,
    model: &FastModel,
    w: (usize, usize),
    g: &[f64],
    local: &[f64],
    buf: &mut Vec<[f64; 3]>,
    out: &mut Vec<f64>,
) {
    predict_window(data, model, w, g, local, buf);
    for (i, k) in (w.0..w.1).enumerate() {
        let e = (buf[i][0] - data.enc[k]) / SIGMA_ENC_DEG;
        let q = (buf[i][1] - data.gyro_deg_s(k, g)) / SIGMA_GYRO_DEG_S;
        out.push(if e.is_finite() { e } else { 1e6 });
        out.push(if q.is_finite() { q } else { 1e6 });
    }
}

/// Forward-difference steps: the globals (in `g`'s order), then a window's locals.
const GLOBAL_STEPS: [f64; N_GLOBAL] = [1e-4, 1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3, 1e-2];
const LOCAL_STEPS: [f64; N_LOCAL] = [1e-3, 1e-4, 1e-4];

/// One window's locals at fixed globals: a small least-squares problem of its own, solved by
/// the `levenberg-marquardt` crate.
struct WindowFit<'a> {
    data: &'a Data,
    model: &'a FastModel,
    w: (usize, usize),
    g: &'a [f64],
    local: DVector<f64>,
    /// The last residuals computed and where.
    last: std::cell::RefCell<Option<(DVector<f64>, DVector<f64>)>>,
}

impl WindowFit<'_> {
    fn residuals_at(&self, local: &[f64]) -> DVector<f64> {
        let (mut buf, mut out) = (Vec::new(), Vec::new());
        window_residuals(
            self.data, self.model, self.w, self.g, local, &mut buf, &mut out,
        );
        DVector::from_vec(out)
    }

    /// `∂r/∂local` by forward differences from `r0`, the residuals at `self.local`.
    fn local_jacobian(&self, r0: &DVector<f64>) -> DMatrix<f64> {
        let mut j = DMatrix::zeros(r0.len(), N_LOCAL);
        for (c, h) in LOCAL_STEPS.iter().enumerate() {
            let mut l = self.local.clone();
            l[c] += h;
            let r = self.residuals_at(l.as_slice());
            j.set_column(c, &((r - r0) / *h));
        }
        j
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for WindowFit<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.local.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.local.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let r = self.residuals_at(self.local.as_slice());
        *self.last.borrow_mut() = Some((self.local.clone(), r.clone()));
        Some(r)
    }

    /// From the residuals the crate has just had at these locals, when it has.
    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let cached = self.last.borrow_mut().take();
        let r0 = match cached {
            Some((at, r)) if at == self.local => r,
            _ => self.residuals_at(self.local.as_slice()),
        };
        Some(self.local_jacobian(&r0))
    }
}

/// The fit of the globals, each window's locals eliminated (variable projection): setting the
/// globals fits every window's locals to them, and the Jacobian is the globals' one projected
/// off the locals' columns (Kaufman's), so the crate's Levenberg–Marquardt works on the eight
/// globals and the pitch walk's knots (one a second) only, whatever the windows.
#[derive(Clone)]
struct Problem<'a> {
    data: &'a Data,
    start: &'a NxtwayParams,
    /// The output delay's range, ms (0..=this).
    max_delay_ms: f64,
    used: Vec<bool>,
    g: DVector<f64>,
    /// Every window's locals (the dropped ones too, for the plot), fitted to `g`.
    locals: Vec<[f64; N_LOCAL]>,
}

/// The inner fits' solver: the locals enter almost linearly, so a few steps do.
fn local_solver() -> LevenbergMarquardt<f64> {
    LevenbergMarquardt::new()
        .with_ftol(1e-6)
        .with_xtol(1e-6)
        .with_patience(3)
}

impl<'a> Problem<'a> {
    fn new(data: &'a Data, start: &'a NxtwayParams, max_delay_ms: f64, p0: &[f64]) -> Problem<'a> {
        let locals = p0[N_GLOBAL..]
            .chunks(N_LOCAL)
            .map(|c| [c[0], c[1], c[2]])
            .collect();
        let mut problem = Problem {
            data,
            start,
            max_delay_ms,
            used: vec![true; data.windows.len()],
            g: DVector::from_iterator(
                N_GLOBAL + data.knots.len(),
                p0[..N_GLOBAL]
                    .iter()
                    .copied()
                    .chain(std::iter::repeat_n(0.0, data.knots.len())),
            ),
            locals,
        };
        problem.fit_locals();
        problem
    }

    fn model(&self) -> FastModel {
        FastModel::new(&params_of(self.start, self.g.as_slice()))
    }

    /// Fits every window's locals to the globals, from where they were (in parallel; each
    /// window's fit is its own, so the result does not depend on the thread count).
    fn fit_locals(&mut self) {
        let model = self.model();
        let g = self.g.as_slice();
        let data = self.data;
        self.locals = data
            .windows
            .par_iter()
            .zip(self.locals.par_iter())
            .map(|(&w, l)| {
                let fit = WindowFit {
                    data,
                    model: &model,
                    w,
                    g,
                    local: DVector::from_column_slice(l),
                    last: Default::default(),
                };
                let (fit, _) = local_solver().minimize(fit);
                let l = fit.local;
                if l.iter().all(|v| v.is_finite()) {
                    [l[0], l[1], l[2]]
                } else {
                    [0.0; N_LOCAL]
                }
            })
            .collect();
    }

    fn used_windows(&self) -> impl Iterator<Item = (usize, (usize, usize))> + '_ {
        self.data
            .windows
            .iter()
            .copied()
            .enumerate()
            .filter(|(wi, _)| self.used[*wi])
    }

    /// Window `wi`'s residuals at the globals and its locals, appended to `out`.
    fn window_residuals(
        &self,
        model: &FastModel,
        wi: usize,
        buf: &mut Vec<[f64; 3]>,
        out: &mut Vec<f64>,
    ) {
        let (g, w) = (self.g.as_slice(), self.data.windows[wi]);
        window_residuals(self.data, model, w, g, &self.locals[wi], buf, out);
    }

    fn all_residuals(&self) -> DVector<f64> {
        let model = self.model();
        let (mut buf, mut out) = (Vec::new(), Vec::new());
        for (wi, _) in self.used_windows() {
            self.window_residuals(&model, wi, &mut buf, &mut out);
        }
        self.data.walk_prior(self.g.as_slice(), &mut out);
        DVector::from_vec(out)
    }

    fn cost(&self) -> f64 {
        self.all_residuals().norm_squared()
    }

    /// The projected Jacobian of every used window (rows in the residuals' order) and each
    /// window's residuals.
    fn projected_jacobians(&self) -> Vec<(DMatrix<f64>, DVector<f64>)> {
        let g = self.g.as_slice();
        let models: Vec<FastModel> = std::iter::once(self.model())
            .chain((0..N_GLOBAL).map(|c| {
                let mut gp = g.to_vec();
                gp[c] += GLOBAL_STEPS[c];
                FastModel::new(&params_of(self.start, &gp))
            }))
            .collect();
        let windows: Vec<(usize, (usize, usize))> = self.used_windows().collect();
        windows
            .par_iter()
            .map(|&(wi, w)| {
                let fit = WindowFit {
                    data: self.data,
                    model: &models[0],
                    w,
                    g,
                    local: DVector::from_column_slice(&self.locals[wi]),
                    last: Default::default(),
                };
                let r0 = fit.residuals_at(&self.locals[wi]);
                let jl = fit.local_jacobian(&r0);
                let mut jg = DMatrix::zeros(r0.len(), N_GLOBAL);
                for c in 0..N_GLOBAL {
                    let mut gp = g.to_vec();
                    gp[c] += GLOBAL_STEPS[c];
                    let perturbed = WindowFit {
                        model: &models[c + 1],
                        g: &gp,
                        local: fit.local.clone(),
                        last: Default::default(),
                        ..fit
                    };
                    let r = perturbed.residuals_at(&self.locals[wi]);
                    jg.set_column(c, &((r - &r0) / GLOBAL_STEPS[c]));
                }
                // J_g less its projection on the locals' columns.
                let jtj = jl.transpose() * &jl;
                let projected = match jtj.cholesky() {
                    Some(ch) => &jg - &jl * ch.solve(&(jl.transpose() * &jg)),
                    None => jg,
                };
                (projected, r0)
            })
            .collect()
    }

    /// The Jacobian of every residual (the used windows', then the walk's prior) in every
    /// parameter, from the windows' projected blocks: a knot moves a window's start pitch by
    /// its weight there, so its column is the start pitch's (column 5) times that weight.
    fn full_jacobian(&self, blocks: &[(DMatrix<f64>, DVector<f64>)]) -> DMatrix<f64> {
        let knots = &self.data.knots;
        let rows: usize = blocks.iter().map(|(j, _)| j.nrows()).sum::<usize>() + knots.len();
        let mut j = DMatrix::zeros(rows, N_GLOBAL + knots.len());
        let mut row = 0;
        for ((b, _), (_, (a, _))) in blocks.iter().zip(self.used_windows()) {
            j.view_mut((row, 0), (b.nrows(), N_GLOBAL)).copy_from(b);
            for (i, w) in self.data.knot_weights(self.data.elapsed[a]) {
                let mut col = j.view_mut((row, N_GLOBAL + i), (b.nrows(), 1));
                col += b.column(5) * w;
            }
            row += b.nrows();
        }
        for (i, &(_, weight)) in knots.iter().enumerate() {
            j[(row + i, N_GLOBAL + i)] = weight;
            if i > 0 {
                j[(row + i, N_GLOBAL + i - 1)] = -weight;
            }
        }
        j
    }

    /// The windows' RMS residuals, every window (∞ where the model fails).
    fn window_rms(&self) -> Vec<f64> {
        let model = self.model();
        let (mut buf, mut out) = (Vec::new(), Vec::new());
        (0..self.data.windows.len())
            .map(|wi| {
                out.clear();
                self.window_residuals(&model, wi, &mut buf, &mut out);
                let v = (out.iter().map(|r| r * r).sum::<f64>() / out.len() as f64).sqrt();
                if v.is_finite() && out.iter().all(|r| r.abs() < 1e6) {
                    v
                } else {
                    f64::INFINITY
                }
            })
            .collect()
    }

    /// Levenberg–Marquardt (the crate's) from the current globals, with a patience of
    /// `iterations` (see [`IdentifySetup::max_iterations`]), to a relative `tolerance` of the
    /// cost and the step; the problem is left at the fit.
    fn solve(self, iterations: usize, tolerance: f64) -> Problem<'a> {
        let (fitted, _) = LevenbergMarquardt::new()
            .with_ftol(tolerance)
            .with_xtol(tolerance)
            .with_patience(iterations.max(1))
            .minimize(self);
        fitted
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    /// Takes the globals within their bounds (the log-scales to ±3, the delay to its range) and
    /// fits the locals to them.
    fn set_params(&mut self, x: &DVector<f64>) {
        self.g.copy_from(x);
        for v in self.g.iter_mut().take(4) {
            *v = v.clamp(-3.0, 3.0);
        }
        self.g[7] = self.g[7].clamp(0.0, self.max_delay_ms);
        self.fit_locals();
    }

    fn params(&self) -> DVector<f64> {
        self.g.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        Some(self.all_residuals())
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        Some(self.full_jacobian(&self.projected_jacobians()))
    }
}

/// The starting vector: globals at the file's values (the delay `delay_ms`), each window's
/// locals (wheel-angle offset, wheel rate, pitch rate) from the record.
fn initial_vector(data: &Data, delay_ms: f64) -> Vec<f64> {
    let mut g = [0.0; N_GLOBAL];
    g[7] = delay_ms;
    let mut p = g.to_vec();
    for &(a, _) in &data.windows {
        let lo = a.saturating_sub(4);
        let hi = (a + 4).min(data.len() - 1);
        let dt = (data.tick[hi] - data.tick[lo]) as f64 / 1000.0;
        let psi_dot = data.gyro_deg_s(a, &g).to_radians();
        let rel = if dt > 0.0 {
            (data.enc[hi] - data.enc[lo]).to_radians() / dt
        } else {
            0.0
        };
        p.extend([0.0, rel + psi_dot, psi_dot]);
    }
    p
}

/// Fits the robot's parameters to the flight record `samples` from the file's `start`
/// parameters (see the module's notes). `start_delay_ms` is the file's output delay
/// (`run.overhead_ms`), reported as the delay's start.
pub fn identify(
    samples: &[FlightSample],
    start: &NxtwayParams,
    start_delay_ms: f64,
    setup: &IdentifySetup,
) -> Result<Identification, IdentifyError> {
    let data = Data::new(samples, start, setup);
    let span_s = match (data.tick.first(), data.tick.last()) {
        (Some(a), Some(b)) => (b - a) as f64 / 1000.0,
        _ => 0.0,
    };
    if span_s < 2.0 || data.windows.len() < 4 {
        return Err(IdentifyError::TooShort(data.len()));
    }
    let max_delay = f64::from(setup.max_delay_ms);
    let d0 = start_delay_ms.clamp(0.0, max_delay);
    // A rough first fit from the file's delay, to a thousandth of the cost: it only has to find
    // the windows the model cannot predict.
    const ROUGH: f64 = 1e-3;
    let first = Problem::new(&data, start, max_delay, &initial_vector(&data, d0))
        .solve(setup.max_iterations / 4, ROUGH);
    let rms = first.window_rms();
    let mut sorted: Vec<f64> = rms.iter().copied().filter(|v| v.is_finite()).collect();
    sorted.sort_by(f64::total_cmp);
    let median = sorted.get(sorted.len() / 2).copied().unwrap_or(1.0);
    let mut problem = first;
    for (u, v) in problem.used.iter_mut().zip(&rms) {
        *u = *v <= 4.0 * median;
    }
    // The cost is not convex in the delay (a loop period away a delay can look alike), so the
    // cost with the locals refitted at every whole ms, the other globals held, picks where the
    // fit starts; each is its own, so the choice does not depend on the thread count.
    let start_delay = (0..=setup.max_delay_ms)
        .into_par_iter()
        .map(|d| {
            let mut p = problem.clone();
            let mut g = p.g.clone();
            g[7] = f64::from(d);
            p.set_params(&g);
            (p.cost(), d)
        })
        .collect::<Vec<_>>()
        .into_iter()
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map_or(problem.g[7], |(_, d)| f64::from(d));
    let mut g = problem.g.clone();
    g[7] = start_delay;
    problem.set_params(&g);
    let problem = problem.solve(setup.max_iterations, 1e-6);
    let used = problem.used.clone();
    let cost = problem.cost();
    let n_res = 2 * data
        .windows
        .iter()
        .zip(&used)
        .filter(|(_, u)| **u)
        .map(|(w, _)| w.1 - w.0)
        .sum::<usize>();
    let n_used = used.iter().filter(|u| **u).count();
    let dof = n_res.saturating_sub(N_GLOBAL + N_LOCAL * n_used).max(1);
    let s2 = cost / dof as f64;
    // The linearisation at the fit, for the intervals: the projected Jacobian's normal matrix is
    // the globals' block of the full one with the locals eliminated (its Schur complement).
    // The pitch walk's knots are parameters too (the prior's rows are information, not a
    // window's data, so they are in JᵀJ and not in the sandwich's scores).
    let blocks = problem.projected_jacobians();
    let full = problem.full_jacobian(&blocks);
    let jtj = full.transpose() * &full;
    let mut scores = Vec::new();
    let mut row = 0;
    for (b, r) in &blocks {
        scores.push(full.rows(row, b.nrows()).transpose() * r);
        row += b.nrows();
    }
    let n = jtj.nrows();
    let mut reg = jtj.clone();
    let trace = (0..n).map(|i| jtj[(i, i)]).sum::<f64>() / n as f64;
    for i in 0..n {
        reg[(i, i)] += 1e-12 * trace.max(1e-300);
    }
    let inverse = reg
        .try_inverse()
        .unwrap_or_else(|| DMatrix::from_element(n, n, f64::INFINITY));
    // Two covariances, and the wider of the two for each parameter: the textbook one, which
    // takes the residuals as white, and the windows' sandwich, which lets the residuals be
    // correlated within a window (the limit cycle, the gyro's whole counts) and takes the
    // windows' disagreement as the measure (Σ_w g_w g_wᵀ · G/(G−1), g_w the window's score Jᵀr
    // at the fit). Both are H⁻¹ M H⁻¹ with H = JᵀJ (the data's rows and the walk's prior), and
    // M the data's part (s² J_dᵀJ_d, or the scores') plus the prior's own J_pᵀJ_p: the walk's
    // width, which the prior knows and the residuals do not.
    let rows_d = full.nrows() - data.knots.len();
    let prior = full.rows(rows_d, data.knots.len());
    let prior_info = prior.transpose() * prior;
    let white = &inverse * ((&jtj - &prior_info) * s2 + &prior_info) * &inverse;
    let groups = scores.len().max(2) as f64;
    let mut meat = DMatrix::zeros(n, n);
    for g in &scores {
        meat += g * g.transpose();
    }
    let sandwich = &inverse * (meat * (groups / (groups - 1.0)) + &prior_info) * &inverse;
    let cov = DMatrix::from_fn(n, n, |i, j| {
        if sandwich[(i, i)] > white[(i, i)] && sandwich[(j, j)] > white[(j, j)] {
            sandwich[(i, j)]
        } else {
            white[(i, j)]
        }
    });
    let sd = |i: usize| cov[(i, i)].max(0.0).sqrt();
    let z = 1.96;
    let p: Vec<f64> = problem.g.iter().copied().collect();
    let params = params_of(start, &p);
    let mut estimates = Vec::new();
    let log_estimate = |name, start_v: f64, value: f64, sigma: f64| {
        let (lo, hi) = (value * (-z * sigma).exp(), value * (z * sigma).exp());
        let rel = (hi - lo) / 2.0 / value.abs();
        ParamEstimate {
            name,
            start: start_v,
            value,
            ci_low: lo,
            ci_high: hi,
            relative_ci: rel,
            determined: rel.is_finite() && rel <= DETERMINED_RELATIVE,
        }
    };
    let ml0 = start.body_mass_kg * start.com_to_axle();
    estimates.push(log_estimate(ML_NAME, ml0, ml0 * p[0].exp(), sd(0)));
    estimates.push(log_estimate(
        L_NAME,
        start.com_to_axle(),
        params.com_to_axle(),
        sd(1),
    ));
    // M = ML / L: var(ln M) = var(ln ML) + var(ln L) − 2 cov.
    let var_m = cov[(0, 0)] + cov[(1, 1)] - 2.0 * cov[(0, 1)];
    estimates.push(log_estimate(
        M_NAME,
        start.body_mass_kg,
        params.body_mass_kg,
        var_m.max(0.0).sqrt(),
    ));
    estimates.push(log_estimate(
        JM_NAME,
        start.motor_inertia_kg_m2,
        params.motor_inertia_kg_m2,
        sd(2),
    ));
    let alpha = |q: &NxtwayParams| q.gear_ratio * q.torque_constant_n_m_a / q.motor_resistance_ohm;
    estimates.push(log_estimate(
        ALPHA_NAME,
        alpha(start),
        alpha(&params),
        sd(3),
    ));
    // The delay: determined when its interval is within a tenth of it or ±0.5 ms, and does
    // not reach the search's end (0 is a true bound).
    let (delay, delay_half) = (p[7], z * sd(7));
    estimates.push(ParamEstimate {
        name: DELAY_NAME,
        start: start_delay_ms,
        value: delay,
        ci_low: (delay - delay_half).max(0.0),
        ci_high: delay + delay_half,
        relative_ci: delay_half / delay.max(1e-9),
        determined: delay_half <= (DETERMINED_RELATIVE * delay).max(0.5)
            && delay + delay_half < max_delay,
    });
    // The additive terms: their interval's half-width is their own scale.
    for (name, k) in [(GYRO_NAME, 4), (PITCH0_NAME, 5), (DRIFT_NAME, 6)] {
        let half_width = z * sd(k);
        estimates.push(ParamEstimate {
            name,
            start: 0.0,
            value: p[k],
            ci_low: p[k] - half_width,
            ci_high: p[k] + half_width,
            relative_ci: half_width,
            determined: half_width <= 0.5,
        });
    }
    // The prediction beside the record, every window.
    let g = &p[..];
    let model = FastModel::new(&params);
    let mut prediction = Vec::new();
    let (mut se, mut sg, mut count) = (0.0, 0.0, 0usize);
    let mut buf = Vec::new();
    for (wi, &w) in data.windows.iter().enumerate() {
        predict_window(&data, &model, w, g, &problem.locals[wi], &mut buf);
        for (i, k) in (w.0..w.1).enumerate() {
            let s = PredictionSample {
                t_s: (data.tick[k] - data.tick[0]) as f64 / 1000.0,
                window: wi,
                used: used[wi],
                encoder_deg: data.enc[k],
                encoder_pred_deg: buf[i][0],
                gyro_deg_s: data.gyro_deg_s(k, g),
                gyro_pred_deg_s: buf[i][1],
                pitch_deg: data.pitch_deg(k, g),
                pitch_pred_deg: buf[i][2],
                power: data.power[k],
            };
            if used[wi] {
                se += (s.encoder_pred_deg - s.encoder_deg).powi(2);
                sg += (s.gyro_pred_deg_s - s.gyro_deg_s).powi(2);
                count += 1;
            }
            prediction.push(s);
        }
    }
    let used_n = used.iter().filter(|u| **u).count();
    Ok(Identification {
        params,
        delay_ms: delay,
        estimates,
        rms_encoder_deg: (se / count.max(1) as f64).sqrt(),
        rms_gyro_deg_s: (sg / count.max(1) as f64).sqrt(),
        windows_used: used_n,
        windows_dropped: data.windows.len() - used_n,
        prediction,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_flight_csv_by_its_header_and_refuses_a_short_record() {
        let text = "tick_ms,t_s,gyro_raw,enc_left_deg,enc_right_deg,power,battery_mv,pitch_deg,\
                    pitch_rate_deg_s,gyro_offset_counts,phase\n\
                    1000,0.000,600,0,0,0,8000,0,0,600,calibrating\n\
                    1004,0.004,65535,-2,-3,-5,7990,0.004,1,600.0005,balancing\n";
        let s = read_flight_csv(text).unwrap();
        assert_eq!(s.len(), 2);
        assert!(!s[0].balancing && s[1].balancing);
        assert_eq!(
            (s[1].tick_ms, s[1].enc_right_deg, s[1].power),
            (1004, -3.0, -5.0)
        );
        assert!(matches!(
            read_flight_csv("tick_ms,gyro_raw\n1,2\n"),
            Err(IdentifyError::Csv(_))
        ));
        let e = identify(
            &s,
            &NxtwayParams::nxtway_gs(),
            1.0,
            &IdentifySetup::default(),
        );
        assert!(matches!(e, Err(IdentifyError::TooShort(1))), "{e:?}");
    }
}
