//! The NXTway-GS two-wheeled inverted pendulum (Yamamoto, 2008), driven by motor voltages.
//!
//! This is the realistic robot model: two DC motors with back-EMF and friction, the wheels, and
//! the body as a pendulum on the axle. Control-reference §3 gives the parameters and the
//! linearisation; this module holds
//!
//! - [`NxtwayParams`]: the physical parameters, with units in every name, and their validation;
//! - [`coefficients`] and [`linear_model`]: the matrices E, F, G, H and the linearised pitch/wheel
//!   state space `x' = A x + B u`, plus the yaw subsystem [`yaw_model`];
//! - [`derivatives`], [`derivatives_with_yaw`] and [`step`]: the nonlinear equations (sin/cos of
//!   the pitch), so that a fall is a fall, with a fixed-step RK4 integrator;
//! - [`pwm_to_voltage`] / [`voltage_to_pwm`]: the battery-dependent PWM mapping, saturated at ±100 %;
//! - [`NxtwayParams::from_robot`]: the parameters of a robot file's `[robot]` section
//!   ([`crate::config::Robot`], where the file's schema and validation live).
//!
//! States are `x = [theta, psi, theta_dot, psi_dot]`: theta is the mean wheel angle (rad, relative
//! to the floor) and psi the body pitch (rad, 0 upright, positive leaning forward). The input is
//! `u = [vl, vr]`, the left and right motor voltages (V). The yaw subsystem adds `[phi, phi_dot]`.
//!
//! ```
//! use nxtbal::model::nxtway::{linear_model, NxtwayParams};
//!
//! let (a, b) = linear_model(&NxtwayParams::nxtway_gs());
//! assert!((a[(2, 1)] + 409.718).abs() < 1e-3);
//! assert!((b[(2, 0)] - 157.580).abs() < 1e-3);
//! ```

use nalgebra::{DMatrix, Matrix2};
use serde::Serialize;

/// Physical parameters of a two-wheeled NXT robot in the NXTway-GS model (SI units).
///
/// The moments of inertia are derived, as in `param_nxtway_gs.m`: a wheel is a uniform disc
/// (`Jw = m R²/2`), the body a rod about its centre of mass for pitch (`Jpsi = M L²/3`) and a
/// cuboid for yaw (`Jphi = M (W² + D²)/12`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct NxtwayParams {
    /// m, the mass of one wheel, kg.
    pub wheel_mass_kg: f64,
    /// R, the wheel radius, m.
    pub wheel_radius_m: f64,
    /// M, the body mass (everything that pitches), kg.
    pub body_mass_kg: f64,
    /// W, the body width (the track between the wheels), m.
    pub body_width_m: f64,
    /// D, the body depth, m.
    pub body_depth_m: f64,
    /// H, the body height, m.
    pub body_height_m: f64,
    /// L, the distance from the axle to the body's centre of mass, m. `None` means H/2.
    pub com_to_axle_m: Option<f64>,
    /// Jm, the motor's rotor inertia, kg m².
    pub motor_inertia_kg_m2: f64,
    /// Rm, the motor's armature resistance, ohm.
    pub motor_resistance_ohm: f64,
    /// Kb, the back-EMF constant, V s/rad.
    pub back_emf_v_s_rad: f64,
    /// Kt, the torque constant, N m/A.
    pub torque_constant_n_m_a: f64,
    /// n, the gear ratio between motor and wheel (1 when Kt and Kb are taken at the output shaft).
    pub gear_ratio: f64,
    /// fm, the friction coefficient between body and motor, N m s/rad.
    pub friction_body_motor: f64,
    /// fw, the friction coefficient between wheel and floor, N m s/rad.
    pub friction_wheel_floor: f64,
    /// g, the gravitational acceleration, m/s².
    pub gravity_m_s2: f64,
    /// The battery voltage the motors see, mV (default 8000 mV, a loaded set of six AA cells).
    pub battery_mv: f64,
    /// The PWM mapping's scale, V of full-scale drive per mV of battery (default 0.001089).
    pub pwm_scale_v_per_mv: f64,
    /// The PWM mapping's offset, V (default 0.625).
    pub pwm_offset_v: f64,
    /// The body's pitch inertia relative to the rod's `M L²/3` (1 for every robot file; the
    /// robust tuner's scenarios draw it to model an error in the belief).
    pub pitch_inertia_scale: f64,
}

