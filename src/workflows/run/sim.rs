//! `run --sim`: a deployed program in closed loop with a simulated robot, through the one
//! closed-loop driver ([`crate::control::driver`]): HTWay's calibration, the program's own
//! estimator and law, the loop period and overhead of `[deploy]`/`[run]`, whole-percent power,
//! and either the seed's pendulum on the first-order motors of `[virtual.motor]` ([`run_sim`],
//! the seed's program) or the NXTway-GS robot ([`super::robot::run_robot`], any template).
//!
//! The loop runs at `deploy.loop_period_ms`, never changed behind the user's back; a loop whose
//! `run.overhead_ms` is longer runs late, as on the brick, and the report says so. The gyro is
//! what `calibrate` and `gyro-idle` measured (`[gyro]`), a typical HiTechnic gyro where nothing
//! was measured; never the virtual brick's `[virtual.gyro]`.

use crate::config::{Config, RunSettings};
use crate::control::deployed::ProgramSettings;
use crate::control::driver::{
    self, Disturbances, DriveOutcome, DriveSetup, LoopSample, LoopTiming, Plant, Push,
};
use crate::control::program::ProgramGains;
use crate::model::gyro::GyroParams;
use crate::model::motor::MotorParams;
use crate::model::{deg2m, Gains, SeedPlant};

/// How to run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSimOptions {
    /// The controller gains (`u = -(k1 theta + k2 theta_dot)`, theta in rad).
    pub gains: Gains,
    /// Simulated time, s.
    pub duration_s: f64,
    /// `[run]` settings: loop timing, EMA, power mapping, fall angle, push size.
    pub settings: RunSettings,
    /// A push (a sudden change of the pitch rate) at this time, s.
    pub push_at_s: Option<f64>,
    /// Hold the body upright by hand (the blog's test), so only the wheels move.
    pub held: bool,
}

/// One loop of the program, as written to `run.csv`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RunSample {
    /// Time, s.
    pub t_s: f64,
    /// True pitch, deg.
    pub pitch_deg: f64,
    /// The program's pitch estimate, deg.
    pub pitch_est_deg: f64,
    /// True pitch rate, deg/s.
    pub rate_deg_s: f64,
    /// Raw gyro reading, counts.
    pub gyro_raw: u16,
    /// The program's offset estimate, counts.
    pub offset_est_counts: f64,
    /// Motor power set this loop, %.
    pub power: i32,
    /// Wheel speed, deg/s.
    pub wheel_speed_deg_s: f64,
    /// Encoder count, deg.
    pub encoder_deg: i64,
}

/// What happened.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RunReport {
    /// |pitch| stayed below the fall angle for the whole run.
    pub stayed_up: bool,
    /// Simulated time, s.
    pub duration_s: f64,
    /// When it fell, s (None if it stayed up).
    pub fell_at_s: Option<f64>,
    /// RMS of the true pitch while up, deg.
    pub rms_pitch_deg: f64,
    /// Largest |power|, %.
    pub max_power: i32,
    /// Share of loops at full power (bang-bang, "jerky"), 0..1.
    pub saturated_fraction: f64,
    /// Reversals of the power's sign per second.
    pub power_reversals_per_s: f64,
    /// The estimate's error at the end (estimated − true pitch), deg.
    pub angle_drift_deg: f64,
    /// Wheel speed at the end, deg/s.
    pub final_wheel_speed_deg_s: f64,
    /// The loop period, ms.
    pub loop_period_ms: f64,
    /// Why the run went as it did, in words.
    pub verdict: String,
    /// Where the simulated gyro's figures came from.
    pub gyro_source: String,
}

/// The seed's pendulum of a config (`[physical]`, `[virtual.motor]`, the virtual battery).
pub fn pendulum(config: &Config, held: bool) -> Plant {
    let v = &config.virtual_brick;
    Plant::Pendulum {
        plant: SeedPlant::from_config(config),
        deg2m: deg2m(config.wheel_diameter_mm()),
        motor: MotorParams {
            no_load_speed_deg_s: v.motor.no_load_speed_deg_s,
            time_constant_s: v.motor.time_constant_s,
            coast_time_constant_s: v.motor.coast_time_constant_s,
        },
        held,
        battery_mv: f64::from(v.battery_mv),
    }
}

