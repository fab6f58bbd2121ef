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

use super::{golden_min, linear_fit, motor_response, offset_scale_fit, DriveStep};
use crate::model::motor::{Drive, MotorParams};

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
}

/// Fits `G`, `τd` and `τc` to angles `angle_deg` sampled at `t_s` under `steps`, where power
/// 100 % gives `max_voltage_v`. `None` with fewer than 8 samples, lengths that differ, or no
/// driven step.
pub fn fit_dc(
    t_s: &[f64],
    angle_deg: &[f64],
    steps: &[DriveStep],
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
    // With a unit no-load speed of max_voltage_v, the weight is the speed per volt in deg/s/V.
    let residual = |log_tau_d: f64, log_tau_c: f64| {
        let unit = MotorParams {
            no_load_speed_deg_s: max_voltage_v,
            time_constant_s: log_tau_d.exp(),
            coast_time_constant_s: log_tau_c.exp(),
        };
        // The offset absorbs the whole-degree encoder's mean truncation.
        let (c, w, r) = offset_scale_fit(&motor_response(t_s, steps, &unit), &y);
        (w, r, c)
    };
    let (lo_d, hi_d) = (0.0002f64.ln(), 10f64.ln());
    let (lo_c, hi_c) = (0.001f64.ln(), 100f64.ln());
    let best_drive = |log_tau_c: f64| golden_min(|x| residual(x, log_tau_c).1, lo_d, hi_d, 40);
    let (log_tau_c, _) = golden_min(|c| best_drive(c).1, lo_c, hi_c, 40);
    let (log_tau_d, _) = best_drive(log_tau_c);
    let (w_deg, r, offset_deg) = residual(log_tau_d, log_tau_c);
    let levels = steady_levels(t_s, angle_deg, steps, max_voltage_v, w_deg);
    let top = levels
        .iter()
        .fold(0.0f64, |m, l| m.max(l.measured_deg_s.abs()));
    let steady_rms_pct = if levels.is_empty() || top == 0.0 {
        f64::NAN
    } else {
        let ss: f64 = levels
            .iter()
            .map(|l| (l.measured_deg_s - l.fitted_deg_s).powi(2))
            .sum();
        100.0 * (ss / levels.len() as f64).sqrt() / top
    };
    Some(DcFit {
        speed_per_volt_rad_s_v: w_deg.to_radians(),
        drive_time_constant_s: log_tau_d.exp(),
        coast_time_constant_s: log_tau_c.exp(),
        offset_deg,
        rms_residual_deg: (r / y.len() as f64).sqrt(),
        levels,
        steady_rms_pct,
    })
}

impl DcFit {
    /// The fitted model's angle under `steps` at `t_s`, from 0 at the first sample (to draw over
    /// the measured one), with full power giving `max_voltage_v`.
    pub fn angles_deg(&self, t_s: &[f64], steps: &[DriveStep], max_voltage_v: f64) -> Vec<f64> {
        let params = MotorParams {
            no_load_speed_deg_s: self.speed_per_volt_rad_s_v.to_degrees() * max_voltage_v,
            time_constant_s: self.drive_time_constant_s,
            coast_time_constant_s: self.coast_time_constant_s,
        };
        motor_response(t_s, steps, &params)
            .into_iter()
            .map(|a| a + self.offset_deg)
            .collect()
    }
}

/// The slope of the angle over the last 40 % of every driven segment.
fn steady_levels(
    t_s: &[f64],
    angle_deg: &[f64],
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
        let (tt, aa): (Vec<f64>, Vec<f64>) = t_s
            .iter()
            .zip(angle_deg)
            .filter(|(t, _)| **t >= from && **t < end)
            .map(|(t, a)| (*t, *a))
            .unzip();
        if tt.len() < 3 {
            continue;
        }
        let voltage_v = p.clamp(-100.0, 100.0) / 100.0 * max_voltage_v;
        out.push(SteadyLevel {
            power_pct: p,
            voltage_v,
            measured_deg_s: linear_fit(&tt, &aa).1,
            fitted_deg_s: speed_per_volt_deg * voltage_v,
        });
    }
    out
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
        let fit = fit_dc(&t, &a, &steps, dc.max_voltage_v(battery_mv)).unwrap();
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
            },
        )
        .unwrap();
        let close = |got: f64, want: f64| (got - want).abs() < 0.03 * want;
        assert!(close(id.back_emf_v_s_rad, 0.52), "{id:?}");
        assert!(close(id.torque_constant_n_m_a, 0.35), "{id:?}");
        assert!(close(id.motor_resistance_ohm, 5.4), "{id:?}");
        assert!(close(id.friction_body_motor, 0.0031), "{id:?}");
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
        };
        let assume = DcAssumptions {
            inertia_kg_m2: 1e-3,
            torque_per_back_emf: 1.0,
            gear_ratio: 1.0,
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
}
