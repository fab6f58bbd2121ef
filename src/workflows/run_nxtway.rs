//! `run --sim` on the realistic robot of NXTway-GS (the nonlinear two-wheeled pendulum with DC
//! motors, back-EMF and friction, driven by a PWM share of the battery voltage), through the one
//! closed-loop driver ([`crate::control::driver`]) with the sensors as on the brick.
//!
//! Three programs can run, each as its template in `data/nxc/` does it: `servo`, the NXTway-GS
//! servo law in volts with battery compensation; `htway`, HiTechnic's 4-gain law; and `seed`, the
//! seed's program, which maps the seed's gains onto this robot. The motors are mounted as
//! `deploy.motor_sign` says; the loop runs at `deploy.loop_period_ms`.

use super::run_sim::{run_deployed, RunReport, RunSample};
use crate::config::Config;
use crate::control::driver::{self, Plant};
use crate::control::servo::ServoGains;
use crate::model::nxtway::NxtwayParams;
use crate::model::Gains;

/// Which program runs.
#[derive(Debug, Clone, PartialEq)]
pub enum Program {
    /// The NXTway-GS servo law.
    Servo(ServoGains),
    /// The seed's program with its gains.
    Seed(Gains),
    /// HiTechnic's HTWay law with `[KGYROANGLE, KGYROSPEED, KPOS, KSPEED]` (as `deploy.htway_gains`).
    Htway([f64; 4]),
}

impl Program {
    /// The driver's program, with the constants `deploy` writes from `config` (the seed's deg2m
    /// and power gain, HTWay's wheel ratio from `physical.wheel_diameter_mm`).
    pub fn for_driver(&self, config: &Config) -> driver::Program {
        let wheel_mm = config.wheel_diameter_mm();
        match self {
            Program::Servo(g) => driver::Program::Servo(g.vector()),
            Program::Seed(g) => driver::Program::Seed {
                gains: *g,
                deg2m: crate::model::deg2m(wheel_mm),
                power_per_deg_s: config.deploy.power_per_deg_s,
            },
            Program::Htway(k) => driver::Program::Htway {
                gains: *k,
                ratio_wheel: wheel_mm / 56.0,
            },
        }
    }
}

/// How to run.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotRunOptions {
    /// The program.
    pub program: Program,
    /// Simulated time, s.
    pub duration_s: f64,
    /// A push (an impulse on the body that changes its pitch rate by `run.push_rate_deg_s`) at
    /// this time, s.
    pub push_at_s: Option<f64>,
}

/// Runs `options.program` on `robot`, with the sensors, loop and fall angle of `config`.
pub fn run_robot(
    robot: &NxtwayParams,
    config: &Config,
    options: &RobotRunOptions,
    on_sample: &mut dyn FnMut(&RunSample),
) -> RunReport {
    run_deployed(
        config,
        &config.run,
        &Plant::Nxtway(*robot),
        &options.program.for_driver(config),
        options.duration_s,
        options.push_at_s,
        on_sample,
    )
}
