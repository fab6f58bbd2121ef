//! `run --brick`: the controller on a brick, recorded as it runs.
//!
//! Two ways: start the deployed program and stream its telemetry (motor rotation counts, the raw
//! gyro, battery, program state, and the phase the program reports in its response mailbox:
//! [`crate::control::deployed::PHASE_MAILBOX`]) over direct commands; or `--host-loop`, where the host computes
//! the seed's control law each period (like Simulink's external mode): GET INPUT VALUES for the
//! gyro, GET OUTPUT STATE for both motors, then SET OUTPUT STATE (no reply) for both. Whatever
//! ends the run (its duration, Ctrl-C, a link fault, a panic), the program and the motors are
//! stopped and the records kept.

use crate::analysis;
use crate::config::Config;
use crate::control::deployed::{Phase, ProgramSettings, SeedController, PHASE_MAILBOX};
use crate::model::Gains;
use crate::nxc::flight::FlightSummary;
use crate::nxt::brick::Brick;
use crate::nxt::clock::Clock;
use crate::nxt::protocol::{BrickStatus, OutputSettings};
use crate::virtual_brick::{Firmware, ProgramEnd, RobotWorldState};
use crate::workflows::calibrate::{calibrate, CalibrateError, CalibrateOptions};
use crate::workflows::gains::ChosenGains;
use crate::workflows::{CaptureError, MotorGuard};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

/// What runs.
#[derive(Debug, Clone, PartialEq)]
pub enum Mode {
    /// The host runs the seed's law with these gains.
    HostLoop(Gains),
    /// The program of this name, already on the brick (see `nxtbal deploy`).
    Program(String),
}

/// How to run.
#[derive(Debug, Clone, PartialEq)]
pub struct BrickRunOptions {
    /// What runs.
    pub mode: Mode,
    /// How long, s.
    pub duration_s: f64,
    /// Loop (host loop) or telemetry (program) period, s.
    pub period_s: f64,
    /// Gyro port, 0..=3.
    pub gyro_port: u8,
    /// The two motor ports, 0..=2.
    pub motor_ports: [u8; 2],
    /// Wheel diameter, mm (for the seed's deg2m).
    pub wheel_diameter_mm: f64,
    /// The program's settings (EMA weight, power gain, motor sign).
    pub program: crate::config::Deploy,
}

/// One telemetry record, as written to `run.csv`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BrickSample {
    /// Time since the start, s.
    pub t_s: f64,
    /// First motor's rotation count, deg.
    pub rotation_a_deg: i32,
    /// Second motor's rotation count, deg.
    pub rotation_b_deg: i32,
    /// Raw gyro, counts.
    pub gyro_raw: u16,
    /// Battery, mV (read once a second; the last reading otherwise).
    pub battery_mv: u16,
    /// Power set (host loop) or reported by the first motor (program), %.
    pub power: i32,
    /// `host-loop`, the running program's name (escaped: [`crate::nxt::brick::printable`]), or
    /// `stopped`.
    pub program_state: String,
    /// The phase the program last reported (`calibrating`, `balancing`, `fallen`; the host loop:
    /// `balancing`, after the host's calibration); empty while it has reported none (a program
    /// deployed by an older nxtbal never does).
    pub phase: Option<Phase>,
    /// The calibration attempts it last reported (the one under way included).
    pub calibration_attempts: Option<u32>,
    /// Power set (host loop) or reported by the second motor (program), % (the last column, so
    /// the older columns keep their places).
    pub power_b: i32,
}

/// The timing achieved.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BrickRunReport {
    /// Records taken.
    pub samples: usize,
    /// Period asked for, ms.
    pub period_ms: f64,
    /// Mean period achieved, ms.
    pub period_ms_mean: f64,
    /// Its standard deviation, ms.
    pub period_ms_jitter: f64,
    /// The longest period, ms.
    pub period_ms_max: f64,
    /// The tolerance the mean is held to: 10 % of the period, at least 1 ms.
    pub period_tolerance_ms: f64,
    /// Whether the mean period stayed within the tolerance.
    pub within_tolerance: bool,
    /// Whether the program ended by itself (program mode).
    pub program_ended: bool,
    /// The phase at the end, as the program last reported it (None: it reported none).
    pub phase: Option<Phase>,
    /// The calibration attempts it last reported.
    pub calibration_attempts: Option<u32>,
}

