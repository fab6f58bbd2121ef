//! The command line: one file per subcommand. Each builds library values, makes one library call
//! and prints the result.

pub mod brick;
pub mod deploy;
pub mod plot;
pub mod progress;
pub mod simulate;
pub mod tune;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use nxtbal::io::config::Config;
use std::path::PathBuf;

/// Tune, deploy and run self-balancing LEGO MINDSTORMS NXT robots.
///
/// The seed's workflow: motor-test -> gyro-idle -> calibrate -> tune -> deploy -> run.
#[derive(Debug, Parser)]
#[command(name = "nxtbal", version, about, long_about = None)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands, in the order of the seed's workflow.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Drive a motor full forward and reverse and measure its saturations [not built yet]
    MotorTest(NotBuilt),
    /// Log raw gyro readings at rest to study its drift [not built yet]
    GyroIdle(NotBuilt),
    /// Find the gyro offset as HTWay does [not built yet]
    Calibrate(NotBuilt),
    /// Tune state-feedback gains on the plant/actuator simulator
    Tune(tune::TuneArgs),
    /// Generate, compile, upload and verify the balancing NXC program
    Deploy(deploy::DeployArgs),
    /// Run the controller on a brick or a simulated robot [not built yet]
    Run(NotBuilt),
    /// Simulate the seed's model with given gains
    Simulate(simulate::SimulateArgs),
    /// Find, inspect and manage a brick; serve the virtual brick over TCP
    Brick(brick::BrickCommand),
}

/// Arguments of a subcommand that is not built yet (all are accepted and ignored).
#[derive(Debug, Args)]
pub struct NotBuilt {
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
    args: Vec<String>,
}

/// `--config FILE` and `--set key=value`, shared by every subcommand.
#[derive(Debug, Args)]
pub struct ConfigArgs {
    /// Config file (TOML); the seed's embedded simplebalance.toml when omitted
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override one config value, e.g. --set sim.step_s=0.001 (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

impl ConfigArgs {
    /// Loads and validates the config.
    pub fn load(&self) -> anyhow::Result<Config> {
        match &self.config {
            Some(path) => Config::load(path, &self.overrides)
                .with_context(|| format!("loading the config {}", path.display())),
            None => Config::from_toml_str(
                nxtbal::io::config::SEED_CONFIG_TOML,
                "embedded simplebalance.toml",
                &self.overrides,
            )
            .context("loading the embedded seed config"),
        }
    }

    /// A short name of the config's origin, for headers.
    pub fn origin(&self) -> String {
        self.config
            .as_ref()
            .map_or("embedded simplebalance.toml".into(), |p| {
                p.display().to_string()
            })
    }
}

/// The exit code of a subcommand that is not built yet.
pub const EXIT_NOT_BUILT: i32 = 3;

/// Says plainly that a subcommand is not built yet.
pub fn not_built(name: &str, issue: u32) -> i32 {
    eprintln!(
        "nxtbal {name} is not built yet (tracked in issue {issue}); nothing was done.\n\
         Built today: `nxtbal tune`, `nxtbal simulate` and `nxtbal brick`."
    );
    EXIT_NOT_BUILT
}

/// Where outputs go: `--out`, or `./nxtbal-out/<kind>-<timestamp>/`.
pub fn out_dir(out: &Option<PathBuf>, kind: &str) -> anyhow::Result<PathBuf> {
    let dir = match out {
        Some(d) => d.clone(),
        None => {
            PathBuf::from("nxtbal-out").join(format!("{kind}-{}", nxtbal::io::utc_now_compact()))
        }
    };
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("creating the output folder {}", dir.display()))?;
    Ok(dir)
}

/// Parses `K1,K2` (or `K1,K2,KI`).
pub fn parse_gains(text: &str) -> Result<nxtbal::model::Gains, String> {
    let parts: Result<Vec<f64>, _> = text.split(',').map(|p| p.trim().parse::<f64>()).collect();
    match parts {
        Ok(v) if v.iter().any(|x| !x.is_finite()) => {
            Err(format!("`{text}`: gains must be finite numbers"))
        }
        Ok(v) if v.len() == 2 => Ok(nxtbal::model::Gains::state_feedback(v[0], v[1])),
        Ok(v) if v.len() == 3 => Ok(nxtbal::model::Gains {
            k1: v[0],
            k2: v[1],
            ki: v[2],
        }),
        _ => Err(format!(
            "`{text}`: expected K1,K2 (or K1,K2,KI), e.g. 19800,630"
        )),
    }
}
