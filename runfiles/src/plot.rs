//! `learning_curve.png`: mean return and success rate against samples,
//! drawn from `metrics.csv` (so a resumed run's curve includes what came
//! before it); and the paper's Figure 4, success rate against samples with
//! one line per method ([`draw_success_curves`]).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;

use crate::metrics::{Metrics, MetricsError};

const FONT_FILE: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// Whether a font for labels could be registered (Debian's fonts-dejavu-core,
/// installed by deploy/setup); without one the curves are drawn unlabelled.
fn font_available() -> bool {
    static FONT: OnceLock<bool> = OnceLock::new();
    *FONT.get_or_init(|| {
        let Ok(bytes) = std::fs::read(FONT_FILE) else {
            return false;
        };
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok()
    })
}

/// Why the plot could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The metrics file could not be read.
    #[error("drawing {path}: {source}")]
    Metrics {
        /// The image.
        path: PathBuf,
        /// What was wrong with the metrics.
        source: MetricsError,
    },
    /// Drawing or writing the image failed.
    #[error("drawing {path}: {why}")]
    Draw {
        /// The image.
        path: PathBuf,
        /// What failed.
        why: String,
    },
}

/// Redraws `png` from the metrics CSV at `csv_path`.
pub fn draw_learning_curve(csv_path: &Path, png: &Path) -> Result<(), PlotError> {
    let err = |why: String| PlotError::Draw {
        path: png.to_owned(),
        why,
    };
    let metrics_err = |source| PlotError::Metrics {
        path: png.to_owned(),
        source,
    };
    let metrics = Metrics::read(csv_path).map_err(metrics_err)?;
    let returns = metrics
        .points("transitions", "mean_return")
        .map_err(metrics_err)?;
    let success = metrics
        .points("transitions", "success_rate")
        .map_err(metrics_err)?;
    let labels = font_available();
    let root = BitMapBackend::new(png, (900, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let (top, bottom) = root.split_vertically(350);
    for (area, series, name, colour) in [
        (&top, &returns, "mean return (last 20 episodes)", BLUE),
        (&bottom, &success, "success rate (last 20 episodes)", RED),
    ] {
        let x_max = series.iter().map(|p| p.0).fold(1.0, f64::max);
        let (mut y_min, mut y_max) = series
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p.1), hi.max(p.1))
            });
        if !y_min.is_finite() || !y_max.is_finite() {
            (y_min, y_max) = (0.0, 1.0);
        }
        if (y_max - y_min).abs() < 1e-9 {
            y_max = y_min + 1.0;
        }
        let mut builder = ChartBuilder::on(area);
        builder.margin(12);
        if labels {
            builder
                .caption(name, ("sans-serif", 20))
                .x_label_area_size(35)
                .y_label_area_size(55);
        }
        let mut chart = builder
            .build_cartesian_2d(0.0..x_max, y_min..y_max)
            .map_err(|e| err(e.to_string()))?;
        if labels {
            chart
                .configure_mesh()
                .x_desc("samples (transitions)")
                .label_style(("sans-serif", 13))
                .draw()
                .map_err(|e| err(e.to_string()))?;
        }
        chart
            .draw_series(LineSeries::new(
                series.iter().copied(),
                colour.stroke_width(2),
            ))
            .map_err(|e| err(e.to_string()))?;
    }
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

/// One method's line in [`draw_success_curves`]: its training curve read
/// from a metrics CSV, or a constant (a method evaluated without training).
#[derive(Debug, Clone)]
pub struct Curve {
    /// Legend name.
    pub name: String,
    /// Points `(samples, success rate in %)`.
    pub points: Vec<(f64, f64)>,
}

impl Curve {
    /// `success_rate` (x100) against `transitions` of the metrics CSV at
    /// `csv` (rows without a finite value left out).
    pub fn from_metrics(name: &str, csv: &Path) -> Result<Self, MetricsError> {
        let points = Metrics::read(csv)?
            .points("transitions", "success_rate")?
            .into_iter()
            .map(|(x, y)| (x, 100.0 * y))
            .collect();
        Ok(Self {
            name: name.to_owned(),
            points,
        })
    }

    /// A line with no points (a method whose training left no metrics).
    pub fn empty(name: &str) -> Self {
        Self {
            name: name.to_owned(),
            points: Vec::new(),
        }
    }
}

/// The paper's Figure 4 for one task: success rate against samples, one
/// line per method.
pub fn draw_success_curves(png: &Path, title: &str, curves: &[Curve]) -> Result<(), PlotError> {
    draw_lines(
        png,
        &LineChart {
            title,
            x_desc: "samples (transitions)",
            y_desc: "success rate, last 20 training episodes (%)",
            y_range: Some((0.0, 100.0)),
        },
        curves,
    )
}