impl BrickRunReport {
    /// Whether the program never left its calibration: it still calibrated when the run ended
    /// (or it ended while calibrating). A program that reports no phase is not judged.
    pub fn never_balanced(&self) -> bool {
        self.phase == Some(Phase::Calibrating)
    }
}

/// Reads the phase messages waiting in the program's response mailbox (at most a few: the
/// program writes one when its phase or calibration attempt changes) and returns the last.
/// An empty mailbox, or no program running, is no message.
fn read_phase(brick: &mut Brick) -> Result<Option<(Phase, u32)>, crate::nxt::brick::BrickError> {
    let mut last = None;
    // The firmware keeps 5 messages per mailbox.
    for _ in 0..5 {
        match brick.message_read(PHASE_MAILBOX, 0, true) {
            Ok(reply) => {
                if let Some(p) = Phase::parse_message(&reply.message) {
                    last = Some(p);
                }
            }
            Err(e)
                if matches!(
                    e.status(),
                    Some(BrickStatus::EmptyMailbox | BrickStatus::NoActiveProgram)
                ) =>
            {
                break
            }
            Err(e) => return Err(e),
        }
    }
    Ok(last)
}

/// Runs on the brick. The motors (and the program) are stopped on every way out.
pub fn run_on_brick(
    brick: &mut Brick,
    clock: &dyn Clock,
    options: &BrickRunOptions,
    stop: &AtomicBool,
    on_sample: &mut dyn FnMut(&BrickSample) -> std::io::Result<()>,
) -> Result<BrickRunReport, CaptureError> {
    let [pa, pb] = options.motor_ports;
    let mut phase: Option<(Phase, u32)> = None;
    let mut controller = match &options.mode {
        Mode::HostLoop(gains) => {
            // HTWay's calibration first, with the robot held still.
            let cal = calibrate(
                brick,
                clock,
                &CalibrateOptions {
                    port: options.gyro_port,
                    ..CalibrateOptions::default()
                },
                stop,
            )
            .map_err(|e| match e {
                CalibrateError::Capture(c) => c,
                other => CaptureError::Calibration(other.to_string()),
            })?;
            phase = Some((Phase::Balancing, cal.attempts as u32));
            let settings =
                ProgramSettings::from_deploy(&options.program, options.wheel_diameter_mm);
            Some(SeedController::new(*gains, &settings, cal.offset_counts))
        }
        Mode::Program(_) => None,
    };
    // A program may drive any port (a deployed program's ports need not be the wheel ports
    // named here): the guard stops all three after it. The host loop drives the two it names.
    let guarded: &[u8] = match options.mode {
        Mode::Program(_) => &[0, 1, 2],
        Mode::HostLoop(_) => &[pa, pb],
    };
    let mut guard = RunGuard {
        brick: MotorGuard::with_clock(brick, guarded, clock),
        program: matches!(options.mode, Mode::Program(_)),
    };
    let t0 = clock.now_s();
    let mut times = Vec::new();
    let mut samples = 0usize;
    let fail = |samples: usize, source| CaptureError::Link {
        samples,
        at_s: clock.now_s() - t0,
        source,
    };
    if let Mode::Program(name) = &options.mode {
        guard.brick.start_program(name).map_err(|e| fail(0, e))?;
    }
    let mut battery_mv = guard.brick.get_battery_level_mv().map_err(|e| fail(0, e))?;
    let mut last_battery_s = 0.0;
    let mut program_ended = false;
    let mut k = 0u64;
    loop {
        let due = k as f64 * options.period_s;
        if due > options.duration_s {
            break;
        }
        if stop.load(Ordering::Relaxed) {
            return Err(CaptureError::Interrupted {
                samples,
                at_s: clock.now_s() - t0,
            });
        }
        clock.sleep_until_s(t0 + due);
        let t = clock.now_s() - t0;
        times.push(t);
        let b = &mut *guard.brick;
        let gyro = b
            .get_input_values(options.gyro_port)
            .map_err(|e| fail(samples, e))?;
        let a = b.get_output_state(pa).map_err(|e| fail(samples, e))?;
        let c = b.get_output_state(pb).map_err(|e| fail(samples, e))?;
        if t - last_battery_s >= 1.0 {
            battery_mv = b.get_battery_level_mv().map_err(|e| fail(samples, e))?;
            last_battery_s = t;
        }
        let (power, power_b, state) = match controller.as_mut() {
            Some(ctl) => {
                let mean = (i64::from(a.rotation_count_deg) + i64::from(c.rotation_count_deg)) / 2;
                let dt = times
                    .len()
                    .checked_sub(2)
                    .map_or(options.period_s, |i| t - times[i]);
                let out = ctl.step(gyro.raw_adc, mean, dt);
                let p = out.power.clamp(-100, 100) as i8;
                // Each command carries a tacho limit of about one period's travel (at least
                // 90 deg), so the brick itself stops the wheels if no next command comes (a dead
                // link, `kill -9`). The virtual brick takes each limit from the position at the
                // command; firmware 1.29 adds back-to-back limits up (docs/design.md).
                let limit =
                    crate::workflows::motor_test::segment_tacho_limit_deg(p, options.period_s);
                for port in [pa, pb] {
                    b.set_output_state_no_reply(&OutputSettings {
                        tacho_limit_deg: limit,
                        ..OutputSettings::run(port, p)
                    })
                    .map_err(|e| fail(samples, e))?;
                }
                (out.power, out.power, "host-loop".to_string())
            }
            None => {
                let state = match b.current_program_name() {
                    // The brick's text, escaped before the status line or run.csv shows it.
                    Ok(Some(name)) => crate::nxt::brick::printable(&name),
                    Ok(None) => {
                        program_ended = true;
                        "stopped".into()
                    }
                    Err(e) if e.status() == Some(BrickStatus::NoActiveProgram) => {
                        program_ended = true;
                        "stopped".into()
                    }
                    Err(e) => return Err(fail(samples, e)),
                };
                if !program_ended && let Some(p) = read_phase(b).map_err(|e| fail(samples, e))? {
                    phase = Some(p);
                }
                (i32::from(a.power_pct), i32::from(c.power_pct), state)
            }
        };
        let sample = BrickSample {
            t_s: t,
            rotation_a_deg: a.rotation_count_deg,
            rotation_b_deg: c.rotation_count_deg,
            gyro_raw: gyro.raw_adc,
            battery_mv,
            power,
            program_state: state,
            phase: phase.map(|p| p.0),
            calibration_attempts: phase.map(|p| p.1),
            power_b,
        };
        on_sample(&sample).map_err(|source| CaptureError::Record { samples, source })?;
        samples += 1;
        k += 1;
        if program_ended {
            break;
        }
    }
    let (mean, jitter) = analysis::period_stats_ms(&times);
    let max = times
        .windows(2)
        .map(|w| (w[1] - w[0]) * 1000.0)
        .fold(0.0, f64::max);
    let period_ms = options.period_s * 1000.0;
    let tolerance = (0.1 * period_ms).max(1.0);
    Ok(BrickRunReport {
        samples,
        period_ms,
        period_ms_mean: mean,
        period_ms_jitter: jitter,
        period_ms_max: max,
        period_tolerance_ms: tolerance,
        within_tolerance: (mean - period_ms).abs() <= tolerance,
        program_ended,
        phase: phase.map(|p| p.0),
        calibration_attempts: phase.map(|p| p.1),
    })
}