impl NxtwayParams {
    /// The published NXTway-GS parameters (control-reference §3a), with an 8000 mV battery.
    pub fn nxtway_gs() -> NxtwayParams {
        NxtwayParams {
            wheel_mass_kg: 0.03,
            wheel_radius_m: 0.04,
            body_mass_kg: 0.6,
            body_width_m: 0.14,
            body_depth_m: 0.04,
            body_height_m: 0.144,
            com_to_axle_m: None,
            motor_inertia_kg_m2: 1e-5,
            motor_resistance_ohm: 6.69,
            back_emf_v_s_rad: 0.468,
            torque_constant_n_m_a: 0.317,
            gear_ratio: 1.0,
            friction_body_motor: 0.0022,
            friction_wheel_floor: 0.0,
            gravity_m_s2: 9.81,
            battery_mv: 8000.0,
            pwm_scale_v_per_mv: PWM_SCALE_V_PER_MV,
            pwm_offset_v: PWM_OFFSET_V,
            pitch_inertia_scale: 1.0,
        }
    }

    /// L, m: `com_to_axle_m`, or H/2 when it is not given.
    pub fn com_to_axle(&self) -> f64 {
        self.com_to_axle_m.unwrap_or(self.body_height_m / 2.0)
    }

    /// Jw = m R²/2, one wheel's inertia about the axle, kg m².
    pub fn wheel_inertia_kg_m2(&self) -> f64 {
        self.wheel_mass_kg * self.wheel_radius_m.powi(2) / 2.0
    }

    /// Jpsi = M L²/3 (times `pitch_inertia_scale`), the body's pitch inertia, kg m².
    pub fn body_pitch_inertia_kg_m2(&self) -> f64 {
        self.pitch_inertia_scale * self.body_mass_kg * self.com_to_axle().powi(2) / 3.0
    }

    /// Jphi = M (W² + D²)/12, the body's yaw inertia, kg m².
    pub fn body_yaw_inertia_kg_m2(&self) -> f64 {
        self.body_mass_kg * (self.body_width_m.powi(2) + self.body_depth_m.powi(2)) / 12.0
    }

    /// The largest voltage the motors get at ±100 % PWM at `battery_mv`, V (never negative).
    pub fn max_voltage_v(&self) -> f64 {
        max_voltage_with(self.battery_mv, self.pwm_scale_v_per_mv, self.pwm_offset_v)
    }

    /// The motor voltage, V, for `pwm_pct` (saturated to ±100 %) with this robot's battery and
    /// PWM mapping (see [`pwm_to_voltage`] for the published one).
    pub fn pwm_to_voltage(&self, pwm_pct: f64) -> f64 {
        pwm_pct.clamp(-100.0, 100.0) / 100.0 * self.max_voltage_v()
    }

    /// The PWM, %, saturated to ±100 %, that asks for `voltage_v` with this robot's battery and
    /// PWM mapping (see [`voltage_to_pwm`] for the published one).
    pub fn voltage_to_pwm(&self, voltage_v: f64) -> f64 {
        voltage_to_pwm_with(voltage_v, self.max_voltage_v())
    }
}

fn max_voltage_with(battery_mv: f64, scale_v_per_mv: f64, offset_v: f64) -> f64 {
    let v = scale_v_per_mv * battery_mv - offset_v;
    if v > 0.0 {
        v
    } else {
        0.0
    }
}

/// The motor voltage, V, that `pwm_pct` (saturated to ±100 %) gives at `battery_mv`, by the
/// NXTway-GS mapping `V = pwm%/100 · (0.001089 VB_mV − 0.625)`. A battery too flat to drive
/// (below about 574 mV) gives 0 V.
pub fn pwm_to_voltage(pwm_pct: f64, battery_mv: f64) -> f64 {
    pwm_pct.clamp(-100.0, 100.0) / 100.0
        * max_voltage_with(battery_mv, PWM_SCALE_V_PER_MV, PWM_OFFSET_V)
}

/// The PWM, %, that asks for `voltage_v` at `battery_mv`, saturated to ±100 %: the inverse of
/// [`pwm_to_voltage`], `pwm% = 100 V / (0.001089 VB_mV − 0.625)`. With a flat battery any
/// non-zero request saturates.
pub fn voltage_to_pwm(voltage_v: f64, battery_mv: f64) -> f64 {
    voltage_to_pwm_with(
        voltage_v,
        max_voltage_with(battery_mv, PWM_SCALE_V_PER_MV, PWM_OFFSET_V),
    )
}

