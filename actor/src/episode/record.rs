//! Per-episode records for diagnosis (`runfiles::record`), one JSON line
//! per episode appended to `episodes-<robot>.jsonl` in the run folder and
//! flushed at once (a crash loses at most the episode under way), and its
//! summary numbers as TensorBoard scalars (`<robot>/return`,
//! `<robot>/success`, ... at the episode's number) in an event file of the
//! robot's own. `deploy/diagnose RUN` draws the records.

use std::io::Write;
use std::path::{Path, PathBuf};

pub use runfiles::record::{EndReason, EpisodeRecord, TdEnd};
use shm_schemas::Controller;

/// The name a controller has in a record.
pub fn controller_name(c: Controller) -> &'static str {
    match c {
        Controller::Prior => runfiles::record::PRIOR,
        Controller::Policy => "policy",
        Controller::Residual => "residual",
    }
}

/// The open records file of one robot, and its event file.
#[derive(Debug)]
pub struct EpisodeLog {
    path: PathBuf,
    file: std::fs::File,
    robot: String,
    events: Option<runfiles::tensorboard::EventWriter>,
}

impl EpisodeLog {
    /// Opens (appending) `run_dir/episodes-<robot>.jsonl`.
    pub fn open(run_dir: &Path, robot: &str) -> std::io::Result<Self> {
        let path = run_dir.join(runfiles::episode_records_file(robot));
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)?;
        // Scalars are a view for people: a folder that takes no event file
        // costs them, not the practice.
        let events = runfiles::tensorboard::EventWriter::create(run_dir)
            .map_err(|e| tracing::warn!("{e}"))
            .ok();
        Ok(Self {
            path,
            file,
            robot: robot.to_owned(),
            events,
        })
    }

    /// Appends one record; a failure is logged (diagnosis must not stop
    /// practice).
    pub fn write(&mut self, record: &EpisodeRecord) {
        let line = match serde_json::to_string(record) {
            Ok(l) => l,
            Err(e) => {
                tracing::warn!("episode record: {e}");
                return;
            }
        };
        if let Err(e) = writeln!(self.file, "{line}").and_then(|()| self.file.flush()) {
            tracing::warn!("writing {}: {e}", self.path.display());
        }
        if let Some(events) = self.events.as_mut()
            && let Err(e) = events.scalars(&self.robot, record.episode, scalars(record))
        {
            tracing::warn!("{e}");
        }
    }
}

/// An episode's summary numbers, by name.
fn scalars(r: &EpisodeRecord) -> Vec<(&'static str, f64)> {
    let steps = r.rewards.len();
    let share = |n: usize| {
        if steps == 0 {
            0.0
        } else {
            n as f64 / steps as f64
        }
    };
    let prior = r
        .controllers
        .iter()
        .filter(|c| *c == runfiles::record::PRIOR)
        .count();
    let flag = |b: bool| if b { 1.0 } else { 0.0 };
    let mut v = vec![
        ("return", r.rewards.iter().sum()),
        ("success", flag(r.success)),
        ("steps", steps as f64),
        ("prior_share", share(prior)),
        ("saturated_share", share(r.saturated as usize)),
        ("grasp_failures", r.grasp_failures as f64),
        (
            "lost_detection",
            flag(r.end == Some(EndReason::LostDetection)),
        ),
        ("skipped", flag(r.end == Some(EndReason::Skipped))),
        ("policy_version", r.policy_version as f64),
    ];
    if let Some(d) = r.distance_m.last() {
        v.push(("final_distance_m", *d));
    }
    if let Some(y) = r.yaw_error_rad.last() {
        v.push(("final_yaw_error_rad", *y));
    }
    v
}