/// Stops the program (if one was started) and then the motors, on every way out.
struct RunGuard<'a> {
    brick: MotorGuard<'a>,
    program: bool,
}

impl Drop for RunGuard<'_> {
    fn drop(&mut self) {
        if self.program {
            // 0xEC (no program running) is fine: it ended by itself.
            let _ = self.brick.stop_program();
        }
    }
}

/// How a balancing program did, in the terms of `run --sim`'s report.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BalanceReport {
    /// Whether the robot stayed up the whole run.
    pub stayed_up: bool,
    /// When it fell, s after the program started balancing (the release).
    pub fell_at_s: Option<f64>,
    /// RMS pitch while balancing, deg.
    pub rms_pitch_deg: f64,
    /// The largest |power| the wheels were driven at, %.
    pub max_power: i32,
    /// The loop period the program achieved, ms (None when the brick cannot tell).
    pub achieved_loop_period_ms: Option<f64>,
    /// Where the figures come from: `flight` (the program's flight record), `robot world` (the
    /// virtual brick's true robot) or
    /// `telemetry` (estimated from the records: the gyro integrated from its reading at rest,
    /// less its least-squares line, so the wobble and not a lean; the fall from the program's
    /// own stop after its motors stayed at full power).
    pub source: &'static str,
}

/// Downloads and decodes the flight record the program left on the brick (after it stopped:
/// the firmware closes its files when a program ends). None when there is none (recorder off,
/// no room, or a program from an older nxtbal); Err when it cannot be read.
pub fn pull_flight(
    brick: &mut Brick,
) -> Result<Option<(Vec<u8>, crate::nxc::flight::FlightLog)>, String> {
    let name = crate::config::FLIGHT_FILE;
    match brick.download(name, &mut |_, _| {}) {
        Ok(bytes) => match crate::nxc::flight::decode(&bytes) {
            Ok(log) => Ok(Some((bytes, log))),
            Err(crate::nxc::flight::FlightError::Empty) => Ok(None),
            Err(e) => Err(format!("{name}: {e}")),
        },
        Err(e) if e.status() == Some(BrickStatus::FileNotFound) => Ok(None),
        Err(e) => Err(format!("downloading {name}: {e}")),
    }
}

