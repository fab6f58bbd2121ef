//! The seed's motor test: full forward and full reverse, 2 s each, twice, then stop, over 10 s,
//! sampling the encoder every 10 ms. Velocity and acceleration by differences (the seed's method)
//! and a first-order fit, whose speed and largest acceleration are robust to encoder quantisation.

use super::{CaptureError, MotorGuard};
use crate::analysis::dc_motor::{
    self, DcAssumptions, DcFit, DcIdentified, DcInertiaFit, DcMeasured, DcNumbers,
};
use crate::analysis::{self, DriveStep, MotorFit};
use crate::model::motor::{DcMotorParams, Drive};
use crate::nxt::brick::Brick;
use crate::nxt::clock::Clock;
use crate::nxt::protocol::OutputSettings;
use std::sync::atomic::{AtomicBool, Ordering};

/// How to run the test.
#[derive(Debug, Clone, PartialEq)]
pub struct MotorTestOptions {
    /// Motor port, 0..=2 for A..C.
    pub port: u8,
    /// Sampling period, s.
    pub period_s: f64,
    /// Length of each forward / reverse / stop segment, s.
    pub segment_s: f64,
    /// Power of the forward and reverse segments, % (100 = full).
    pub power_pct: i8,
}

impl Default for MotorTestOptions {
    fn default() -> Self {
        MotorTestOptions {
            port: 0,
            period_s: 0.010,
            segment_s: 2.0,
            power_pct: 100,
        }
    }
}

impl MotorTestOptions {
    /// The power schedule: forward, reverse, forward, reverse, stop.
    pub fn schedule(&self) -> [(f64, i8); 5] {
        let (p, s) = (self.power_pct, self.segment_s);
        [(0.0, p), (s, -p), (2.0 * s, p), (3.0 * s, -p), (4.0 * s, 0)]
    }

    /// Total length of the test, s.
    pub fn duration_s(&self) -> f64 {
        5.0 * self.segment_s
    }
}

/// One sample, as written to `motor_test.csv`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MotorRecord {
    /// Time since the start, s.
    pub t_s: f64,
    /// Encoder rotation count, deg.
    pub rotation_deg: f64,
    /// First difference of the rotation, deg/s.
    pub velocity_deg_s: f64,
    /// Second difference, deg/s².
    pub accel_deg_s2: f64,
    /// Power commanded at this time, %.
    pub power: i8,
}

/// What a test captured.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MotorCapture {
    /// The samples.
    pub records: Vec<MotorRecord>,
    /// The commands, with the time each was sent.
    pub steps: Vec<DriveStep>,
    /// The battery level read before the test, mV (0 when not read).
    pub battery_mv: u16,
    /// For each record, the midpoint of its GET OUTPUT STATE's request and reply, s (empty when
    /// the brick logged by itself: then the records' times are exact).
    pub read_mid_s: Vec<f64>,
    /// For each record, its GET OUTPUT STATE's round trip, s (empty when the brick logged by
    /// itself). A read that took much longer than most was held up somewhere (a busy computer, a
    /// busy link), and its midpoint is then unsure by half the round trip: the fit leaves it out
    /// ([`LATE_READ_S`]).
    pub read_round_trip_s: Vec<f64>,
    /// For each command, the midpoint of its SET OUTPUT STATE's request and reply, s (empty
    /// when the brick applied the schedule itself).
    pub command_mid_s: Vec<f64>,
    /// For each command, its SET OUTPUT STATE's round trip, s (empty when the brick applied the
    /// schedule itself). A command that took much longer than most is fitted with its own time
    /// within it ([`LATE_READ_S`]).
    pub command_round_trip_s: Vec<f64>,
}

