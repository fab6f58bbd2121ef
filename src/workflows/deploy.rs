//! Deploying a program: the one compile-and-install sequence every subcommand that puts a
//! program on a brick shares (`deploy`, `run --brick sim --result R`, the on-brick loggers of
//! `motor-test`/`gyro-idle --on-brick`, `vm timing-program`).
//!
//! [`build_balancing`] generates the balancing program of the chosen gains
//! ([`super::gains::resolve_gains`]) and compiles it; [`build`] compiles a generated program with nbc ([`Built`]: its source, `.rxe` and the
//! constants as the brick holds them); [`install`] uploads it with room for the flight record,
//! reads it back and compares byte for byte, reconnecting once if the link drops.

use super::gains::ChosenGains;
use crate::nxc::generate::{program_for, GenerateError, Program, ProgramSpec};
use crate::nxc::literal::BrickFloat;
use crate::nxc::nbc::{Diagnostic, Nbc, NbcError, RxeVersion};
use crate::nxc::upload::{self, InstallError, Installed, Phase};
use crate::nxt::brick::Brick;

/// A compiled program, ready to install.
#[derive(Debug, Clone, PartialEq)]
pub struct Built {
    /// The source file's name (`nxtbal.nxc`), which nbc's messages name.
    pub nxc_name: String,
    /// The NXC source.
    pub nxc: String,
    /// The `.rxe` nbc made of it.
    pub rxe: Vec<u8>,
    /// Its header's version.
    pub version: RxeVersion,
    /// Every numeric constant the program sets, as the brick holds it.
    pub constants: Vec<(String, BrickFloat)>,
    /// nbc's warnings.
    pub warnings: Vec<Diagnostic>,
}

/// Why a balancing program could not be built.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// The program could not be generated (a constant the brick cannot hold, say).
    #[error("generating the NXC program: {0}")]
    Generate(#[from] GenerateError),
    /// nbc could not compile it; `nxc` is the source it was given, to keep for the user.
    #[error("{error}")]
    Compile {
        /// The generated source.
        nxc: String,
        /// nbc's error.
        error: NbcError,
    },
}

/// Generates the balancing program that runs `chosen`'s gains with `spec`'s `[deploy]`
/// (provenance dated `created_utc`) and compiles it as `nxc_name`.
pub fn build_balancing(
    chosen: &ChosenGains,
    spec: &ProgramSpec<'_>,
    nxc_name: &str,
    created_utc: &str,
) -> Result<Built, BuildError> {
    let program = program_for(&chosen.gains, &chosen.source, spec, created_utc)?;
    build(&program, nxc_name, &spec.deploy.nbc_path).map_err(|error| BuildError::Compile {
        nxc: program.source,
        error,
    })
}

/// Compiles `program` as `nxc_name` with the nbc that `nbc_path` (`deploy.nbc_path`; empty:
/// the one on PATH) names.
pub fn build(program: &Program, nxc_name: &str, nbc_path: &str) -> Result<Built, NbcError> {
    build_source(&program.source, nxc_name, nbc_path).map(|built| Built {
        constants: program.constants.clone(),
        ..built
    })
}

/// Compiles a fixed NXC source (a program with no generated constants).
pub fn build_source(source: &str, nxc_name: &str, nbc_path: &str) -> Result<Built, NbcError> {
    let compiled = Nbc::locate(nbc_path)?.compile(source, nxc_name)?;
    Ok(Built {
        nxc_name: nxc_name.to_string(),
        nxc: source.to_string(),
        rxe: compiled.rxe,
        version: compiled.version,
        constants: Vec::new(),
        warnings: compiled.warnings,
    })
}

/// Installs `built` on `brick` as `name`: checks the name and that the program and its flight
/// record (`flight_file`: its name and size, `deploy.flight_file()`) fit in the free flash,
/// uploads, reads back and compares. `progress` hears each phase's bytes; `reconnect` opens the
/// brick again if the link drops mid-way (None: give up).
pub fn install(
    brick: &mut Brick,
    name: &str,
    built: &Built,
    flight_file: Option<(&str, u32)>,
    progress: &mut dyn FnMut(Phase, usize, usize),
    reconnect: &mut dyn FnMut() -> Option<Brick>,
) -> Result<Installed, InstallError> {
    upload::install_with_room(brick, name, &built.rxe, flight_file, progress, reconnect)
}
