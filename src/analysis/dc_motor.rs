//! Identifying a DC motor (the NXTway-GS model of [`crate::model::motor::DcMotorParams`]) from
//! its encoder under power steps and coast-downs.
//!
//! Driven at a voltage `V` the shaft follows `J ω' = α V − β ω`, coasting `J ω' = −fm ω`. The
//! encoder alone gives three numbers: the steady speed per volt `G = α / β`, the driven time
//! constant `τd = J / β` and the coast-down time constant `τc = J / fm`. [`fit_dc`] finds them by
//! least squares on the whole angle record (for fixed time constants the angle is linear in `G`
//! and an offset, so both are solved exactly and the two time constants found by nested golden-section searches).
//!
//! Five constants (Kb, Kt, Rm, fm, J) from three numbers need two assumptions, which
//! [`DcAssumptions`] states: the inertia `J` the shaft turns, and the ratio `Kt / Kb` (a stronger
//! or weaker motor scales both together). Then [`identify_dc`]:
//! `fm = J / τc`, `β = J / τd`, `α = G β`, `Kb = (β − fm) / α = (1 − τd / τc) / G`,
//! `Kt = (Kt/Kb) Kb`, `Rm = n Kt / α`. Kb does not depend on `J`; fm and Rm scale with it.

use super::{golden_min, linear_fit, offset_scale_fit, DriveStep};
use crate::model::motor::{Drive, MotorParams, MotorState};

/// The three numbers the encoder gives, and how well they explain it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DcFit {
    /// G = α / β, the steady speed per volt, rad/s per V.
    pub speed_per_volt_rad_s_v: f64,
    /// τd = J / β, the time constant when driven, s.
    pub drive_time_constant_s: f64,
    /// τc = J / fm, the time constant of a coast-down, s.
    pub coast_time_constant_s: f64,
    /// The fitted angle's offset (the encoder's truncation), deg.
    pub offset_deg: f64,
    /// RMS residual of the fitted angle, deg.
    pub rms_residual_deg: f64,
    /// The steady speed of each driven segment against the fitted line.
    pub levels: Vec<SteadyLevel>,
    /// RMS of the steady speeds' deviation from `G V`, % of the largest steady speed.
    pub steady_rms_pct: f64,
    /// The dead time fitted jointly: how long after its recorded time a command acts on the
    /// shaft, less how old a reading is at its recorded time, s (the link's latency, the
    /// firmware's next 1 ms frame and the AVR's even-tick PWM update).
    pub dead_time_s: f64,
    /// RMS of the steady speeds' deviation from the fitted model's mean speed over the same
    /// windows, % of the largest steady speed: large when the steady speeds and the time
    /// constants cannot both fit (a load, a stall, a non-linear motor).
    pub model_rms_pct: f64,
}

/// One driven segment's steady speed.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SteadyLevel {
    /// Commanded power, %.
    pub power_pct: f64,
    /// The voltage that power gives at the battery level read, V.
    pub voltage_v: f64,
    /// The speed measured over the segment's last 40 %, deg/s.
    pub measured_deg_s: f64,
    /// The fitted model's steady speed `G V`, deg/s.
    pub fitted_deg_s: f64,
    /// The fitted model's mean speed over the same window (below `G V` while it still speeds
    /// up), deg/s.
    pub model_deg_s: f64,
}

/// The angle (deg, 0 at rest before anything happened) of a first-order motor `params` under
/// `steps` each acting `delay_s` after its time, sampled at `t_s` (sorted). It starts at rest at
/// the first sample or the first command, whichever is earlier, so a command that acts before the
/// first sample has moved the shaft by then.
fn delayed_response(
    t_s: &[f64],
    steps: &[DriveStep],
    delay_s: f64,
    params: &MotorParams,
) -> Vec<f64> {
    let first_step = steps.first().map_or(f64::INFINITY, |s| s.t_s + delay_s);
    let mut now = t_s.first().copied().unwrap_or(0.0).min(first_step);
    let mut m = MotorState::default();
    let mut drive = Drive::Power(0.0);
    let mut next = 0;
    let mut out = Vec::with_capacity(t_s.len());
    for &t in t_s {
        while next < steps.len() && steps[next].t_s + delay_s <= t {
            let at = steps[next].t_s + delay_s;
            if at > now {
                m.step(params, drive, at - now);
                now = at;
            }
            drive = steps[next].drive;
            next += 1;
        }
        if t > now {
            m.step(params, drive, t - now);
            now = t;
        }
        out.push(m.angle_deg);
    }
    out
}