/// The test's results.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MotorTestReport {
    /// Samples taken.
    pub samples: usize,
    /// Mean sampling period achieved, ms.
    pub period_ms_mean: f64,
    /// Its standard deviation, ms.
    pub period_ms_jitter: f64,
    /// Largest |velocity| by differences, deg/s (the seed's method).
    pub max_velocity_deg_s: f64,
    /// Largest |acceleration| by differences, deg/s².
    pub max_accel_deg_s2: f64,
    /// Speed at full power from the first-order fit, deg/s.
    pub fitted_speed_deg_s: f64,
    /// Time constant from the fit, s.
    pub fitted_time_constant_s: f64,
    /// Largest acceleration of the fitted model, deg/s².
    pub fitted_max_accel_deg_s2: f64,
    /// RMS residual of the fit, deg.
    pub fit_rms_residual_deg: f64,
    /// Things the user should know (e.g. a link too slow for the period).
    pub warnings: Vec<super::Warning>,
}

/// Runs the test, handing each record to `on_record` as it is captured. The motor is stopped on
/// every way out. `stop` is checked before every sample.
pub fn capture(
    brick: &mut Brick,
    clock: &dyn Clock,
    options: &MotorTestOptions,
    stop: &AtomicBool,
    on_record: &mut dyn FnMut(&MotorRecord) -> std::io::Result<()>,
) -> Result<MotorCapture, CaptureError> {
    let schedule: Vec<(f64, Drive)> = options
        .schedule()
        .iter()
        .map(|&(t, p)| (t, Drive::Power(f64::from(p))))
        .collect();
    let plan = Plan {
        port: options.port,
        period_s: options.period_s,
        duration_s: options.duration_s(),
        schedule: &schedule,
    };
    capture_plan(brick, clock, &plan, stop, on_record)
}

/// How to identify a DC motor: a power step at each level, each followed by a coast-down.
#[derive(Debug, Clone, PartialEq)]
pub struct IdentifyOptions {
    /// Motor port, 0..=2 for A..C.
    pub port: u8,
    /// Sampling period, s.
    pub period_s: f64,
    /// The power levels, %, in order.
    pub levels: Vec<i8>,
    /// How long each level is held, s.
    pub drive_s: f64,
    /// How long the motor then coasts, s.
    pub coast_s: f64,
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        IdentifyOptions {
            port: 0,
            period_s: 0.005,
            levels: vec![100, -100, 60, -60, 30, -30],
            drive_s: 0.6,
            coast_s: 1.0,
        }
    }
}

impl IdentifyOptions {
    /// The commands: for each level, drive at it, then coast.
    pub fn schedule(&self) -> Vec<(f64, Drive)> {
        let segment = self.drive_s + self.coast_s;
        self.levels
            .iter()
            .enumerate()
            .flat_map(|(k, p)| {
                let t = k as f64 * segment;
                [
                    (t, Drive::Power(f64::from(*p))),
                    (t + self.drive_s, Drive::Coast),
                ]
            })
            .collect()
    }

    /// Total length, s.
    pub fn duration_s(&self) -> f64 {
        self.levels.len() as f64 * (self.drive_s + self.coast_s)
    }
}

/// Runs the identification schedule, as [`capture`] runs the seed's.
pub fn capture_identify(
    brick: &mut Brick,
    clock: &dyn Clock,
    options: &IdentifyOptions,
    stop: &AtomicBool,
    on_record: &mut dyn FnMut(&MotorRecord) -> std::io::Result<()>,
) -> Result<MotorCapture, CaptureError> {
    let schedule = options.schedule();
    let plan = Plan {
        port: options.port,
        period_s: options.period_s,
        duration_s: options.duration_s(),
        schedule: &schedule,
    };
    capture_plan(brick, clock, &plan, stop, on_record)
}