/// A chart's words and its y range (`None`: fitted to the data).
#[derive(Debug, Clone, Copy)]
pub struct LineChart<'a> {
    /// Caption.
    pub title: &'a str,
    /// The x axis.
    pub x_desc: &'a str,
    /// The y axis.
    pub y_desc: &'a str,
    /// The y axis's range.
    pub y_range: Option<(f64, f64)>,
}

/// Draws `curves` as lines (a curve with one point as a dot), one colour
/// and legend entry each, into `png`.
pub fn draw_lines(png: &Path, words: &LineChart<'_>, curves: &[Curve]) -> Result<(), PlotError> {
    let err = |why: String| PlotError::Draw {
        path: png.to_owned(),
        why,
    };
    let labels = font_available();
    let root = BitMapBackend::new(png, (900, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let points = || curves.iter().flat_map(|c| c.points.iter());
    let x_max = points().map(|p| p.0).fold(1.0, f64::max);
    let (y_min, y_max) = words.y_range.unwrap_or_else(|| {
        let (lo, hi) = points()
            .map(|p| p.1)
            .filter(|y| y.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), y| {
                (lo.min(y), hi.max(y))
            });
        if !lo.is_finite() {
            (0.0, 1.0)
        } else if hi - lo < 1e-9 {
            (lo - 0.5, hi + 0.5)
        } else {
            (lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
        }
    });
    let mut builder = ChartBuilder::on(&root);
    builder.margin(15);
    if labels {
        builder
            .caption(words.title, ("sans-serif", 22))
            .x_label_area_size(40)
            .y_label_area_size(55);
    }
    let mut chart = builder
        .build_cartesian_2d(0.0..x_max, y_min..y_max)
        .map_err(|e| err(e.to_string()))?;
    if labels {
        chart
            .configure_mesh()
            .x_desc(words.x_desc)
            .y_desc(words.y_desc)
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(|e| err(e.to_string()))?;
    }
    for (i, curve) in curves.iter().enumerate() {
        let colour = Palette99::pick(i).to_rgba();
        let series = chart
            .draw_series(LineSeries::new(
                curve.points.iter().copied(),
                colour.stroke_width(2),
            ))
            .map_err(|e| err(e.to_string()))?;
        if labels {
            series.label(curve.name.clone()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
        }
    }
    if labels {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(|e| err(e.to_string()))?;
    }
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(test: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("runfiles-{test}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        dir
    }

    fn is_png(path: &Path) -> bool {
        std::fs::read(path).is_ok_and(|b| b.get(1..4) == Some(b"PNG".as_slice()))
    }

    #[test]
    fn a_curve_is_drawn_from_the_csv() {
        let dir = scratch("plot");
        let csv = dir.join(crate::METRICS_FILE);
        let mut text = String::from("elapsed_s,transitions,mean_return,success_rate\n");
        text.push_str("1,0,NaN,NaN\n");
        for i in 1..50 {
            text.push_str(&format!(
                "{i},{},{},{}\n",
                i * 100,
                -10.0 + i as f64 * 0.2,
                i as f64 / 50.0
            ));
        }
        std::fs::write(&csv, text).expect("csv");
        let png = dir.join(crate::LEARNING_CURVE_FILE);
        draw_learning_curve(&csv, &png).expect("draw");
        assert!(is_png(&png));
        let curve = Curve::from_metrics("ours", &csv).expect("curve");
        assert_eq!(curve.points.len(), 49);
        assert_eq!(curve.points[0], (100.0, 2.0));

        let figure = dir.join("figure4-sweep.png");
        let flat = Curve {
            name: "Only Prior (eval)".to_owned(),
            points: vec![(0.0, 30.0), (4900.0, 30.0)],
        };
        draw_success_curves(&figure, "Sweeping", &[curve, Curve::empty("Only RL"), flat])
            .expect("figure");
        assert!(is_png(&figure));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_curve_without_its_metrics_is_an_error_naming_the_file() {
        let dir = scratch("plot-missing");
        let csv = dir.join(crate::METRICS_FILE);
        let png = dir.join(crate::LEARNING_CURVE_FILE);
        let err = draw_learning_curve(&csv, &png).expect_err("no metrics");
        assert!(matches!(err, PlotError::Metrics { .. }), "{err}");
        assert!(err.to_string().contains("metrics.csv"), "{err}");
        assert!(Curve::from_metrics("ours", &csv).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }
}