/// The model's shape for `p = [ln τd, ln τc, dead time, then one shift for each command of
/// `unsure` in order]`: the least-squares `(offset, weight)` of the unit response (deg per deg/s/V
/// of speed per volt) and the residuals.
struct Shape {
    offset: f64,
    weight: f64,
    residuals: Vec<f64>,
}

fn shape(
    t_s: &[f64],
    y: &[f64],
    steps: &[DriveStep],
    unsure: &[Unsure],
    max_voltage_v: f64,
    p: &[f64],
) -> Shape {
    let unit = MotorParams {
        no_load_speed_deg_s: max_voltage_v,
        time_constant_s: p[0].exp(),
        coast_time_constant_s: p[1].exp(),
    };
    let mut ordered: Vec<DriveStep> = steps
        .iter()
        .map(|s| DriveStep {
            t_s: s.t_s + p[2],
            drive: s.drive,
        })
        .collect();
    for (u, shift) in unsure.iter().zip(&p[3..]) {
        ordered[u.step].t_s += shift;
    }
    // Shifts may reorder two commands a moment apart: keep the order.
    for k in 1..ordered.len() {
        if ordered[k].t_s < ordered[k - 1].t_s {
            ordered[k].t_s = ordered[k - 1].t_s;
        }
    }
    let g = delayed_response(t_s, &ordered, 0.0, &unit);
    let (offset, weight, _) = offset_scale_fit(&g, y);
    let residuals = g
        .iter()
        .zip(y)
        .map(|(a, b)| b - offset - weight * a)
        .collect();
    Shape {
        offset,
        weight,
        residuals,
    }
}

fn sum_sq(r: &[f64]) -> f64 {
    let s: f64 = r.iter().map(|v| v * v).sum();
    if s.is_finite() {
        s
    } else {
        f64::INFINITY
    }
}

/// A command whose time is unsure: it took effect up to `half_width_s` before or after its
/// step's time.
#[derive(Debug, Clone, Copy)]
struct Unsure {
    step: usize,
    half_width_s: f64,
}

/// Bounds of parameter `k` of the search: ln τd (0.2 ms to 10 s), ln τc (1 ms to 100 s), the
/// dead time (−20 to 50 ms), then each unsure command's shift (within its half-width).
fn bounds(k: usize, unsure: &[Unsure]) -> (f64, f64) {
    match k {
        0 => (0.0002f64.ln(), 10f64.ln()),
        1 => (0.001f64.ln(), 100f64.ln()),
        2 => (-0.02, 0.05),
        _ => {
            let w = unsure[k - 3].half_width_s;
            (-w, w)
        }
    }
}