/// The DC motor's constants from an identification capture.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DcReport {
    /// The battery level the brick reported, mV.
    pub battery_mv: u16,
    /// The motor voltage at full power on that battery, by the config's PWM mapping, V.
    pub max_voltage_v: f64,
    /// What the identification assumed (from the config, or J from an added-inertia run).
    pub assumptions: DcAssumptions,
    /// The fit, with its quality.
    pub fit: Option<DcFit>,
    /// The constants, when the fit gives a motor.
    pub identified: Option<DcIdentified>,
    /// Why there are no constants, when there are none.
    pub error: Option<String>,
    /// What to do about the error.
    #[serde(skip)]
    pub error_hint: Option<super::Hint>,
    /// Things the user should know (e.g. a time constant too short for the sampling period).
    pub warnings: Vec<super::Warning>,
    /// Reads the fit left out because their round trip was more than [`LATE_READ_S`] over the
    /// median (0 when the brick logged by itself).
    pub late_reads: usize,
    /// The seed's actuator saturations, from the same capture.
    pub saturations: Saturations,
    /// What the encoder measured without any assumption (of this run's shaft).
    pub measured: Option<DcMeasured>,
    /// With `--added-inertia-kg-m2`: J, α, β and fm from this run and the bare one.
    pub inertia_run: Option<DcInertiaFit>,
    /// With an added-inertia run: the rotor's inertia through the gears, `(J − Jw) / n²`, kg m²
    /// (robot.motor_inertia_kg_m2; Jw is the file's wheel, which both runs turn: the wheel stays
    /// on, off the floor).
    pub motor_inertia_kg_m2: Option<f64>,
    /// Which identified constant rests on which assumption.
    pub rests_on: Vec<RestsOn>,
    /// What no encoder record can tell, in words.
    pub not_measurable: String,
}

/// One stored constant and the assumptions its value rests on (none: measured).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RestsOn {
    /// The `[robot]` key.
    pub key: &'static str,
    /// Its identified value.
    pub value: f64,
    /// The assumptions: `"J"` (the file's inertia), `"Kt/Kb"` (the file's ratio), `"Jw"` (the
    /// file's wheel).
    pub assumptions: Vec<&'static str>,
}

/// The bare run an added-inertia run is combined with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AddedInertia {
    /// X, the inertia added to the shaft for this run, kg m².
    pub added_inertia_kg_m2: f64,
    /// The bare run's fit (its `motor_test.json`).
    pub bare: DcNumbers,
    /// Jw, the wheel's inertia on the shaft (the file's), kg m²: both runs are with the wheel on,
    /// so the measured J is `n² Jm + Jw` and the rotor is what is left after Jw.
    pub wheel_inertia_kg_m2: f64,
}

/// The seed's actuator saturations (its `[actuator]`), as the seed's motor test gives them, from
/// a robot file's identification capture.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Saturations {
    /// Largest |velocity| by differences, deg/s (the seed's method).
    pub max_velocity_deg_s: f64,
    /// Largest |acceleration| by differences, deg/s² (the seed's method).
    pub max_accel_deg_s2: f64,
    /// The DC fit's steady speed at full power on the battery read, deg/s.
    pub fitted_speed_deg_s: f64,
    /// That speed over the driven time constant: the fit's largest acceleration, deg/s².
    pub fitted_max_accel_deg_s2: f64,
}

impl DcReport {
    /// The constants when they can be trusted: identified and without a warning.
    pub fn trusted(&self) -> Option<&DcIdentified> {
        self.identified
            .as_ref()
            .filter(|_| self.warnings.is_empty())
    }

    /// The stored constants that rest on `assumption` (`"J"`, `"Kt/Kb"`, `"Jw"`).
    pub fn resting_on(&self, assumption: &str) -> Vec<&'static str> {
        self.rests_on
            .iter()
            .filter(|r| r.assumptions.contains(&assumption))
            .map(|r| r.key)
            .collect()
    }
}

/// What the encoder cannot tell, said once for the text and the JSON.
pub const NOT_MEASURABLE: &str = "the encoder sees the shaft, whose motion depends only on \
    alpha = n Kt/Rm, beta = n Kt Kb/Rm + fm and J: it measures Kb, alpha/J, beta/J and fm/J. J \
    itself needs a second run with a known added inertia, and Kt and Rm \
    individually can never be measured from the encoder (only n Kt/Rm shows): they rest on the \
    file's Kt/Kb (a current or torque measurement would separate them)";

/// How much longer than the median round trip a request may take and still count as on time, s.
/// Idle, a served virtual brick answers in about 0.1 ms (99 % within 0.2 ms); with both cores
/// busy beside it, 10-45 % of the reads wait a scheduler slice (2-10 ms) while the rest stay
/// near 0.1 ms. A late read's time is unsure by half its round trip, so the fit leaves it out; a
/// late command is fitted with its own time within its round trip. Fitted at their midpoints
/// instead, such requests moved Kt/Rm by up to 7 % (a 25 ms time constant); this way, with two
/// busy loops beside the test, within the 2 % that idle runs spread.
pub const LATE_READ_S: f64 = 0.001;

