//! The command line: one file per subcommand. Each builds library values, makes one library call
//! and prints the result.

pub mod brick;
pub mod deploy;
pub mod experiments;
pub mod plot;
pub mod progress;
pub mod run;
pub mod simulate;
pub mod tune;
pub mod tune_robot;
pub mod vm;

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
    /// Drive a motor full forward and reverse and measure its saturations
    MotorTest(experiments::MotorTestArgs),
    /// Log raw gyro readings at rest to study its drift
    GyroIdle(experiments::GyroIdleArgs),
    /// Find the gyro offset as HTWay does
    Calibrate(experiments::CalibrateArgs),
    /// Tune state-feedback gains on the plant/actuator simulator
    Tune(tune::TuneArgs),
    /// Generate, compile, upload and verify the balancing NXC program
    Deploy(deploy::DeployArgs),
    /// Run the controller on a brick, or on a simulated robot (--sim), and record what happens
    Run(run::RunArgs),
    /// Simulate the seed's model with given gains
    Simulate(simulate::SimulateArgs),
    /// Find, inspect and manage a brick; serve the virtual brick over TCP
    Brick(brick::BrickCommand),
    /// Disassemble or run an .rxe program on nxtbal's NXT bytecode VM
    Vm(vm::VmCommand),
    /// Print a shell completion script: nxtbal completions bash > ~/.local/share/bash-completion/completions/nxtbal
    Completions {
        /// The shell
        shell: clap_complete::Shell,
    },
    /// Print the man page (roff): nxtbal man | man -l -
    Man,
}

/// Prints the completion script for `shell`.
pub fn completions(shell: clap_complete::Shell) -> anyhow::Result<()> {
    let mut cmd = <Cli as clap::CommandFactory>::command();
    clap_complete::generate(shell, &mut cmd, "nxtbal", &mut std::io::stdout());
    Ok(())
}

/// Prints the man page.
pub fn man() -> anyhow::Result<()> {
    let cmd = <Cli as clap::CommandFactory>::command();
    let mut out = Vec::new();
    clap_mangen::Man::new(cmd).render(&mut out)?;
    std::io::Write::write_all(&mut std::io::stdout(), &out)?;
    Ok(())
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

/// An error with its own exit code (e.g. 130 after Ctrl-C); `main` prints the message.
#[derive(Debug)]
pub struct Exit {
    /// The process exit code.
    pub code: i32,
    /// What to tell the user.
    pub message: String,
}

impl std::fmt::Display for Exit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Exit {}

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
