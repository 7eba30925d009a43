//! The progress line and the learner's `RUN_DIR/metrics.csv` as launch
//! reads it: the newest row's `transitions` (for `--samples`) and a status
//! line of a few columns. The file is re-read whole each time: it is small
//! and the learner appends to it, so nothing is kept between reads.

use std::io::Write;
use std::path::Path;
use std::time::Duration;

/// The learner's newest `transitions` count in DIR/metrics.csv (0 before
/// the first row).
pub fn transitions_so_far(run_dir: &Path) -> u64 {
    runfiles::metrics::last_value(&run_dir.join(runfiles::METRICS_FILE), "transitions")
        .map_or(0, |v| v as u64)
}

/// The status line: rewritten in place on a terminal at each new metrics
/// row (the learner writes one a second); in a log (stderr not a
/// terminal), one line per [`LOG_INTERVAL`] and the last one at the end.
#[derive(Debug)]
pub struct Progress {
    rows_shown: usize,
    /// A line shown in place that has not ended yet.
    line_open: bool,
    terminal: bool,
    /// When a line last went to a log.
    logged_at: Option<Duration>,
}

/// How often the progress line goes to a log.
pub const LOG_INTERVAL: Duration = Duration::from_secs(10);

impl Progress {
    /// A status line on stderr, in place when stderr is a terminal.
    pub fn on_stderr() -> Self {
        use std::io::IsTerminal;
        Self {
            rows_shown: 0,
            line_open: false,
            terminal: std::io::stderr().is_terminal(),
            logged_at: None,
        }
    }

    /// Shows the newest row if it has not been shown (in a log, once per
    /// interval).
    pub fn show(&mut self, run_dir: &Path, elapsed: Duration) {
        if !self.due(elapsed) {
            return;
        }
        let Some(line) = self.line(run_dir, elapsed) else {
            return;
        };
        self.logged_at = Some(elapsed);
        if self.terminal {
            eprint!("\r{line}   ");
            self.line_open = true;
        } else {
            eprintln!("{line}");
        }
        let _ = std::io::stderr().flush();
    }

    /// Ends the line shown in place, before other output (in a log every
    /// line has ended already: nothing).
    pub fn end_line(&mut self) {
        if self.line_open {
            eprintln!();
            self.line_open = false;
        }
    }

    /// Shows the newest row whatever the interval (the run's last line).
    pub fn show_last(&mut self, run_dir: &Path, elapsed: Duration) {
        self.logged_at = None;
        self.show(run_dir, elapsed);
    }

    /// Whether a line may go out now.
    fn due(&self, elapsed: Duration) -> bool {
        self.terminal || self.logged_at.is_none_or(|t| elapsed >= t + LOG_INTERVAL)
    }

    /// The line for the newest row, once per row; `None` before the
    /// learner's first row, for a row already shown, and for a damaged
    /// file (nothing rather than a guess).
    fn line(&mut self, run_dir: &Path, elapsed: Duration) -> Option<String> {
        let metrics =
            runfiles::metrics::Metrics::read(&run_dir.join(runfiles::METRICS_FILE)).ok()?;
        if metrics.rows() == 0 || metrics.rows() == self.rows_shown {
            return None;
        }
        self.rows_shown = metrics.rows();
        let get = |name: &str| metrics.last(name).map_or_else(|_| "-".to_owned(), shown);
        Some(format!(
            "[{:>6.0}s] samples {:>8}  episodes {:>6}  updates {:>7}  {:>5} upd/s  utd {:>5}  return {:>8}  success {:>6}  lost {}",
            elapsed.as_secs_f64(),
            get("transitions"),
            get("episodes"),
            get("updates"),
            get("updates_per_s"),
            get("achieved_utd"),
            get("mean_return"),
            get("success_rate"),
            get("lost"),
        ))
    }
}

/// A metrics value as the progress line shows it: counts whole, rates and
/// returns to three decimals.
fn shown(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{v:.0}")
    } else {
        format!("{v:.3}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh folder under the system's temp dir.
    fn scratch(name: &str) -> std::path::PathBuf {
        let dir =
            std::env::temp_dir().join(format!("launch-progress-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn transitions_come_from_the_newest_row() {
        let dir = scratch("rows");
        assert_eq!(transitions_so_far(&dir), 0, "no file yet");
        std::fs::write(dir.join("metrics.csv"), "updates,transitions\n").unwrap();
        assert_eq!(transitions_so_far(&dir), 0, "header only");
        std::fs::write(dir.join("metrics.csv"), "updates,transitions\n1,40\n3,90\n").unwrap();
        assert_eq!(transitions_so_far(&dir), 90);
        std::fs::write(dir.join("metrics.csv"), "updates,episodes\n1,40\n").unwrap();
        assert_eq!(transitions_so_far(&dir), 0, "no such column");
        std::fs::write(dir.join("metrics.csv"), "transitions\nx\n").unwrap();
        assert_eq!(transitions_so_far(&dir), 0, "not a number");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn each_row_is_shown_once() {
        let dir = scratch("once");
        let mut p = Progress {
            rows_shown: 0,
            line_open: false,
            terminal: false,
            logged_at: None,
        };
        let at = Duration::from_secs(3);
        assert_eq!(p.line(&dir, at), None, "no file yet");
        std::fs::write(dir.join("metrics.csv"), "updates,transitions\n1,40\n").unwrap();
        let first = p.line(&dir, at).expect("a new row");
        assert!(first.contains("samples       40"), "{first}");
        assert_eq!(p.line(&dir, at), None, "the same row again");
        std::fs::write(dir.join("metrics.csv"), "updates,transitions\n1,40\n2,80\n").unwrap();
        assert!(p.line(&dir, at).expect("the next row").contains("80"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_log_gets_one_line_per_interval_and_a_terminal_every_row() {
        let log = Progress {
            rows_shown: 0,
            line_open: false,
            terminal: false,
            logged_at: Some(Duration::from_secs(5)),
        };
        assert!(!log.due(Duration::from_secs(6)));
        assert!(!log.due(Duration::from_secs(14)));
        assert!(log.due(Duration::from_secs(15)));
        let fresh = Progress {
            logged_at: None,
            ..log
        };
        assert!(fresh.due(Duration::from_secs(1)), "the first line goes out");
        let terminal = Progress {
            terminal: true,
            logged_at: Some(Duration::from_secs(5)),
            rows_shown: 0,
            line_open: false,
        };
        assert!(terminal.due(Duration::from_secs(6)));
    }
}