/// The round trip over which a request was late: [`LATE_READ_S`] over the median of
/// `round_trips_s` (`None` when it is not one per request of `n`, or empty).
fn late_bound_s(round_trips_s: &[f64], n: usize) -> Option<f64> {
    if round_trips_s.len() != n || n == 0 {
        return None;
    }
    let mut sorted = round_trips_s.to_vec();
    sorted.sort_by(f64::total_cmp);
    Some(sorted[n / 2] + LATE_READ_S)
}

/// Which of `n` reads to fit: all when `round_trips_s` is not one per read (the brick logged by
/// itself), else those that were not late.
fn on_time_reads(round_trips_s: &[f64], n: usize) -> Vec<bool> {
    match late_bound_s(round_trips_s, n) {
        Some(bound) => round_trips_s.iter().map(|&rt| rt <= bound).collect(),
        None => vec![true; n],
    }
}

/// For each of `n` commands, how far either side of its midpoint it may have taken effect: half
/// its round trip when it was late, else 0 (its midpoint is its time; empty when the brick
/// applied the schedule itself).
fn unsure_commands_s(round_trips_s: &[f64], n: usize) -> Vec<f64> {
    match late_bound_s(round_trips_s, n) {
        Some(bound) => round_trips_s
            .iter()
            .map(|&rt| if rt > bound { rt / 2.0 } else { 0.0 })
            .collect(),
        None => Vec::new(),
    }
}

/// Identifies the motor of `capture` (taken with [`capture_identify`]); `config_motor` gives the
/// PWM mapping and the assumptions (inertia and Kt/Kb).
pub fn identify(capture: &MotorCapture, config_motor: &DcMotorParams) -> DcReport {
    identify_with(capture, config_motor, None)
}

