//! The progress bar over an invocation's runs, with an estimate of the
//! time left: each cell (task, method, seed) is one unit, its training
//! counted by the learner's samples and its evaluation by the episodes
//! recorded. On a terminal the bar is redrawn in place every second; in a
//! log, one line every [`LOG_INTERVAL`].

use std::io::Write;
use std::time::{Duration, Instant};

/// How often the bar goes to a log.
pub const LOG_INTERVAL: Duration = Duration::from_secs(30);
/// Characters of the bar itself.
const WIDTH: usize = 30;
/// The share of a trained cell's time its training takes (the playpen's
/// 1,200-sample runs: 1.6 to 2.1 minutes of training, 0.2 to 0.4 of
/// evaluation).
pub const TRAINING_SHARE: f64 = 0.85;

/// The bar of one invocation.
#[derive(Debug)]
pub struct Bar {
    cells: usize,
    done: usize,
    started: Instant,
    terminal: bool,
    logged_at: Option<Instant>,
}

impl Bar {
    /// A bar over `cells` runs, on stderr.
    pub fn new(cells: usize) -> Self {
        use std::io::IsTerminal;
        Self {
            cells,
            done: 0,
            started: Instant::now(),
            terminal: std::io::stderr().is_terminal(),
            logged_at: None,
        }
    }

    /// The cell under way is `within` (0 to 1) done, doing `what`.
    pub fn show(&mut self, within: f64, what: &str) {
        let now = Instant::now();
        if !self.terminal && self.logged_at.is_some_and(|t| now < t + LOG_INTERVAL) {
            return;
        }
        self.logged_at = Some(now);
        let text = line(self.done, self.cells, within, self.started.elapsed(), what);
        if self.terminal {
            eprint!("\r{text}\x1b[K");
        } else {
            eprintln!("{text}");
        }
        let _ = std::io::stderr().flush();
    }

    /// A cell is over: the next line starts afresh.
    pub fn cell_done(&mut self) {
        self.done += 1;
        if self.terminal {
            eprintln!();
        }
    }
}

/// The bar's text: `done` of `cells` runs over and the next `within`
/// done, `elapsed` since the start.
pub fn line(done: usize, cells: usize, within: f64, elapsed: Duration, what: &str) -> String {
    let fraction = if cells == 0 {
        1.0
    } else {
        ((done as f64 + within.clamp(0.0, 1.0)) / cells as f64).min(1.0)
    };
    let filled = (fraction * WIDTH as f64).round() as usize;
    let minutes = elapsed.as_secs_f64() / 60.0;
    let left = if fraction > 0.0 {
        format!("~{:.0} min left", minutes * (1.0 - fraction) / fraction)
    } else {
        "time left unknown".to_owned()
    };
    format!(
        "[{}{}] {:>3.0}%  run {} of {cells}  {minutes:.0} min so far, {left}  {what}",
        "#".repeat(filled),
        "-".repeat(WIDTH - filled),
        100.0 * fraction,
        (done + 1).min(cells),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_estimate_scales_the_time_so_far_by_what_is_left() {
        let l = line(1, 4, 0.0, Duration::from_secs(600), "sweep ours seed 0");
        assert!(
            l.starts_with(&format!("[{}{}]", "#".repeat(8), "-".repeat(22))),
            "{l}"
        );
        assert!(l.contains(" 25%") && l.contains("run 2 of 4"), "{l}");
        // A quarter in 10 minutes: 30 more.
        assert!(l.contains("10 min so far, ~30 min left"), "{l}");
        assert!(l.ends_with("sweep ours seed 0"));
        let start = line(0, 4, 0.0, Duration::ZERO, "x");
        assert!(start.contains("time left unknown"), "{start}");
        let end = line(4, 4, 0.7, Duration::from_secs(60), "x");
        assert!(end.contains("100%") && end.contains("run 4 of 4"), "{end}");
    }
}
