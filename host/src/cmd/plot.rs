//! `ganglion plot RUN_DIR...`: learning curves (SVG) from one or several run directories,
//! overlaid on one chart.

use std::path::PathBuf;

use anyhow::Context;

use crate::train::metrics::MetricsTable;
use crate::train::plot::{load_series, plot_svg};

/// What `plot` draws when no `--columns` are given, in this order, where every run has them.
const DEFAULT_COLUMNS: [&str; 6] = [
    "reward_mean",
    "eval_success",
    "ticks",
    "policy_loss",
    "entropy",
    "value_loss",
];

/// Arguments of `ganglion plot`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Run directories (each with a metrics.csv).
    #[arg(required = true)]
    pub run_dirs: Vec<PathBuf>,
    /// Metrics columns to plot, one chart each (default: those of reward_mean,
    /// eval_success, ticks, policy_loss, entropy, value_loss that every run has; a hexapod
    /// run has the first three, a snake run reward_mean and the losses).
    #[arg(long, value_delimiter = ',')]
    pub columns: Option<Vec<String>>,
    /// Moving-mean window (episodes) for every column except eval_success.
    #[arg(long, default_value_t = 10)]
    pub smooth: usize,
    /// Output directory (default: the first run directory); files are <column>.svg.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs `ganglion plot`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let out = args.out.clone().unwrap_or_else(|| args.run_dirs[0].clone());
    let columns = match &args.columns {
        Some(c) => c.clone(),
        None => {
            let mut tables = Vec::new();
            for d in &args.run_dirs {
                let path = d.join("metrics.csv");
                tables.push(
                    MetricsTable::read(&path)
                        .with_context(|| format!("read {}", path.display()))?,
                );
            }
            let have: Vec<String> = DEFAULT_COLUMNS
                .iter()
                .filter(|c| tables.iter().all(|t| t.columns.iter().any(|x| x == *c)))
                .map(|c| c.to_string())
                .collect();
            if have.is_empty() {
                anyhow::bail!(
                    "none of the columns {} is in every run's metrics.csv: name some with --columns",
                    DEFAULT_COLUMNS.join(",")
                );
            }
            have
        }
    };
    std::fs::create_dir_all(&out).with_context(|| format!("create {}", out.display()))?;
    for c in &columns {
        let smooth = if c == "eval_success" { 1 } else { args.smooth };
        let series = load_series(&args.run_dirs, c, smooth)?;
        let path = out.join(format!("{c}.svg"));
        let title = if smooth > 1 {
            format!("{c} (mean of {smooth})")
        } else {
            c.clone()
        };
        plot_svg(&path, &title, c, &series)?;
        println!("{}", path.display());
    }
    Ok(())
}