fn voltage_to_pwm_with(voltage_v: f64, max_v: f64) -> f64 {
    if max_v > 0.0 {
        (100.0 * voltage_v / max_v).clamp(-100.0, 100.0)
    } else if voltage_v == 0.0 {
        0.0
    } else {
        100.0 * voltage_v.signum()
    }
}

/// The constants of the NXTway-GS equations (control-reference §3b), SI units.
///
/// Pitch/wheel: `E [th'' psi''] + F [th' psi'] + G [th psi] = H [vl vr]`.
/// Yaw: `I phi'' + J phi' = K (vr - vl)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coefficients {
    /// alpha = n Kt / Rm, N m/V.
    pub alpha: f64,
    /// beta = n Kt Kb / Rm + fm, N m s/rad.
    pub beta: f64,
    /// E, the (upright) inertia matrix, kg m².
    pub e: Matrix2<f64>,
    /// F, the damping matrix, N m s/rad.
    pub f: Matrix2<f64>,
    /// G, the gravity (stiffness) matrix, N m/rad.
    pub g: Matrix2<f64>,
    /// H, the input matrix, N m/V.
    pub h: Matrix2<f64>,
    /// I, the yaw inertia, kg m².
    pub yaw_i: f64,
    /// J, the yaw damping, N m s/rad.
    pub yaw_j: f64,
    /// K, the yaw input gain, N m/V.
    pub yaw_k: f64,
}

/// Computes alpha, beta, E, F, G, H and the yaw I, J, K from the parameters.
pub fn coefficients(p: &NxtwayParams) -> Coefficients {
    let (m, r, big_m, w) = (
        p.wheel_mass_kg,
        p.wheel_radius_m,
        p.body_mass_kg,
        p.body_width_m,
    );
    let l = p.com_to_axle();
    let (jw, jpsi, jphi) = (
        p.wheel_inertia_kg_m2(),
        p.body_pitch_inertia_kg_m2(),
        p.body_yaw_inertia_kg_m2(),
    );
    let n2jm = p.gear_ratio.powi(2) * p.motor_inertia_kg_m2;
    // One DC motor model: the robot's alpha and beta are the bench motor's.
    let motor = crate::model::motor::DcMotorParams::from_nxtway(p);
    let (alpha, beta) = (motor.alpha(), motor.beta());
    let fw = p.friction_wheel_floor;
    let e11 = (2.0 * m + big_m) * r * r + 2.0 * jw + 2.0 * n2jm;
    let e12 = big_m * l * r - 2.0 * n2jm;
    let e22 = big_m * l * l + jpsi + 2.0 * n2jm;
    Coefficients {
        alpha,
        beta,
        e: Matrix2::new(e11, e12, e12, e22),
        f: Matrix2::new(2.0 * (beta + fw), -2.0 * beta, -2.0 * beta, 2.0 * beta),
        g: Matrix2::new(0.0, 0.0, 0.0, -big_m * p.gravity_m_s2 * l),
        h: Matrix2::new(alpha, alpha, -alpha, -alpha),
        yaw_i: m * w * w / 2.0 + jphi + w * w * (jw + n2jm) / (2.0 * r * r),
        yaw_j: w * w * (beta + fw) / (2.0 * r * r),
        yaw_k: w * alpha / (2.0 * r),
    }
}

/// The linearised pitch/wheel model about upright: `x' = A x + B u` with
/// `x = [theta, psi, theta_dot, psi_dot]`, `u = [vl, vr]`:
/// `A = [0 I; -E⁻¹G -E⁻¹F]` (4×4), `B = [0; E⁻¹H]` (4×2).
///
/// E is positive definite for any parameters that pass the robot file's validation (`config::Robot::validate`); if it is
/// singular anyway, A and B are filled with NaN rather than panicking.
pub fn linear_model(p: &NxtwayParams) -> (DMatrix<f64>, DMatrix<f64>) {
    let c = coefficients(p);
    let e_inv =
        c.e.try_inverse()
            .unwrap_or_else(|| Matrix2::repeat(f64::NAN));
    let lower_a = [-(e_inv * c.g), -(e_inv * c.f)];
    let lower_b = e_inv * c.h;
    let mut a = DMatrix::zeros(4, 4);
    a[(0, 2)] = 1.0;
    a[(1, 3)] = 1.0;
    let mut b = DMatrix::zeros(4, 2);
    for i in 0..2 {
        for j in 0..2 {
            a[(2 + i, j)] = lower_a[0][(i, j)];
            a[(2 + i, 2 + j)] = lower_a[1][(i, j)];
            b[(2 + i, j)] = lower_b[(i, j)];
        }
    }
    (a, b)
}

