//! indicatif adapters for the library's progress observers.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use nxtbal::optim::{HistoryPoint, Observer};

/// A bar over the evaluation budget; hidden when stderr is not a terminal or with `--quiet`.
pub struct SwarmBar {
    bar: ProgressBar,
}

impl SwarmBar {
    /// A bar for `budget` evaluations.
    pub fn new(budget: u64, quiet: bool) -> SwarmBar {
        SwarmBar {
            bar: bar(
                budget,
                "{spinner} tuning [{bar:30}] {pos}/{len} evaluations, best cost {msg}, {eta} left ({elapsed})",
                quiet,
            ),
        }
    }

    /// Removes the bar.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

impl Observer for SwarmBar {
    fn on_iter(&mut self, point: &HistoryPoint, _budget: u64) {
        self.bar.set_position(point.evaluations);
        self.bar.set_message(format!("{:.3e}", point.best_cost));
    }
}

/// A bar on stderr over `len` steps drawn with `template`; hidden with `quiet` (and by indicatif
/// when stderr is not a terminal).
pub fn bar(len: u64, template: &str, quiet: bool) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    if quiet {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template(template)
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar
}

/// A bar over a host-polled capture's samples, with the time left.
pub fn capture_bar(samples: u64, quiet: bool) -> ProgressBar {
    bar(
        samples,
        "capturing [{bar:30}] {pos}/{len} samples, {eta} left ({elapsed})",
        quiet,
    )
}
