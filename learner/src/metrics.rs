//! `metrics.csv` in the run folder: one row per interval, appended and
//! flushed as it goes, so a crash loses at most the current interval.
//! `runfiles::metrics` reads it back.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::session::MetricsRow;

/// Why the metrics file could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write metrics file {path}: {source}")]
pub struct MetricsWriteError {
    /// The file.
    pub path: PathBuf,
    /// What the OS said.
    pub source: std::io::Error,
}

/// The open metrics file.
#[derive(Debug)]
pub struct MetricsCsv {
    out: BufWriter<File>,
    path: PathBuf,
}

impl MetricsCsv {
    /// Opens `run_dir/metrics.csv`, writing the header when the file is new.
    pub fn open(run_dir: &Path) -> Result<Self, MetricsWriteError> {
        let path = run_dir.join(runfiles::METRICS_FILE);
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
            writeln!(out, "{}", MetricsRow::CSV_HEADER).map_err(error)?;
            out.flush().map_err(error)?;
        }
        Ok(Self { out, path })
    }

    /// Appends one row.
    pub fn write(&mut self, row: &MetricsRow) -> Result<(), MetricsWriteError> {
        let error = |source| MetricsWriteError {
            path: self.path.clone(),
            source,
        };
        writeln!(self.out, "{}", row.csv()).map_err(error)?;
        self.out.flush().map_err(error)
    }
}