/// The yaw subsystem `[phi, phi_dot]' = A2 [phi, phi_dot] + B2 [vl, vr]`:
/// `A2 = [[0, 1], [0, -J/I]]`, `B2 = [[0, 0], [-K/I, K/I]]`.
pub fn yaw_model(p: &NxtwayParams) -> (DMatrix<f64>, DMatrix<f64>) {
    let c = coefficients(p);
    let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, -c.yaw_j / c.yaw_i]);
    let k = c.yaw_k / c.yaw_i;
    let b = DMatrix::from_row_slice(2, 2, &[0.0, 0.0, -k, k]);
    (a, b)
}

/// The nonlinear pitch/wheel equations without yaw (`phi_dot = 0`): `x'` for
/// `x = [theta, psi, theta_dot, psi_dot]` and voltages `[vl, vr]` (V, applied as given; saturate
/// them first, e.g. with [`voltage_to_pwm`]).
///
/// Yamamoto's equations of motion (the Lagrangian of wheels, body and motor rotors):
///
/// ```text
/// E11 th'' + (M L R cos psi - 2 n² Jm) psi'' - M L R psi'² sin psi = F_th
/// (M L R cos psi - 2 n² Jm) th'' + E22 psi'' - M g L sin psi - M L² phi'² sin psi cos psi = F_psi
/// F_th  =  alpha (vl + vr) - 2 (beta + fw) th' + 2 beta psi'
/// F_psi = -alpha (vl + vr) + 2 beta th' - 2 beta psi'
/// ```
///
/// Linearised about `psi = 0` these are [`linear_model`]'s. The pitch can go anywhere, so an
/// unstabilised robot falls to |psi| near π/2 and beyond (the floor is not modelled; see
/// [`is_fallen`]).
pub fn derivatives(p: &NxtwayParams, state: &[f64; 4], voltages: [f64; 2]) -> [f64; 4] {
    let full = [state[0], state[1], state[2], state[3], 0.0, 0.0];
    let d = derivatives_with_yaw(p, &full, voltages);
    [d[0], d[1], d[2], d[3]]
}

/// The nonlinear equations with yaw: `x'` for `x = [theta, psi, theta_dot, psi_dot, phi,
/// phi_dot]`. Adds to [`derivatives`] the centrifugal term `M L² phi'² sin psi cos psi` in the
/// pitch equation and the yaw equation
/// `(I + M L² sin² psi) phi'' + 2 M L² psi' phi' sin psi cos psi = K (vr - vl) - J phi'`.
pub fn derivatives_with_yaw(p: &NxtwayParams, state: &[f64; 6], voltages: [f64; 2]) -> [f64; 6] {
    let c = coefficients(p);
    let [_, psi, th_d, psi_d, _, phi_d] = *state;
    let [vl, vr] = voltages;
    let (m_big, r, l) = (p.body_mass_kg, p.wheel_radius_m, p.com_to_axle());
    let n2jm = p.gear_ratio.powi(2) * p.motor_inertia_kg_m2;
    let (s, co) = psi.sin_cos();
    let fw = p.friction_wheel_floor;
    let f_th = c.alpha * (vl + vr) - 2.0 * (c.beta + fw) * th_d + 2.0 * c.beta * psi_d;
    let f_psi = -c.alpha * (vl + vr) + 2.0 * c.beta * th_d - 2.0 * c.beta * psi_d;
    let e11 = c.e[(0, 0)];
    let e22 = c.e[(1, 1)];
    let e12 = m_big * l * r * co - 2.0 * n2jm;
    let rhs1 = f_th + m_big * l * r * psi_d * psi_d * s;
    let rhs2 = f_psi + m_big * p.gravity_m_s2 * l * s + m_big * l * l * phi_d * phi_d * s * co;
    let det = e11 * e22 - e12 * e12;
    let th_dd = (e22 * rhs1 - e12 * rhs2) / det;
    let psi_dd = (e11 * rhs2 - e12 * rhs1) / det;
    let ml2 = m_big * l * l;
    let f_phi = c.yaw_k * (vr - vl) - c.yaw_j * phi_d;
    let phi_dd = (f_phi - 2.0 * ml2 * psi_d * phi_d * s * co) / (c.yaw_i + ml2 * s * s);
    [th_d, psi_d, th_dd, psi_dd, phi_d, phi_dd]
}

