//! `run --sim --robot FILE`: a deployed controller on the realistic robot of NXTway-GS (the
//! nonlinear two-wheeled pendulum with DC motors, back-EMF and friction, driven by a PWM share of
//! the battery voltage), with the same sensors as on the brick:
//!
//! - the HiTechnic gyro from `[virtual.gyro]` (offset, white noise, drift, whole counts), with
//!   HTWay's calibration at the start and the program's EMA offset tracking;
//! - the encoders, in whole degrees of the motor shaft relative to the body;
//! - a loop of `deploy.loop_period_ms` (never shorter than `run.overhead_ms`), a zero-order hold
//!   on the power, which takes effect after the loop's overhead, and whole percent of PWM.
//!
//! Three programs can run, each as its template in `data/nxc/` does it: `servo`, the NXTway-GS
//! servo law `u = -(k_f x + k_i ∫theta)` in volts with battery compensation; `htway`, HiTechnic's
//! 4-gain law; and `seed`, the seed's program ([`SeedController`]), which maps the seed's gains
//! onto this robot. The motors are mounted as `deploy.motor_sign` says.

use super::run_sim::{PowerStats, RunReport, RunSample};
use crate::control::deployed::SeedController;
use crate::control::servo::ServoGains;
use crate::io::config::Config;
use crate::model::gyro::{Gyro, GyroParams};
use crate::model::nxtway::{self, NxtwayParams};
use crate::model::Gains;

const PHYSICS_DT_S: f64 = 0.001;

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

/// How to run.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotRunOptions {
    /// The program.
    pub program: Program,
    /// Simulated time, s.
    pub duration_s: f64,
    /// A push (a sudden change of the pitch rate by `run.push_rate_deg_s`) at this time, s.
    pub push_at_s: Option<f64>,
}

