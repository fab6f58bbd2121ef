//! The workflows, as library functions: what each subcommand does, from typed settings (or the
//! config) to a typed result, with no printing: the gain policy ([`gains`]), [`tune`],
//! [`deploy`], [`run`] (on a simulation or a brick), and the bench experiments `motor-test`,
//! `gyro-idle` and `calibrate`.
//!
//! Each bench experiment takes a [`Brick`], a [`Clock`] (the wall clock, or the virtual brick's simulated one), a
//! stop flag (set by Ctrl-C) and a record sink that the caller writes to disk as records arrive.
//! Anything that moves a motor holds a [`MotorGuard`], which stops the motors when it is dropped:
//! at the end, on an error, on a panic, and after a stop request.

pub mod calibrate;
pub mod connect;
pub mod deploy;
pub mod gains;
pub mod gyro_idle;
pub mod motor_test;
pub mod plausible;
pub mod run;
pub mod tune;
pub mod world;

use crate::nxt::brick::{Brick, BrickError};
use crate::nxt::clock::Clock;
use crate::nxt::protocol::{OutputSettings, SensorMode, SensorType};
use std::ops::{Deref, DerefMut};

/// What the user could do next, as data: the CLI words it (`cli::hints`), naming its own
/// commands and flags, so the library never does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hint {
    /// Start over on the NXTway-GS robot file (`nxtbal init --model nxtway`).
    UseNxtwayModel,
    /// Name the sensor port the gyro is on (`--port`).
    GiveSensorPort,
    /// Take a longer gyro record (`--samples`), or, when even the longest cannot show the
    /// drift at this period, a longer period (`--period-ms`); the file's drift is kept.
    LongerGyroRecord {
        /// The readings that would show the drift at this period (None: no count does).
        samples: Option<usize>,
        /// The most readings a record takes.
        max_samples: usize,
    },
    /// The link is too slow for the period asked: use USB, or log on the brick (`--on-brick`).
    UseUsbOrOnBrick,
    /// The added inertia did not show: on the virtual brick, give it one
    /// (`virtual.bench_load_inertia_kg_m2`).
    AddBenchLoad,
    /// The inertia itself needs a second run with a known added inertia
    /// (`--added-inertia-kg-m2`).
    AddedInertiaRun,
}

/// A warning in a workflow's report: what it found, in the library's words, and what the user
/// could do, as data ([`Hint`]; the CLI words it). Serialised as its text alone.
#[derive(Debug, Clone, PartialEq)]
pub struct Warning {
    /// What was found.
    pub text: String,
    /// What to do about it.
    pub hint: Option<Hint>,
}

impl Warning {
    /// A warning with nothing to do about it.
    pub fn new(text: impl Into<String>) -> Warning {
        Warning {
            text: text.into(),
            hint: None,
        }
    }

    /// A warning and what to do about it.
    pub fn with_hint(text: impl Into<String>, hint: Hint) -> Warning {
        Warning {
            text: text.into(),
            hint: Some(hint),
        }
    }
}

impl serde::Serialize for Warning {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.text)
    }
}

/// Why a capture ended early. Whatever was recorded before stays recorded.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// The user asked to stop (Ctrl-C).
    #[error("stopped by the user after {samples} samples ({at_s:.3} s)")]
    Interrupted {
        /// Samples captured.
        samples: usize,
        /// Time of the stop, s.
        at_s: f64,
    },
    /// The link or the brick failed.
    #[error("the link failed after {samples} samples ({at_s:.3} s)")]
    Link {
        /// Samples captured.
        samples: usize,
        /// Time of the failure, s.
        at_s: f64,
        /// What failed.
        #[source]
        source: BrickError,
    },
    /// A record could not be stored.
    #[error("cannot store sample {samples}")]
    Record {
        /// Samples stored before it.
        samples: usize,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The gyro could not be calibrated before the run.
    #[error("cannot start: {0}")]
    Calibration(String),
    /// An analog port read the same rail value every time: nothing is plugged in (1023, pulled
    /// up) or it is shorted (0).
    #[error(
        "nothing seems plugged into S{port}: every reading is {raw} ({readings} readings, no noise); \
         an empty analog port reads 1023 and a shorted one 0. Plug the gyro into S{port}"
    )]
    NothingPlugged {
        /// The port, 1-based.
        port: u8,
        /// The value every reading had.
        raw: u16,
        /// Readings taken.
        readings: usize,
    },
    /// A sensor never reported a valid value after SET INPUT MODE.
    #[error("sensor port S{port} never became valid; is the sensor plugged in?")]
    SensorNotValid {
        /// The port, 1-based.
        port: u8,
    },
}