/// One classical RK4 step of [`derivatives`] over `dt_s` with the voltages held.
pub fn step(p: &NxtwayParams, state: &[f64; 4], voltages: [f64; 2], dt_s: f64) -> [f64; 4] {
    rk4(&|x: &[f64; 4]| derivatives(p, x, voltages), state, dt_s)
}

/// One classical RK4 step of [`derivatives_with_yaw`] over `dt_s` with the voltages held.
pub fn step_with_yaw(
    p: &NxtwayParams,
    state: &[f64; 6],
    voltages: [f64; 2],
    dt_s: f64,
) -> [f64; 6] {
    rk4(
        &|x: &[f64; 6]| derivatives_with_yaw(p, x, voltages),
        state,
        dt_s,
    )
}

/// One classical RK4 step of `x' = f(x)` over `h`. Always inlined: the lanes' step
/// ([`FastModel::rk4_lanes`]) vectorises only with the whole step, `f` included, in its lane
/// loop, and compiled for the caller's CPU features (AVX2 in the tuner's kernel); called out of
/// line, it and `f` ran scalar, for the baseline CPU.
#[inline(always)]
fn rk4<const N: usize>(f: &impl Field<N>, x: &[f64; N], h: f64) -> [f64; N] {
    let add = |a: &[f64; N], k: &[f64; N], s: f64| -> [f64; N] {
        let mut out = *a;
        for i in 0..N {
            out[i] += s * k[i];
        }
        out
    };
    let k1 = f.at(x);
    let k2 = f.at(&add(x, &k1, h / 2.0));
    let k3 = f.at(&add(x, &k2, h / 2.0));
    let k4 = f.at(&add(x, &k3, h));
    let mut out = *x;
    for i in 0..N {
        out[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    out
}

/// The right-hand side `x' = f(x)` that [`rk4`] integrates: any closure, or a type whose
/// `at` is always inlined (a closure's body is inlined only as LLVM sees fit, and in the lanes'
/// large kernel it was not).
trait Field<const N: usize> {
    fn at(&self, x: &[f64; N]) -> [f64; N];
}

impl<const N: usize, F: Fn(&[f64; N]) -> [f64; N]> Field<N> for F {
    #[inline(always)]
    fn at(&self, x: &[f64; N]) -> [f64; N] {
        self(x)
    }
}

/// One lane's derivatives in [`FastModel::rk4_lanes`]: the series' sine and cosine, and whether
/// a stage's pitch passed [`SMALL_ANGLE_RAD`] (`far`).
struct LaneField<'a> {
    model: &'a FastModel,
    v_sum: f64,
    far: std::cell::Cell<bool>,
}

impl Field<4> for LaneField<'_> {
    #[inline(always)]
    fn at(&self, y: &[f64; 4]) -> [f64; 4] {
        self.far
            .set(self.far.get() | (y[1].abs() > SMALL_ANGLE_RAD));
        self.model.derivatives_by(y, self.v_sum, taylor_sin_cos)
    }
}

/// Beyond this |pitch|, rad (20°), [`small_angle_sin_cos`] is the library's.
pub const SMALL_ANGLE_RAD: f64 = 0.35;

/// `(sin x, cos x)`: by their Taylor series to x¹³ and x¹⁴ for |x| ≤ [`SMALL_ANGLE_RAD`], where
/// the first term left out is below 2·10⁻¹⁹, and by the library beyond. The closed-loop driver,
/// the swarm's lanes and `identify` all integrate with it, so a lane is the scalar run bit for
/// bit, and the series vectorises where the library's call cannot.
#[inline(always)]
pub fn small_angle_sin_cos(x: f64) -> (f64, f64) {
    if x.abs() > SMALL_ANGLE_RAD {
        return x.sin_cos();
    }
    taylor_sin_cos(x)
}

