//! The one `metrics.csv` reader: a header line of column names, then one
//! row of numbers per interval (`NaN` where there is no value yet), read
//! into columns by name.
//!
//! The reader is strict: every row has as many fields as the header and
//! every field is a number, or the whole file is refused with a
//! [`MetricsError`] naming the file, the line (1 is the header) and the
//! column. A file with a header and no rows is valid (a run before its
//! first interval).

use std::path::{Path, PathBuf};

/// Why a metrics file could not be read, or lacks what was asked of it.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    /// The file system failed (the file is missing, unreadable, not UTF-8).
    #[error("cannot read metrics file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The file is empty: not even a header line.
    #[error("metrics file {path} is empty: no header line")]
    NoHeader {
        /// The file.
        path: PathBuf,
    },
    /// A row has more or fewer fields than the header names.
    #[error("metrics file {path} line {line}: {found} fields where the header names {expected}")]
    Width {
        /// The file.
        path: PathBuf,
        /// 1-based line number (line 1 is the header).
        line: usize,
        /// Columns in the header.
        expected: usize,
        /// Fields in this row.
        found: usize,
    },
    /// A field is not a number.
    #[error("metrics file {path} line {line}, column {column:?}: {value:?} is not a number")]
    Number {
        /// The file.
        path: PathBuf,
        /// 1-based line number (line 1 is the header).
        line: usize,
        /// The column's name.
        column: String,
        /// The field as written.
        value: String,
    },
    /// The header does not name the column asked for.
    #[error("metrics file {path} has no column {column:?} (header: {header})")]
    MissingColumn {
        /// The file.
        path: PathBuf,
        /// The column asked for.
        column: String,
        /// The header line as written.
        header: String,
    },
    /// The file has a header but no row yet.
    #[error("metrics file {path} has no rows yet")]
    NoRows {
        /// The file.
        path: PathBuf,
    },
}

/// A parsed metrics file: its column names and every row's values, by column.
#[derive(Debug, Clone, PartialEq)]
pub struct Metrics {
    path: PathBuf,
    names: Vec<String>,
    /// `columns[c][r]`: column `c` of row `r`.
    columns: Vec<Vec<f64>>,
}

