//! Classical designs, the baselines the swarm is compared with: Ziegler–Nichols, pole placement
//! (Ackermann) and the linear-quadratic regulator (continuous algebraic Riccati equation).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// A design that cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    /// The pair (A, B) is not controllable, so the poles cannot be placed.
    #[error("the plant is not controllable (the controllability matrix is singular), so its poles cannot be placed")]
    Uncontrollable,
    /// The Riccati iteration did not converge.
    #[error("the Riccati equation has no stabilising solution here (the sign iteration did not converge); check that (A, B) is stabilisable and Q >= 0, R > 0")]
    NoRiccatiSolution,
    /// Wrong dimensions.
    #[error("{what}: expected {expected} entries, got {got}")]
    Dimension {
        /// Which argument.
        what: &'static str,
        /// Entries expected.
        expected: usize,
        /// Entries given.
        got: usize,
    },
}

/// PID gains from a Ziegler–Nichols rule, in parallel form `Kp e + Ki ∫e + Kd e'`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Pid {
    /// Proportional gain.
    pub kp: f64,
    /// Integral gain, per s.
    pub ki: f64,
    /// Derivative gain, s.
    pub kd: f64,
}

/// Ziegler–Nichols ultimate-gain rules: `(Kp/Ku, Ti/Tu, Td/Tu)`, `None` for a term not used.
pub fn zn_coefficients(rule: ZnRule) -> (f64, Option<f64>, Option<f64>) {
    match rule {
        ZnRule::P => (0.5, None, None),
        ZnRule::Pi => (0.45, Some(1.0 / 1.2), None),
        ZnRule::Pd => (0.8, None, Some(1.0 / 8.0)),
        ZnRule::Pid => (0.6, Some(0.5), Some(1.0 / 8.0)),
        ZnRule::Pessen => (0.7, Some(0.4), Some(0.15)),
        ZnRule::SomeOvershoot => (0.33, Some(0.5), Some(0.33)),
        ZnRule::NoOvershoot => (0.2, Some(0.5), Some(0.33)),
    }
}

/// Applies a Ziegler–Nichols rule to the ultimate gain `ku` and period `tu_s`.
pub fn ziegler_nichols(rule: ZnRule, ku: f64, tu_s: f64) -> Pid {
    let (p, ti, td) = zn_coefficients(rule);
    let kp = p * ku;
    Pid {
        kp,
        ki: ti.map_or(0.0, |ti| kp / (ti * tu_s)),
        kd: td.map_or(0.0, |td| kp * td * tu_s),
    }
}

/// Real coefficients `[c0, c1, ..., c_{n-1}]` of the monic polynomial with these roots
/// (`s^n + c_{n-1} s^{n-1} + ... + c0`). Complex roots must come in conjugate pairs.
pub fn poly_from_roots(roots: &[Pole]) -> Vec<f64> {
    // Multiply (s - r) factors in complex arithmetic; the imaginary parts cancel.
    let mut re = vec![1.0];
    let mut im = vec![0.0];
    for root in roots {
        let (rr, ri) = root.parts();
        let n = re.len();
        let mut nre = vec![0.0; n + 1];
        let mut nim = vec![0.0; n + 1];
        for k in 0..n {
            // coefficient k is of s^k; multiply by s and by -root
            nre[k + 1] += re[k];
            nim[k + 1] += im[k];
            nre[k] -= re[k] * rr - im[k] * ri;
            nim[k] -= re[k] * ri + im[k] * rr;
        }
        re = nre;
        im = nim;
    }
    re.pop(); // the leading 1
    re
}

/// Ackermann's formula: the K for which `eig(A - B K)` are `poles`, for a single input.
pub fn place_ackermann(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    poles: &[Pole],
) -> Result<DVector<f64>, DesignError> {
    let n = a.nrows();
    if poles.len() != n {
        return Err(DesignError::Dimension {
            what: "poles",
            expected: n,
            got: poles.len(),
        });
    }
    let mut ctrb = DMatrix::zeros(n, n);
    let mut col = b.clone();
    for j in 0..n {
        ctrb.set_column(j, &col);
        col = a * col;
    }
    let inv = ctrb
        .clone()
        .try_inverse()
        .filter(|m| m.iter().all(|v| v.is_finite()))
        .ok_or(DesignError::Uncontrollable)?;
    let coeffs = poly_from_roots(poles);
    // phi(A) = A^n + c_{n-1} A^{n-1} + ... + c0 I, by Horner.
    let eye = DMatrix::<f64>::identity(n, n);
    let mut phi = eye.clone();
    for k in (0..n).rev() {
        phi = a * phi + &eye * coeffs[k];
    }
    let last_row = inv.row(n - 1).into_owned();
    Ok((last_row * phi).transpose())
}

