//! Control: cost functions over simulated runs, classical designs (Ziegler–Nichols, pole
//! placement, LQR) and the `tune` workflow that ties them to the optimiser.

pub mod cost;
pub mod deployed;
pub mod design;
pub mod driver;
pub mod program;
pub mod robust;
pub mod servo;
pub mod tune;