impl Metrics {
    /// Reads and parses the metrics file at `path`.
    pub fn read(path: &Path) -> Result<Self, MetricsError> {
        let text = std::fs::read_to_string(path).map_err(|source| MetricsError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(path, &text)
    }

    /// Parses `text`, the contents of the metrics file at `path` (which
    /// only names the file in errors).
    pub fn parse(path: &Path, text: &str) -> Result<Self, MetricsError> {
        let mut lines = text.lines();
        let header = match lines.next() {
            Some(h) if !h.is_empty() => h,
            _ => {
                return Err(MetricsError::NoHeader {
                    path: path.to_owned(),
                });
            }
        };
        let names: Vec<String> = header.split(',').map(str::to_owned).collect();
        let mut columns: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
        for (i, row) in lines.enumerate() {
            let line = i + 2;
            let fields: Vec<&str> = row.split(',').collect();
            if fields.len() != names.len() {
                return Err(MetricsError::Width {
                    path: path.to_owned(),
                    line,
                    expected: names.len(),
                    found: fields.len(),
                });
            }
            for ((field, name), column) in fields.iter().zip(&names).zip(&mut columns) {
                let value = field.parse().map_err(|_| MetricsError::Number {
                    path: path.to_owned(),
                    line,
                    column: name.clone(),
                    value: (*field).to_owned(),
                })?;
                column.push(value);
            }
        }
        Ok(Self {
            path: path.to_owned(),
            names,
            columns,
        })
    }

    /// The file this was read from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The column names, in the header's order.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// How many rows follow the header.
    pub fn rows(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }

    /// Every row's value of `column`, first row first.
    pub fn series(&self, column: &str) -> Result<&[f64], MetricsError> {
        let index = self.names.iter().position(|n| n == column).ok_or_else(|| {
            MetricsError::MissingColumn {
                path: self.path.clone(),
                column: column.to_owned(),
                header: self.names.join(","),
            }
        })?;
        Ok(&self.columns[index])
    }

    /// The last row's value of `column`.
    pub fn last(&self, column: &str) -> Result<f64, MetricsError> {
        self.series(column)?
            .last()
            .copied()
            .ok_or_else(|| MetricsError::NoRows {
                path: self.path.clone(),
            })
    }

    /// `(x, y)` for every row where both values are finite (rows of `NaN`,
    /// before any episode ended, are left out).
    pub fn points(&self, x: &str, y: &str) -> Result<Vec<(f64, f64)>, MetricsError> {
        let xs = self.series(x)?;
        let ys = self.series(y)?;
        Ok(xs
            .iter()
            .zip(ys)
            .map(|(x, y)| (*x, *y))
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect())
    }
}

/// Column `column` of the last row of the metrics file at `csv`.
pub fn last_value(csv: &Path, column: &str) -> Result<f64, MetricsError> {
    Metrics::read(csv)?.last(column)
}

/// Every row's value of column `column` of the metrics file at `csv`.
pub fn series(csv: &Path, column: &str) -> Result<Vec<f64>, MetricsError> {
    Ok(Metrics::read(csv)?.series(column)?.to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = "elapsed_s,updates,transitions,mean_return\n\
                        1.000,0,10,NaN\n\
                        2.000,5,250,-3.5000\n";

    fn path() -> &'static Path {
        Path::new("run/metrics.csv")
    }

    #[test]
    fn a_good_file_is_read_by_column_name() {
        let m = Metrics::parse(path(), GOOD).unwrap();
        assert_eq!(
            m.names(),
            ["elapsed_s", "updates", "transitions", "mean_return"]
        );
        assert_eq!(m.rows(), 2);
        assert_eq!(m.series("transitions").unwrap(), [10.0, 250.0]);
        assert_eq!(m.last("updates").unwrap(), 5.0);
        assert!(m.series("mean_return").unwrap()[0].is_nan());
        assert_eq!(
            m.points("transitions", "mean_return").unwrap(),
            [(250.0, -3.5)]
        );
    }

    #[test]
    fn last_value_and_series_read_the_file() {
        let dir = std::env::temp_dir().join(format!("runfiles-metrics-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let csv = dir.join(crate::METRICS_FILE);
        let err = last_value(&csv, "transitions").unwrap_err();
        assert!(matches!(err, MetricsError::Io { .. }), "{err}");
        assert!(err.to_string().contains("metrics.csv"), "{err}");
        std::fs::write(&csv, GOOD).unwrap();
        assert_eq!(last_value(&csv, "transitions").unwrap(), 250.0);
        assert_eq!(series(&csv, "elapsed_s").unwrap(), [1.0, 2.0]);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_missing_column_is_named() {
        let m = Metrics::parse(path(), GOOD).unwrap();
        let err = m.last("success_rate").unwrap_err();
        assert!(
            matches!(&err, MetricsError::MissingColumn { column, .. } if column == "success_rate"),
            "{err}"
        );
        let msg = err.to_string();
        assert!(
            msg.contains("run/metrics.csv") && msg.contains("success_rate"),
            "{msg}"
        );
    }

    #[test]
    fn a_malformed_number_names_its_line_and_column() {
        let text = format!("{GOOD}3.000,7,2x0,1.0\n");
        let err = Metrics::parse(path(), &text).unwrap_err();
        match &err {
            MetricsError::Number {
                line,
                column,
                value,
                ..
            } => {
                assert_eq!(*line, 4);
                assert_eq!(column, "transitions");
                assert_eq!(value, "2x0");
            }
            other => panic!("expected a Number error, got {other}"),
        }
        let msg = err.to_string();
        assert!(
            msg.contains("run/metrics.csv")
                && msg.contains("line 4")
                && msg.contains("transitions"),
            "{msg}"
        );
    }

    #[test]
    fn a_row_of_the_wrong_width_is_refused() {
        let text = format!("{GOOD}3.000,7\n");
        let err = Metrics::parse(path(), &text).unwrap_err();
        assert!(
            matches!(
                err,
                MetricsError::Width {
                    line: 4,
                    expected: 4,
                    found: 2,
                    ..
                }
            ),
            "{err}"
        );
    }

    #[test]
    fn an_empty_file_has_no_header_and_a_header_alone_no_rows() {
        let err = Metrics::parse(path(), "").unwrap_err();
        assert!(matches!(err, MetricsError::NoHeader { .. }), "{err}");
        assert!(err.to_string().contains("run/metrics.csv"), "{err}");

        let m = Metrics::parse(path(), "elapsed_s,transitions\n").unwrap();
        assert_eq!(m.rows(), 0);
        assert!(m.series("transitions").unwrap().is_empty());
        let err = m.last("transitions").unwrap_err();
        assert!(matches!(err, MetricsError::NoRows { .. }), "{err}");
    }
}