/// The report of a program run from its flight record (`report_source` "flight"): the program's
/// own pitch estimate, the loop period from its ticks, its power and phase.
pub fn flight_report(summary: &crate::nxc::flight::FlightSummary) -> BalanceReport {
    BalanceReport {
        stayed_up: summary.fell_at_s.is_none(),
        fell_at_s: summary.fell_at_s,
        rms_pitch_deg: summary.rms_pitch_deg,
        max_power: summary.max_power,
        achieved_loop_period_ms: Some(summary.loop_period_ms),
        source: "flight",
    }
}

/// The report of a program run from its records, or from the virtual brick's robot world
/// when the brick stands in one.
pub fn balance_report(
    samples: &[BrickSample],
    report: &BrickRunReport,
    counts_per_deg_s: f64,
    world: Option<crate::virtual_brick::RobotWorldState>,
) -> BalanceReport {
    let max_power = samples.iter().map(|s| s.power.abs()).max().unwrap_or(0);
    if let Some(w) = world {
        let fell_at_s = match (w.released_at_s, w.fell_at_s) {
            (Some(r), Some(f)) => Some(f - r),
            _ => None,
        };
        return BalanceReport {
            stayed_up: w.released_at_s.is_some() && fell_at_s.is_none(),
            fell_at_s,
            rms_pitch_deg: w.rms_pitch_deg,
            max_power: w.max_power.max(max_power),
            achieved_loop_period_ms: w.loop_period_ms,
            source: "robot world",
        };
    }
    // The records while the program ran (the firmware resets the outputs when it ends).
    let running = samples
        .iter()
        .position(|s| s.program_state == "stopped")
        .map_or(samples, |k| &samples[..k]);
    // Released when the program first drives the wheels; the gyro's reading at rest before.
    let release = running.iter().position(|s| s.power != 0);
    let scale = if counts_per_deg_s > 0.0 {
        counts_per_deg_s
    } else {
        1.0
    };
    let (rms, fell) = match release {
        None => (0.0, None),
        Some(i) => {
            let rest = &running[..i.max(1)];
            let offset =
                rest.iter().map(|s| f64::from(s.gyro_raw)).sum::<f64>() / rest.len() as f64;
            // The pitch integrated from the records, less its least-squares line: the gyro's
            // offset error and drift integrate into a ramp, and a robot that balances keeps no
            // lean for long, so what is left is its wobble.
            let mut pitch = 0.0;
            let mut trace = Vec::with_capacity(running.len() - i);
            for w in running[i..].windows(2) {
                pitch += (f64::from(w[0].gyro_raw) - offset) / scale * (w[1].t_s - w[0].t_s);
                trace.push((w[1].t_s, pitch));
            }
            let n = trace.len();
            let sum_sq = if n >= 2 {
                let nf = n as f64;
                let mt = trace.iter().map(|p| p.0).sum::<f64>() / nf;
                let mp = trace.iter().map(|p| p.1).sum::<f64>() / nf;
                let stt = trace.iter().map(|p| (p.0 - mt).powi(2)).sum::<f64>();
                let stp = trace.iter().map(|p| (p.0 - mt) * (p.1 - mp)).sum::<f64>();
                let slope = if stt > 0.0 { stp / stt } else { 0.0 };
                trace
                    .iter()
                    .map(|p| (p.1 - mp - slope * (p.0 - mt)).powi(2))
                    .sum::<f64>()
            } else {
                0.0
            };
            // A program that stopped itself fell when its power reached ±100 for the last time
            // (the start of its final run at full power).
            let fell = report.program_ended.then(|| {
                let run = &running[i..];
                let at = match run.iter().rposition(|s| s.power.abs() < 100) {
                    Some(k) if k + 1 < run.len() => run[k + 1].t_s,
                    Some(_) => run.last().map_or(0.0, |s| s.t_s),
                    None => run[0].t_s,
                };
                at - running[i].t_s
            });
            ((sum_sq / n.max(1) as f64).sqrt(), fell)
        }
    };
    BalanceReport {
        stayed_up: release.is_some() && fell.is_none(),
        fell_at_s: fell,
        rms_pitch_deg: rms,
        max_power,
        achieved_loop_period_ms: None,
        source: "telemetry",
    }
}

