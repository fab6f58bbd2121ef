//! The command line: one file per subcommand. Each builds library values, makes one library call
//! and prints the result.

/// Returns a usage error (a flag value outside its range, flags that do not go together): the
/// process exits 2, as clap does for the usage errors it finds itself.
macro_rules! usage_bail {
    ($($arg:tt)*) => {
        return Err($crate::cli::usage_error(format!($($arg)*)))
    };
}

pub mod brick;
pub mod calibrate;
pub mod deploy;
pub mod experiments;
pub mod gyro_idle;
pub mod hints;
pub mod identify;
pub mod init;
pub mod live;
pub mod motor_test;
pub mod plot;
pub mod progress;
pub mod run;
pub mod simulate;
pub mod truth;
pub mod tune;
pub mod tune_robot;
pub mod vm;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use nxtbal::config::{Config, TemplateKind};
use nxtbal::control::program::ProgramGains;
use std::path::PathBuf;

/// Tune, deploy and run self-balancing LEGO MINDSTORMS NXT robots.
///
/// The workflow, on one robot file (./nxtbal.toml, the NXTway-GS model): init -> measure
/// (motor-test, gyro-idle, calibrate with --write-config nxtbal.toml) -> tune --robust -> deploy
/// --result R -> run --sim --result R, or run --brick ... --result R.
///
/// The seed's reproduction: the same steps on the seed's model (the embedded simplebalance.toml,
/// or init --model seed), which cannot balance: its B is 46x too small.
#[derive(Debug, Parser)]
#[command(name = "nxtbal", version, about)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands, in workflow order (init, measure, tune, deploy, run), then the tools.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Write a commented robot file (./nxtbal.toml) to start from
    Init(init::InitArgs),
    /// Measure a motor: the seed's saturations, or a robot file's DC motor constants
    MotorTest(motor_test::MotorTestArgs),
    /// Log raw gyro readings at rest to study its drift
    GyroIdle(gyro_idle::GyroIdleArgs),
    /// Find the gyro offset as HTWay does
    Calibrate(calibrate::CalibrateArgs),
    /// Tune state-feedback gains on the plant/actuator simulator
    Tune(tune::TuneArgs),
    /// Generate, compile, upload and verify the balancing NXC program
    Deploy(deploy::DeployArgs),
    /// Run the controller on a brick, or on a simulated robot (--sim), and record what happens
    Run(run::RunArgs),
    /// Fit the robot's parameters to a balancing run's flight record (flight.csv)
    Identify(identify::IdentifyArgs),
    /// Simulate the seed's model with given gains
    Simulate(simulate::SimulateArgs),
    /// Find, inspect and manage a brick; serve the virtual brick over TCP
    Brick(brick::BrickCommand),
    /// Disassemble or run an .rxe program on nxtbal's NXT bytecode VM; calibrate its timing on a brick
    Vm(vm::VmCommand),
    /// Print a shell completion script (bash: mkdir -p ~/.local/share/bash-completion/completions;
    /// nxtbal completions bash > ~/.local/share/bash-completion/completions/nxtbal; needs the
    /// bash-completion package)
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
    /// Config file (TOML) [default: ./nxtbal.toml if it exists, else the seed's embedded
    /// simplebalance.toml]
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override one config value, e.g. --set sim.step_s=0.001 (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

/// The robot file every subcommand uses when `--config` is not given and it exists.
pub const DEFAULT_CONFIG_FILE: &str = "nxtbal.toml";

impl ConfigArgs {
    /// The config file: `--config`, else `./nxtbal.toml` when it exists, else none (embedded).
    pub fn path(&self) -> Option<PathBuf> {
        self.config.clone().or_else(|| {
            let local = PathBuf::from(DEFAULT_CONFIG_FILE);
            local.is_file().then_some(local)
        })
    }

    /// Loads and validates the config, saying on stderr which one it used.
    pub fn load(&self) -> anyhow::Result<Config> {
        eprintln!("config: {}", self.origin());
        match self.path() {
            Some(path) => Config::load(&path, &self.overrides)
                .with_context(|| format!("loading the config {}", path.display())),
            None => Config::from_toml_str(
                nxtbal::config::SEED_CONFIG_TOML,
                "embedded simplebalance.toml",
                &self.overrides,
            )
            .context("loading the embedded seed config"),
        }
    }

    /// A short name of the config's origin, for headers.
    pub fn origin(&self) -> String {
        self.path()
            .map_or("embedded simplebalance.toml".into(), |p| {
                p.display().to_string()
            })
    }

    /// A tune result and the config to use with it: the result's own config with `--set`
    /// applied, or `--config FILE` (with `--set`) when given, and what differs from the config
    /// the result was tuned on (`key: tuned → used`).
    pub fn load_with_result(&self, path: &std::path::Path) -> anyhow::Result<WithResult> {
        use nxtbal::config::result::{config_differences, TuneResult};
        let result = TuneResult::load(path)
            .with_context(|| format!("loading the tune result {}", path.display()))?;
        let tuned = result.config(&[])?;
        let config = match &self.config {
            Some(_) => self.load()?,
            None => {
                eprintln!("config: the one stored in {}", path.display());
                result.config(&self.overrides).with_context(|| {
                    format!("applying --set to the config of {}", path.display())
                })?
            }
        };
        if config.kind() != result.model {
            anyhow::bail!(
                "{} was tuned on model.kind = {:?}, but the config is model.kind = {:?}: drop \
                 --config to use the result's own",
                path.display(),
                result.model.name(),
                config.kind().name()
            );
        }
        let differences = config_differences(&tuned, &config);
        // `[virtual]` is the virtual brick's truth (its world, motors, gyro), which a tune never
        // reads: set apart from R's on purpose, it cannot change what R's gains were tuned for,
        // and `world` says which one a virtual brick plays.
        for d in differences.iter().filter(|d| !d.starts_with("virtual.")) {
            eprintln!(
                "note: {d} (the config {} was tuned on → the one in force): its gains were \
                 tuned for the first value, so they may behave differently here",
                path.display()
            );
        }
        Ok(WithResult {
            result,
            config,
            differences,
        })
    }

    /// The config a virtual brick running `w`'s program stands in: `w.config` with the
    /// `[virtual]` section (the brick's truth) of the config in force: `--config`, else
    /// `./nxtbal.toml`, else the result's own; never the result's belief. Says which on stderr
    /// unless `quiet`.
    pub fn world(&self, w: &WithResult, quiet: bool) -> anyhow::Result<Config> {
        let local = self.config.is_none().then(|| self.path()).flatten();
        let Some(local) = local else {
            if !quiet {
                match &self.config {
                    Some(p) => eprintln!("virtual brick: the world of {} ([virtual])", p.display()),
                    None => {
                        eprintln!("virtual brick: the world of the result's own config ([virtual])")
                    }
                }
            }
            return Ok(w.config.clone());
        };
        let here = Config::load(&local, &self.overrides)
            .with_context(|| format!("loading the config {}", local.display()))?;
        if here.kind() != w.config.kind() {
            anyhow::bail!(
                "{} is model.kind = {:?} but the result is {:?}: its [virtual] cannot stand the \
                 result's robot; give --config with a file of the result's model",
                local.display(),
                here.kind().name(),
                w.config.kind().name()
            );
        }
        let mut world = w.config.clone();
        world.virtual_brick = here.virtual_brick;
        world
            .validate()
            .with_context(|| format!("the [virtual] of {}", local.display()))?;
        if !quiet {
            eprintln!(
                "virtual brick: the world of {} ([virtual])",
                local.display()
            );
        }
        Ok(world)
    }
}

/// A tune result with the config it runs on ([`ConfigArgs::load_with_result`]).
pub struct WithResult {
    /// The result.
    pub result: nxtbal::config::result::TuneResult,
    /// The config to use.
    pub config: Config,
    /// Keys whose values differ from the result's config, `key: tuned → used`.
    pub differences: Vec<String>,
}

/// How to give `kind`'s gains on the command line, naming how many it takes (e.g. `--gains K1,K2
/// (the seed template takes 2 gains)`).
pub fn gains_usage(kind: TemplateKind) -> String {
    format!(
        "--gains {} (the {} template takes {} gains)",
        kind.gain_list(),
        kind.name(),
        kind.gains().len()
    )
}

/// `--gains`' help, from the one table: each template's gains in order, with their units.
pub fn gains_help(default: &str) -> String {
    let each: Vec<String> = TemplateKind::ALL
        .iter()
        .map(|k| {
            let units: Vec<&str> = k.gains().iter().map(|g| g.unit).collect();
            format!("{} ({}: {})", k.gain_list(), k.name(), units.join(", "))
        })
        .collect();
    format!(
        "Gains, in the template's order: {} [{default}]",
        each.join("; ")
    )
}

/// The template and gains a command runs (the one policy, [`nxtbal::workflows::gains`]): from
/// `--result` (read with its config, `with_result`), else `--gains`, else the template's default.
pub fn chosen_gains(
    template: Option<TemplateKind>,
    result: Option<(&std::path::Path, &WithResult)>,
    gains: Option<&GainList>,
    config: &Config,
) -> anyhow::Result<nxtbal::workflows::gains::ChosenGains> {
    use nxtbal::workflows::gains::GainRequest;
    let request = match (result, gains) {
        (Some((path, w)), _) => GainRequest::Result {
            path,
            result: &w.result,
        },
        (None, Some(list)) => GainRequest::Values(&list.0),
        (None, None) => GainRequest::Default,
    };
    nxtbal::workflows::gains::resolve_gains(template, request, config).map_err(gain_error)
}

/// A gain choice's error in the CLI's words: which flag gives what is missing.
pub fn gain_error(e: nxtbal::workflows::gains::GainError) -> anyhow::Error {
    use nxtbal::workflows::gains::GainError;
    match e {
        GainError::TemplateMismatch {
            path,
            holds,
            count,
            asked,
        } => anyhow::anyhow!(
            "{} holds {count} gains for the {} template, not for --template {} (which takes {}): \
             drop --template, or give {}",
            path.display(),
            holds.name(),
            asked.name(),
            asked.gains().len(),
            gains_usage(asked)
        ),
        GainError::NoDefault { template } => usage_error(format!(
            "give the gains: --result result.toml (from nxtbal tune) or {}",
            gains_usage(template)
        )),
        other => anyhow::Error::new(other),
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

/// Clap's exit code for a usage error.
pub const USAGE_EXIT: i32 = 2;

/// A usage error: exit [`USAGE_EXIT`] with `message`.
pub fn usage_error(message: String) -> anyhow::Error {
    Exit {
        code: USAGE_EXIT,
        message,
    }
    .into()
}

/// Where outputs go: `--out`, or `./nxtbal-out/<kind>-<timestamp>/`.
///
/// A timestamped folder is new every time: two runs in the same second get `<kind>-<time>` and
/// `<kind>-<time>-2` (created with `create_dir`, which fails on an existing folder, so two
/// processes never share one). Call it once per command.
pub fn out_dir(out: &Option<PathBuf>, kind: &str) -> anyhow::Result<PathBuf> {
    if let Some(dir) = out {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating the output folder {}", dir.display()))?;
        return Ok(dir.clone());
    }
    let parent = PathBuf::from("nxtbal-out");
    std::fs::create_dir_all(&parent)
        .with_context(|| format!("creating the output folder {}", parent.display()))?;
    new_folder(
        &parent,
        &format!("{kind}-{}", nxtbal::io::utc_now_compact()),
    )
}

/// Creates `parent/stem`, or `parent/stem-2`, `-3`, ... when it exists; returns the new folder.
pub fn new_folder(parent: &std::path::Path, stem: &str) -> anyhow::Result<PathBuf> {
    for n in 1..10_000u32 {
        let name = if n == 1 {
            stem.to_string()
        } else {
            format!("{stem}-{n}")
        };
        let dir = parent.join(name);
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => {
                return Err(e)
                    .with_context(|| format!("creating the output folder {}", dir.display()))
            }
        }
    }
    anyhow::bail!(
        "{}: 9999 folders named {stem}-N already; clear some out",
        parent.display()
    )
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

/// A comma-separated list of gains (`--gains`), checked by clap so a bad one exits with 2.
#[derive(Debug, Clone, PartialEq)]
pub struct GainList(pub Vec<f64>);

/// Parses `--gains`: finite numbers separated by commas. How many a template takes is checked
/// where the template is known.
pub fn parse_gain_list(text: &str) -> Result<GainList, String> {
    nxtbal::control::program::parse_gain_values(text)
        .map(GainList)
        .map_err(|e| e.to_string())
}

impl GainList {
    /// The gains of `kind` (the one parser's count check, naming the template).
    pub fn program(&self, kind: TemplateKind) -> anyhow::Result<ProgramGains> {
        Ok(ProgramGains::from_values(kind, &self.0)?)
    }
}

/// `--template` of `run` and `deploy`: the templates of [`TemplateKind`] by their names in the
/// config (`seed`, `htway`, `servo`), each with its law and gains from the one table, checked by
/// clap so a bad one exits with 2.
pub fn template_parser() -> impl clap::builder::TypedValueParser<Value = TemplateKind> {
    let values = TemplateKind::ALL.map(|kind| {
        let notes = match kind {
            TemplateKind::Seed => "",
            TemplateKind::Htway => "; default deploy.htway_gains; run --sim needs a robot file",
            TemplateKind::Servo => {
                "; the servo LQR design by default; run --sim needs a robot file"
            }
        };
        let help = format!(
            "{} ({} gains {}{notes})",
            kind.summary(),
            kind.gains().len(),
            kind.gain_list()
        );
        clap::builder::PossibleValue::new(kind.name()).help(help)
    });
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(values).try_map(|name: String| {
        TemplateKind::from_name(&name).ok_or_else(|| format!("no template `{name}`"))
    })
}

/// Parses a duration in seconds: finite and positive.
pub fn parse_seconds(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!(
            "`{text}`: expected a positive number of seconds, e.g. 10"
        )),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn output_folders_of_the_same_second_never_collide() {
        let parent = tempfile::tempdir().unwrap();
        let made: Vec<_> = (0..3)
            .map(|_| super::new_folder(parent.path(), "run-20261215-114700").unwrap())
            .collect();
        let names: Vec<_> = made
            .iter()
            .map(|d| d.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "run-20261215-114700",
                "run-20261215-114700-2",
                "run-20261215-114700-3"
            ]
        );
        assert!(made.iter().all(|d| d.is_dir()));
    }
}