/// Levenberg–Marquardt on the non-linear parameters (see [`shape`]), the offset and speed per
/// volt solved exactly at each (variable projection), numerical derivatives.
fn refine(
    t_s: &[f64],
    y: &[f64],
    steps: &[DriveStep],
    unsure: &[Unsure],
    max_voltage_v: f64,
    start: Vec<f64>,
) -> Vec<f64> {
    let n = start.len();
    let clamp = |p: &mut [f64]| {
        for (k, v) in p.iter_mut().enumerate() {
            let (lo, hi) = bounds(k, unsure);
            *v = v.clamp(lo, hi);
        }
    };
    let mut p = start;
    clamp(&mut p);
    let mut cur = shape(t_s, y, steps, unsure, max_voltage_v, &p);
    let mut cost = sum_sq(&cur.residuals);
    let mut lambda = 1e-3;
    let h = |k: usize| if k < 2 { 1e-4 } else { 1e-5 };
    for _ in 0..60 {
        // Jacobian of the residuals by forward differences.
        let cols: Vec<Vec<f64>> = (0..n)
            .map(|k| {
                let mut q = p.clone();
                q[k] += h(k);
                let s = shape(t_s, y, steps, unsure, max_voltage_v, &q);
                s.residuals
                    .iter()
                    .zip(&cur.residuals)
                    .map(|(a, b)| (a - b) / h(k))
                    .collect()
            })
            .collect();
        let mut jtj = vec![vec![0.0f64; n]; n];
        let mut jtr = vec![0.0f64; n];
        for a in 0..n {
            for b in a..n {
                let v: f64 = cols[a].iter().zip(&cols[b]).map(|(x, z)| x * z).sum();
                jtj[a][b] = v;
                jtj[b][a] = v;
            }
            jtr[a] = -cols[a]
                .iter()
                .zip(&cur.residuals)
                .map(|(x, r)| x * r)
                .sum::<f64>();
        }
        let mut improved = false;
        for _ in 0..12 {
            let mut m = jtj.clone();
            for (k, row) in m.iter_mut().enumerate() {
                row[k] += lambda * jtj[k][k].max(1e-12);
            }
            let Some(d) = solve(m, jtr.clone()) else {
                lambda *= 10.0;
                continue;
            };
            let mut q: Vec<f64> = p.iter().zip(&d).map(|(a, b)| a + b).collect();
            clamp(&mut q);
            let s = shape(t_s, y, steps, unsure, max_voltage_v, &q);
            let c = sum_sq(&s.residuals);
            if c < cost {
                let small = (0..n).all(|k| (q[k] - p[k]).abs() < h(k) * 1e-2);
                let gain = cost - c;
                p = q;
                cur = s;
                cost = c;
                lambda = (lambda / 3.0).max(1e-9);
                improved = !small && gain > 1e-10 * cost.max(1e-12);
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    p
}

/// Solves `m x = b` by Gaussian elimination with partial pivoting; `None` when singular.
fn solve(mut m: Vec<Vec<f64>>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    for c in 0..n {
        let pivot = (c..n).max_by(|&i, &j| m[i][c].abs().total_cmp(&m[j][c].abs()))?;
        if m[pivot][c].abs() <= 1e-300 || m[pivot][c].is_nan() {
            return None;
        }
        m.swap(c, pivot);
        b.swap(c, pivot);
        let (top, rest) = m.split_at_mut(c + 1);
        let row = &top[c];
        for (r, other) in rest.iter_mut().enumerate() {
            let f = other[c] / row[c];
            for (o, v) in other[c..].iter_mut().zip(&row[c..]) {
                *o -= f * v;
            }
            b[c + 1 + r] -= f * b[c];
        }
    }
    let mut x = vec![0.0; n];
    for c in (0..n).rev() {
        let s: f64 = (c + 1..n).map(|k| m[c][k] * x[k]).sum();
        x[c] = (b[c] - s) / m[c][c];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Fits `G`, `τd`, `τc` and the dead time to angles `angle_deg` sampled at `t_s` under `steps`,
/// where power 100 % gives `max_voltage_v`. `None` with fewer than 8 samples, lengths that
/// differ, or no driven step.
///
/// `unsure_s` says, for each step, how far either side of its time the command may have taken
/// effect, s (empty, or 0 for a step: known). A command sent over a link is known to have taken
/// effect between its request and its reply; when that round trip was long (a busy computer or
/// link), the step's own shift within it is fitted too, since one dead time for every command
/// would smear the steps and show as a slower, earlier response (seen: Kt/Rm −7 %, a dead time of
/// −1.6 ms).
///
/// The time constants start from nested golden-section searches without dead time, then all
/// three (and the dead time, and the unsure commands' shifts) are refined together by
/// Levenberg–Marquardt. Without the dead time a command's latency (the link, the firmware's next
/// frame, the even-tick PWM update) shows as a longer driven time constant.
pub fn fit_dc(
    t_s: &[f64],
    angle_deg: &[f64],
    steps: &[DriveStep],
    unsure_s: &[f64],
    max_voltage_v: f64,
) -> Option<DcFit> {
    let driven = |s: &DriveStep| matches!(s.drive, Drive::Power(p) if p != 0.0);
    if t_s.len() < 8 || t_s.len() != angle_deg.len() || !steps.iter().any(driven) {
        return None;
    }
    if !(max_voltage_v.is_finite() && max_voltage_v > 0.0) {
        return None;
    }
    let y: Vec<f64> = angle_deg.iter().map(|a| a - angle_deg[0]).collect();
    let unsure: Vec<Unsure> = unsure_s
        .iter()
        .enumerate()
        .take(steps.len())
        .filter(|(_, w)| **w > 0.0 && w.is_finite())
        .map(|(step, &half_width_s)| Unsure { step, half_width_s })
        .collect();
    let cost = |p: [f64; 3]| sum_sq(&shape(t_s, &y, steps, &[], max_voltage_v, &p).residuals);
    let ((lo_d, hi_d), (lo_c, hi_c)) = (bounds(0, &[]), bounds(1, &[]));
    let best_drive = |log_tau_c: f64| golden_min(|x| cost([x, log_tau_c, 0.0]), lo_d, hi_d, 30);
    let (log_tau_c, _) = golden_min(|c| best_drive(c).1, lo_c, hi_c, 30);
    let (log_tau_d, _) = best_drive(log_tau_c);
    // One dead time for all commands: fitting one for each lets each segment trade its dead
    // time against the time constant, which costs more than the latency's spread. Only a
    // command whose time is unsure gets its own shift, within what its round trip allows.
    let mut start = vec![log_tau_d, log_tau_c, 0.0];
    start.resize(3 + unsure.len(), 0.0);
    let p = refine(t_s, &y, steps, &unsure, max_voltage_v, start);
    let s = shape(t_s, &y, steps, &unsure, max_voltage_v, &p);
    let w_deg = s.weight;
    let model: Vec<f64> = y
        .iter()
        .zip(&s.residuals)
        .map(|(a, r)| a - r + angle_deg[0])
        .collect();
    let levels = steady_levels(t_s, angle_deg, &model, steps, max_voltage_v, w_deg);
    let top = levels
        .iter()
        .fold(0.0f64, |m, l| m.max(l.measured_deg_s.abs()));
    let rms_pct = |f: fn(&SteadyLevel) -> f64| {
        if levels.is_empty() || top == 0.0 {
            f64::NAN
        } else {
            let ss: f64 = levels
                .iter()
                .map(|l| (l.measured_deg_s - f(l)).powi(2))
                .sum();
            100.0 * (ss / levels.len() as f64).sqrt() / top
        }
    };
    Some(DcFit {
        speed_per_volt_rad_s_v: w_deg.to_radians(),
        drive_time_constant_s: p[0].exp(),
        coast_time_constant_s: p[1].exp(),
        offset_deg: s.offset,
        rms_residual_deg: (sum_sq(&s.residuals) / y.len() as f64).sqrt(),
        steady_rms_pct: rms_pct(|l| l.fitted_deg_s),
        model_rms_pct: rms_pct(|l| l.model_deg_s),
        levels,
        dead_time_s: p[2],
    })
}

impl DcFit {
    /// The fitted model's angle under `steps` at `t_s`, less the first sample's (to draw over
    /// the measured one), with full power giving `max_voltage_v`.
    pub fn angles_deg(&self, t_s: &[f64], steps: &[DriveStep], max_voltage_v: f64) -> Vec<f64> {
        let params = MotorParams {
            no_load_speed_deg_s: self.speed_per_volt_rad_s_v.to_degrees() * max_voltage_v,
            time_constant_s: self.drive_time_constant_s,
            coast_time_constant_s: self.coast_time_constant_s,
        };
        delayed_response(t_s, steps, self.dead_time_s, &params)
            .into_iter()
            .map(|a| a + self.offset_deg)
            .collect()
    }
}

/// The slope of the angle (measured and modelled) over the last 40 % of every driven segment.
fn steady_levels(
    t_s: &[f64],
    angle_deg: &[f64],
    model_deg: &[f64],
    steps: &[DriveStep],
    max_voltage_v: f64,
    speed_per_volt_deg: f64,
) -> Vec<SteadyLevel> {
    let end_of_record = t_s.last().copied().unwrap_or(0.0);
    let mut out = Vec::new();
    for (k, s) in steps.iter().enumerate() {
        let Drive::Power(p) = s.drive else { continue };
        if p == 0.0 {
            continue;
        }
        let end = steps.get(k + 1).map_or(end_of_record, |n| n.t_s);
        let from = s.t_s + 0.6 * (end - s.t_s);
        let window: Vec<usize> = (0..t_s.len())
            .filter(|&i| t_s[i] >= from && t_s[i] < end)
            .collect();
        if window.len() < 3 {
            continue;
        }
        let tt: Vec<f64> = window.iter().map(|&i| t_s[i]).collect();
        let aa: Vec<f64> = window.iter().map(|&i| angle_deg[i]).collect();
        let mm: Vec<f64> = window.iter().map(|&i| model_deg[i]).collect();
        let voltage_v = p.clamp(-100.0, 100.0) / 100.0 * max_voltage_v;
        out.push(SteadyLevel {
            power_pct: p,
            voltage_v,
            measured_deg_s: linear_fit(&tt, &aa).1,
            fitted_deg_s: speed_per_volt_deg * voltage_v,
            model_deg_s: linear_fit(&tt, &mm).1,
        });
    }
    out
}

/// What the encoder measures whatever the assumptions: the back-EMF and the three torques per
/// unit inertia (the shaft's dynamics depend only on α, β, fm and J, and only through their
/// ratios to J).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DcMeasured {
    /// Kb = (1 − τd/τc) / G, V s/rad.
    pub back_emf_v_s_rad: f64,
    /// α / J = G / τd, rad/s² per V.
    pub alpha_per_inertia: f64,
    /// β / J = 1 / τd, 1/s.
    pub beta_per_inertia: f64,
    /// fm / J = 1 / τc, 1/s.
    pub friction_per_inertia: f64,
}

impl DcMeasured {
    /// The measured quantities of `fit`.
    pub fn of(fit: &DcFit) -> DcMeasured {
        let (g, tau_d, tau_c) = (
            fit.speed_per_volt_rad_s_v,
            fit.drive_time_constant_s,
            fit.coast_time_constant_s,
        );
        DcMeasured {
            back_emf_v_s_rad: (1.0 - tau_d / tau_c) / g,
            alpha_per_inertia: g / tau_d,
            beta_per_inertia: 1.0 / tau_d,
            friction_per_inertia: 1.0 / tau_c,
        }
    }
}

/// The three numbers of a fit, as a later run reads them back (`--baseline`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DcNumbers {
    /// G, rad/s per V.
    pub speed_per_volt_rad_s_v: f64,
    /// τd, s.
    pub drive_time_constant_s: f64,
    /// τc, s.
    pub coast_time_constant_s: f64,
}

impl From<&DcFit> for DcNumbers {
    fn from(fit: &DcFit) -> DcNumbers {
        DcNumbers {
            speed_per_volt_rad_s_v: fit.speed_per_volt_rad_s_v,
            drive_time_constant_s: fit.drive_time_constant_s,
            coast_time_constant_s: fit.coast_time_constant_s,
        }
    }
}

/// The inertia pinned down by a second run with a known inertia `X` added to the shaft:
/// `τd1 = J/β`, `τd2 = (J+X)/β` give `β = X/(τd2 − τd1)`, `J = β τd1`, then `fm = J/τc1` and
/// `α = G β`, with no assumption but `X`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DcInertiaFit {
    /// X, the inertia added for the second run, kg m².
    pub added_inertia_kg_m2: f64,
    /// The bare run's numbers.
    pub bare: DcNumbers,
    /// The loaded run's numbers.
    pub loaded: DcNumbers,
    /// J, the inertia the bare shaft turns, kg m².
    pub inertia_kg_m2: f64,
    /// α = n Kt / Rm, N m/V.
    pub alpha_n_m_v: f64,
    /// β = n Kt Kb / Rm + fm, N m s/rad.
    pub beta_n_m_s_rad: f64,
    /// fm, N m s/rad.
    pub friction_n_m_s_rad: f64,
    /// τd2 / τd1.
    pub drive_ratio: f64,
    /// τc2 / τc1 (equal to the driven ratio when both runs' motor is the same linear one).
    pub coast_ratio: f64,
    /// J by the coast-downs instead, `X τc1 / (τc2 − τc1)`, kg m².
    pub coast_inertia_kg_m2: f64,
}

/// Combines a bare run and one with `added_kg_m2` on the shaft (see [`DcInertiaFit`]).
pub fn inertia_from_runs(
    bare: &DcNumbers,
    loaded: &DcNumbers,
    added_kg_m2: f64,
) -> Result<DcInertiaFit, DcIdentifyError> {
    let checks = [
        ("the added inertia", added_kg_m2),
        (
            "the bare run's driven time constant",
            bare.drive_time_constant_s,
        ),
        (
            "the loaded run's driven time constant",
            loaded.drive_time_constant_s,
        ),
        ("the bare run's speed per volt", bare.speed_per_volt_rad_s_v),
    ];
    // An added inertia slows the driven response in proportion; less than 2 % is no load at all
    // (the fit itself scatters by about 1 %).
    if loaded.drive_time_constant_s < 1.02 * bare.drive_time_constant_s {
        return Err(DcIdentifyError::NoLoad {
            bare_s: bare.drive_time_constant_s,
            loaded_s: loaded.drive_time_constant_s,
        });
    }
    for (what, value) in checks {
        if !(value.is_finite() && value > 0.0) {
            return Err(DcIdentifyError::NotPositive { what, value });
        }
    }
    let beta = added_kg_m2 / (loaded.drive_time_constant_s - bare.drive_time_constant_s);
    let j = beta * bare.drive_time_constant_s;
    let coast_gap = loaded.coast_time_constant_s - bare.coast_time_constant_s;
    Ok(DcInertiaFit {
        added_inertia_kg_m2: added_kg_m2,
        bare: *bare,
        loaded: *loaded,
        inertia_kg_m2: j,
        alpha_n_m_v: bare.speed_per_volt_rad_s_v * beta,
        beta_n_m_s_rad: beta,
        friction_n_m_s_rad: j / bare.coast_time_constant_s,
        drive_ratio: loaded.drive_time_constant_s / bare.drive_time_constant_s,
        coast_ratio: loaded.coast_time_constant_s / bare.coast_time_constant_s,
        coast_inertia_kg_m2: added_kg_m2 * bare.coast_time_constant_s / coast_gap,
    })
}

/// What the identification assumes: the numbers the encoder cannot give.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DcAssumptions {
    /// J, the inertia the shaft turns, kg m² (the config's `n² Jm + Jw`).
    pub inertia_kg_m2: f64,
    /// Kt / Kb (the config's ratio; a stronger or weaker motor scales both).
    pub torque_per_back_emf: f64,
    /// n, the gear ratio.
    pub gear_ratio: f64,
    /// Where `inertia_kg_m2` comes from: `"config"` (assumed) or `"added-inertia run"`
    /// (measured).
    pub inertia_from: &'static str,
}

/// The identified constants, named as the `[robot]` keys they go to.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DcIdentified {
    /// Kb, V s/rad.
    pub back_emf_v_s_rad: f64,
    /// Kt, N m/A (from Kb and the assumed ratio).
    pub torque_constant_n_m_a: f64,
    /// Rm, ohm.
    pub motor_resistance_ohm: f64,
    /// fm, N m s/rad.
    pub friction_body_motor: f64,
}