/// What a run on a brick is asked to do: its options, and what it takes from the config.
#[derive(Debug, Clone, PartialEq)]
pub struct BrickRunPlan {
    /// How to run.
    pub options: BrickRunOptions,
    /// Where the program's flight record is written as CSV when the run ends (None: it is not
    /// pulled).
    pub flight_csv: Option<PathBuf>,
    /// The gyro's scale, counts per deg/s (the telemetry's pitch estimate).
    pub counts_per_deg_s: f64,
    /// How long the programs run at full power before they stop themselves, ms
    /// (`deploy.fall_time_ms`).
    pub fall_time_ms: u32,
}

impl BrickRunOptions {
    /// The options of `config`'s program (its ports, period and settings) for `mode`: the host
    /// loop runs at `deploy.loop_period_ms`; a program is watched every 20 ms.
    pub fn from_config(config: &Config, mode: Mode, duration_s: f64) -> Result<Self, String> {
        let port = |name: &str, key: &str| {
            crate::workflows::parse_motor_port(name).map_err(|e| format!("deploy.{key}: {e}"))
        };
        let d = &config.deploy;
        Ok(BrickRunOptions {
            period_s: match mode {
                Mode::HostLoop(_) => f64::from(d.loop_period_ms) / 1000.0,
                // Telemetry every 20 ms: fast enough that the gyro integrated from it follows a
                // balancing robot's wobble (at 50 ms the estimate was 6 times the true RMS).
                Mode::Program(_) => 0.02,
            },
            mode,
            duration_s,
            gyro_port: d.gyro_port.saturating_sub(1),
            motor_ports: [
                port(&d.left_motor_port, "left_motor_port")?,
                port(&d.right_motor_port, "right_motor_port")?,
            ],
            wheel_diameter_mm: config.wheel_diameter_mm(),
            program: d.clone(),
        })
    }
}

/// A program's flight record, pulled when its run ended.
#[derive(Debug, Clone, PartialEq)]
pub struct Flight {
    /// Where its CSV was written.
    pub path: PathBuf,
    /// The figures the run's report takes from it.
    pub summary: FlightSummary,
    /// The program's pitch, deg, with its phase, loop by loop (`t_s` from the first loop).
    pub pitch: Vec<(f64, f64, Phase)>,
}

/// Why a run has no flight record.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoFlight {
    /// The brick has none: the recorder was off, or the program is an older nxtbal's.
    #[error("no flight record ({}) on the brick", crate::nxc::flight::FLIGHT_FILE)]
    Absent,
    /// It could not be read or decoded.
    #[error("the flight record could not be read ({0})")]
    Unreadable(String),
    /// Its CSV could not be written.
    #[error("could not write {}: {error}", path.display())]
    Write {
        /// The CSV's path.
        path: PathBuf,
        /// What went wrong.
        error: String,
    },
}

