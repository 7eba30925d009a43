//! `metrics.csv` in the run folder: one row per interval, appended and
//! flushed as it goes, so a crash loses at most the current interval; and
//! `episodes.csv`, one row per finished episode (the critic's estimate at
//! its start against the return that followed). `runfiles::metrics` reads
//! both back. Every row also goes to a TensorBoard event file in the run
//! folder (`runfiles::tensorboard`), its columns as scalars under
//! `metrics/` and `episodes/`, at the step of its `transitions` column.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use runfiles::tensorboard::{EventWriter, csv_fields};

use crate::session::{EpisodeStat, MetricsRow};

/// Why the metrics file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum MetricsWriteError {
    /// The CSV file.
    #[error("cannot write metrics file {path}: {source}")]
    Csv {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The TensorBoard event file.
    #[error(transparent)]
    Events(#[from] runfiles::tensorboard::EventsError),
}

/// An open CSV file of the run folder, appended to and flushed per row,
/// and its rows' TensorBoard events.
#[derive(Debug)]
pub struct CsvLog {
    out: BufWriter<File>,
    path: PathBuf,
    header: &'static str,
    events: EventWriter,
    /// The events' tag prefix.
    prefix: &'static str,
}

/// The open `metrics.csv`.
pub type MetricsCsv = CsvLog;

impl CsvLog {
    /// Opens `run_dir/metrics.csv`, writing the header when the file is new.
    pub fn open(run_dir: &Path) -> Result<Self, MetricsWriteError> {
        Self::open_file(
            run_dir,
            runfiles::METRICS_FILE,
            MetricsRow::CSV_HEADER,
            "metrics",
        )
    }

    /// Opens `run_dir/episodes.csv`, writing the header when the file is new.
    pub fn open_episodes(run_dir: &Path) -> Result<Self, MetricsWriteError> {
        Self::open_file(
            run_dir,
            runfiles::EPISODES_FILE,
            EpisodeStat::CSV_HEADER,
            "episodes",
        )
    }

    fn open_file(
        run_dir: &Path,
        name: &str,
        header: &'static str,
        prefix: &'static str,
    ) -> Result<Self, MetricsWriteError> {
        let path = run_dir.join(name);
        let error = |source| MetricsWriteError::Csv {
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
        let events = EventWriter::create(run_dir)?;
        Ok(Self {
            out,
            path,
            header,
            events,
            prefix,
        })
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
        let error = |source| MetricsWriteError::Csv {
            path: self.path.clone(),
            source,
        };
        writeln!(self.out, "{line}").map_err(error)?;
        self.out.flush().map_err(error)?;
        let fields = csv_fields(self.header, line);
        let step = fields
            .iter()
            .find(|(name, _)| *name == "transitions")
            .map_or(0, |(_, v)| *v as u64);
        self.events.scalars(self.prefix, step, fields)?;
        Ok(())
    }
}