/// [`identify`], and with `added` this capture is the run with a known inertia added to the
/// shaft: combined with the bare run's fit it measures J, and the constants are the bare shaft's.
pub fn identify_with(
    capture: &MotorCapture,
    config_motor: &DcMotorParams,
    added: Option<&AddedInertia>,
) -> DcReport {
    let t: Vec<f64> = if capture.read_mid_s.len() == capture.records.len() {
        capture.read_mid_s.clone()
    } else {
        capture.records.iter().map(|r| r.t_s).collect()
    };
    let angle: Vec<f64> = capture.records.iter().map(|r| r.rotation_deg).collect();
    let on_time = on_time_reads(&capture.read_round_trip_s, t.len());
    let late_reads = on_time.iter().filter(|&&k| !k).count();
    let keep = |v: &[f64]| -> Vec<f64> {
        v.iter()
            .zip(&on_time)
            .filter_map(|(x, &k)| k.then_some(*x))
            .collect()
    };
    let (period_ms, _) = analysis::period_stats_ms(&t);
    let (t, angle) = (keep(&t), keep(&angle));
    let steps: Vec<DriveStep> = if capture.command_mid_s.len() == capture.steps.len() {
        capture
            .steps
            .iter()
            .zip(&capture.command_mid_s)
            .map(|(s, &t_s)| DriveStep { t_s, ..*s })
            .collect()
    } else {
        capture.steps.clone()
    };
    let max_voltage_v = config_motor.max_voltage_v(f64::from(capture.battery_mv));
    let mut assumptions = DcAssumptions {
        inertia_kg_m2: config_motor.inertia_kg_m2,
        torque_per_back_emf: config_motor.torque_constant_n_m_a / config_motor.back_emf_v_s_rad,
        gear_ratio: config_motor.gear_ratio,
        inertia_from: "config",
    };
    let by_differences = |f: fn(&MotorRecord) -> f64| {
        analysis::max_abs(&capture.records.iter().map(f).collect::<Vec<_>>())
    };
    let mut report = DcReport {
        battery_mv: capture.battery_mv,
        max_voltage_v,
        assumptions,
        fit: None,
        identified: None,
        error: None,
        error_hint: None,
        warnings: Vec::new(),
        late_reads,
        saturations: Saturations {
            max_velocity_deg_s: by_differences(|r| r.velocity_deg_s),
            max_accel_deg_s2: by_differences(|r| r.accel_deg_s2),
            fitted_speed_deg_s: f64::NAN,
            fitted_max_accel_deg_s2: f64::NAN,
        },
        measured: None,
        inertia_run: None,
        motor_inertia_kg_m2: None,
        rests_on: Vec::new(),
        not_measurable: NOT_MEASURABLE.to_string(),
    };
    let unsure = unsure_commands_s(&capture.command_round_trip_s, steps.len());
    let Some(fit) = dc_motor::fit_dc(&t, &angle, &steps, &unsure, max_voltage_v) else {
        report.error = Some(format!(
            "no DC fit: {} samples, {} commands, {:.2} V at full power on {} mV (a record needs at least 8 samples, a driven step and a battery above about 0.6 V)",
            t.len(),
            capture.steps.len(),
            max_voltage_v,
            capture.battery_mv
        ));
        return report;
    };
    if fit.drive_time_constant_s * 1000.0 < 1.5 * period_ms {
        report.warnings.push(super::Warning::new(format!(
            "the driven time constant ({:.1} ms) is shorter than 1.5 sampling periods ({:.1} ms): \
             the resistance, which only it separates from the back-EMF, is not measured. It assumes \
             an inertia of {:.3e} kg m^2 (robot.motor_inertia_kg_m2 through the gears plus the wheel); \
             if your motor's is larger, set it and test again",
            fit.drive_time_constant_s * 1000.0,
            period_ms,
            config_motor.inertia_kg_m2
        )));
    }
    if fit.model_rms_pct > 5.0 {
        report.warnings.push(super::Warning::new(format!(
            "the steady speeds and the time constants cannot both fit: the steady speeds stray {:.1} % \
             from the fitted model's (and {:.1} % from a straight line through 0 in the voltage); \
             the motor is not the linear DC motor of the model (a load, a stall, or a wheel touching the floor?)",
            fit.model_rms_pct, fit.steady_rms_pct
        )));
    }
    let full_speed_deg_s =
        fit.speed_per_volt_rad_s_v * max_voltage_v * 180.0 / std::f64::consts::PI;
    report.saturations.fitted_speed_deg_s = full_speed_deg_s;
    report.saturations.fitted_max_accel_deg_s2 = full_speed_deg_s / fit.drive_time_constant_s;
    report.measured = Some(DcMeasured::of(&fit));
    let mut numbers = DcNumbers::from(&fit);
    if let Some(added) = added {
        match dc_motor::inertia_from_runs(&added.bare, &numbers, added.added_inertia_kg_m2) {
            Ok(run) => {
                let gap = |a: f64, b: f64| 100.0 * (a / b - 1.0);
                let ratios = gap(run.coast_ratio, run.drive_ratio);
                if ratios.abs() > 5.0 {
                    report.warnings.push(super::Warning::new(format!(
                        "the two runs disagree about J: the coast-downs say {:.3e} kg m^2 (tau_c2/tau_c1 = {:.3}), \
                         the driven responses {:.3e} (tau_d2/tau_d1 = {:.3}), {ratios:+.1} % apart; the added \
                         inertia ({:.3e} kg m^2) or the motor changed between the runs (did the load slip, or rub?)",
                        run.coast_inertia_kg_m2,
                        run.coast_ratio,
                        run.inertia_kg_m2,
                        run.drive_ratio,
                        run.added_inertia_kg_m2
                    )));
                }
                let g = gap(
                    numbers.speed_per_volt_rad_s_v,
                    added.bare.speed_per_volt_rad_s_v,
                );
                if g.abs() > 3.0 {
                    report.warnings.push(super::Warning::new(format!(
                        "the steady speed per volt changed by {g:+.1} % between the runs, though an added \
                         inertia does not change it: the load brakes the shaft, or the battery's level \
                         changed more than its reading says"
                    )));
                }
                assumptions.inertia_kg_m2 = run.inertia_kg_m2;
                assumptions.inertia_from = "added-inertia run";
                let n = assumptions.gear_ratio;
                let rotor = (run.inertia_kg_m2 - added.wheel_inertia_kg_m2) / (n * n);
                if rotor > 0.0 {
                    report.motor_inertia_kg_m2 = Some(rotor);
                } else {
                    report.warnings.push(super::Warning::new(format!(
                        "the measured inertia ({:.3e} kg m^2) is no more than the file's wheel ({:.3e}): \
                         no rotor inertia is left for robot.motor_inertia_kg_m2 (both runs must be with the wheel on, off the floor)",
                        run.inertia_kg_m2, added.wheel_inertia_kg_m2
                    )));
                }
                numbers = added.bare;
                report.inertia_run = Some(run);
            }
            Err(e) => {
                if matches!(e, dc_motor::DcIdentifyError::NoLoad { .. }) {
                    report.error_hint = Some(super::Hint::AddBenchLoad);
                }
                report.error = Some(format!("the added-inertia run gives no inertia: {e}"));
                report.fit = Some(fit);
                return report;
            }
        }
    }
    report.assumptions = assumptions;
    match dc_motor::identify_numbers(&numbers, &assumptions) {
        Ok(id) => {
            let j: &[&'static str] = if report.inertia_run.is_some() {
                &[]
            } else {
                &["J"]
            };
            let with = |extra: &[&'static str]| [j, extra].concat();
            report.rests_on = vec![
                RestsOn {
                    key: "back_emf_v_s_rad",
                    value: id.back_emf_v_s_rad,
                    assumptions: Vec::new(),
                },
                RestsOn {
                    key: "torque_constant_n_m_a",
                    value: id.torque_constant_n_m_a,
                    assumptions: vec!["Kt/Kb"],
                },
                RestsOn {
                    key: "motor_resistance_ohm",
                    value: id.motor_resistance_ohm,
                    assumptions: with(&["Kt/Kb"]),
                },
                RestsOn {
                    key: "friction_body_motor",
                    value: id.friction_body_motor,
                    assumptions: with(&[]),
                },
            ];
            if let Some(rotor) = report.motor_inertia_kg_m2 {
                report.rests_on.push(RestsOn {
                    key: "motor_inertia_kg_m2",
                    value: rotor,
                    assumptions: vec!["Jw"],
                });
            }
            report.identified = Some(id);
        }
        Err(e) => report.error = Some(e.to_string()),
    }
    report.fit = Some(fit);
    report
}

/// A schedule of commands on one port, sampled at a period.
/// Faster than an NXT motor turns unloaded at full power on a fresh battery (about 1,000 deg/s
/// at 9 V, 1,200 deg/s at 10.5 V), deg/s: what a segment's tacho limit allows for.
pub const SEGMENT_LIMIT_SPEED_DEG_S: f64 = 1250.0;

/// Slack on a segment's length in its tacho limit (link latency, the firmware's frame).
pub const SEGMENT_LIMIT_SLACK: f64 = 1.25;

/// The tacho limit a host-driven segment at `power_pct` lasting `segment_s` is sent with: more
/// than the motor can turn in it (so the limit never cuts a segment short), but bounded, so the
/// brick itself stops the motor within about one segment when the host goes silent (a dead link,
/// `kill -9`). Never 0, which would mean "run forever".
pub fn segment_tacho_limit_deg(power_pct: i8, segment_s: f64) -> u32 {
    let share = f64::from(power_pct.unsigned_abs()) / 100.0;
    let deg = SEGMENT_LIMIT_SPEED_DEG_S * share * segment_s.max(0.0) * SEGMENT_LIMIT_SLACK;
    deg.ceil().clamp(90.0, 1.0e6) as u32
}

struct Plan<'a> {
    port: u8,
    period_s: f64,
    duration_s: f64,
    schedule: &'a [(f64, Drive)],
}