/// Pulls the program's flight record into `path` (CSV, one row per loop) and summarizes it.
pub fn pull_flight_csv(brick: &mut Brick, path: &Path) -> Result<Flight, NoFlight> {
    let log = match pull_flight(brick) {
        Ok(Some((_, log))) => log,
        Ok(None) => return Err(NoFlight::Absent),
        Err(e) => return Err(NoFlight::Unreadable(e)),
    };
    crate::io::write_atomic(path, crate::nxc::flight::to_csv(&log).as_bytes()).map_err(|e| {
        NoFlight::Write {
            path: path.to_path_buf(),
            error: e.to_string(),
        }
    })?;
    let t0 = log.records.first().map_or(0, |r| r.tick_ms);
    let pitch = log
        .records
        .iter()
        .map(|r| {
            (
                f64::from(r.tick_ms.wrapping_sub(t0)) / 1000.0,
                f64::from(r.pitch_deg),
                r.phase,
            )
        })
        .collect();
    let summary = crate::nxc::flight::summarize(&log).ok_or(NoFlight::Absent)?;
    Ok(Flight {
        path: path.to_path_buf(),
        summary,
        pitch,
    })
}

/// A finished run on a brick, judged.
#[derive(Debug, Clone, PartialEq)]
pub struct BrickRun {
    /// Every telemetry record.
    pub samples: Vec<BrickSample>,
    /// The timing achieved and how the program ended.
    pub report: BrickRunReport,
    /// The program's flight record, when it was pulled.
    pub flight: Result<Flight, NoFlight>,
    /// How it balanced: from the flight record, the virtual brick's robot world, or the
    /// telemetry.
    pub balance: BalanceReport,
    /// The in-process virtual brick held the robot on the bench: there was no balance to judge.
    pub bench: bool,
    /// The in-process virtual brick's truth: its robot world, when it stands in one.
    pub world: Option<RobotWorldState>,
    /// How the program ended on the in-process virtual brick, when it faulted or did not load.
    pub fault: Option<String>,
    /// What the run shows, in words.
    pub verdict: String,
    /// Every record read 1023 on the gyro's port: nothing is connected there.
    pub gyro_unconnected: bool,
}

/// Runs `plan` on `brick` ([`run_on_brick`]; `in_process` is the in-process virtual brick, for
/// its truth), then pulls the program's flight record (after the motors stopped, whatever ended
/// the run) and judges the run.
pub fn run(
    plan: &BrickRunPlan,
    brick: &mut Brick,
    clock: &dyn Clock,
    in_process: Option<&Mutex<Firmware>>,
    stop: &AtomicBool,
    on_sample: &mut dyn FnMut(&BrickSample) -> std::io::Result<()>,
) -> Result<BrickRun, CaptureError> {
    let mut samples: Vec<BrickSample> = Vec::new();
    let result = run_on_brick(brick, clock, &plan.options, stop, &mut |s| {
        samples.push(s.clone());
        on_sample(s)
    });
    let flight = match (&plan.options.mode, &plan.flight_csv) {
        (Mode::Program(_), Some(path)) => pull_flight_csv(brick, path),
        _ => Err(NoFlight::Absent),
    };
    let report = result?;
    fn lock(fw: &Mutex<Firmware>) -> std::sync::MutexGuard<'_, Firmware> {
        fw.lock().unwrap_or_else(|e| e.into_inner())
    }
    let world = in_process.and_then(|fw| lock(fw).robot_state());
    let bench = in_process.is_some() && world.is_none();
    let balance = match &flight {
        Ok(f) if !bench => flight_report(&f.summary),
        _ => balance_report(&samples, &report, plan.counts_per_deg_s, world),
    };
    let fault = in_process.and_then(|fw| match lock(fw).last_outcome().map(|o| o.end.clone()) {
        Some(ProgramEnd::Faulted(f)) => Some(f.to_string()),
        Some(ProgramEnd::NotLoaded(e)) => Some(e),
        _ => None,
    });
    Ok(BrickRun {
        verdict: verdict(&samples, &report, plan.fall_time_ms),
        gyro_unconnected: !samples.is_empty() && samples.iter().all(|s| s.gyro_raw == 1023),
        samples,
        report,
        flight,
        balance,
        bench,
        world,
        fault,
    })
}