impl CaptureError {
    /// What else the user could do, beyond what the message says.
    pub fn hint(&self) -> Option<Hint> {
        matches!(self, CaptureError::NothingPlugged { .. }).then_some(Hint::GiveSensorPort)
    }

    /// How many samples were captured before the capture ended.
    pub fn samples(&self) -> usize {
        match self {
            CaptureError::Interrupted { samples, .. }
            | CaptureError::Link { samples, .. }
            | CaptureError::Record { samples, .. } => *samples,
            CaptureError::SensorNotValid { .. }
            | CaptureError::NothingPlugged { .. }
            | CaptureError::Calibration(_) => 0,
        }
    }
}

/// How long the guard waits for braked shafts to stop before letting them coast, s.
pub const SETTLE_MAX_S: f64 = 1.5;
/// Time between the guard's rotation readings while the shafts settle, s.
const SETTLE_POLL_S: f64 = 0.02;
/// A shaft whose count has not changed for this many readings in a row has stopped.
const SETTLE_READINGS: usize = 3;

/// Holds a brick whose motors it stops when dropped: braked (power 0, brake on) until the shafts
/// stand still or [`SETTLE_MAX_S`] passed, then left to coast (idle), so a wheel at full speed
/// stops at once instead of running down.
pub struct MotorGuard<'a> {
    brick: &'a mut Brick,
    ports: Vec<u8>,
    clock: Option<&'a dyn Clock>,
}

impl<'a> MotorGuard<'a> {
    /// Guards the motors on `ports` (0..=2 for A..C); the shafts settle on the wall clock.
    pub fn new(brick: &'a mut Brick, ports: &[u8]) -> MotorGuard<'a> {
        MotorGuard {
            brick,
            ports: ports.to_vec(),
            clock: None,
        }
    }

    /// Guards the motors on `ports`, waiting for the shafts to settle on `clock` (the virtual
    /// brick's simulated clock in process).
    pub fn with_clock(brick: &'a mut Brick, ports: &[u8], clock: &'a dyn Clock) -> MotorGuard<'a> {
        MotorGuard {
            brick,
            ports: ports.to_vec(),
            clock: Some(clock),
        }
    }
}

/// Why a stop could not be confirmed.
#[derive(Debug, thiserror::Error)]
pub enum StopError {
    /// A stop or a read-back failed on the link.
    #[error("the link failed while stopping the motors: {0}")]
    Link(#[from] BrickError),
    /// The brick reports a port still powered after it was told to coast.
    #[error("motor {} still reads power {power_pct} after the stop", (b'A' + port) as char)]
    StillPowered {
        /// The port, 0..=2.
        port: u8,
        /// The power it reads, %.
        power_pct: i8,
    },
}

/// Brakes the motors on `ports`, waits until their rotation counts stop changing (at most
/// [`SETTLE_MAX_S`] on `clock`, or on the wall clock without one), lets them coast, then reads
/// every port's output state back: `Ok` only when each one reads power 0. Best effort: tries every
/// port, returns the first failure. The outcome is also kept on the brick
/// ([`Brick::last_motor_stop`]) for the message of a command a guard stopped.
pub fn stop_motors(
    brick: &mut Brick,
    ports: &[u8],
    clock: Option<&dyn Clock>,
) -> Result<(), StopError> {
    let result = stop_and_confirm(brick, ports, clock);
    brick.record_motor_stop(result.as_ref().map(|_| ()).map_err(|e| e.to_string()));
    result
}

fn stop_and_confirm(
    brick: &mut Brick,
    ports: &[u8],
    clock: Option<&dyn Clock>,
) -> Result<(), StopError> {
    let mut first_err: Option<BrickError> = None;
    for &p in ports {
        if let Err(e) = brick.set_output_state(&OutputSettings::brake_stop(p)) {
            first_err.get_or_insert(e);
        }
    }
    if first_err.is_none() {
        let wall = std::time::Instant::now();
        let now = |wall: &std::time::Instant| match clock {
            Some(c) => c.now_s(),
            None => wall.elapsed().as_secs_f64(),
        };
        let t0 = now(&wall);
        let read = |brick: &mut Brick| -> Option<Vec<i32>> {
            ports
                .iter()
                .map(|&p| brick.get_output_state(p).ok().map(|s| s.rotation_count_deg))
                .collect()
        };
        let mut last = read(brick);
        let mut still = 0;
        while last.is_some() && now(&wall) - t0 < SETTLE_MAX_S {
            let next = now(&wall) + SETTLE_POLL_S;
            match clock {
                Some(c) => c.sleep_until_s(next),
                None => std::thread::sleep(std::time::Duration::from_secs_f64(SETTLE_POLL_S)),
            }
            let counts = read(brick);
            match (&last, &counts) {
                (Some(a), Some(b)) if a == b => still += 1,
                (Some(_), Some(_)) => still = 0,
                _ => break,
            }
            last = counts;
            if still >= SETTLE_READINGS {
                break;
            }
        }
    }
    for &p in ports {
        if let Err(e) = brick.set_output_state(&OutputSettings::coast(p)) {
            first_err.get_or_insert(e);
        }
    }
    let mut first_err: Option<StopError> = first_err.map(StopError::Link);
    for &p in ports {
        match brick.get_output_state(p) {
            Ok(state) if state.power_pct == 0 => {}
            Ok(state) => {
                first_err.get_or_insert(StopError::StillPowered {
                    port: p,
                    power_pct: state.power_pct,
                });
            }
            Err(e) => {
                first_err.get_or_insert(StopError::Link(e));
            }
        }
    }
    first_err.map_or(Ok(()), Err)
}

impl Deref for MotorGuard<'_> {
    type Target = Brick;
    fn deref(&self) -> &Brick {
        self.brick
    }
}