fn capture_plan(
    brick: &mut Brick,
    clock: &dyn Clock,
    plan: &Plan,
    stop: &AtomicBool,
    on_record: &mut dyn FnMut(&MotorRecord) -> std::io::Result<()>,
) -> Result<MotorCapture, CaptureError> {
    let port = plan.port;
    let mut brick = MotorGuard::with_clock(brick, &[port], clock);
    // The battery the motor runs on (the PWM is a share of it), read before the clock starts.
    let battery_mv = brick
        .get_battery_level_mv()
        .map_err(|source| CaptureError::Link {
            samples: 0,
            at_s: 0.0,
            source,
        })?;
    let mut out = MotorCapture {
        battery_mv,
        ..MotorCapture::default()
    };
    let t0 = clock.now_s();
    let fail = |out: &MotorCapture, source| CaptureError::Link {
        samples: out.records.len(),
        at_s: clock.now_s() - t0,
        source,
    };
    brick
        .reset_motor_position(port, false)
        .map_err(|e| fail(&out, e))?;
    let schedule = plan.schedule;
    let mut next_segment = 0;
    let mut power = 0i8;
    let samples = (plan.duration_s / plan.period_s).round() as usize + 1;
    for k in 0..samples {
        if stop.load(Ordering::Relaxed) {
            return Err(CaptureError::Interrupted {
                samples: out.records.len(),
                at_s: clock.now_s() - t0,
            });
        }
        let due = k as f64 * plan.period_s;
        clock.sleep_until_s(t0 + due);
        while next_segment < schedule.len() && schedule[next_segment].0 <= due + 1e-9 {
            let drive = schedule[next_segment].1;
            let segment_s = schedule
                .get(next_segment + 1)
                .map_or(plan.duration_s, |next| next.0)
                - schedule[next_segment].0;
            // Power 0 with the brake on is the seed's "stopped"; the guard coasts at the end.
            let settings = match drive {
                Drive::Power(p) => {
                    power = p.round().clamp(-100.0, 100.0) as i8;
                    OutputSettings {
                        tacho_limit_deg: segment_tacho_limit_deg(power, segment_s),
                        ..OutputSettings::run(port, power)
                    }
                }
                Drive::Brake => {
                    power = 0;
                    OutputSettings::brake(port)
                }
                Drive::Coast => {
                    power = 0;
                    OutputSettings::coast(port)
                }
            };
            let sent_at = clock.now_s() - t0;
            brick
                .set_output_state(&settings)
                .map_err(|e| fail(&out, e))?;
            let replied_at = clock.now_s() - t0;
            out.steps.push(DriveStep {
                t_s: sent_at,
                drive,
            });
            out.command_mid_s.push((sent_at + replied_at) / 2.0);
            out.command_round_trip_s.push(replied_at - sent_at);
            next_segment += 1;
        }
        let t = clock.now_s() - t0;
        let state = brick.get_output_state(port).map_err(|e| fail(&out, e))?;
        let replied_at = clock.now_s() - t0;
        out.read_mid_s.push((t + replied_at) / 2.0);
        out.read_round_trip_s.push(replied_at - t);
        let rotation = f64::from(state.rotation_count_deg);
        let record = next_record(&out.records, t, rotation, power);
        on_record(&record).map_err(|source| CaptureError::Record {
            samples: out.records.len(),
            source,
        })?;
        out.records.push(record);
    }
    Ok(out)
}

