//! Ingest of transitions from every actor, and the interval metrics the
//! learner writes while it runs.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use shm_schemas::{IngestStats, TransitionSubscriber};

/// Why the metrics file could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write metrics file {path}: {source}")]
pub struct MetricsWriteError {
    /// The file.
    pub path: PathBuf,
    /// What the OS said.
    pub source: std::io::Error,
}

/// One interval row of `metrics.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct IngestRow {
    /// Seconds since the learner started.
    pub elapsed_s: f64,
    /// Valid transitions received so far.
    pub transitions: u64,
    /// Refused transitions so far.
    pub rejected: u64,
    /// Transitions lost in transport so far.
    pub lost: u64,
    /// Episodes seen so far (transitions flagged first).
    pub episodes: u64,
    /// Transitions per second over the interval.
    pub transitions_per_s: f64,
    /// Payload megabytes per second over the interval.
    pub mb_per_s: f64,
    /// Mean send-to-receive latency over the interval, microseconds.
    pub mean_latency_us: f64,
}

/// Drains a [`TransitionSubscriber`] and keeps the interval metrics.
#[derive(Debug)]
pub struct IngestMeter {
    started: Instant,
    last_row_at: Instant,
    last_transitions: u64,
    last_bytes: u64,
    episodes: u64,
    latency_sum_ns: u128,
    latency_count: u64,
    csv: BufWriter<File>,
    path: PathBuf,
}

impl IngestMeter {
    /// Header of `metrics.csv`.
    pub const CSV_HEADER: &'static str =
        "elapsed_s,transitions,rejected,lost,episodes,transitions_per_s,mb_per_s,mean_latency_us";

    /// Creates `run_dir/metrics.csv` (appending if it exists).
    pub fn create(run_dir: &Path) -> Result<Self, MetricsWriteError> {
        let path = run_dir.join("metrics.csv");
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
        let mut csv = BufWriter::new(file);
        if !existed {
            writeln!(csv, "{}", Self::CSV_HEADER).map_err(error)?;
            csv.flush().map_err(error)?;
        }
        let now = Instant::now();
        Ok(Self {
            started: now,
            last_row_at: now,
            last_transitions: 0,
            last_bytes: 0,
            episodes: 0,
            latency_sum_ns: 0,
            latency_count: 0,
            csv,
            path,
        })
    }

    /// Receives every waiting transition; returns how many arrived.
    pub fn drain(
        &mut self,
        subscriber: &mut TransitionSubscriber,
    ) -> Result<u64, shm_schemas::TransitionReceiveError> {
        let mut n = 0;
        while let Some(t) = subscriber.receive()? {
            let h = t.header();
            if h.flags.contains(shm_schemas::TransitionFlags::FIRST) {
                self.episodes += 1;
            }
            let now = shm_schemas::clock::monotonic_ns();
            self.latency_sum_ns += u128::from(now.saturating_sub(h.sent_ns));
            self.latency_count += 1;
            n += 1;
        }
        Ok(n)
    }

    /// Whether `interval` has passed since the last row.
    pub fn row_due(&self, interval: Duration) -> bool {
        self.last_row_at.elapsed() >= interval
    }

    /// Appends one row for the interval since the last row and returns it.
    pub fn write_row(&mut self, stats: &IngestStats) -> Result<IngestRow, MetricsWriteError> {
        let now = Instant::now();
        let dt = now.duration_since(self.last_row_at).as_secs_f64().max(1e-9);
        let row = IngestRow {
            elapsed_s: now.duration_since(self.started).as_secs_f64(),
            transitions: stats.received,
            rejected: stats.rejected,
            lost: stats.lost,
            episodes: self.episodes,
            transitions_per_s: (stats.received - self.last_transitions) as f64 / dt,
            mb_per_s: (stats.received_bytes - self.last_bytes) as f64 / dt / 1e6,
            mean_latency_us: if self.latency_count == 0 {
                0.0
            } else {
                self.latency_sum_ns as f64 / self.latency_count as f64 / 1e3
            },
        };
        self.last_row_at = now;
        self.last_transitions = stats.received;
        self.last_bytes = stats.received_bytes;
        self.latency_sum_ns = 0;
        self.latency_count = 0;
        let error = |source| MetricsWriteError {
            path: self.path.clone(),
            source,
        };
        writeln!(
            self.csv,
            "{:.3},{},{},{},{},{:.1},{:.3},{:.1}",
            row.elapsed_s,
            row.transitions,
            row.rejected,
            row.lost,
            row.episodes,
            row.transitions_per_s,
            row.mb_per_s,
            row.mean_latency_us
        )
        .map_err(error)?;
        self.csv.flush().map_err(error)?;
        Ok(row)
    }
}
