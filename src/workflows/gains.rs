//! Which template a program is and which gains it runs with: the one policy `deploy`, `run --sim`
//! and `run --brick sim --result R` share.
//!
//! A tune result fixes both (its template and its gains); `--gains` fixes the numbers of the
//! template asked for; with neither, the template's default: the servo LQR designed on the robot
//! file's `[robot]` and `[robot.lqr]` (the published NXTway-GS on a seed file),
//! `deploy.htway_gains` for HTWay, and none for the seed's program, whose gains only a tune gives.

use crate::config::result::TuneResult;
use crate::config::{Config, ConfigError, TemplateKind};
use crate::control::program::{GainsError, ProgramGains};
use crate::control::robust::RobotConfig;
use crate::control::servo::{LqrDesign, ServoLqrSettings};
use crate::model::nxtway::NxtwayParams;
use crate::nxc::generate::GainSource;
use std::path::{Path, PathBuf};

/// What the user gave for the gains.
#[derive(Debug, Clone, Copy)]
pub enum GainRequest<'a> {
    /// A tune result: its path as given, and the result read from it.
    Result {
        /// The file.
        path: &'a Path,
        /// What it holds.
        result: &'a TuneResult,
    },
    /// Numbers (`--gains`), in the template's order.
    Values(&'a [f64]),
    /// Nothing: the template's default.
    Default,
}

/// The gains chosen, with their template and where they come from.
#[derive(Debug, Clone, PartialEq)]
pub struct ChosenGains {
    /// The template they are for.
    pub template: TemplateKind,
    /// The gains.
    pub gains: ProgramGains,
    /// Where they come from (the program's provenance header).
    pub source: GainSource,
}

/// Why no gains could be chosen. The CLI says which flag to give.
#[derive(Debug, thiserror::Error)]
pub enum GainError {
    /// A result's template is not the one asked for.
    #[error(
        "{} holds {count} gains for the {} template, not for the {} template (which takes {})",
        path.display(), holds.name(), asked.name(), asked.gains().len()
    )]
    TemplateMismatch {
        /// The result file.
        path: PathBuf,
        /// The template it holds gains for.
        holds: TemplateKind,
        /// How many gains it holds.
        count: usize,
        /// The template asked for.
        asked: TemplateKind,
    },
    /// The template has no default gains (the seed's program: only a tune gives them).
    #[error("the {} template has no default gains", template.name())]
    NoDefault {
        /// The template.
        template: TemplateKind,
    },
    /// The numbers do not fit the template.
    #[error(transparent)]
    Values(#[from] GainsError),
    /// A result's gains do not fit its template.
    #[error("reading the gains of {}: {source}", path.display())]
    Result {
        /// The result file.
        path: PathBuf,
        /// What is wrong.
        source: ConfigError,
    },
    /// A result file could not be read again for its SHA-256.
    #[error("reading {}: {source}", path.display())]
    Read {
        /// The result file.
        path: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// The servo LQR could not be designed.
    #[error("designing the servo LQR: {0}")]
    Design(#[from] crate::control::design::DesignError),
}

/// The template a program is: the one asked for, else the result's, else `default`
/// (`deploy.template`). A result for another template than the one asked for is refused.
pub fn resolve_template(
    asked: Option<TemplateKind>,
    result: Option<(&Path, &TuneResult)>,
    default: TemplateKind,
) -> Result<TemplateKind, GainError> {
    match (asked, result) {
        (Some(asked), Some((path, r))) if asked != r.template => Err(GainError::TemplateMismatch {
            path: path.to_path_buf(),
            holds: r.template,
            count: r.gains.len(),
            asked,
        }),
        (Some(asked), _) => Ok(asked),
        (None, Some((_, r))) => Ok(r.template),
        (None, None) => Ok(default),
    }
}

/// Chooses the template (see [`resolve_template`]) and its gains from what the user gave and
/// the config in force.
pub fn resolve_gains(
    asked: Option<TemplateKind>,
    request: GainRequest<'_>,
    config: &Config,
) -> Result<ChosenGains, GainError> {
    let result = match request {
        GainRequest::Result { path, result } => Some((path, result)),
        _ => None,
    };
    let template = resolve_template(asked, result, config.deploy.template)?;
    let (gains, source) = match request {
        GainRequest::Result { path, result } => result_gains(path, result)?,
        GainRequest::Values(values) => (
            ProgramGains::from_values(template, values)?,
            GainSource::CommandLine,
        ),
        GainRequest::Default => default_gains(template, config)?,
    };
    Ok(ChosenGains {
        template,
        gains,
        source,
    })
}

/// The gains a result holds (its template's, through the one parser) and their provenance: the
/// file's path and SHA-256 and the config hash it records.
fn result_gains(path: &Path, r: &TuneResult) -> Result<(ProgramGains, GainSource), GainError> {
    let gains = r.program_gains().map_err(|source| GainError::Result {
        path: path.to_path_buf(),
        source,
    })?;
    let bytes =
        crate::io::read_input_file(path, crate::io::MAX_INPUT_FILE_BYTES).map_err(|source| {
            GainError::Read {
                path: path.to_path_buf(),
                source,
            }
        })?;
    Ok((
        gains,
        GainSource::ResultFile {
            path: path.display().to_string(),
            sha256: crate::io::sha256_hex(&bytes),
            config_hash: r.config_hash.clone(),
        },
    ))
}

/// A template's default gains on `config`.
fn default_gains(
    template: TemplateKind,
    config: &Config,
) -> Result<(ProgramGains, GainSource), GainError> {
    match template {
        TemplateKind::Servo => {
            // The robot file's own robot and weights; the published NXTway-GS on a seed file.
            let (params, lqr, source) = match RobotConfig::from_config(config) {
                Ok(robot) => (robot.params, robot.lqr, GainSource::RobotDesign),
                Err(_) => (
                    NxtwayParams::nxtway_gs(),
                    ServoLqrSettings::default(),
                    GainSource::ServoDesign,
                ),
            };
            let gains = lqr.design(&params)?;
            Ok((ProgramGains::Servo(gains.vector()), source))
        }
        TemplateKind::Htway => Ok((
            ProgramGains::Htway(config.deploy.htway_gains),
            GainSource::Config,
        )),
        TemplateKind::Seed => Err(GainError::NoDefault { template }),
    }
}
