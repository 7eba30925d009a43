//! What a run folder holds, without libtorch: the names of its files, the
//! one `metrics.csv` reader, and the plots drawn from that file.
//!
//! - this file: the file names, as constants (and functions for the
//!   per-robot summaries, recordings and videos), and [`unused_path`].
//! - [`metrics`]: `metrics.csv` parsed by column name ([`metrics::Metrics`],
//!   [`metrics::last_value`], [`metrics::series`]) with a typed
//!   [`metrics::MetricsError`] naming the file, the line and the column.
//! - [`plot`]: `learning_curve.png`, the paper's Figure 4 and any chart of
//!   lines ([`plot::draw_lines`]).
//! - [`record`]: one episode's record (`episodes-<robot>.jsonl`).
//! - [`tensorboard`]: TensorBoard event files of the learner's scalars.
//! - [`manifest`]: `manifest.json`, what produced a run (commit, task file
//!   hash, seeds, clock, machine).
//! - [`runs`]: where a run lives when nobody says (`runs/<stamp>-<task>`,
//!   `runs/latest`) and what a process joining one reads from its folder.
//! - [`diagnose`]: a run's diagnosis, figures and a summary, from its
//!   records, `episodes.csv` and `metrics.csv` (`deploy/diagnose RUN`).
//!
//! The learner writes `metrics.csv`, the policy and the checkpoint; the
//! actors write their summaries; launch, experiments and the end-to-end
//! tests read them.

pub mod diagnose;
pub mod manifest;
pub mod metrics;
pub mod plot;
pub mod record;
pub mod runs;
pub mod tensorboard;

use std::path::{Path, PathBuf};

/// The learner's metrics, one row per interval (`learner::metrics::MetricsCsv`).
pub const METRICS_FILE: &str = "metrics.csv";
/// The learner's per-episode rows: `episodes.csv`.
pub const EPISODES_FILE: &str = "episodes.csv";
/// Where `diagnose` draws its figures: `RUN/diagnose/`.
pub const DIAGNOSE_DIR: &str = "diagnose";
/// The newest policy's weights (safetensors), for `actor --weights`.
pub const POLICY_FILE: &str = "policy.safetensors";
/// The newest policy's version and size, for people.
pub const POLICY_JSON_FILE: &str = "policy.json";
/// The learner's checkpoint (agent and replay), for `--resume`.
pub const CHECKPOINT_FILE: &str = "checkpoint.bin";
/// The learner's journal of the transitions its checkpoint does not hold
/// yet, replayed on `--resume`.
pub const JOURNAL_FILE: &str = "journal.bin";
/// Mean return and success rate against samples, drawn from [`METRICS_FILE`].
pub const LEARNING_CURVE_FILE: &str = "learning_curve.png";
/// How an actor's training summary starts: `actor-<robot>.json`.
pub const ACTOR_SUMMARY_PREFIX: &str = "actor-";
/// How an actor's evaluation summary starts: `eval-<robot>.json`.
pub const EVAL_SUMMARY_PREFIX: &str = "eval-";
/// How either summary ends.
pub const SUMMARY_SUFFIX: &str = ".json";

/// `actor-<robot>.json`: the training counters of the actor driving `robot`.
pub fn actor_summary_file(robot: &str) -> String {
    format!("{ACTOR_SUMMARY_PREFIX}{robot}{SUMMARY_SUFFIX}")
}

/// How a robot's episode records start: `episodes-<robot>.jsonl`.
pub const EPISODE_RECORDS_PREFIX: &str = "episodes-";
/// How they end.
pub const EPISODE_RECORDS_SUFFIX: &str = ".jsonl";

/// `episodes-<robot>.jsonl`: one record per episode of the actor driving
/// `robot` (controllers, distances to the goal, ends), for `diagnose`.
pub fn episode_records_file(robot: &str) -> String {
    format!("{EPISODE_RECORDS_PREFIX}{robot}{EPISODE_RECORDS_SUFFIX}")
}

/// Whether a file name is some robot's `episodes-<robot>.jsonl`.
pub fn is_episode_records_file(name: &str) -> bool {
    name.starts_with(EPISODE_RECORDS_PREFIX) && name.ends_with(EPISODE_RECORDS_SUFFIX)
}

/// `eval-<robot>.json`: the evaluation counters of the actor driving `robot`.
pub fn eval_summary_file(robot: &str) -> String {
    format!("{EVAL_SUMMARY_PREFIX}{robot}{SUMMARY_SUFFIX}")
}

/// Whether a file name is some robot's `eval-<robot>.json`.
pub fn is_eval_summary_file(name: &str) -> bool {
    name.starts_with(EVAL_SUMMARY_PREFIX) && name.ends_with(SUMMARY_SUFFIX)
}

/// The folder of a run's evaluation videos.
pub const VIDEOS_DIR: &str = "videos";

/// `eval-<robot>-<episode>.gif`: one evaluation episode's video (in
/// [`VIDEOS_DIR`]).
pub fn eval_video_file(robot: &str, episode: u64) -> String {
    format!("eval-{robot}-{episode:03}.gif")
}

/// `recording-<robot>.rrd` (training) or `eval-recording-<robot>.rrd`
/// (evaluation): the run's rerun recording of `robot`.
pub fn recording_file(robot: &str, eval: bool) -> String {
    let what = if eval { "eval-recording" } else { "recording" };
    format!("{what}-{robot}.rrd")
}

/// `dir/name` when no such file exists yet, else the first free
/// `dir/<stem>.<i>.<ext>` beside it (`i` from 1): a file a run writes
/// again (an actor restarted, an attempt that keeps its episode number)
/// never replaces the one before.
pub fn unused_path(dir: &Path, name: &str) -> PathBuf {
    let (stem, ext) = name.rsplit_once('.').unwrap_or((name, ""));
    let dot = if ext.is_empty() { "" } else { "." };
    (0u64..)
        .map(|i| match i {
            0 => dir.join(name),
            i => dir.join(format!("{stem}.{i}{dot}{ext}")),
        })
        .find(|p| !p.exists())
        .unwrap_or_else(|| dir.join(name))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_name_in_use_gets_the_first_free_number_beside_it() {
        let dir = std::env::temp_dir().join(format!("unused-path-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(unused_path(&dir, "a.gif"), dir.join("a.gif"));
        std::fs::write(dir.join("a.gif"), b"").unwrap();
        assert_eq!(unused_path(&dir, "a.gif"), dir.join("a.1.gif"));
        std::fs::write(dir.join("a.1.gif"), b"").unwrap();
        assert_eq!(unused_path(&dir, "a.gif"), dir.join("a.2.gif"));
        assert_eq!(eval_video_file("spot-1", 7), "eval-spot-1-007.gif");
        assert_eq!(recording_file("spot-1", true), "eval-recording-spot-1.rrd");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_summaries_are_named_after_their_robot() {
        assert_eq!(actor_summary_file("spot-1"), "actor-spot-1.json");
        assert_eq!(eval_summary_file("spot-1"), "eval-spot-1.json");
        assert!(is_eval_summary_file(&eval_summary_file("spot-2")));
        assert!(!is_eval_summary_file(&actor_summary_file("spot-2")));
        assert!(!is_eval_summary_file("eval-spot-1.log"));
        assert!(is_episode_records_file(&episode_records_file("spot-1")));
        assert!(!is_episode_records_file("episodes.csv"));
    }
}
