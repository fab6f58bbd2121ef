//! The fixed-step simulator, batched: `L` independent runs advance in lock step ("lanes"), so the
//! compiler can keep them in SIMD registers and the dependency chain of one run hides behind the
//! others. Nothing allocates inside the step loop.
//!
//! What is recorded is up to an [`Observer`]: a cost accumulator for the tuner, or a [`Logger`]
//! for a plotted response. The arithmetic is the same for every lane whatever its neighbours, so a
//! particle's cost does not depend on how the swarm was split into batches or threads.

use super::{ActuatorLimits, Gains, Response, Sample, SimSetup};
use serde::{Deserialize, Serialize};

/// The state of `L` runs: pendulum angle and rate, the actuator's (unlimited) velocity integrator
/// and the integral of theta.
#[derive(Debug, Clone, Copy)]
pub struct Lanes<const L: usize> {
    /// theta, rad.
    pub theta: [f64; L],
    /// theta_dot, rad/s.
    pub theta_dot: [f64; L],
    /// Integrated (saturated) acceleration before the velocity saturation, m/s.
    pub velocity: [f64; L],
    /// ∫ theta dt, rad·s (used only by an integral gain).
    pub theta_int: [f64; L],
}

/// Actuator signals of `L` runs at one instant.
#[derive(Debug, Clone, Copy)]
pub struct Signals<const L: usize> {
    /// Commanded acceleration u = -Kx, m/s².
    pub u: [f64; L],
    /// Acceleration after the acceleration saturation (what the integrator sees), m/s².
    pub accel_sat: [f64; L],
    /// Acceleration passed to the plant (0 while the velocity is saturated), m/s².
    pub accel_out: [f64; L],
}

/// Receives what a run produces. Methods are called for all lanes at once.
pub trait Observer<const L: usize> {
    /// Whether [`Observer::step`] is wanted (lets the hot loop skip it).
    const WANTS_STEPS: bool;
    /// Called at t = k·dt for k = 0..=steps, with the trapezoid weight of that point (dt, or dt/2
    /// at both ends), so that `Σ weight·f` is the trapezoid integral of f.
    fn step(&mut self, t_s: f64, weight_s: f64, state: &Lanes<L>, signals: &Signals<L>);
    /// Called at every logged instant, `index` 0 at t = 0 up to `setup.logs`.
    fn log(&mut self, index: usize, t_s: f64, state: &Lanes<L>, signals: &Signals<L>);
}

#[derive(Clone, Copy)]
struct Coeffs<const L: usize> {
    a21: f64,
    b2: f64,
    max_accel: f64,
    max_velocity: f64,
    // dt·a21 and dt·b2, for Euler.
    dt_a21: f64,
    dt_b2: f64,
    // Negated gains, so u = nk1 theta + nk2 theta_dot + nki theta_int.
    nk1: [f64; L],
    nk2: [f64; L],
    nki: [f64; L],
}

impl<const L: usize> Coeffs<L> {
    /// The actuator's signals; `I` says whether the integral gain is in use.
    #[inline(always)]
    fn signals<const I: bool>(&self, s: &Lanes<L>) -> Signals<L> {
        let mut out = Signals {
            u: [0.0; L],
            accel_sat: [0.0; L],
            accel_out: [0.0; L],
        };
        for i in 0..L {
            let mut u = self.nk1[i] * s.theta[i] + self.nk2[i] * s.theta_dot[i];
            if I {
                u += self.nki[i] * s.theta_int[i];
            }
            let a = u.max(-self.max_accel).min(self.max_accel);
            out.u[i] = u;
            out.accel_sat[i] = a;
            out.accel_out[i] = if s.velocity[i].abs() >= self.max_velocity {
                0.0
            } else {
                a
            };
        }
        out
    }

    /// The derivative of the state.
    #[inline(always)]
    fn deriv<const I: bool>(&self, s: &Lanes<L>) -> Lanes<L> {
        let sig = self.signals::<I>(s);
        let mut d = *s;
        for i in 0..L {
            d.theta[i] = s.theta_dot[i];
            d.theta_dot[i] = self.a21 * s.theta[i] + self.b2 * sig.accel_out[i];
            d.velocity[i] = sig.accel_sat[i];
            d.theta_int[i] = if I { s.theta[i] } else { 0.0 };
        }
        d
    }
}

#[inline(always)]
fn axpy<const L: usize, const I: bool>(s: &Lanes<L>, h: f64, d: &Lanes<L>) -> Lanes<L> {
    let mut o = *s;
    for i in 0..L {
        o.theta[i] += h * d.theta[i];
        o.theta_dot[i] += h * d.theta_dot[i];
        o.velocity[i] += h * d.velocity[i];
        if I {
            o.theta_int[i] += h * d.theta_int[i];
        }
    }
    o
}