/// The series of [`small_angle_sin_cos`], at any x (accurate only for |x| ≤ [`SMALL_ANGLE_RAD`]).
#[inline(always)]
fn taylor_sin_cos(x: f64) -> (f64, f64) {
    let x2 = x * x;
    // Horner in x², the coefficients (−1)ᵏ/(2k+1)! and (−1)ᵏ/(2k)!.
    let s = x
        * (1.0
            + x2 * (-1.0 / 6.0
                + x2 * (1.0 / 120.0
                    + x2 * (-1.0 / 5040.0
                        + x2 * (1.0 / 362_880.0
                            + x2 * (-1.0 / 39_916_800.0 + x2 * (1.0 / 6_227_020_800.0)))))));
    let c = 1.0
        + x2 * (-0.5
            + x2 * (1.0 / 24.0
                + x2 * (-1.0 / 720.0
                    + x2 * (1.0 / 40_320.0
                        + x2 * (-1.0 / 3_628_800.0
                            + x2 * (1.0 / 479_001_600.0 + x2 * (-1.0 / 87_178_291_200.0)))))));
    (s, c)
}

/// `L` states `[theta, psi, theta_dot, psi_dot]` side by side, one array of lanes per variable.
pub type StateLanes<const L: usize> = [[f64; L]; 4];

/// The nonlinear pitch/wheel model with its constants computed once: the same equations as
/// [`derivatives`] (no yaw, the same voltage on both motors), cheaper per call. The closed-loop
/// driver and the tuners integrate this one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FastModel {
    alpha: f64,
    beta: f64,
    fw: f64,
    e11: f64,
    e22: f64,
    mlr: f64,
    n2jm: f64,
    mgl: f64,
    radius_m: f64,
    com_m: f64,
}

impl FastModel {
    /// Precomputes the constants of `p`.
    pub fn new(p: &NxtwayParams) -> FastModel {
        let c = coefficients(p);
        FastModel {
            alpha: c.alpha,
            beta: c.beta,
            fw: p.friction_wheel_floor,
            e11: c.e[(0, 0)],
            e22: c.e[(1, 1)],
            mlr: p.body_mass_kg * p.com_to_axle() * p.wheel_radius_m,
            n2jm: p.gear_ratio.powi(2) * p.motor_inertia_kg_m2,
            mgl: p.body_mass_kg * p.gravity_m_s2 * p.com_to_axle(),
            radius_m: p.wheel_radius_m,
            com_m: p.com_to_axle(),
        }
    }

    /// `x'` for `x = [theta, psi, theta_dot, psi_dot]` with the same voltage on both motors
    /// (`v_sum = vl + vr`, V).
    pub fn derivatives(&self, x: &[f64; 4], v_sum: f64) -> [f64; 4] {
        self.derivatives_by(x, v_sum, f64::sin_cos)
    }

    #[inline(always)]
    fn derivatives_by(
        &self,
        x: &[f64; 4],
        v_sum: f64,
        sin_cos: impl Fn(f64) -> (f64, f64),
    ) -> [f64; 4] {
        let [_, psi, th_d, psi_d] = *x;
        let (s, co) = sin_cos(psi);
        let (th_dd, psi_dd) = self.accelerations(s, co, th_d, psi_d, v_sum);
        [th_d, psi_d, th_dd, psi_dd]
    }

    /// `[theta'', psi'']` from the pitch's sine `s` and cosine `co`, the rates and `v_sum`: the
    /// one place the equations are written, for the scalar and the laned derivatives alike.
    #[inline(always)]
    fn accelerations(&self, s: f64, co: f64, th_d: f64, psi_d: f64, v_sum: f64) -> (f64, f64) {
        let f_th =
            self.alpha * v_sum - 2.0 * (self.beta + self.fw) * th_d + 2.0 * self.beta * psi_d;
        let f_psi = -self.alpha * v_sum + 2.0 * self.beta * th_d - 2.0 * self.beta * psi_d;
        let e12 = self.mlr * co - 2.0 * self.n2jm;
        let rhs1 = f_th + self.mlr * psi_d * psi_d * s;
        let rhs2 = f_psi + self.mgl * s;
        let det = self.e11 * self.e22 - e12 * e12;
        (
            (self.e22 * rhs1 - e12 * rhs2) / det,
            (self.e11 * rhs2 - e12 * rhs1) / det,
        )
    }

    /// One classical RK4 step over `h` s with `v_sum` held, the pitch's sine and cosine by
    /// [`small_angle_sin_cos`] (the library's to a few units in the last place, and a series that
    /// vectorises where the robot balances).
    pub fn rk4(&self, x: &[f64; 4], v_sum: f64, h: f64) -> [f64; 4] {
        rk4(
            &|y: &[f64; 4]| self.derivatives_by(y, v_sum, small_angle_sin_cos),
            x,
            h,
        )
    }