/// Runs `options.program` on `robot`, with the sensors, loop and fall angle of `config`.
pub fn run_robot(
    robot: &NxtwayParams,
    config: &Config,
    options: &RobotRunOptions,
    on_sample: &mut dyn FnMut(&RunSample),
) -> RunReport {
    let s = &config.run;
    let v = &config.virtual_brick;
    let (gyro_params, gyro_source) = GyroParams::for_run(config);
    let mut gyro = Gyro::new(gyro_params, v.seed ^ 0x6e78_7477);
    let calibration: f64 = (0..100)
        .map(|i| f64::from(gyro.read_raw(i as f64 * 0.005, 0.0)))
        .sum::<f64>()
        / 100.0;
    let t_start = 0.5;
    let period_s = f64::from(config.deploy.loop_period_ms).max(s.overhead_ms) / 1000.0;
    // Time runs in whole physics steps (1 ms), so the loop and its overhead never drift apart.
    let period_ticks = ((period_s / PHYSICS_DT_S).round() as u64).max(1);
    let overhead_ticks = ((s.overhead_ms.min(period_s * 1000.0) / 1000.0 / PHYSICS_DT_S).round()
        as u64)
        .min(period_ticks);
    let total_ticks = (options.duration_s / PHYSICS_DT_S).round() as u64;
    // The loop runs every whole number of ticks; that is the dt the program sees.
    let period_s = period_ticks as f64 * PHYSICS_DT_S;
    let ema = config.deploy.gyro_ema_weight;
    // The motors are mounted as the program's motor sign says (the seed's: backwards), so the
    // program's sign and the mount cancel. The seed's angle convention is the gyro's reverse.
    let mount = f64::from(config.deploy.motor_sign);
    let program_sign = mount;
    let gyro_sign = match options.program {
        Program::Seed(_) => -1.0,
        _ => 1.0,
    };
    let ratio_wheel = robot.wheel_radius_m * 2000.0 / 56.0;
    let (mut motor_pos_deg, mut last_sum_deg, mut deltas) = (0.0f64, None::<f64>, [0.0f64; 3]);
    let mut seed = match &options.program {
        Program::Seed(g) => Some(SeedController::new(
            *g,
            // The deployed program's deg2m comes from the config's wheel, as `deploy` writes it.
            crate::model::deg2m(config.wheel_diameter_mm()),
            &config.deploy,
            calibration,
        )),
        _ => None,
    };

    // State [theta, psi, theta_dot, psi_dot].
    let mut x = [0.0, s.initial_pitch_deg.to_radians(), 0.0, 0.0];
    let (mut offset, mut psi_est, mut z, mut last_theta_est) =
        (calibration, 0.0f64, 0.0f64, None::<f64>);
    let mut theta_dot_est = 0.0;
    let mut voltage = 0.0;
    let mut pending: Option<(u64, f64)> = None;
    let (mut t, mut pushed) = (0.0f64, false);
    let (mut sum_sq, mut n) = (0.0, 0usize);
    let mut stats = PowerStats::default();
    let (mut fell_at, mut last_est) = (None, 0.0);
    for tick in 0..total_ticks {
        t = tick as f64 * PHYSICS_DT_S;
        if let Some((at, v_applied)) = pending {
            if tick >= at {
                voltage = v_applied;
                pending = None;
            }
        }
        if tick % period_ticks == 0 {
            let rate_deg_s = x[3].to_degrees();
            let raw = gyro.read_raw(t_start + t, gyro_sign * rate_deg_s);
            // The encoders count whole degrees of the shaft relative to the body.
            let encoder = (mount * (x[0] - x[1]).to_degrees()).floor() as i64;
            let (power, est_deg, offset_now) = match &options.program {
                Program::Seed(_) => {
                    let out = seed
                        .as_mut()
                        .expect("seed program")
                        .step(raw, encoder, period_s);
                    (out.power, gyro_sign * out.angle_est_deg, out.offset_counts)
                }
                Program::Htway(k) => {
                    offset = ema * f64::from(raw) + (1.0 - ema) * offset;
                    let gyro_speed = f64::from(raw) - offset;
                    psi_est += gyro_speed.to_radians() * period_s;
                    // data/nxc/htway.nxc: the encoder sum in the robot's frame, its change, and
                    // the mean of the last four changes per second.
                    let sum_deg = 2.0 * program_sign * encoder as f64;
                    let diff = last_sum_deg.map_or(0.0, |last| sum_deg - last);
                    last_sum_deg = Some(sum_deg);
                    motor_pos_deg += diff;
                    let motor_speed = (diff + deltas.iter().sum::<f64>()) / (4.0 * period_s);
                    deltas = [diff, deltas[0], deltas[1]];
                    let power = (k[1] * gyro_speed + k[0] * psi_est.to_degrees()) / ratio_wheel
                        + k[2] * motor_pos_deg
                        + k[3] * motor_speed;
                    let p = (program_sign * power).round().clamp(-100.0, 100.0) as i32;
                    (p, psi_est.to_degrees(), offset)
                }
                Program::Servo(g) => {
                    offset = ema * f64::from(raw) + (1.0 - ema) * offset;
                    let psi_dot = (f64::from(raw) - offset).to_radians();
                    psi_est += psi_dot * period_s;
                    let theta_est = (program_sign * encoder as f64).to_radians() + psi_est;
                    if let Some(last) = last_theta_est {
                        // nxtOSEK's wheel-speed low-pass, as the template's.
                        let a = crate::nxc::generate::SERVO_THETA_DOT_FILTER;
                        theta_dot_est =
                            a * theta_dot_est + (1.0 - a) * (theta_est - last) / period_s;
                    }
                    last_theta_est = Some(theta_est);
                    let xs = [theta_est, psi_est, theta_dot_est, psi_dot];
                    // The integral is updated after u, as data/nxc/servo.nxc does.
                    let u_v = -(g.k_f.iter().zip(&xs).map(|(k, v)| k * v).sum::<f64>() + g.k_i * z);
                    z += theta_est * period_s;
                    let pwm = (program_sign * robot.voltage_to_pwm(u_v))
                        .round()
                        .clamp(-100.0, 100.0) as i32;
                    (pwm, psi_est.to_degrees(), offset)
                }
            };
            let applied = mount * robot.pwm_to_voltage(f64::from(power));
            pending = Some((tick + overhead_ticks, applied));
            if overhead_ticks == 0 {
                voltage = applied;
                pending = None;
            }
            stats.add(power);
            last_est = est_deg;
            on_sample(&RunSample {
                t_s: t,
                pitch_deg: x[1].to_degrees(),
                pitch_est_deg: est_deg,
                rate_deg_s,
                gyro_raw: raw,
                offset_est_counts: offset_now,
                power,
                wheel_speed_deg_s: x[2].to_degrees(),
                encoder_deg: encoder,
            });
        }
        if let Some(push_at) = options.push_at_s {
            if !pushed && t >= push_at {
                x[3] += s.push_rate_deg_s.to_radians();
                pushed = true;
            }
        }
        x = nxtway::step(robot, &x, [voltage, voltage], PHYSICS_DT_S);
        t = (tick + 1) as f64 * PHYSICS_DT_S;
        let pitch_deg = x[1].to_degrees();
        sum_sq += pitch_deg * pitch_deg;
        n += 1;
        if !pitch_deg.is_finite() || pitch_deg.abs() > s.fall_angle_deg {
            fell_at = Some(t);
            break;
        }
    }
    let saturated_fraction = stats.saturated_fraction();
    let drift = last_est - x[1].to_degrees();
    let mut parts = Vec::new();
    if saturated_fraction > 0.3 {
        parts.push(format!(
            "the power was at ±100 in {:.0} % of the loops (bang-bang: jerky)",
            saturated_fraction * 100.0
        ));
    }
    if drift.abs() > 2.0 {
        parts.push(format!(
            "the gyro's drift walked the angle estimate {drift:+.1} deg off"
        ));
    }
    let verdict = match fell_at {
        Some(t) => format!(
            "fell at {t:.2} s{}",
            if parts.is_empty() {
                String::new()
            } else {
                format!(": {}", parts.join("; "))
            }
        ),
        None if parts.is_empty() => "stayed up".into(),
        None => format!("stayed up, but {}", parts.join("; ")),
    };
    RunReport {
        stayed_up: fell_at.is_none(),
        duration_s: options.duration_s,
        fell_at_s: fell_at,
        rms_pitch_deg: (sum_sq / n.max(1) as f64).sqrt(),
        max_power: stats.max_power,
        saturated_fraction,
        power_reversals_per_s: stats.reversals_per_s(t),
        angle_drift_deg: drift,
        final_wheel_speed_deg_s: x[2].to_degrees(),
        loop_period_ms: period_s * 1000.0,
        verdict,
        gyro_source: gyro_source.to_string(),
    }
}