/// At each logged instant an angle or rate below this is flushed to zero. Subnormal floats are
/// about 100 times slower on common CPUs, and the seed's cost drives theta through them
/// (|theta(10 s)| ~ 1e-271 for its gains), as the seed said: "smaller than what can be stored ...
/// sufficiently small to be zero". Nothing physical is lost at 1e-200 rad.
pub const FLUSH_BELOW: f64 = 1e-200;

#[inline(always)]
fn flush<const L: usize>(s: &mut Lanes<L>) {
    for i in 0..L {
        if s.theta[i].abs() < FLUSH_BELOW {
            s.theta[i] = 0.0;
        }
        if s.theta_dot[i].abs() < FLUSH_BELOW {
            s.theta_dot[i] = 0.0;
        }
    }
}

#[inline(always)]
fn euler<const L: usize, const I: bool>(c: &Coeffs<L>, s: &mut Lanes<L>, dt: f64) {
    // `axpy(s, dt, deriv(s))` written out so that it stays in registers.
    for i in 0..L {
        let (th, om, v) = (s.theta[i], s.theta_dot[i], s.velocity[i]);
        let mut u = c.nk1[i] * th + c.nk2[i] * om;
        if I {
            u += c.nki[i] * s.theta_int[i];
            s.theta_int[i] += dt * th;
        }
        let a = u.max(-c.max_accel).min(c.max_accel);
        let a_out = if v.abs() >= c.max_velocity { 0.0 } else { a };
        s.theta[i] = th + dt * om;
        // dt·a21 and dt·b2 are folded so that a_out is two operations from the next state.
        s.theta_dot[i] = (om + c.dt_a21 * th) + c.dt_b2 * a_out;
        s.velocity[i] = v + dt * a;
    }
}

#[inline(always)]
fn rk4<const L: usize, const I: bool>(c: &Coeffs<L>, s: &mut Lanes<L>, dt: f64) {
    let k1 = c.deriv::<I>(s);
    let k2 = c.deriv::<I>(&axpy::<L, I>(s, 0.5 * dt, &k1));
    let k3 = c.deriv::<I>(&axpy::<L, I>(s, 0.5 * dt, &k2));
    let k4 = c.deriv::<I>(&axpy::<L, I>(s, dt, &k3));
    let w = dt / 6.0;
    for i in 0..L {
        s.theta[i] += w * (k1.theta[i] + 2.0 * k2.theta[i] + 2.0 * k3.theta[i] + k4.theta[i]);
        s.theta_dot[i] +=
            w * (k1.theta_dot[i] + 2.0 * k2.theta_dot[i] + 2.0 * k3.theta_dot[i] + k4.theta_dot[i]);
        s.velocity[i] +=
            w * (k1.velocity[i] + 2.0 * k2.velocity[i] + 2.0 * k3.velocity[i] + k4.velocity[i]);
        if I {
            s.theta_int[i] += w
                * (k1.theta_int[i]
                    + 2.0 * k2.theta_int[i]
                    + 2.0 * k3.theta_int[i]
                    + k4.theta_int[i]);
        }
    }
}

