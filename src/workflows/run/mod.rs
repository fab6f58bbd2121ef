//! `nxtbal run`: the controller in closed loop, on a simulated robot or on a brick.
//!
//! - [`sim`]: the seed's program on the seed's pendulum (and the deployed loop both share);
//! - [`robot`]: any template on the NXTway-GS robot, through the one closed-loop driver;
//! - [`brick`]: the deployed program (or the host loop) on a brick, recorded as it runs, with
//!   its flight record pulled and judged when it ends.

pub mod brick;
pub mod robot;
pub mod sim;
