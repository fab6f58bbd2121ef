//! Time as a workflow sees it: the wall clock for a real brick, the virtual brick's simulated clock
//! in process (so a 10 s motor test takes milliseconds with the same 10 ms sample timing).

use std::time::Instant;

/// A clock a sampling loop can read and wait on.
pub trait Clock {
    /// Seconds since the clock's start.
    fn now_s(&self) -> f64;
    /// Waits until `t_s` (returns at once if it has passed).
    fn sleep_until_s(&self, t_s: f64);
}

/// The wall clock.
#[derive(Debug, Clone, Copy)]
pub struct RealClock {
    start: Instant,
}

impl RealClock {
    /// A clock starting now.
    pub fn new() -> RealClock {
        RealClock {
            start: Instant::now(),
        }
    }
}

impl Default for RealClock {
    fn default() -> Self {
        RealClock::new()
    }
}

impl Clock for RealClock {
    fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    fn sleep_until_s(&self, t_s: f64) {
        let wait = t_s - self.now_s();
        if wait > 0.0 {
            std::thread::sleep(std::time::Duration::from_secs_f64(wait));
        }
    }
}
