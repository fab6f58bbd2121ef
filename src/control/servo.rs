//! The NXTway-GS servo controller: an LQR on the linearised robot with an integral state
//! (control-reference §3c).
//!
//! The design plant adds `z = ∫ theta dt`, the integral of the wheel-angle error, to the four
//! states of [`crate::model::nxtway::linear_model`]:
//!
//! ```text
//! A_BAR = [[A, 0], [C1(1,:), 0]]   (5×5, C1(1,:) = [1 0 0 0] picks theta)
//! B_BAR = [B; 0 0]                  (5×2)
//! ```
//!
//! [`servo_lqr`] solves the LQR for `Q = diag(q)`, `R = r·I2` with [`crate::control::design::lqr`].
//!
//! **Sign convention.** The gain is for `u = -KK [x; z]`, the convention of MATLAB's and
//! python-control's `lqr`. Both motors get the same voltage (the two columns of B are equal), so
//! both rows of KK are the same, and `k_f = KK(1, 1:4)`, `k_i = KK(1, 5)`. The nxtOSEK balancer
//! writes the same law as `u = K_F (x_ref - x) + K_I ∫(theta_ref - theta)`, with the same numbers.
//! For the published weights KK = [-0.8351, -34.1896, -1.2935, -2.8141, -0.4472]: a forward lean
//! (psi > 0) drives the wheels forward under the body.
//!
//! NXTway-GS then multiplies the wheel-speed gain `k_f[2]` by 0.85; that is a separate step,
//! [`ServoGains::with_speed_gain_scale`], so the pure LQR result stays available.

use crate::control::design::{lqr, DesignError};
use crate::model::nxtway::{linear_model, NxtwayParams};
use nalgebra::{Complex, DMatrix};
use serde::{Deserialize, Serialize};

/// The servo LQR design of a robot file's `[robot.lqr]` settings.
pub trait LqrDesign {
    /// Designs with these weights and applies the speed-gain scale.
    fn design(&self, params: &NxtwayParams) -> Result<ServoGains, DesignError>;
}

impl LqrDesign for ServoLqrSettings {
    fn design(&self, params: &NxtwayParams) -> Result<ServoGains, DesignError> {
        Ok(servo_lqr(params, &self.q, self.r)?.with_speed_gain_scale(self.speed_gain_scale))
    }
}

/// Servo gains for `u = -(k_f · x + k_i z)` on each motor, `x = [theta, psi, theta_dot,
/// psi_dot]`, `z = ∫ theta dt`.
#[derive(Debug, Clone, PartialEq)]
pub struct ServoGains {
    /// State gains, V per [rad, rad, rad/s, rad/s].
    pub k_f: [f64; 4],
    /// Integral gain, V per rad s.
    pub k_i: f64,
    /// The full 2×5 LQR gain as designed (before any speed-gain scaling).
    pub kk: DMatrix<f64>,
}

impl ServoGains {
    /// The gains with the wheel-speed gain scaled: `k_f[2] *= scale` (NXTway-GS uses 0.85 "to
    /// tame the wheel-speed gain"). `kk` is left as designed.
    pub fn with_speed_gain_scale(mut self, scale: f64) -> ServoGains {
        self.k_f[2] *= scale;
        self
    }

    /// Gains given as one vector `[k_f, k_i]` (e.g. from `--gains` or a tune result); `kk` is that
    /// one row.
    pub fn from_vector(v: [f64; 5]) -> ServoGains {
        ServoGains {
            k_f: [v[0], v[1], v[2], v[3]],
            k_i: v[4],
            kk: DMatrix::from_row_slice(1, 5, &v),
        }
    }

    /// The 5 gains `[k_f, k_i]` as one vector.
    pub fn vector(&self) -> [f64; 5] {
        [self.k_f[0], self.k_f[1], self.k_f[2], self.k_f[3], self.k_i]
    }
}

/// The augmented design plant `(A_BAR 5×5, B_BAR 5×2)` with the integral of theta as fifth state.
pub fn servo_plant(params: &NxtwayParams) -> (DMatrix<f64>, DMatrix<f64>) {
    let (a, b) = linear_model(params);
    let mut a_bar = DMatrix::zeros(5, 5);
    a_bar.view_mut((0, 0), (4, 4)).copy_from(&a);
    a_bar[(4, 0)] = 1.0;
    let mut b_bar = DMatrix::zeros(5, 2);
    b_bar.view_mut((0, 0), (4, 2)).copy_from(&b);
    (a_bar, b_bar)
}