/// Why the fitted numbers give no motor.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DcIdentifyError {
    /// The run with an added inertia responds no slower than the bare run.
    #[error(
        "the run with the added inertia has a driven time constant of {:.1} ms, not 2 % longer \
         than the bare run's {:.1} ms: the inertia was not on the shaft, or is too small to show (fix it to the hub and run \
         again)",
        .loaded_s * 1000.0,
        .bare_s * 1000.0
    )]
    NoLoad {
        /// The bare run's τd, s.
        bare_s: f64,
        /// The loaded run's τd, s.
        loaded_s: f64,
    },
    /// A fitted number or an assumption is not a positive finite number.
    #[error("{what} is {value}, not a positive number: the record does not show a driven DC motor (is a motor on that port, and did it turn?)")]
    NotPositive {
        /// Which number.
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// Coasting slowed the shaft as fast as driving, so there is no back-EMF to identify.
    #[error(
        "the coast-down ({coast_s:.4} s) is no slower than the driven response ({drive_s:.4} s): \
         a DC motor coasts longer than it takes to spin up, so the record is not one (check that the \
         wheel turns freely and that the port's motor is the one tested)"
    )]
    NoBackEmf {
        /// τd, s.
        drive_s: f64,
        /// τc, s.
        coast_s: f64,
    },
}

