//! nxtbal: tune, deploy and run self-balancing LEGO MINDSTORMS NXT robots.
//!
//! The library holds all the work; the `nxtbal` binary is a thin shell over it. Modules, bottom
//! up:
//!
//! - [`io`]: the TOML config (schema, `--set` overrides, validation), CSV records, result files.
//! - [`analysis`]: motor fits, gyro statistics, drift and Allan deviation.
//! - [`model`]: the seed's plant and actuator and the batched fixed-step simulator.
//! - [`optim`]: a seeded particle swarm (and MOL) with Pedersen's parameter table.
//! - [`control`]: cost functions, classical designs (Ziegler–Nichols, pole placement, LQR) and
//!   the `tune` workflow.
//! - [`nxt`]: the NXT protocol, transports and the typed brick API.
//! - [`workflows`]: the bench experiments (motor-test, gyro-idle, calibrate).
//! - [`virtual_brick`]: a brick that answers like the firmware, in process or over TCP.
//! - [`nxc`]: NXC program generation, the `nbc` compiler and safe upload to a brick.
//! - [`vm`]: the NXT bytecode VM: RXE loader, dataspace, interpreter and scheduler behind an
//!   IO-map trait, and the brick's output, input and file-system modules (`vm::io::Modules`)
//!   that the headless VM and the virtual brick share.
//!
//! ```
//! use nxtbal::config::Config;
//! use nxtbal::model::{simulate, Gains, SimSetup};
//!
//! // The seed's gains keep its model upright: |theta(10 s)| is vanishingly small.
//! let setup = SimSetup::from_config(&Config::seed());
//! let response = simulate(&setup, Gains::state_feedback(19800.0, 630.0));
//! assert!(response.final_abs_theta() < 1e-12);
//! ```
#![warn(missing_docs)]

pub mod analysis;
pub mod config;
pub mod control;
pub mod io;
pub mod model;
pub mod nxc;
pub mod nxt;
pub mod optim;
pub mod virtual_brick;
pub mod vm;
pub mod workflows;
