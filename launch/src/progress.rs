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

/// One status line from the learner's newest metrics row.
pub fn print_progress(run_dir: &Path, elapsed: Duration) {
    // Before the learner's first row there is nothing to show; a damaged
    // file shows nothing rather than a guess.
    let Ok(metrics) = runfiles::metrics::Metrics::read(&run_dir.join(runfiles::METRICS_FILE))
    else {
        return;
    };
    let get = |name: &str| metrics.last(name).map_or_else(|_| "-".to_owned(), shown);
    eprint!(
        "\r[{:>6.0}s] samples {:>8}  episodes {:>6}  updates {:>7}  {:>5} upd/s  utd {:>5}  return {:>8}  success {:>6}  lost {}   ",
        elapsed.as_secs_f64(),
        get("transitions"),
        get("episodes"),
        get("updates"),
        get("updates_per_s"),
        get("achieved_utd"),
        get("mean_return"),
        get("success_rate"),
        get("lost"),
    );
    let _ = std::io::stderr().flush();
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
}
