//! `ganglion plot RUN_DIR...`: learning curves (SVG) from one or several run directories,
//! overlaid on one chart.

use std::path::PathBuf;

use crate::train::plot::{load_series, plot_svg};

/// Arguments of `ganglion plot`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Run directories (each with a metrics.csv).
    #[arg(required = true)]
    pub run_dirs: Vec<PathBuf>,
    /// Metrics columns to plot, one chart each.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "reward_mean,eval_success,ticks"
    )]
    pub columns: Vec<String>,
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
    std::fs::create_dir_all(&out)?;
    for c in &args.columns {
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