/// Runs `program` on `plant` with the sensors, loop and fall angle of `config` and `settings`,
/// and says what happened.
pub fn run_deployed(
    config: &Config,
    settings: &RunSettings,
    plant: &Plant,
    program: &ProgramGains,
    duration_s: f64,
    push_at_s: Option<f64>,
    on_sample: &mut dyn FnMut(&RunSample),
) -> RunReport {
    let (gyro, gyro_source) = GyroParams::for_run(config);
    let (pendulum, held, no_load) = match plant {
        Plant::Pendulum { held, motor, .. } => (true, *held, Some(motor.no_load_speed_deg_s)),
        Plant::Nxtway(_) => (false, false, None),
    };
    let disturbances = Disturbances {
        initial_pitch_deg: if held {
            0.0
        } else {
            settings.initial_pitch_deg
        },
        push: push_at_s.map(|at_s| Push {
            at_s,
            pitch_rate_deg_s: settings.push_rate_deg_s,
        }),
        gyro,
        gyro_seed: config.virtual_brick.seed ^ if pendulum { 0x7275_6e00 } else { 0x6e78_7477 },
        offset_shift_counts: settings.gyro_offset_error_counts,
    };
    let timing = LoopTiming::from_config(config, settings);
    let setup = DriveSetup {
        timing,
        duration_s,
        fall_angle_deg: settings.fall_angle_deg,
    };
    let mut sink = |l: &LoopSample| {
        on_sample(&RunSample {
            t_s: l.t_s,
            pitch_deg: l.state[1].to_degrees(),
            pitch_est_deg: l.output.angle_est_deg,
            rate_deg_s: l.state[3].to_degrees(),
            gyro_raw: l.gyro_raw,
            offset_est_counts: l.output.offset_counts,
            power: l.output.power,
            wheel_speed_deg_s: l.state[2].to_degrees(),
            encoder_deg: l.encoder_deg,
        })
    };
    let out = driver::drive(
        plant,
        program,
        &ProgramSettings::from_deploy(&config.deploy, config.wheel_diameter_mm()),
        &disturbances,
        &setup,
        &mut sink,
    );
    let final_wheel = out.final_state[2].to_degrees();
    RunReport {
        stayed_up: out.fell_at_s.is_none(),
        duration_s,
        fell_at_s: out.fell_at_s,
        rms_pitch_deg: out.rms_pitch_deg,
        max_power: out.power.max_power,
        saturated_fraction: out.power.saturated_fraction(),
        power_reversals_per_s: out.power.reversals_per_s(out.ran_s),
        angle_drift_deg: out.estimate_error_deg - out.first_estimate_error_deg,
        final_wheel_speed_deg_s: final_wheel,
        loop_period_ms: out.period_ms,
        verdict: verdict(&out, &timing, no_load, held),
        gyro_source: gyro_source.to_string(),
    }
}

/// Runs the seed's program on the seed's pendulum, handing each loop's sample to `on_sample`.
pub fn run_sim(
    config: &Config,
    options: &RunSimOptions,
    on_sample: &mut dyn FnMut(&RunSample),
) -> RunReport {
    let program = ProgramGains::Seed(options.gains);
    run_deployed(
        config,
        &options.settings,
        &pendulum(config, options.held),
        &program,
        options.duration_s,
        options.push_at_s,
        on_sample,
    )
}

/// Why the run went as it did: the causes the run shows, the first that explains a fall first.
fn verdict(
    out: &DriveOutcome,
    timing: &LoopTiming,
    no_load_deg_s: Option<f64>,
    held: bool,
) -> String {
    let saturated = out.power.saturated_fraction();
    let drift = out.estimate_error_deg - out.first_estimate_error_deg;
    let mut parts = Vec::new();
    if let Some(t) = out.program_stopped_at_s {
        parts.push(format!(
            "the program stopped the motors at {t:.2} s after more than {} ms at full power (its fall detection)",
            timing.fall_time_ms
        ));
    }
    if saturated > 0.3 {
        parts.push(format!(
            "the power was at ±100 in {:.0} % of the loops: bang-bang control, the jerky motion the seed saw",
            saturated * 100.0
        ));
    }
    if drift.abs() > 2.0 {
        parts.push(format!(
            "the gyro's drift walked the angle estimate {drift:+.1} deg away from the truth, so the \
             controller balanced around the wrong angle"
        ));
    }
    if let Some(no_load) = no_load_deg_s
        && out.final_state[2].to_degrees().abs() > 0.8 * no_load
    {
        parts
            .push("the wheels ran up to full speed, leaving nothing to catch the body with".into());
    }
    if timing.runs_late() && out.fell_at_s.is_some() {
        parts.push(format!(
            "the loop runs every {:.0} ms, not the {} ms asked: run.overhead_ms is longer",
            out.period_ms, timing.period_ms
        ));
    }
    match (out.fell_at_s, held) {
        (Some(t), _) => format!(
            "fell at {t:.2} s in the deployed loop: {}",
            if parts.is_empty() {
                format!(
                    "the gains do not hold this robot at a {:.0} ms loop (no saturation, no drift: the loop itself is unstable)",
                    out.period_ms
                )
            } else {
                parts.join("; ")
            }
        ),
        (None, true) => format!(
            "held by hand: {}",
            if parts.is_empty() {
                "the wheels stayed calm".to_string()
            } else {
                parts.join("; ")
            }
        ),
        (None, false) if parts.is_empty() => "stayed up".into(),
        (None, false) => format!("stayed up, but {}", parts.join("; ")),
    }
}

/// The seed's tuned gains checked in the deployed loop ([`deployed_check`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DeployedCheck {
    /// The run on the seed's pendulum, as `run --sim` would do it (no push).
    pub report: RunReport,
    /// The verdict in words, with why when it fell.
    pub message: String,
    /// What to do when it fell.
    #[serde(skip)]
    pub hint: Option<crate::workflows::Hint>,
}

/// Runs the seed's program with `gains` on the seed's robot for `duration_s`, as deployed (the
/// config's `[deploy]`, `[run]` and gyro), and says what the user should know: the seed's model
/// tunes gains that a deployed loop cannot hold.
pub fn deployed_check(config: &Config, gains: Gains, duration_s: f64) -> DeployedCheck {
    let options = RunSimOptions {
        gains,
        duration_s,
        settings: config.run.clone(),
        push_at_s: None,
        held: false,
    };
    let report = run_sim(config, &options, &mut |_| {});
    let message = if report.stayed_up {
        format!(
            "stays up for {duration_s} s in the deployed loop ({:.0} ms): {}",
            report.loop_period_ms, report.verdict
        )
    } else {
        format!(
            "{}. The seed's model is a faithful reproduction, not a robot: its B is far smaller \
             than a real base's and its a21 half of g/l, so gains tuned on it do not carry over",
            report.verdict
        )
    };
    let hint = (!report.stayed_up).then_some(crate::workflows::Hint::UseNxtwayModel);
    DeployedCheck {
        report,
        message,
        hint,
    }
}