/// What a run on a brick shows, in words: the brick reports no pitch, so this reads the
/// program's end and the power.
pub fn verdict(samples: &[BrickSample], report: &BrickRunReport, fall_time_ms: u32) -> String {
    let saturated = samples.iter().filter(|s| s.power.abs() >= 100).count();
    let share = 100.0 * saturated as f64 / samples.len().max(1) as f64;
    let timing = if report.within_tolerance {
        String::new()
    } else {
        format!(
            "; the link did not hold the {:.1} ms period (mean {:.1} ms)",
            report.period_ms, report.period_ms_mean
        )
    };
    let end = samples.last().map_or(0.0, |s| s.t_s);
    let attempt = report.calibration_attempts.unwrap_or(0);
    if report.never_balanced() && report.program_ended {
        format!("the program ended while calibrating (attempt {attempt}) after {end:.2} s{timing}")
    } else if report.never_balanced() {
        format!(
            "still calibrating at {end:.1} s (attempt {attempt}): the program never balanced{timing}"
        )
    } else if report.program_ended && report.phase == Some(Phase::Fallen) {
        format!(
            "the program reported a fall and ended by itself after {end:.2} s: its power stayed \
             at full scale longer than {fall_time_ms} ms ({share:.0} % of records at ±100){timing}"
        )
    } else if report.program_ended {
        format!(
            "the program ended by itself after {end:.2} s: the balancing programs stop after \
             {fall_time_ms} ms at full power, so it probably fell ({share:.0} % of records at ±100){timing}"
        )
    } else {
        format!("ran the whole {end:.2} s; power at ±100 in {share:.0} % of records{timing}")
    }
}

