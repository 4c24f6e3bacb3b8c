//! `ganglion policy ...`: the authors' actor as a blob, and action probabilities of a policy
//! for a CSV of observations (firmware fixed-point engine, or float with `--float`).

use crate::snake::policy::{import_paper, probs};
use clap::{Args as ClapArgs, Subcommand};
use std::path::PathBuf;

/// Arguments of `ganglion policy`.
#[derive(Debug, ClapArgs)]
pub struct Args {
    /// What to do.
    #[command(subcommand)]
    pub command: PolicyCommand,
}

/// `ganglion policy` subcommands.
#[derive(Debug, Subcommand)]
pub enum PolicyCommand {
    /// Convert the authors' snake actor (Global_Net tensors of model-50000.weights.json)
    /// into a blob (and its float sidecar OUT.float.json).
    ImportPaper {
        /// The converted weights JSON.
        #[arg(long)]
        weights: PathBuf,
        /// Output blob.
        #[arg(long)]
        out: PathBuf,
        /// Calibration states: ExperienceReplay CSVs (state_w*_ columns) or observation CSVs
        /// (header tau,amp,...); default: the ExperienceReplay_*.csv beside the weights.
        #[arg(long)]
        calib: Vec<PathBuf>,
        /// Or calibrate on a snake database.
        #[arg(long)]
        db: Option<PathBuf>,
        /// int16 weights instead of int8.
        #[arg(long)]
        int16: bool,
    },
    /// Action probabilities for every row of a CSV of observations
    /// (header tau,amp,spfreq,tau_amp,tau_spf,amp_nom,spf_nom), written with header p0,...,p8.
    Probs {
        /// A blob (.gnw); with --float, its float sidecar is used, or give the float network
        /// directly (an authors' weights .json, a sidecar .float.json or a snake checkpoint).
        #[arg(long)]
        policy: PathBuf,
        /// Observations CSV.
        #[arg(long)]
        input: PathBuf,
        /// Output CSV.
        #[arg(long)]
        output: PathBuf,
        /// Float64 reference instead of the firmware's fixed-point engine.
        #[arg(long)]
        float: bool,
    },
}

/// Runs `ganglion policy`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        PolicyCommand::ImportPaper {
            weights,
            out,
            calib,
            db,
            int16,
        } => {
            import_paper(&weights, &out, &calib, db.as_deref(), int16)?;
        }
        PolicyCommand::Probs {
            policy,
            input,
            output,
            float,
        } => {
            let rows = probs(&policy, &input, &output, float)?;
            println!(
                "{}: {} rows ({})",
                output.display(),
                rows.len(),
                if float { "float64" } else { "fixed point" }
            );
        }
    }
    Ok(())
}
