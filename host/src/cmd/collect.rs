//! `ganglion collect ...`: the snake's replay database from the compliant controller in the
//! simulator, and its NumPy export.

use crate::snake::db::{self, CollectSpec, Db, RestShape};
use crate::snake::npz;
use crate::snake::sim::SimSetting;
use clap::{Args as ClapArgs, Subcommand};
use std::path::PathBuf;

/// Arguments of `ganglion collect`.
#[derive(Debug, ClapArgs)]
pub struct Args {
    /// What to collect.
    #[command(subcommand)]
    pub command: CollectCommand,
}

/// `ganglion collect` subcommands.
#[derive(Debug, Subcommand)]
pub enum CollectCommand {
    /// Run the compliant controller (firmware SnakeGait, data-collection options) in seeded
    /// peg arrays with M, B, K diagonals drawn per trial, and write the database (format
    /// GSNKDB v1, documented in host/src/snake/db.rs).
    Snake {
        /// Number of trials.
        #[arg(long, default_value_t = 310)]
        trials: usize,
        /// Simulated seconds per trial.
        #[arg(long, default_value_t = 15.0)]
        seconds: f64,
        /// Master seed (gains and peg arrays derive from it).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output database file.
        #[arg(long)]
        out: PathBuf,
        /// Lowest value of every M, B, K diagonal entry.
        #[arg(long, default_value_t = 0.5)]
        gain_min: f32,
        /// Highest value of every M, B, K diagonal entry.
        #[arg(long, default_value_t = 5.0)]
        gain_max: f32,
        /// Pegs per square metre of the arrays (default: the simulator's calibrated arrays).
        #[arg(long)]
        peg_density: Option<f64>,
        /// Worker threads (results do not depend on it).
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Where each trial's admittance operates: `spread` (the shape it settles at drawn
        /// per trial, A ~ U[0.1, 2], S ~ U[1.5π, 4π], and the trial starts there, so the
        /// database covers the shape space; see `snake::db::RestShape`) or `authors`
        /// (rest (π/4, 3π), start (π/2, 3π), which in our simulator keeps S within
        /// 3.00-3.05 π).
        #[arg(long, default_value = "spread")]
        rest_shape: String,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Write a database as a NumPy .npz (`np.load("OUT.npz")`; arrays listed in the docs of
    /// `Db::to_npz`: trial, tick, modular_time, position, obs, shape, shape_change,
    /// shape_after, torque, seed, start, gains).
    Export {
        /// The database.
        db: PathBuf,
        /// Output .npz file.
        #[arg(long)]
        npz: PathBuf,
    },
}

/// Runs `ganglion collect`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        CollectCommand::Snake {
            trials,
            seconds,
            seed,
            out,
            gain_min,
            gain_max,
            peg_density,
            threads,
            rest_shape,
            quiet,
        } => {
            let rest_shape = match rest_shape.as_str() {
                "spread" => RestShape::SPREAD,
                "authors" => RestShape::Authors,
                other => anyhow::bail!("--rest-shape must be spread or authors, not {other:?}"),
            };
            anyhow::ensure!(
                gain_min > 0.0 && gain_max >= gain_min,
                "need 0 < gain-min <= gain-max"
            );
            let mut setting = SimSetting::default();
            if let Some(d) = peg_density {
                setting.pegs.density = d;
            }
            let spec = CollectSpec {
                trials,
                seconds,
                seed,
                gain_range: (gain_min, gain_max),
                threads,
                rest_shape,
            };
            let bar = crate::train::progress_bar(trials as u64, 0, !quiet, "collect snake");
            let t0 = std::time::Instant::now();
            let tick = || bar.inc(1);
            let dbv = db::collect(&setting, &spec, &tick);
            bar.finish();
            dbv.save(&out)?;
            println!(
                "{}: {} trials, {} ticks, {:.1} s wall",
                out.display(),
                dbv.trials.len(),
                dbv.total_ticks(),
                t0.elapsed().as_secs_f64()
            );
        }
        CollectCommand::Export { db, npz: out } => {
            let d = Db::load(&db)?;
            let arrays = d.to_npz();
            std::fs::write(&out, npz::npz_bytes(&arrays)?)?;
            for a in &arrays {
                println!("{} {:?} {}", a.name, a.shape, a.descr);
            }
            println!("wrote {}", out.display());
        }
    }
    Ok(())
}
