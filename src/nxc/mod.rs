//! NXC programs for the brick: generation from templates, the `nbc` compiler, and putting the
//! result on a brick safely.
//!
//! - [`literal`]: exact float literals and the exact 32-bit encoding of every constant.
//! - [`generate`]: the balancing programs (`seed`, `htway`, `servo`) and two small logging programs
//!   (`gyro_idle`, `motor_test`) from the templates under `data/nxc/`.
//! - [`nbc`]: finding and running `nbc`, its diagnostics with NXC line numbers, the `.rxe` header.
//! - [`upload`]: free-flash check, upload, byte-for-byte read-back, and running a logging program
//!   to completion and fetching its CSV.
//!
//! ```
//! use nxtbal::config::{Config, TemplateKind};
//! use nxtbal::nxc::generate::{balance_program, GainSource, ProgramSpec};
//!
//! let config = Config::seed();
//! let program = balance_program(
//!     TemplateKind::Seed,
//!     &[19800.0, 630.0],
//!     &GainSource::CommandLine,
//!     &ProgramSpec::from_config(&config),
//!     "2024-01-01T00:00:00Z",
//! )
//! .unwrap();
//! assert!(program.source.contains("K1 = 19800.0;"));
//! ```

pub mod deploy;
pub mod flight;
pub mod generate;
pub mod literal;
pub mod nbc;
pub mod upload;

// The NXT's file-name rules live with the config that checks `deploy.program` against them.
pub use crate::io::names::{
    brick_name_problem, check_program_name, valid_program_name, MAX_BRICK_NAME_LEN,
};