/// The stabilising solution P of `A'P + PA - P B R⁻¹ B' P + Q = 0`, by the matrix sign function of
/// the Hamiltonian (with determinant scaling).
pub fn care(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DMatrix<f64>, DesignError> {
    let n = a.nrows();
    let r_inv = r
        .clone()
        .try_inverse()
        .ok_or(DesignError::NoRiccatiSolution)?;
    let g = b * r_inv * b.transpose();
    let mut z = DMatrix::zeros(2 * n, 2 * n);
    z.view_mut((0, 0), (n, n)).copy_from(a);
    z.view_mut((0, n), (n, n)).copy_from(&(-&g));
    z.view_mut((n, 0), (n, n)).copy_from(&(-q));
    z.view_mut((n, n), (n, n)).copy_from(&(-a.transpose()));
    let mut converged = false;
    for _ in 0..100 {
        let inv = z
            .clone()
            .try_inverse()
            .ok_or(DesignError::NoRiccatiSolution)?;
        let det = z.determinant().abs();
        let c = if det.is_finite() && det > 0.0 {
            det.powf(-1.0 / (2.0 * n as f64))
        } else {
            1.0
        };
        let next = (&z * c + inv / c) * 0.5;
        let change = (&next - &z).norm() / next.norm();
        z = next;
        if change < 1e-13 {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(DesignError::NoRiccatiSolution);
    }
    let eye = DMatrix::<f64>::identity(n, n);
    let w11 = z.view((0, 0), (n, n)).into_owned();
    let w12 = z.view((0, n), (n, n)).into_owned();
    let w21 = z.view((n, 0), (n, n)).into_owned();
    let w22 = z.view((n, n), (n, n)).into_owned();
    let mut lhs = DMatrix::zeros(2 * n, n);
    lhs.view_mut((0, 0), (n, n)).copy_from(&w12);
    lhs.view_mut((n, 0), (n, n)).copy_from(&(w22 + &eye));
    let mut rhs = DMatrix::zeros(2 * n, n);
    rhs.view_mut((0, 0), (n, n)).copy_from(&(-(w11 + &eye)));
    rhs.view_mut((n, 0), (n, n)).copy_from(&(-w21));
    let p = lhs
        .svd(true, true)
        .solve(&rhs, 1e-14)
        .map_err(|_| DesignError::NoRiccatiSolution)?;
    let p = (&p + p.transpose()) * 0.5;
    if p.iter().any(|v| !v.is_finite()) {
        return Err(DesignError::NoRiccatiSolution);
    }
    Ok(p)
}

/// LQR gain `K = R⁻¹ B' P` and the Riccati solution P, for `u = -K x`.
pub fn lqr(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>), DesignError> {
    let p = care(a, b, q, r)?;
    let r_inv = r
        .clone()
        .try_inverse()
        .ok_or(DesignError::NoRiccatiSolution)?;
    Ok((r_inv * b.transpose() * &p, p))
}

/// A closed-loop pole: a real number or `[re, im]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Pole {
    /// A real pole, rad/s.
    Real(f64),
    /// A complex pole `[re, im]`, rad/s.
    Complex([f64; 2]),
}

impl Pole {
    /// Real and imaginary parts.
    pub fn parts(self) -> (f64, f64) {
        match self {
            Pole::Real(re) => (re, 0.0),
            Pole::Complex([re, im]) => (re, im),
        }
    }
}

/// Ziegler–Nichols tuning rule (ultimate-gain method).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ZnRule {
    /// P: Kp = 0.5 Ku.
    P,
    /// PI: Kp = 0.45 Ku, Ti = Tu / 1.2 (the seed's choice).
    Pi,
    /// PD: Kp = 0.8 Ku, Td = Tu / 8.
    Pd,
    /// Classic PID: Kp = 0.6 Ku, Ti = Tu / 2, Td = Tu / 8.
    Pid,
    /// Pessen integral rule: 0.7 Ku, 0.4 Tu, 0.15 Tu.
    Pessen,
    /// Some overshoot: 0.33 Ku, 0.5 Tu, 0.33 Tu.
    SomeOvershoot,
    /// No overshoot: 0.2 Ku, 0.5 Tu, 0.33 Tu.
    NoOvershoot,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zn_pi_is_the_seeds_rule() {
        // The seed: Kp = 0.45 Kc, Ki = 1.2 Kp / Pc.
        let pid = ziegler_nichols(ZnRule::Pi, 1.25, 0.2);
        assert!((pid.kp - 0.5625).abs() < 1e-15);
        assert!((pid.ki - 1.2 * 0.5625 / 0.2).abs() < 1e-12);
        assert_eq!(pid.kd, 0.0);
        let pid = ziegler_nichols(ZnRule::Pid, 2.0, 1.0);
        assert!((pid.ki - 1.2 * 2.0).abs() < 1e-12 && (pid.kd - 0.075 * 2.0).abs() < 1e-12);
    }

    #[test]
    fn poly_of_conjugate_pair() {
        // (s + 1 - 2j)(s + 1 + 2j) = s^2 + 2 s + 5
        let c = poly_from_roots(&[Pole::Complex([-1.0, 2.0]), Pole::Complex([-1.0, -2.0])]);
        assert_eq!(c, vec![5.0, 2.0]);
    }

    #[test]
    fn ackermann_on_a_double_integrator() {
        // x'' = u; poles -2, -3: s^2 + k2 s + k1 = s^2 + 5 s + 6.
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = DVector::from_vec(vec![0.0, 1.0]);
        let k = place_ackermann(&a, &b, &[Pole::Real(-2.0), Pole::Real(-3.0)]).unwrap();
        assert!((k[0] - 6.0).abs() < 1e-12 && (k[1] - 5.0).abs() < 1e-12);
        let b0 = DVector::from_vec(vec![1.0, 0.0]);
        assert_eq!(
            place_ackermann(&a, &b0, &[Pole::Real(-2.0), Pole::Real(-3.0)]),
            Err(DesignError::Uncontrollable)
        );
    }

    #[test]
    fn lqr_of_a_double_integrator_has_the_closed_form() {
        // x'' = u, Q = I, R = 1: K = [1, sqrt(3)].
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let (k, p) = lqr(&a, &b, &DMatrix::identity(2, 2), &DMatrix::identity(1, 1)).unwrap();
        assert!((k[(0, 0)] - 1.0).abs() < 1e-10, "{k}");
        assert!((k[(0, 1)] - 3f64.sqrt()).abs() < 1e-10, "{k}");
        let residual = a.transpose() * &p + &p * &a - &p * &b * b.transpose() * &p
            + DMatrix::<f64>::identity(2, 2);
        assert!(residual.norm() < 1e-10);
    }
}
