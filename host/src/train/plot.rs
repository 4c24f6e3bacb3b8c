//! Learning curves as SVG, from the `metrics.csv` of one or several run directories
//! (overlaid on one chart, one colour per run).

use std::path::{Path, PathBuf};

use anyhow::{anyhow, ensure};
use plotters::prelude::*;

use super::metrics::MetricsTable;

/// One curve: a label and (x, y) points.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Series {
    /// Legend label.
    pub label: String,
    /// Points (NaN values are skipped).
    pub points: Vec<(f64, f64)>,
}

/// Centred-left moving mean over `window` points (NaNs skipped), for noisy reward curves.
pub(crate) fn moving_mean(v: &[f64], window: usize) -> Vec<f64> {
    let w = window.max(1);
    (0..v.len())
        .map(|i| {
            let lo = (i + 1).saturating_sub(w);
            let vals: Vec<f64> = v[lo..=i]
                .iter()
                .copied()
                .filter(|x| x.is_finite())
                .collect();
            if vals.is_empty() {
                f64::NAN
            } else {
                vals.iter().sum::<f64>() / vals.len() as f64
            }
        })
        .collect()
}

/// The series of `column` (against `episode`) from each run dir's metrics; `smooth` > 1
/// applies [`moving_mean`]. Labels are the run directories' names.
pub(crate) fn load_series(
    run_dirs: &[PathBuf],
    column: &str,
    smooth: usize,
) -> anyhow::Result<Vec<Series>> {
    let mut out = Vec::new();
    for d in run_dirs {
        let t = MetricsTable::read(&d.join("metrics.csv"))?;
        let x = t
            .column("episode")
            .ok_or_else(|| anyhow!("{}: no episode column", d.display()))?;
        let y = t.column(column).ok_or_else(|| {
            anyhow!(
                "{}: no column {column:?} (have {:?})",
                d.display(),
                t.columns
            )
        })?;
        let y = if smooth > 1 {
            moving_mean(&y, smooth)
        } else {
            y
        };
        let label = d
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| d.display().to_string());
        out.push(Series {
            label,
            points: x
                .into_iter()
                .zip(y)
                .filter(|(a, b)| a.is_finite() && b.is_finite())
                .collect(),
        });
    }
    Ok(out)
}

/// Draws the series on one chart into an SVG file.
pub(crate) fn plot_svg(
    path: &Path,
    title: &str,
    y_label: &str,
    series: &[Series],
) -> anyhow::Result<()> {
    let pts = series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    ensure!(x0.is_finite() && y0.is_finite(), "nothing to plot");
    if x1 - x0 < 1e-12 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(1e-6);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let root = SVGBackend::new(path, (900, 540)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("episode")
        .y_desc(y_label)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for (i, s) in series.iter().enumerate() {
        let c = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(s.points.iter().copied(), c.stroke_width(2)))
            .map_err(|e| anyhow!("{e}"))?
            .label(s.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_mean_skips_nan() {
        let m = moving_mean(&[1.0, f64::NAN, 3.0, 5.0], 2);
        assert_eq!(m[0], 1.0);
        assert_eq!(m[1], 1.0);
        assert_eq!(m[2], 3.0);
        assert_eq!(m[3], 4.0);
    }

    #[test]
    fn writes_an_svg_with_every_series() {
        let p = std::env::temp_dir().join(format!("ganglion-plot-{}.svg", std::process::id()));
        let s = vec![
            Series {
                label: "a".into(),
                points: vec![(1.0, 0.0), (2.0, 1.0)],
            },
            Series {
                label: "b".into(),
                points: vec![(1.0, 0.5), (3.0, -1.0)],
            },
        ];
        plot_svg(&p, "t", "reward", &s).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(
            text.contains("<svg") && text.contains("episode") && text.contains("reward"),
            "{}",
            &text[..400.min(text.len())]
        );
        // Both legend labels are there (plotters writes each text on its own line).
        let lines: Vec<&str> = text.lines().map(str::trim).collect();
        assert!(
            lines.contains(&"a") && lines.contains(&"b"),
            "legend labels missing"
        );
        std::fs::remove_file(&p).unwrap();
    }
}