    /// [`FastModel::rk4`] on `L` states side by side (one array per state variable), each lane
    /// with its own `v_sum` and step `h`: lane by lane the scalar step's operations in the same
    /// order, so a lane's result is the scalar one's bit for bit (no multiply-add is contracted
    /// in either). Each lane is first stepped with the series at every stage (a loop over the
    /// lanes whose body is the whole step, which the compiler vectorises with the step's
    /// temporaries in registers); a lane where a stage's pitch passed [`SMALL_ANGLE_RAD`] (a robot
    /// falling; rare) is then stepped again by [`FastModel::rk4`], the library's sine there.
    /// A lane not `live` is stepped from the upright rest state instead of its own (its result
    /// is for the caller to drop; a fallen robot's pitch would take the library's sine at every
    /// stage).
    #[inline(always)]
    pub fn rk4_lanes<const L: usize>(
        &self,
        x: &StateLanes<L>,
        live: &[bool; L],
        v_sum: &[f64; L],
        h: &[f64; L],
    ) -> StateLanes<L> {
        let mut out = [[0.0; L]; 4];
        let mut beyond = [false; L];
        let mut any = false;
        for i in 0..L {
            let xi = if live[i] {
                [x[0][i], x[1][i], x[2][i], x[3][i]]
            } else {
                [0.0; 4]
            };
            let f = LaneField {
                model: self,
                v_sum: v_sum[i],
                far: std::cell::Cell::new(false),
            };
            let y = rk4(&f, &xi, h[i]);
            for j in 0..4 {
                out[j][i] = y[j];
            }
            beyond[i] = f.far.get();
            any |= f.far.get();
        }
        if any {
            self.rk4_lanes_beyond(x, v_sum, h, &beyond, &mut out);
        }
        out
    }

    /// The lanes of [`FastModel::rk4_lanes`] marked `beyond`, stepped again by
    /// [`FastModel::rk4`].
    #[cold]
    #[inline(never)]
    fn rk4_lanes_beyond<const L: usize>(
        &self,
        x: &StateLanes<L>,
        v_sum: &[f64; L],
        h: &[f64; L],
        beyond: &[bool; L],
        out: &mut StateLanes<L>,
    ) {
        for i in (0..L).filter(|&i| beyond[i]) {
            let y = self.rk4(&[x[0][i], x[1][i], x[2][i], x[3][i]], v_sum[i], h[i]);
            for j in 0..4 {
                out[j][i] = y[j];
            }
        }
    }

    /// The mass matrix `M(psi)` of the generalized coordinates `[theta, psi]`:
    /// `[[E11, M L R cos psi − 2 n² Jm], [M L R cos psi − 2 n² Jm, E22]]`.
    pub fn mass_matrix(&self, psi: f64) -> Matrix2<f64> {
        let e12 = self.mlr * psi.cos() - 2.0 * self.n2jm;
        Matrix2::new(self.e11, e12, e12, self.e22)
    }

    /// The change of `[theta_dot, psi_dot]` (rad/s) from a horizontal impulse of `impulse_n_s`
    /// (N s, positive forward) on the body at its centre of mass, at pitch `psi`.
    ///
    /// The centre of mass is at `x = R theta + L sin psi`, so the impulse's Jacobian is
    /// `J = ∂x/∂[theta, psi] = [R, L cos psi]`, and over an instant (forces finite, so positions
    /// unchanged) the momentum balance `M Δq' = Jᵀ p` gives `Δq' = M⁻¹ Jᵀ p`. The wheels are free
    /// to roll, so a push turns them as well as the body.
    pub fn impulse_velocity_change(&self, psi: f64, impulse_n_s: f64) -> [f64; 2] {
        let j = nalgebra::Vector2::new(self.radius_m, self.com_m * psi.cos());
        match self.mass_matrix(psi).try_inverse() {
            Some(m_inv) => {
                let d = m_inv * j * impulse_n_s;
                [d[0], d[1]]
            }
            None => [0.0; 2],
        }
    }

