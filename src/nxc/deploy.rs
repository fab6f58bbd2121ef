//! The `[deploy]` settings a balancing program is generated, compiled and installed with. The
//! robot file's schema re-exports them (`config::Deploy`), and validates them there.

use super::flight::FLIGHT_FILE;
use crate::control::program::TemplateKind;
use serde::{Deserialize, Serialize};

/// The balancing program: compiler, on-brick name, timing, ports and the hardware mapping.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Deploy {
    /// Path to the `nbc` compiler; empty means "find nbc on PATH".
    pub nbc_path: String,
    /// Name of the program on the brick (NXT rules: at most 19 characters with ".rxe").
    pub program: String,
    /// Default template when `--template` is not given.
    pub template: TemplateKind,
    /// Control loop period, ms.
    pub loop_period_ms: u32,
    /// Sensor port of the HiTechnic gyro, 1..=4 (S1..S4).
    pub gyro_port: u8,
    /// Output port of the left motor: "A", "B" or "C".
    pub left_motor_port: String,
    /// Output port of the right motor: "A", "B" or "C".
    pub right_motor_port: String,
    /// Weight of the newest raw reading in the gyro offset's exponential moving average, per loop
    /// (HTWay 0.0005; the seed tried 0.01 in a faster loop).
    pub gyro_ema_weight: f64,
    /// Power saturated (|power| = 100) for longer than this means the robot fell: motors stop and
    /// the brick beeps, ms.
    pub fall_time_ms: u32,
    /// Motor power per deg/s of commanded wheel speed (the seed's 1/9: 900 deg/s is power 100).
    pub power_per_deg_s: f64,
    /// +1, or -1 when the motors are mounted backwards (the seed's robot).
    pub motor_sign: i8,
    /// HTWay gains [KGYROANGLE, KGYROSPEED, KPOS, KSPEED] for the `htway` template.
    pub htway_gains: [f64; 4],
    /// Whether the balancing programs log every loop to [`FLIGHT_FILE`] on the brick (the flight
    /// recorder, docs/flight-recorder.md). Left out of the TOML (and so the config hash) while
    /// default, as is `flight_recorder_bytes`, so the hashes of older files stay.
    #[serde(skip_serializing_if = "is_true")]
    pub flight_recorder: bool,
    /// The flight record's size on the brick, bytes: whole 256-byte pages of 8 loops each (a
    /// remainder is not used); checked against the brick's free flash at deploy.
    #[serde(skip_serializing_if = "is_default_flight_bytes")]
    pub flight_recorder_bytes: u32,
}

impl Deploy {
    /// The flight record the program creates (its name and size), when it keeps one.
    pub fn flight_file(&self) -> Option<(&'static str, u32)> {
        self.flight_recorder.then(|| {
            let page = 256;
            (FLIGHT_FILE, self.flight_recorder_bytes / page * page)
        })
    }

    /// Whether every value is the default (then the section is left out of the TOML).
    pub fn is_default(&self) -> bool {
        *self == Deploy::default()
    }
}

impl Default for Deploy {
    fn default() -> Self {
        Deploy {
            nbc_path: String::new(),
            program: "nxtbal.rxe".into(),
            template: TemplateKind::Seed,
            loop_period_ms: 10,
            gyro_port: 4,
            left_motor_port: "B".into(),
            right_motor_port: "C".into(),
            gyro_ema_weight: 0.0005,
            fall_time_ms: 1000,
            power_per_deg_s: 1.0 / 9.0,
            motor_sign: -1,
            htway_gains: [7.5, 1.15, 0.07, 0.1],
            flight_recorder: true,
            flight_recorder_bytes: 65_536,
        }
    }
}

fn is_true(b: &bool) -> bool {
    *b
}

fn is_default_flight_bytes(n: &u32) -> bool {
    *n == Deploy::default().flight_recorder_bytes
}
