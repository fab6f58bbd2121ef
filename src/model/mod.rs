//! The seed's plant and actuator, and the fixed-step simulator that runs them.
//!
//! The plant is the seed's linearised pendulum `x' = A x + B a` with `x = [theta, theta_dot]` and
//! the base acceleration `a` as input, built from the physical constants by [`SeedPlant::from_config`].
//! The actuator is the seed's Simulink subsystem: saturate the commanded acceleration, integrate it
//! to a base velocity, saturate that velocity, and pass 0 on while the velocity is saturated.
//!
//! [`simulate`] logs one run; [`sim::run_lanes`] is the batched hot path used by the tuner.

pub mod gyro;
pub mod motor;
pub mod nxtway;
pub mod robot;
pub mod sim;

use nalgebra::{Matrix2, Vector2};
pub use sim::Integrator;

/// Metres of wheel travel per wheel degree for a wheel of `diameter_mm`.
pub fn deg2m(diameter_mm: f64) -> f64 {
    // rot/deg * mm/rot * m/mm, as the seed writes it
    1.0 / 360.0 * diameter_mm * std::f64::consts::PI / 1000.0
}

/// The seed's 2-state plant: `theta'' = a21 theta + b2 a`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeedPlant {
    /// A(2,1) = m g l / (2 m l²), 1/s².
    pub a21: f64,
    /// B(2) = M l / (2 m l²), rad per (m/s²) per s².
    pub b2: f64,
}

impl SeedPlant {
    /// The state matrix A.
    pub fn a(&self) -> Matrix2<f64> {
        Matrix2::new(0.0, 1.0, self.a21, 0.0)
    }

    /// The input matrix B.
    pub fn b(&self) -> Vector2<f64> {
        Vector2::new(0.0, self.b2)
    }

    /// The smallest K1 that stabilises the linear loop: b2 K1 > a21.
    pub fn min_stabilising_k1(&self) -> f64 {
        self.a21 / self.b2
    }
}

/// The actuator's saturations in SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorLimits {
    /// Largest base acceleration, m/s² (infinite when saturation is off).
    pub max_accel_m_s2: f64,
    /// Largest base velocity, m/s (infinite when saturation is off).
    pub max_velocity_m_s: f64,
}

/// Everything the simulator needs, derived once from a config.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimSetup {
    /// The plant.
    pub plant: SeedPlant,
    /// The actuator limits.
    pub limits: ActuatorLimits,
    /// Integration step, s.
    pub step_s: f64,
    /// Steps between logged samples.
    pub steps_per_log: usize,
    /// Logged samples after the initial one (the run has `logs + 1` samples).
    pub logs: usize,
    /// Integration method.
    pub integrator: Integrator,
    /// Initial `[theta_rad, theta_dot_rad_s]`.
    pub initial_state: [f64; 2],
}

impl SimSetup {
    /// The logging period, s.
    pub fn log_period_s(&self) -> f64 {
        self.step_s * self.steps_per_log as f64
    }

    /// The simulated time, s.
    pub fn duration_s(&self) -> f64 {
        self.log_period_s() * self.logs as f64
    }

    /// Integration steps in one run.
    pub fn steps(&self) -> usize {
        self.steps_per_log * self.logs
    }
}

/// Controller gains: `u = -(k1 theta + k2 theta_dot + ki ∫theta)`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Gains {
    /// Gain on theta, (m/s²)/rad.
    pub k1: f64,
    /// Gain on theta_dot, (m/s²)/(rad/s).
    pub k2: f64,
    /// Gain on the integral of theta (the Ziegler–Nichols PI/PID rows), (m/s²)/(rad·s).
    pub ki: f64,
}

impl Gains {
    /// State-feedback gains K = [k1, k2].
    pub fn state_feedback(k1: f64, k2: f64) -> Gains {
        Gains { k1, k2, ki: 0.0 }
    }
}

/// One logged sample of a run.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Sample {
    /// Time, s.
    pub t_s: f64,
    /// Pendulum angle, rad.
    pub theta_rad: f64,
    /// Pendulum rate, rad/s.
    pub theta_dot_rad_s: f64,
    /// Commanded acceleration u = -Kx, m/s².
    pub u_m_s2: f64,
    /// Acceleration passed to the plant after the actuator, m/s².
    pub accel_m_s2: f64,
    /// Base velocity after its saturation, m/s.
    pub base_velocity_m_s: f64,
}

/// A logged run.
#[derive(Debug, Clone, PartialEq)]
pub struct Response {
    /// The samples, `logs + 1` of them from t = 0.
    pub samples: Vec<Sample>,
    /// Whether the acceleration limit was reached at any step.
    pub accel_saturated: bool,
    /// Whether the velocity limit was reached at any step.
    pub velocity_saturated: bool,
}

impl Response {
    /// |theta| at the last sample.
    pub fn final_abs_theta(&self) -> f64 {
        self.samples.last().map_or(f64::NAN, |s| s.theta_rad.abs())
    }
}

/// Simulates one run with logging.
pub fn simulate(setup: &SimSetup, gains: Gains) -> Response {
    let mut logger = sim::Logger::new(setup.logs + 1).with_limits(setup.limits);
    sim::run_lanes::<1, _>(setup, &[gains], &mut logger);
    logger.into_response()
}
