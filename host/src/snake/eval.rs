//! `ganglion eval snake`: learned policies against the compliant controller on the same
//! seeded peg arrays from identical starts, scored by gait cycles per metre
//! ([`crate::logs::cycles_per_metre`] on the simulated motion capture; lower is better).

use super::sim::{self, ActionChoice, SimSetting};
use crate::logs::cycles_per_metre;
use anyhow::{anyhow, Context, Result};
use ganglion_firmware::nn::PolicyBank;
use ganglion_firmware::snake::AdmittanceGains;
use plotters::prelude::*;
use std::path::Path;

/// The seed of the peg array of evaluation run `i` (disjoint from collection seeds by the
/// constant mixed in).
pub fn array_seed(seed: u64, i: usize) -> u64 {
    let mut r =
        crate::nn::SplitMix64::new(seed ^ 0xE7A1_0000_0000 ^ (i as u64).wrapping_mul(0x9E37_79B9));
    r.next_u64()
}

/// One controller's scores.
#[derive(Clone, Debug, PartialEq)]
pub struct Scores {
    /// Name (`compliant`, `learned`, ...).
    pub name: String,
    /// Cycles per metre per array (NaN if the run was too short or did not move).
    pub per_array: Vec<f64>,
}

impl Scores {
    /// Mean over finite values.
    pub fn mean(&self) -> f64 {
        let v: Vec<f64> = self
            .per_array
            .iter()
            .copied()
            .filter(|x| x.is_finite())
            .collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    }
    /// Population variance over finite values.
    pub fn variance(&self) -> f64 {
        let v: Vec<f64> = self
            .per_array
            .iter()
            .copied()
            .filter(|x| x.is_finite())
            .collect();
        let m = self.mean();
        v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len().max(1) as f64
    }
}

/// A controller to evaluate.
pub enum Controller<'a> {
    /// The compliant loop with these gains.
    Compliant(AdmittanceGains),
    /// A policy blob in the firmware engine, through the learned loop.
    Learned(&'a PolicyBank, ActionChoice),
}

/// Runs `ctrl` on arrays 0..n, writing `<log_dir>/<name>_<i>.csv` if given.
// The arguments are the evaluation's independent knobs; a struct would only rename them.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    setting: &SimSetting,
    name: &str,
    ctrl: &Controller<'_>,
    seed: u64,
    arrays: usize,
    seconds: f64,
    log_dir: Option<&Path>,
    progress: &dyn Fn(),
) -> Result<Scores> {
    let ticks = (seconds / setting.params.dt).round() as usize;
    let mut per = Vec::new();
    for i in 0..arrays {
        let s = array_seed(seed, i);
        let (start, log) = match ctrl {
            Controller::Compliant(g) => sim::run_compliant_log(setting, s, ticks, g),
            Controller::Learned(bank, choice) => {
                let p = bank.policy().context("no policy in the bank")?;
                let choice = match choice {
                    ActionChoice::Sample(k) => ActionChoice::Sample(k ^ i as u64),
                    c => *c,
                };
                sim::run_learned(setting, s, ticks, &p, choice)?
            }
        };
        if let Some(d) = log_dir {
            sim::write_log(&d.join(format!("{name}_{i:02}.csv")), start, &log)?;
        }
        per.push(cycles_per_metre(&sim::positions(start, &log)).unwrap_or(f64::NAN));
        progress();
    }
    Ok(Scores {
        name: name.into(),
        per_array: per,
    })
}

/// The results table (markdown).
pub fn table(scores: &[Scores]) -> String {
    let mut s =
        String::from("| controller | mean cycles/m | variance | arrays |\n|---|---|---|---|\n");
    for c in scores {
        s.push_str(&format!(
            "| {} | {:.3} | {:.3} | {} |\n",
            c.name,
            c.mean(),
            c.variance(),
            c.per_array.iter().filter(|x| x.is_finite()).count()
        ));
    }
    if let (Some(c), Some(l)) = (
        scores.iter().find(|s| s.name == "compliant"),
        scores.iter().find(|s| s.name == "learned"),
    ) {
        s.push_str(&format!(
            "\nlearned / compliant = {:.3}\n",
            l.mean() / c.mean()
        ));
    }
    s
}

/// Per-array cycles per metre of every controller, as an SVG plot.
pub fn plot(path: &Path, scores: &[Scores]) -> Result<()> {
    let n = scores.iter().map(|s| s.per_array.len()).max().unwrap_or(0);
    let finite = || {
        scores
            .iter()
            .flat_map(|s| s.per_array.iter())
            .copied()
            .filter(|v| v.is_finite() && *v > 0.0)
    };
    let ymax = finite().fold(0.0, f64::max).max(1.0);
    let ymin = finite().fold(f64::INFINITY, f64::min).min(ymax);
    let root = SVGBackend::new(path, (900, 540)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Snake in simulated peg arrays: gait cycles per metre (lower is better)",
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        // Log scale (y is ln of the value, labelled with the value): a controller that
        // stalls (tens of cycles/m) and the ones near 3 stay readable on one plot.
        .build_cartesian_2d(
            -0.5..(n as f64 - 0.5),
            (ymin * 0.8).max(0.1).ln()..(ymax * 1.25).ln(),
        )
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("peg array")
        .y_desc("cycles per metre (log scale)")
        .x_labels(n + 1)
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_labels(20)
        .y_label_formatter(&|v| format!("{:.2}", v.exp()))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for (k, s) in scores.iter().enumerate() {
        let c = Palette99::pick(k).to_rgba();
        let pts: Vec<(f64, f64)> = s
            .per_array
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite())
            .map(|(i, v)| (i as f64, v.ln()))
            .collect();
        let m = s.mean();
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.filled())))
            .map_err(|e| anyhow!("{e}"))?
            .label(format!(
                "{} (mean {:.2}, var {:.2})",
                s.name,
                m,
                s.variance()
            ))
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
        chart
            .draw_series(LineSeries::new(
                vec![(-0.5, m.ln()), (n as f64 - 0.5, m.ln())],
                c.stroke_width(1),
            ))
            .map_err(|e| anyhow!("{e}"))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_and_plot_show_both_controllers() {
        let scores = vec![
            Scores {
                name: "compliant".into(),
                per_array: vec![3.0, 4.0, 5.0],
            },
            Scores {
                name: "learned".into(),
                per_array: vec![2.0, 3.0, f64::NAN],
            },
        ];
        assert_eq!(scores[0].mean(), 4.0);
        assert!((scores[0].variance() - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!((scores[1].mean(), scores[1].variance()), (2.5, 0.25));
        let t = table(&scores);
        assert!(t.contains("| compliant | 4.000 | 0.667 | 3 |"), "{t}");
        assert!(t.contains("| learned | 2.500 | 0.250 | 2 |"), "{t}");
        assert!(t.contains("learned / compliant = 0.625"), "{t}");
        let p = std::env::temp_dir().join(format!("ganglion-eval-plot-{}.svg", std::process::id()));
        plot(&p, &scores).unwrap();
        let svg = std::fs::read_to_string(&p).unwrap();
        assert!(svg.starts_with("<svg") || svg.contains("<svg"));
        assert!(svg.contains("compliant (mean 4.00") && svg.contains("learned (mean 2.50"));
        let _ = std::fs::remove_file(&p);
    }
}
