//! `run --sim` on the realistic robot of NXTway-GS (the nonlinear two-wheeled pendulum with DC
//! motors, back-EMF and friction, driven by a PWM share of the battery voltage), through the one
//! closed-loop driver ([`crate::control::driver`]) with the sensors as on the brick.
//!
//! Three programs can run, each as its template in `data/nxc/` does it: `servo`, the NXTway-GS
//! servo law in volts with battery compensation; `htway`, HiTechnic's 4-gain law; and `seed`, the
//! seed's program, which maps the seed's gains onto this robot. The motors are mounted as
//! `deploy.motor_sign` says; the loop runs at `deploy.loop_period_ms`.

use super::sim::{run_deployed, RunReport, RunSample};
use crate::config::Config;
use crate::control::driver::Plant;
use crate::control::program::ProgramGains;
use crate::model::nxtway::NxtwayParams;

/// How to run.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotRunOptions {
    /// The program (the seed's deg2m, HTWay's RATIO_WHEEL and the seed's power gain from
    /// `config`, as `deploy` writes them).
    pub program: ProgramGains,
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
        &options.program,
        options.duration_s,
        options.push_at_s,
        on_sample,
    )
}