/// A capture from a log of `(t_s, rotation_deg)` pairs taken on the brick itself, which applied
/// the schedule at its exact times: differences as [`capture`] computes them.
pub fn from_log(log: &[(f64, f64)], options: &MotorTestOptions) -> MotorCapture {
    let schedule = options.schedule();
    let mut out = MotorCapture {
        records: Vec::with_capacity(log.len()),
        steps: schedule
            .iter()
            .map(|&(t_s, p)| DriveStep {
                t_s,
                drive: Drive::Power(f64::from(p)),
            })
            .collect(),
        ..MotorCapture::default()
    };
    for &(t, rotation) in log {
        let power = schedule
            .iter()
            .rev()
            .find(|(start, _)| *start <= t)
            .map_or(0, |s| s.1);
        let record = next_record(&out.records, t, rotation, power);
        out.records.push(record);
    }
    out
}

/// A DC identification capture from a log of `(t_s, rotation_deg)` pairs the brick took itself
/// while it applied `options`' schedule: each command acts at the first reading at or after its
/// time (the program changes the output there), and the battery level is `battery_mv`.
pub fn from_dc_log(log: &[(f64, f64)], options: &IdentifyOptions, battery_mv: u16) -> MotorCapture {
    let schedule = options.schedule();
    let mut out = MotorCapture {
        records: Vec::with_capacity(log.len()),
        battery_mv,
        ..MotorCapture::default()
    };
    for &(t_s, drive) in &schedule {
        if let Some(&(at, _)) = log.iter().find(|(t, _)| *t >= t_s - 1e-9) {
            out.steps.push(DriveStep { t_s: at, drive });
        }
    }
    for &(t, rotation) in log {
        let power = match out.steps.iter().rev().find(|s| s.t_s <= t) {
            Some(DriveStep {
                drive: Drive::Power(p),
                ..
            }) => p.round().clamp(-100.0, 100.0) as i8,
            _ => 0,
        };
        let record = next_record(&out.records, t, rotation, power);
        out.records.push(record);
    }
    out
}

