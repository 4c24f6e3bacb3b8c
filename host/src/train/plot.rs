//! Learning curves as SVG, from the `metrics.csv` of one or several run directories
//! (overlaid on one chart, one colour per run).

use std::path::{Path, PathBuf};

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::metrics::MetricsTable;
use crate::error::{CsvError, DrawError, Error, PlotError};

/// An SVG drawing area, as every chart of the host draws on.
pub(crate) type SvgRoot<'a> = DrawingArea<SVGBackend<'a>, Shift>;
/// A chart with f64 axes on an [`SvgRoot`] (borrowed for `'a`).
pub(crate) type SvgChart<'a, 'b> =
    ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The plotters error of drawing into `path`, as a [`PlotError`] naming it (for `map_err`).
pub(crate) fn drawing(
    path: &Path,
) -> impl Fn(DrawingAreaErrorKind<std::io::Error>) -> PlotError + '_ {
    |e| PlotError::Draw {
        path: path.to_path_buf(),
        source: DrawError(e),
    }
}

/// A white 900 x 540 SVG canvas for `path`, with a chart titled `title` (in `title_size`
/// points) over `x` and `y`.
pub(crate) fn svg_chart<'a, 'b>(
    path: &Path,
    root: &'a SvgRoot<'b>,
    title: &str,
    title_size: u32,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
) -> Result<SvgChart<'a, 'b>, PlotError> {
    root.fill(&WHITE).map_err(drawing(path))?;
    ChartBuilder::on(root)
        .caption(title, ("sans-serif", title_size))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x, y)
        .map_err(drawing(path))
}

/// Draws the legend of `chart` at `position` and writes the SVG file.
pub(crate) fn finish_svg<'a, 'b: 'a>(
    path: &Path,
    root: &SvgRoot<'b>,
    chart: &mut SvgChart<'a, 'b>,
    position: SeriesLabelPosition,
) -> Result<(), PlotError> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(position)
        .draw()
        .map_err(drawing(path))?;
    root.present().map_err(drawing(path))
}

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
) -> Result<Vec<Series>, Error> {
    let mut out = Vec::new();
    for d in run_dirs {
        let path = d.join("metrics.csv");
        let t = MetricsTable::read(&path)?;
        let missing = |column: &str| {
            Error::csv(&path)(CsvError::MissingColumn {
                column: column.to_string(),
                needed: format!("the columns are {}", t.columns.join(",")),
            })
        };
        let x = t.column("episode").ok_or_else(|| missing("episode"))?;
        let y = t.column(column).ok_or_else(|| missing(column))?;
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
) -> Result<(), PlotError> {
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
    if !(x0.is_finite() && y0.is_finite()) {
        return Err(PlotError::Empty {
            path: path.to_path_buf(),
        });
    }
    if x1 - x0 < 1e-12 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(1e-6);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let root = SVGBackend::new(path, (900, 540)).into_drawing_area();
    let mut chart = svg_chart(path, &root, title, 22, x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("episode")
        .y_desc(y_label)
        .draw()
        .map_err(drawing(path))?;
    for (i, s) in series.iter().enumerate() {
        let c = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(s.points.iter().copied(), c.stroke_width(2)))
            .map_err(drawing(path))?
            .label(s.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    finish_svg(path, &root, &mut chart, SeriesLabelPosition::LowerRight)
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

    #[test]
    fn a_missing_run_dir_or_column_names_the_file() {
        let dir = std::env::temp_dir().join(format!("ganglion-plot-none-{}", std::process::id()));
        let e = load_series(std::slice::from_ref(&dir), "reward", 1).unwrap_err();
        let metrics = dir.join("metrics.csv");
        assert_eq!(e.to_string(), format!("reading {}", metrics.display()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(&metrics, "episode,ticks\n1,5\n").unwrap();
        let e = load_series(std::slice::from_ref(&dir), "reward", 1).unwrap_err();
        assert_eq!(
            crate::error::Chain(&e).to_string(),
            format!(
                "in {}: no `reward` column (the columns are episode,ticks)",
                metrics.display()
            )
        );
        // An SVG that cannot be written names the file.
        let svg = dir.join("no-such-folder").join("r.svg");
        let s = [Series {
            label: "a".into(),
            points: vec![(1.0, 0.0)],
        }];
        let e = plot_svg(&svg, "t", "r", &s).unwrap_err();
        assert_eq!(e.to_string(), format!("drawing {}", svg.display()));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