impl DerefMut for MotorGuard<'_> {
    fn deref_mut(&mut self) -> &mut Brick {
        self.brick
    }
}

impl Drop for MotorGuard<'_> {
    fn drop(&mut self) {
        // Best effort: on a dead link there is nothing more to do here; the outcome stays on the
        // brick (`Brick::last_motor_stop`), so the command can tell the user whether the motors
        // were stopped or `nxtbal brick stop` is needed.
        let _ = stop_motors(self.brick, &self.ports, self.clock);
    }
}

/// Readings [`setup_gyro`] takes to tell an empty port from a gyro, and their spacing, s.
const PLUGGED_CHECK: (usize, f64) = (10, 0.005);

/// Sets an input port up for the HiTechnic gyro (LIGHT_INACTIVE + RAW, as NXC's SetSensorHTGyro),
/// waits, on `clock`, until its values are valid, and refuses a port with nothing plugged in
/// (every one of a few readings at the same rail value, see [`crate::analysis::rail_value`]).
pub fn setup_gyro(brick: &mut Brick, clock: &dyn Clock, port: u8) -> Result<(), CaptureError> {
    let link = |source| CaptureError::Link {
        samples: 0,
        at_s: clock.now_s(),
        source,
    };
    brick
        .set_input_mode(port, SensorType::LightInactive, SensorMode::Raw)
        .map_err(link)?;
    for _ in 0..100 {
        if brick.get_input_values(port).map_err(link)?.valid {
            let (readings, spacing_s) = PLUGGED_CHECK;
            let mut raw = Vec::with_capacity(readings);
            for _ in 0..readings {
                clock.sleep_until_s(clock.now_s() + spacing_s);
                raw.push(brick.get_input_values(port).map_err(link)?.raw_adc);
            }
            return match crate::analysis::rail_value(&raw) {
                Some(value) => Err(CaptureError::NothingPlugged {
                    port: port + 1,
                    raw: value,
                    readings,
                }),
                None => Ok(()),
            };
        }
        clock.sleep_until_s(clock.now_s() + 0.01);
    }
    Err(CaptureError::SensorNotValid { port: port + 1 })
}

/// Parses a motor port: `A`, `B` or `C` (any case) to 0..=2.
pub fn parse_motor_port(s: &str) -> Result<u8, String> {
    match s.to_ascii_uppercase().as_str() {
        "A" => Ok(0),
        "B" => Ok(1),
        "C" => Ok(2),
        _ => Err(format!("`{s}` is not a motor port: use A, B or C")),
    }
}

/// Parses a sensor port: `S1`..`S4` or `1`..`4` to 0..=3.
pub fn parse_sensor_port(s: &str) -> Result<u8, String> {
    let digits = s.strip_prefix(['S', 's']).unwrap_or(s);
    match digits.parse::<u8>() {
        Ok(n @ 1..=4) => Ok(n - 1),
        _ => Err(format!("`{s}` is not a sensor port: use S1, S2, S3 or S4")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ports_parse() {
        assert_eq!(parse_motor_port("a"), Ok(0));
        assert_eq!(parse_sensor_port("S4"), Ok(3));
        assert_eq!(parse_sensor_port("2"), Ok(1));
        assert!(parse_motor_port("D").is_err() && parse_sensor_port("S5").is_err());
    }
}
