//! `learning_curve.png`: mean return and success rate against samples,
//! drawn from `metrics.csv` (so a resumed run's curve includes what came
//! before it).

use std::path::Path;
use std::sync::OnceLock;

use plotters::prelude::*;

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
#[error("drawing {path}: {why}")]
pub struct PlotError {
    /// The image.
    pub path: String,
    /// What failed.
    pub why: String,
}

/// Reads columns `x` and `ys` of a metrics CSV, skipping NaN values.
fn columns(csv: &str, x: &str, y: &str) -> Vec<(f64, f64)> {
    let mut lines = csv.lines();
    let Some(header) = lines.next() else {
        return Vec::new();
    };
    let names: Vec<&str> = header.split(',').collect();
    let (Some(xi), Some(yi)) = (
        names.iter().position(|n| *n == x),
        names.iter().position(|n| *n == y),
    ) else {
        return Vec::new();
    };
    lines
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let xv: f64 = f.get(xi)?.parse().ok()?;
            let yv: f64 = f.get(yi)?.parse().ok()?;
            (xv.is_finite() && yv.is_finite()).then_some((xv, yv))
        })
        .collect()
}

/// Redraws `png` from the metrics CSV at `csv_path`.
pub fn draw_learning_curve(csv_path: &Path, png: &Path) -> Result<(), PlotError> {
    let err = |why: String| PlotError {
        path: png.display().to_string(),
        why,
    };
    let csv = std::fs::read_to_string(csv_path).map_err(|e| err(e.to_string()))?;
    let returns = columns(&csv, "transitions", "mean_return");
    let success = columns(&csv, "transitions", "success_rate");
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
    /// `success_rate` (x100) against `transitions` of the metrics CSV at `csv`.
    pub fn from_metrics(name: &str, csv: &Path) -> Self {
        let points = std::fs::read_to_string(csv)
            .map(|t| columns(&t, "transitions", "success_rate"))
            .unwrap_or_default()
            .into_iter()
            .map(|(x, y)| (x, 100.0 * y))
            .collect();
        Self {
            name: name.to_owned(),
            points,
        }
    }
}

/// The paper's Figure 4 for one task: success rate against samples, one
/// line per method.
pub fn draw_success_curves(png: &Path, title: &str, curves: &[Curve]) -> Result<(), PlotError> {
    let err = |why: String| PlotError {
        path: png.display().to_string(),
        why,
    };
    let labels = font_available();
    let root = BitMapBackend::new(png, (900, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let x_max = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.0))
        .fold(1.0, f64::max);
    let mut builder = ChartBuilder::on(&root);
    builder.margin(15);
    if labels {
        builder
            .caption(title, ("sans-serif", 22))
            .x_label_area_size(40)
            .y_label_area_size(55);
    }
    let mut chart = builder
        .build_cartesian_2d(0.0..x_max, 0.0..100.0)
        .map_err(|e| err(e.to_string()))?;
    if labels {
        chart
            .configure_mesh()
            .x_desc("samples (transitions)")
            .y_desc("success rate, last 20 training episodes (%)")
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

    #[test]
    fn a_curve_is_drawn_from_the_csv() {
        let dir = std::env::temp_dir().join(format!("plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let csv = dir.join("metrics.csv");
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
        let png = dir.join("learning_curve.png");
        draw_learning_curve(&csv, &png).expect("draw");
        let bytes = std::fs::read(&png).expect("png");
        assert_eq!(&bytes[1..4], b"PNG");
        assert_eq!(
            columns(
                &std::fs::read_to_string(&csv).expect("csv"),
                "transitions",
                "mean_return"
            )
            .len(),
            49
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