/// The servo LQR: `KK = lqr(A_BAR, B_BAR, diag(q), r·I2)`, `k_f = KK(1, 1:4)`, `k_i = KK(1, 5)`,
/// without the speed-gain scaling. Weights that are not finite, a negative `q` or a non-positive
/// `r` give [`DesignError::NoRiccatiSolution`].
pub fn servo_lqr(params: &NxtwayParams, q: &[f64; 5], r: f64) -> Result<ServoGains, DesignError> {
    if q.iter().any(|q| !(q.is_finite() && *q >= 0.0)) || !(r.is_finite() && r > 0.0) {
        return Err(DesignError::NoRiccatiSolution);
    }
    let (a_bar, b_bar) = servo_plant(params);
    if a_bar.iter().chain(b_bar.iter()).any(|v| !v.is_finite()) {
        return Err(DesignError::NoRiccatiSolution);
    }
    let q_m = DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(q));
    let r_m = DMatrix::identity(2, 2) * r;
    let (kk, _p) = lqr(&a_bar, &b_bar, &q_m, &r_m)?;
    Ok(ServoGains {
        k_f: [kk[(0, 0)], kk[(0, 1)], kk[(0, 2)], kk[(0, 3)]],
        k_i: kk[(0, 4)],
        kk,
    })
}

/// Eigenvalues of the continuous closed loop `A_BAR - B_BAR K`, where both motors use `k_f` and
/// `k_i` (so a scaled speed gain is reflected), sorted by real part, most negative first.
/// Empty if the matrices are not finite or the eigenvalue iteration fails.
pub fn closed_loop_eigenvalues(params: &NxtwayParams, gains: &ServoGains) -> Vec<Complex<f64>> {
    let (a_bar, b_bar) = servo_plant(params);
    let row = gains.vector();
    let k = DMatrix::from_fn(2, 5, |_, j| row[j]);
    let closed = a_bar - b_bar * k;
    if closed.iter().any(|v| !v.is_finite()) {
        return Vec::new();
    }
    let Some(schur) = closed.try_schur(1e-14, 10_000) else {
        return Vec::new();
    };
    let mut eig: Vec<Complex<f64>> = schur.complex_eigenvalues().iter().copied().collect();
    eig.sort_by(|x, y| x.re.total_cmp(&y.re).then(x.im.total_cmp(&y.im)));
    eig
}
/// The published NXTway-GS state weights: Q = diag(1, 6e5, 1, 1, 400) on `[theta, psi,
/// theta_dot, psi_dot, ∫theta]`.
pub const NXTWAY_GS_Q: [f64; 5] = [1.0, 6e5, 1.0, 1.0, 400.0];

/// The published NXTway-GS input weight: R = 1e3·I2 on `[vl, vr]` (V²).
pub const NXTWAY_GS_R: f64 = 1e3;

/// The published NXTway-GS scale on the wheel-speed gain `k_f[2]`.
pub const NXTWAY_GS_SPEED_GAIN_SCALE: f64 = 0.85;

/// The `[robot.lqr]` settings of a robot file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoLqrSettings {
    /// Diagonal of Q for `[theta_rad, psi_rad, theta_dot_rad_s, psi_dot_rad_s, int_theta_rad_s]`.
    pub q: [f64; 5],
    /// R = r·I2, the weight on each motor voltage, per V².
    pub r: f64,
    /// The factor applied to the wheel-speed gain `k_f[2]` after the design.
    pub speed_gain_scale: f64,
}

impl Default for ServoLqrSettings {
    /// The published NXTway-GS design: [`NXTWAY_GS_Q`], [`NXTWAY_GS_R`],
    /// [`NXTWAY_GS_SPEED_GAIN_SCALE`].
    fn default() -> ServoLqrSettings {
        ServoLqrSettings {
            q: NXTWAY_GS_Q,
            r: NXTWAY_GS_R,
            speed_gain_scale: NXTWAY_GS_SPEED_GAIN_SCALE,
        }
    }
}