    /// The impulse, N s, that changes the pitch rate by `pitch_rate_change_rad_s` at `psi`, and
    /// the `[theta_dot, psi_dot]` change it makes (the wheel rate as the impulse dictates).
    pub fn push(&self, psi: f64, pitch_rate_change_rad_s: f64) -> (f64, [f64; 2]) {
        let unit = self.impulse_velocity_change(psi, 1.0);
        if unit[1].abs() < 1e-12 || !unit[1].is_finite() {
            return (0.0, [0.0; 2]);
        }
        let p = pitch_rate_change_rad_s / unit[1];
        (p, [unit[0] * p, pitch_rate_change_rad_s])
    }
}

/// Whether the pitch of `state = [theta, psi, ...]` is beyond `threshold_rad` (or not finite).
pub fn is_fallen(state: &[f64; 4], threshold_rad: f64) -> bool {
    let psi = state[1].abs();
    psi.is_nan() || psi > threshold_rad
}

/// The default pitch beyond which the robot counts as fallen, rad (about 57°); the model's
/// `DEFAULT_FALLEN_PITCH_RAD` is this value.
pub const DEFAULT_FALLEN_PITCH_RAD: f64 = 1.0;

/// Volts of full-scale PWM per millivolt of battery, in the NXTway-GS balancer's mapping
/// `pwm% = 100 V / (0.001089 VB_mV - 0.625)` (the default of `robot.pwm_scale_v_per_mv`).
pub const PWM_SCALE_V_PER_MV: f64 = 0.001089;

/// Volts lost at full-scale PWM in the same mapping (the default of `robot.pwm_offset_v`).
pub const PWM_OFFSET_V: f64 = 0.625;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_angle_sin_cos_is_the_library_s_to_the_last_places() {
        // Against the library's sine and cosine (correctly rounded to within an ulp) on a fine
        // grid to 0.35 rad and past it.
        for i in -4000..=4000 {
            let x = f64::from(i) * 1e-4;
            let (s, c) = small_angle_sin_cos(x);
            assert!(
                (s - x.sin()).abs() <= 4.0 * f64::EPSILON * x.abs().max(1e-300),
                "{x}"
            );
            assert!((c - x.cos()).abs() <= 4.0 * f64::EPSILON, "{x}");
        }
    }

    #[test]
    fn nxtway_gs_coefficients_match_the_published_numbers() {
        let c = coefficients(&NxtwayParams::nxtway_gs());
        assert!((c.alpha - 0.047384).abs() < 5e-7, "{}", c.alpha);
        assert!((c.beta - 0.024376).abs() < 5e-7, "{}", c.beta);
        assert!((c.e[(0, 0)] - 1.124e-3).abs() < 5e-7);
        assert!((c.e[(0, 1)] - 1.708e-3).abs() < 5e-7);
        assert!((c.e[(1, 1)] - 4.1672e-3).abs() < 5e-8);
    }

    #[test]
    fn pwm_mapping_round_trips_and_saturates() {
        let vmax = 0.001089 * 8000.0 - 0.625;
        assert!((pwm_to_voltage(100.0, 8000.0) - vmax).abs() < 1e-12);
        assert!((pwm_to_voltage(250.0, 8000.0) - vmax).abs() < 1e-12);
        assert!((voltage_to_pwm(vmax / 2.0, 8000.0) - 50.0).abs() < 1e-12);
        assert_eq!(voltage_to_pwm(-100.0, 8000.0), -100.0);
        assert_eq!(pwm_to_voltage(50.0, 100.0), 0.0);
        assert_eq!(voltage_to_pwm(1.0, 100.0), 100.0);
        assert_eq!(voltage_to_pwm(0.0, 100.0), 0.0);
        let p = NxtwayParams::nxtway_gs();
        assert_eq!(p.pwm_to_voltage(40.0), pwm_to_voltage(40.0, 8000.0));
        assert_eq!(p.voltage_to_pwm(3.0), voltage_to_pwm(3.0, 8000.0));
    }

    #[test]
    fn upright_at_rest_is_an_equilibrium() {
        let p = NxtwayParams::nxtway_gs();
        assert_eq!(derivatives(&p, &[0.3, 0.0, 0.0, 0.0], [0.0; 2]), [0.0; 4]);
        assert!(!is_fallen(&[0.0, 0.5, 0.0, 0.0], 1.0));
        assert!(is_fallen(&[0.0, -1.2, 0.0, 0.0], 1.0));
        assert!(is_fallen(&[0.0, f64::NAN, 0.0, 0.0], 1.0));
    }
}