/// The constants from a fit under the stated assumptions (see the module documentation).
pub fn identify_dc(fit: &DcFit, assume: &DcAssumptions) -> Result<DcIdentified, DcIdentifyError> {
    identify_numbers(&DcNumbers::from(fit), assume)
}

/// [`identify_dc`] from a fit's three numbers.
pub fn identify_numbers(
    fit: &DcNumbers,
    assume: &DcAssumptions,
) -> Result<DcIdentified, DcIdentifyError> {
    let checks = [
        ("the fitted speed per volt", fit.speed_per_volt_rad_s_v),
        ("the fitted driven time constant", fit.drive_time_constant_s),
        (
            "the fitted coast-down time constant",
            fit.coast_time_constant_s,
        ),
        ("the assumed inertia", assume.inertia_kg_m2),
        ("the assumed Kt/Kb", assume.torque_per_back_emf),
        ("the assumed gear ratio", assume.gear_ratio),
    ];
    for (what, value) in checks {
        if !(value.is_finite() && value > 0.0) {
            return Err(DcIdentifyError::NotPositive { what, value });
        }
    }
    let (tau_d, tau_c) = (fit.drive_time_constant_s, fit.coast_time_constant_s);
    if tau_d >= tau_c {
        return Err(DcIdentifyError::NoBackEmf {
            drive_s: tau_d,
            coast_s: tau_c,
        });
    }
    let j = assume.inertia_kg_m2;
    let beta = j / tau_d;
    let fm = j / tau_c;
    let alpha = fit.speed_per_volt_rad_s_v * beta;
    let kb = (beta - fm) / alpha;
    let kt = assume.torque_per_back_emf * kb;
    Ok(DcIdentified {
        back_emf_v_s_rad: kb,
        torque_constant_n_m_a: kt,
        motor_resistance_ohm: assume.gear_ratio * kt / alpha,
        friction_body_motor: fm,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::motor::{DcMotorParams, MotorState};

    /// A motor unlike the published one, and a schedule of steps and coast-downs.
    fn hidden() -> DcMotorParams {
        DcMotorParams {
            back_emf_v_s_rad: 0.52,
            torque_constant_n_m_a: 0.35,
            resistance_ohm: 5.4,
            gear_ratio: 1.0,
            friction_n_m_s_rad: 0.0031,
            inertia_kg_m2: 1.2e-3,
            pwm_scale_v_per_mv: 0.001089,
            pwm_offset_v: 0.625,
        }
    }

    fn schedule() -> Vec<DriveStep> {
        let mut steps = Vec::new();
        for (k, p) in [100.0, -100.0, 60.0, -30.0].into_iter().enumerate() {
            let t = k as f64 * 1.6;
            steps.push(DriveStep {
                t_s: t,
                drive: Drive::Power(p),
            });
            steps.push(DriveStep {
                t_s: t + 0.6,
                drive: Drive::Coast,
            });
        }
        steps
    }

    /// Whole-degree encoder samples every 10 ms of the motor simulated independently of the fit
    /// (1 ms steps of its own first-order solution, the brick's integrator).
    fn record(dc: &DcMotorParams, battery_mv: f64, steps: &[DriveStep]) -> (Vec<f64>, Vec<f64>) {
        let params = dc.first_order(battery_mv);
        let mut m = MotorState::default();
        let (mut t, mut a) = (Vec::new(), Vec::new());
        for k in 0..=6400 {
            let now = k as f64 * 0.001;
            if k % 10 == 0 {
                t.push(now);
                a.push(m.angle_deg.floor());
            }
            let drive = steps
                .iter()
                .rev()
                .find(|s| s.t_s <= now + 1e-9)
                .map_or(Drive::Coast, |s| s.drive);
            m.step(&params, drive, 0.001);
        }
        (t, a)
    }

    #[test]
    fn identifies_a_hidden_motor_from_whole_degree_samples() {
        let dc = hidden();
        let battery_mv = 7600.0;
        let steps = schedule();
        let (t, a) = record(&dc, battery_mv, &steps);
        let fit = fit_dc(&t, &a, &steps, &[], dc.max_voltage_v(battery_mv)).unwrap();
        let beta = dc.beta();
        assert!(
            (fit.drive_time_constant_s - dc.inertia_kg_m2 / beta).abs()
                < 0.03 * dc.inertia_kg_m2 / beta,
            "{fit:?}"
        );
        assert!(fit.steady_rms_pct < 1.0, "{fit:?}");
        assert_eq!(fit.levels.len(), 4);
        let id = identify_dc(
            &fit,
            &DcAssumptions {
                inertia_kg_m2: dc.inertia_kg_m2,
                torque_per_back_emf: 0.35 / 0.52,
                gear_ratio: 1.0,
                inertia_from: "config",
            },
        )
        .unwrap();
        let close = |got: f64, want: f64| (got - want).abs() < 0.03 * want;
        assert!(close(id.back_emf_v_s_rad, 0.52), "{id:?}");
        assert!(close(id.torque_constant_n_m_a, 0.35), "{id:?}");
        assert!(close(id.motor_resistance_ohm, 5.4), "{id:?}");
        assert!(close(id.friction_body_motor, 0.0031), "{id:?}");
    }

    /// Commands that took effect away from their recorded times (a busy link: the test shifts
    /// four of them by 2-3.5 ms, the fit sees only the recorded times and how unsure each is):
    /// fitted with their own shifts the time constants stay within 2 %; with one dead time for all
    /// they do not.
    #[test]
    fn commands_of_unsure_time_are_fitted_within_their_round_trips() {
        let dc = hidden();
        let battery_mv = 7600.0;
        let recorded = schedule();
        let shifts_s = [0.0, 0.0035, 0.0, -0.002, 0.003, 0.0, 0.0, -0.0025];
        let took_effect: Vec<DriveStep> = recorded
            .iter()
            .zip(shifts_s)
            .map(|(s, d)| DriveStep {
                t_s: s.t_s + d,
                ..*s
            })
            .collect();
        let (t, a) = record(&dc, battery_mv, &took_effect);
        let unsure: Vec<f64> = shifts_s
            .iter()
            .map(|d| if *d == 0.0 { 0.0 } else { 0.004 })
            .collect();
        let v = dc.max_voltage_v(battery_mv);
        let tau_d = dc.inertia_kg_m2 / dc.beta();
        let tau_c = dc.inertia_kg_m2 / dc.friction_n_m_s_rad;
        let error = |fit: &DcFit| {
            [
                fit.drive_time_constant_s / tau_d - 1.0,
                fit.coast_time_constant_s / tau_c - 1.0,
            ]
        };
        let [drive, coast] = error(&fit_dc(&t, &a, &recorded, &unsure, v).unwrap());
        assert!(drive.abs() < 0.02 && coast.abs() < 0.02, "{drive} {coast}");
        let [blind, _] = error(&fit_dc(&t, &a, &recorded, &[], v).unwrap());
        assert!(blind.abs() > 2.0 * drive.abs(), "{blind} against {drive}");
    }

    #[test]
    fn a_record_without_back_emf_is_refused() {
        let fit = DcFit {
            speed_per_volt_rad_s_v: 2.0,
            drive_time_constant_s: 0.5,
            coast_time_constant_s: 0.4,
            offset_deg: 0.0,
            rms_residual_deg: 0.0,
            levels: vec![],
            steady_rms_pct: 0.0,
            dead_time_s: 0.0,
            model_rms_pct: 0.0,
        };
        let assume = DcAssumptions {
            inertia_kg_m2: 1e-3,
            torque_per_back_emf: 1.0,
            gear_ratio: 1.0,
            inertia_from: "config",
        };
        let err = identify_dc(&fit, &assume).unwrap_err();
        assert!(matches!(err, DcIdentifyError::NoBackEmf { .. }), "{err}");
        let still = DcFit {
            speed_per_volt_rad_s_v: 0.0,
            ..fit
        };
        let err = identify_dc(&still, &assume).unwrap_err().to_string();
        assert!(err.contains("speed per volt is 0"), "{err}");
    }

    #[test]
    fn a_loaded_run_no_slower_than_the_bare_one_says_the_load_is_missing() {
        let bare = DcNumbers {
            speed_per_volt_rad_s_v: 1.9,
            drive_time_constant_s: 0.030,
            coast_time_constant_s: 0.4,
        };
        let err = inertia_from_runs(&bare, &bare, 1e-3).unwrap_err();
        assert!(matches!(err, DcIdentifyError::NoLoad { .. }), "{err}");
        // What to do, in the library's words; the CLI adds how to give a virtual brick one.
        assert!(err.to_string().contains("fix it to the hub"), "{err}");
        // Twice the time constant: the added inertia equals the shaft's.
        let loaded = DcNumbers {
            drive_time_constant_s: 0.060,
            coast_time_constant_s: 0.8,
            ..bare
        };
        let run = inertia_from_runs(&bare, &loaded, 1e-3).unwrap();
        assert!((run.inertia_kg_m2 - 1e-3).abs() < 1e-12, "{run:?}");
    }
}