/// Runs `L` simulations, one per entry of `gains`, reporting to `observer`.
///
/// On x86-64 CPUs with AVX-512 or AVX2 the same code is compiled for wider vectors and chosen at
/// run time.
/// Neither path contracts multiplies and adds, so both give bit-identical results.
pub fn run_lanes<const L: usize, O: Observer<L>>(
    setup: &SimSetup,
    gains: &[Gains; L],
    observer: &mut O,
) {
    let c = Coeffs {
        a21: setup.plant.a21,
        b2: setup.plant.b2,
        dt_a21: setup.step_s * setup.plant.a21,
        dt_b2: setup.step_s * setup.plant.b2,
        max_accel: setup.limits.max_accel_m_s2,
        max_velocity: setup.limits.max_velocity_m_s,
        nk1: gains.map(|g| -g.k1),
        nk2: gains.map(|g| -g.k2),
        nki: gains.map(|g| -g.ki),
    };
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has just been checked to support AVX-512F.
        unsafe { run_avx512(setup, &c, observer) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has just been checked to support AVX2.
        unsafe { run_avx2(setup, &c, observer) };
        return;
    }
    dispatch(setup, &c, observer);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn run_avx2<const L: usize, O: Observer<L>>(
    setup: &SimSetup,
    c: &Coeffs<L>,
    observer: &mut O,
) {
    dispatch(setup, c, observer);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn run_avx512<const L: usize, O: Observer<L>>(
    setup: &SimSetup,
    c: &Coeffs<L>,
    observer: &mut O,
) {
    dispatch(setup, c, observer);
}

#[inline(always)]
fn dispatch<const L: usize, O: Observer<L>>(setup: &SimSetup, c: &Coeffs<L>, observer: &mut O) {
    let integral = c.nki.iter().any(|k| *k != 0.0);
    match (setup.integrator, integral) {
        (Integrator::Euler, false) => {
            run_with::<L, O, false>(setup, c, observer, euler::<L, false>)
        }
        (Integrator::Euler, true) => run_with::<L, O, true>(setup, c, observer, euler::<L, true>),
        (Integrator::Rk4, false) => run_with::<L, O, false>(setup, c, observer, rk4::<L, false>),
        (Integrator::Rk4, true) => run_with::<L, O, true>(setup, c, observer, rk4::<L, true>),
    }
}

#[inline(always)]
fn run_with<const L: usize, O: Observer<L>, const I: bool>(
    setup: &SimSetup,
    c: &Coeffs<L>,
    observer: &mut O,
    stepper: impl Fn(&Coeffs<L>, &mut Lanes<L>, f64),
) {
    let dt = setup.step_s;
    let mut s = Lanes {
        theta: [setup.initial_state[0]; L],
        theta_dot: [setup.initial_state[1]; L],
        velocity: [0.0; L],
        theta_int: [0.0; L],
    };
    let steps = setup.steps();
    let first = c.signals::<I>(&s);
    observer.log(0, 0.0, &s, &first);
    if O::WANTS_STEPS {
        observer.step(0.0, 0.5 * dt, &s, &first);
    }
    let mut k = 0usize;
    for index in 1..=setup.logs {
        for _ in 0..setup.steps_per_log {
            stepper(c, &mut s, dt);
            k += 1;
            if O::WANTS_STEPS && k < steps {
                observer.step(k as f64 * dt, dt, &s, &c.signals::<I>(&s));
            }
        }
        let t = k as f64 * dt;
        let sig = c.signals::<I>(&s);
        observer.log(index, t, &s, &sig);
        if O::WANTS_STEPS && k == steps {
            observer.step(t, 0.5 * dt, &s, &sig);
        }
        flush(&mut s);
    }
}

/// Records every logged sample of one run (lane 0) and whether the saturations were reached.
#[derive(Debug)]
pub struct Logger {
    samples: Vec<Sample>,
    limits: Option<ActuatorLimits>,
    accel_saturated: bool,
    velocity_saturated: bool,
}

impl Logger {
    /// A logger with room for `capacity` samples.
    pub fn new(capacity: usize) -> Logger {
        Logger {
            samples: Vec::with_capacity(capacity),
            limits: None,
            accel_saturated: false,
            velocity_saturated: false,
        }
    }

    /// The response recorded so far.
    pub fn into_response(self) -> Response {
        Response {
            samples: self.samples,
            accel_saturated: self.accel_saturated,
            velocity_saturated: self.velocity_saturated,
        }
    }

    /// Tells the logger the limits so it can flag saturation.
    pub fn with_limits(mut self, limits: ActuatorLimits) -> Logger {
        self.limits = Some(limits);
        self
    }
}

impl<const L: usize> Observer<L> for Logger {
    const WANTS_STEPS: bool = true;

    fn step(&mut self, _t: f64, _w: f64, state: &Lanes<L>, signals: &Signals<L>) {
        if let Some(lim) = self.limits {
            self.accel_saturated |= signals.u[0].abs() >= lim.max_accel_m_s2;
            self.velocity_saturated |= state.velocity[0].abs() >= lim.max_velocity_m_s;
        }
    }

    fn log(&mut self, _index: usize, t_s: f64, state: &Lanes<L>, signals: &Signals<L>) {
        let v_max = self.limits.map_or(f64::INFINITY, |l| l.max_velocity_m_s);
        self.samples.push(Sample {
            t_s,
            theta_rad: state.theta[0],
            theta_dot_rad_s: state.theta_dot[0],
            u_m_s2: signals.u[0],
            accel_m_s2: signals.accel_out[0],
            base_velocity_m_s: state.velocity[0].max(-v_max).min(v_max),
        });
    }
}

/// Fixed-step integration method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Integrator {
    /// Forward Euler.
    Euler,
    /// Classical 4th-order Runge–Kutta.
    Rk4,
}
