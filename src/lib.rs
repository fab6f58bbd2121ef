//! nxtbal: tune, deploy and run self-balancing LEGO MINDSTORMS NXT robots.
//!
//! The library holds all the work; the `nxtbal` binary is a thin shell over it. Modules, bottom
//! up (each uses only those before it in this list; `docs/design.md` gives the reasons and
//! `tests/layers.rs` checks it):
//!
//! - [`io`]: files a person opens: atomic writes, bounded reads, CSV records, timestamps.
//! - [`optim`]: a seeded particle swarm (and MOL) with Pedersen's parameter table.
//! - [`model`]: the seed's plant and actuator, the batched fixed-step simulator, the DC motor,
//!   the gyro and the NXTway-GS robot.
//! - [`analysis`]: motor fits, gyro statistics, drift, Allan deviation, and `identify`'s fit of
//!   a flight record.
//! - [`control`]: costs, classical designs (Ziegler–Nichols, pole placement, LQR), the deployed
//!   programs' laws, the one closed-loop driver and robust tuning.
//! - [`nxt`]: the NXT protocol, transports, status codes and the typed brick API.
//! - [`vm`]: the NXT bytecode VM: RXE loader, dataspace, interpreter and scheduler behind an
//!   IO-map trait, and the brick's output, input and file-system modules (`vm::io::Modules`)
//!   that the headless VM and the virtual brick share.
//! - [`virtual_brick`]: a brick that answers like the firmware, in process or over TCP.
//! - [`nxc`]: NXC program generation, the `nbc` compiler and safe upload to a brick.
//! - [`config`]: the one robot-file schema (`--set`, validation), the result file, and the
//!   conversions of its sections into the typed parameters of the layers above.
//! - [`workflows`]: tune, motor-test, gyro-idle, calibrate, run on a simulation or a brick.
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
