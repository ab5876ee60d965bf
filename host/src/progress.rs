//! Progress on the terminal for long work: a spinner, and lines printed above
//! a bar without breaking it.

use indicatif::ProgressBar;
use std::time::Duration;

/// A spinner that says `what` and ticks on its own.
pub fn spinner(what: &str) -> ProgressBar {
    let progress = ProgressBar::new_spinner();
    progress.set_message(what.to_string());
    progress.enable_steady_tick(Duration::from_millis(120));
    progress
}

/// Prints a line above `progress`, or on stderr when the bar is hidden (output
/// not a terminal), where indicatif would drop it.
pub fn say(progress: &ProgressBar, line: impl AsRef<str>) {
    if progress.is_hidden() {
        eprintln!("{}", line.as_ref());
    } else {
        progress.println(line.as_ref());
    }
}
