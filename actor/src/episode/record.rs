//! Per-episode records for diagnosis (`runfiles::record`), one JSON line
//! per episode appended to `episodes-<robot>.jsonl` in the run folder and
//! flushed at once (a crash loses at most the episode under way).
//! `deploy/diagnose RUN` draws them.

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

/// The open records file of one robot.
#[derive(Debug)]
pub struct EpisodeLog {
    path: PathBuf,
    file: std::fs::File,
}

impl EpisodeLog {
    /// Opens (appending) `run_dir/episodes-<robot>.jsonl`.
    pub fn open(run_dir: &Path, robot: &str) -> std::io::Result<Self> {
        let path = run_dir.join(runfiles::episode_records_file(robot));
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)?;
        Ok(Self { path, file })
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
    }
}