/// The record after `previous`: velocity and acceleration by first and second differences over
/// the real timestamps (0 until there are enough samples).
fn next_record(previous: &[MotorRecord], t_s: f64, rotation_deg: f64, power: i8) -> MotorRecord {
    let (velocity, accel) = match previous.last() {
        Some(prev) if t_s > prev.t_s => {
            let v = (rotation_deg - prev.rotation_deg) / (t_s - prev.t_s);
            (v, (v - prev.velocity_deg_s) / (t_s - prev.t_s))
        }
        _ => (0.0, 0.0),
    };
    MotorRecord {
        t_s,
        rotation_deg,
        velocity_deg_s: velocity,
        accel_deg_s2: if previous.len() >= 2 { accel } else { 0.0 },
        power,
    }
}

/// Analyses a capture: differences and maxima, the first-order fit, the timing achieved.
pub fn analyse(capture: &MotorCapture, options: &MotorTestOptions) -> MotorTestReport {
    let t: Vec<f64> = capture.records.iter().map(|r| r.t_s).collect();
    let angle: Vec<f64> = capture.records.iter().map(|r| r.rotation_deg).collect();
    let v: Vec<f64> = capture.records.iter().map(|r| r.velocity_deg_s).collect();
    let a: Vec<f64> = capture.records.iter().map(|r| r.accel_deg_s2).collect();
    let (period_ms_mean, period_ms_jitter) = analysis::period_stats_ms(&t);
    // The commands carry their power, so the fitted speed is the speed at power 100.
    let fit = analysis::fit_first_order(&t, &angle, &capture.steps).unwrap_or(MotorFit {
        speed_deg_s: f64::NAN,
        time_constant_s: f64::NAN,
        rms_residual_deg: f64::NAN,
    });
    let mut warnings = Vec::new();
    let wanted_ms = options.period_s * 1000.0;
    if period_ms_mean > wanted_ms * 1.1 {
        warnings.push(super::Warning::with_hint(
            format!(
                "the link could not keep {wanted_ms:.0} ms: the mean period was \
                 {period_ms_mean:.1} ms (Bluetooth takes about 30 ms a command); velocities use \
                 the real timestamps"
            ),
            super::Hint::UseUsbOrOnBrick,
        ));
    }
    if period_ms_jitter > wanted_ms * 0.2 {
        warnings.push(super::Warning::new(format!(
            "the sample timing jittered by {period_ms_jitter:.1} ms; differences amplify it, trust the fit"
        )));
    }
    MotorTestReport {
        samples: capture.records.len(),
        period_ms_mean,
        period_ms_jitter,
        max_velocity_deg_s: analysis::max_abs(&v),
        max_accel_deg_s2: analysis::max_abs(&a),
        fitted_speed_deg_s: fit.speed_deg_s,
        fitted_time_constant_s: fit.time_constant_s,
        fitted_max_accel_deg_s2: fit.max_accel_deg_s2(),
        fit_rms_residual_deg: fit.rms_residual_deg,
        warnings,
    }
}
