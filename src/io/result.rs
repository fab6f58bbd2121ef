//! `result.toml`: everything a later subcommand (deploy, run) or a reproduction needs from a tune.

use super::config::{Config, ConfigError};
use crate::control::design::Pid;
use crate::control::tune::TuneOutcome;
use crate::model::Gains;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The swarm's parameters as recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwarmRecord {
    /// Pedersen's table row used: dims, evaluations, variant.
    pub table_row: String,
    /// Swarm size.
    pub swarm_size: usize,
    /// Inertia weight.
    pub omega: f64,
    /// Personal-best attraction.
    pub phi_p: f64,
    /// Global-best attraction.
    pub phi_g: f64,
    /// Why it stopped: "budget" or "target-cost".
    pub termination: String,
}

/// A tune result file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TuneRecord {
    /// The nxtbal version that wrote it.
    pub nxtbal_version: String,
    /// When, UTC.
    pub created_utc: String,
    /// Tuning method.
    pub method: String,
    /// Cost minimised or reported.
    pub cost_kind: String,
    /// The cost of the gains.
    pub cost: f64,
    /// State-feedback gains `[K1, K2]` for `u = -K x`.
    pub gains: [f64; 2],
    /// Gain on ∫theta (Ziegler–Nichols PI/PID rows; 0 otherwise).
    pub integral_gain: f64,
    /// Seed of the optimiser.
    pub seed: u64,
    /// Cost evaluations.
    pub evaluations: u64,
    /// Wall-clock time, s.
    pub wall_s: f64,
    /// SHA-256 of the resolved config below.
    pub config_hash: String,
    /// Swarm parameters (PSO and MOL).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub swarm: Option<SwarmRecord>,
    /// PID gains (Ziegler–Nichols).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pid: Option<Pid>,
    /// The resolved config the result came from.
    pub config: Config,
}

impl TuneRecord {
    /// The record of a tune outcome on `config`.
    pub fn new(outcome: &TuneOutcome, config: &Config) -> TuneRecord {
        TuneRecord {
            nxtbal_version: env!("CARGO_PKG_VERSION").to_string(),
            created_utc: super::utc_now_iso(),
            method: outcome.method.name().to_string(),
            cost_kind: outcome.cost_kind.name().to_string(),
            cost: outcome.cost,
            gains: [outcome.gains.k1, outcome.gains.k2],
            integral_gain: outcome.gains.ki,
            seed: config.tune.seed,
            evaluations: outcome.evaluations,
            wall_s: outcome.wall_s,
            config_hash: config.hash_hex(),
            swarm: outcome.swarm.map(|(row, p)| SwarmRecord {
                table_row: format!(
                    "{} dims / {} evaluations / {}",
                    row.dims, row.evaluations, row.variant
                ),
                swarm_size: p.swarm_size,
                omega: p.omega,
                phi_p: p.phi_p,
                phi_g: p.phi_g,
                termination: match outcome.termination {
                    Some(crate::optim::Termination::TargetCost) => "target-cost".into(),
                    _ => "budget".into(),
                },
            }),
            pid: outcome.pid,
            config: config.clone(),
        }
    }

    /// The gains as the simulator takes them.
    pub fn gains(&self) -> Gains {
        Gains {
            k1: self.gains[0],
            k2: self.gains[1],
            ki: self.integral_gain,
        }
    }

    /// The record as TOML.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a result always serialises")
    }

    /// Reads a result file; its embedded config is validated and its hash checked.
    pub fn load(path: &Path) -> Result<TuneRecord, ConfigError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Syntax {
            origin: origin.clone(),
            message: format!("cannot read the file: {e}"),
        })?;
        let record: TuneRecord = toml::from_str(&text).map_err(|e| ConfigError::Syntax {
            origin: origin.clone(),
            message: e.to_string().trim().to_string(),
        })?;
        record.config.validate()?;
        let hash = record.config.hash_hex();
        if hash != record.config_hash {
            return Err(ConfigError::Invalid {
                key: "config_hash".into(),
                value: format!("{:?}", record.config_hash),
                rule: format!("does not match the embedded [config] (which hashes to {hash}); the file was edited"),
            });
        }
        Ok(record)
    }
}
