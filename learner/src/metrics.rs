//! `metrics.csv` in the run folder: one row per interval, appended and
//! flushed as it goes, so a crash loses at most the current interval; and
//! `episodes.csv`, one row per finished episode (the critic's estimate at
//! its start against the return that followed). `runfiles::metrics` reads
//! both back.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::session::{EpisodeStat, MetricsRow};

/// Why the metrics file could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write metrics file {path}: {source}")]
pub struct MetricsWriteError {
    /// The file.
    pub path: PathBuf,
    /// What the OS said.
    pub source: std::io::Error,
}

/// An open CSV file of the run folder, appended to and flushed per row.
#[derive(Debug)]
pub struct CsvLog {
    out: BufWriter<File>,
    path: PathBuf,
}

/// The open `metrics.csv`.
pub type MetricsCsv = CsvLog;

impl CsvLog {
    /// Opens `run_dir/metrics.csv`, writing the header when the file is new.
    pub fn open(run_dir: &Path) -> Result<Self, MetricsWriteError> {
        Self::open_file(run_dir, runfiles::METRICS_FILE, MetricsRow::CSV_HEADER)
    }

    /// Opens `run_dir/episodes.csv`, writing the header when the file is new.
    pub fn open_episodes(run_dir: &Path) -> Result<Self, MetricsWriteError> {
        Self::open_file(run_dir, runfiles::EPISODES_FILE, EpisodeStat::CSV_HEADER)
    }

    fn open_file(run_dir: &Path, name: &str, header: &str) -> Result<Self, MetricsWriteError> {
        let path = run_dir.join(name);
        let error = |source| MetricsWriteError {
            path: path.clone(),
            source,
        };
        let existed = path.exists();
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(error)?;
        let mut out = BufWriter::new(file);
        if !existed {
            writeln!(out, "{header}").map_err(error)?;
            out.flush().map_err(error)?;
        }
        Ok(Self { out, path })
    }

    /// Appends one metrics row.
    pub fn write(&mut self, row: &MetricsRow) -> Result<(), MetricsWriteError> {
        self.write_line(&row.csv())
    }

    /// Appends one episode row.
    pub fn write_episode(&mut self, row: &EpisodeStat) -> Result<(), MetricsWriteError> {
        self.write_line(&row.csv())
    }

    fn write_line(&mut self, line: &str) -> Result<(), MetricsWriteError> {
        let error = |source| MetricsWriteError {
            path: self.path.clone(),
            source,
        };
        writeln!(self.out, "{line}").map_err(error)?;
        self.out.flush().map_err(error)
    }
}