/// Why the in-process virtual brick could not be made ready for a result's program.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// Its world could not be set up.
    #[error(transparent)]
    World(#[from] crate::workflows::world::WorldError),
    /// The program could not be built.
    #[error(transparent)]
    Build(#[from] crate::workflows::deploy::BuildError),
    /// It could not be installed (the cause follows in the error's chain).
    #[error("deploying {name} to the in-process virtual brick")]
    Install {
        /// The program's name on the brick.
        name: String,
        /// What went wrong.
        source: Box<crate::nxc::upload::InstallError>,
    },
}

/// Readies the in-process virtual brick (which starts empty) for a run of `chosen`'s program:
/// stands it in the world of `truth` (the `[virtual]` of the config in force, with `push`
/// added), then builds the program on `config` (the result's belief) and installs it as
/// `config.deploy.program`.
pub fn stage_in_process(
    firmware: &Mutex<Firmware>,
    brick: &mut Brick,
    truth: &Config,
    config: &Config,
    chosen: &ChosenGains,
    push: Option<crate::workflows::world::WorldPush>,
) -> Result<(), StageError> {
    {
        let mut fw = firmware.lock().unwrap_or_else(|e| e.into_inner());
        crate::workflows::world::apply(&mut fw, truth, chosen.template, push)?;
    }
    let built = crate::workflows::deploy::build_balancing(
        chosen,
        &crate::nxc::generate::ProgramSpec::from_config(config),
        "nxtbal_run.nxc",
        &crate::io::utc_now_iso(),
    )?;
    let name = &config.deploy.program;
    crate::workflows::deploy::install(
        brick,
        name,
        &built,
        config.deploy.flight_file(),
        &mut |_, _, _| {},
        &mut || None,
    )
    .map_err(|source| StageError::Install {
        name: name.clone(),
        source: Box::new(source),
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_s: f64, gyro_raw: u16, power: i32, state: &str) -> BrickSample {
        BrickSample {
            t_s,
            rotation_a_deg: 0,
            rotation_b_deg: 0,
            gyro_raw,
            battery_mv: 8000,
            power,
            program_state: state.into(),
            phase: None,
            calibration_attempts: None,
            power_b: power,
        }
    }

    fn report(ended: bool) -> BrickRunReport {
        BrickRunReport {
            samples: 0,
            period_ms: 50.0,
            period_ms_mean: 50.0,
            period_ms_jitter: 0.0,
            period_ms_max: 50.0,
            period_tolerance_ms: 5.0,
            within_tolerance: true,
            program_ended: ended,
            phase: None,
            calibration_attempts: None,
        }
    }

    #[test]
    fn the_phase_is_the_last_message_in_the_response_mailbox() {
        let config = crate::config::Config::seed();
        let vb = crate::virtual_brick::VirtualBrick::new(&config.virtual_brick);
        vb.shared()
            .lock()
            .unwrap()
            .flash_mut()
            .put(
                "echo.rxe",
                include_bytes!("../../../tests/vm/fixtures/echo.rxe"),
            )
            .unwrap();
        let mut brick = Brick::new(Box::new(vb));
        assert_eq!(read_phase(&mut brick).unwrap(), None, "no program running");
        brick.start_program("echo.rxe").unwrap();
        assert_eq!(
            read_phase(&mut brick).unwrap(),
            None,
            "nothing reported yet"
        );
        brick
            .message_write(PHASE_MAILBOX, b"calibrating 1")
            .unwrap();
        assert_eq!(
            read_phase(&mut brick).unwrap(),
            Some((Phase::Calibrating, 1))
        );
        // Several waiting (the host fell behind): the last one counts; others are skipped.
        for m in ["calibrating 2", "hello", "balancing 2"] {
            brick.message_write(PHASE_MAILBOX, m.as_bytes()).unwrap();
        }
        assert_eq!(read_phase(&mut brick).unwrap(), Some((Phase::Balancing, 2)));
        assert_eq!(
            read_phase(&mut brick).unwrap(),
            None,
            "the mailbox is drained"
        );
        brick.message_write(PHASE_MAILBOX, b"fallen 2").unwrap();
        assert_eq!(read_phase(&mut brick).unwrap(), Some((Phase::Fallen, 2)));
        let _ = brick.stop_program();
    }

    #[test]
    fn the_telemetry_estimate_integrates_the_gyro_and_dates_the_fall() {
        // Held at rest (600) for 1 s; then released (power 5) with a gyro that reads 10 counts
        // high throughout (an offset error: the integrated pitch is a ramp, no wobble), for
        // 1 s; then full power from 2.0 s until the program stops at 3.0 s (its last record
        // reports power 0: the outputs reset).
        let mut s = Vec::new();
        for k in 0..20 {
            s.push(sample(k as f64 * 0.05, 600, 0, "p.rxe"));
        }
        for k in 20..40 {
            s.push(sample(k as f64 * 0.05, 610, 5, "p.rxe"));
        }
        for k in 40..60 {
            s.push(sample(k as f64 * 0.05, 610, -100, "p.rxe"));
        }
        s.push(sample(3.0, 600, 0, "stopped"));
        let b = balance_report(&s, &report(true), 1.0, None);
        assert_eq!(b.source, "telemetry");
        assert!(!b.stayed_up);
        assert!((b.fell_at_s.unwrap() - 1.0).abs() < 1e-9, "{b:?}");
        assert_eq!(b.max_power, 100);
        assert!(
            b.rms_pitch_deg < 1e-9,
            "a ramp is a lean, not a wobble: {b:?}"
        );
        // A wobble: the gyro alternates ±10 deg/s about its rest reading, so the pitch steps
        // 0.5 deg up and back every record: a square wave of 0.5 deg, RMS 0.25 about its mean.
        let mut w: Vec<BrickSample> = s[..20].to_vec();
        for k in 20..420 {
            let raw = if k % 2 == 0 { 610 } else { 590 };
            w.push(sample(k as f64 * 0.05, raw, 5, "p.rxe"));
        }
        let b = balance_report(&w, &report(false), 1.0, None);
        assert!(b.stayed_up && b.fell_at_s.is_none(), "{b:?}");
        assert!((b.rms_pitch_deg - 0.25).abs() < 0.005, "{b:?}");
        // Twice the counts per deg/s: half the pitch.
        let half = balance_report(&w, &report(false), 2.0, None);
        assert!((half.rms_pitch_deg - 0.125).abs() < 0.003, "{half:?}");
    }
}
