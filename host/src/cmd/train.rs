//! `ganglion train hexapod`: online A3C of the per-leg policy (or a centralized baseline)
//! with the simulator in process.

use std::path::PathBuf;

use crate::env::hexapod::{parse_terrain, HexapodEnv, HexapodEnvConfig};
use crate::train::hexapod::{default_run_dir, HexapodTrainer, Mode, TrainOptions};
use crate::train::{Preset, Schedule};

/// What to train.
#[derive(clap::Subcommand, Debug, Clone)]
pub enum Target {
    /// The hexapod, online in the in-process simulator.
    Hexapod(HexapodArgs),
}

/// Arguments of `ganglion train`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Robot.
    #[command(subcommand)]
    pub target: Target,
}

/// Arguments of `ganglion train hexapod`.
#[derive(clap::Args, Debug, Clone)]
pub struct HexapodArgs {
    /// Preset name (`paper-hexapod`) or TOML file.
    #[arg(long, default_value = "paper-hexapod")]
    pub preset: String,
    /// Total episodes (overrides the preset).
    #[arg(long)]
    pub episodes: Option<u64>,
    /// Seed of everything.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Fixed round-robin gradient pushes: the run repeats bit for bit.
    #[arg(long)]
    pub deterministic: bool,
    /// Run directory (metrics.csv, preset.toml, checkpoint/); default runs/hexapod-<net>-s<seed>.
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Continue from the run directory's checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Train a centralized baseline instead: `joint729` or `factored`.
    #[arg(long)]
    pub centralized: Option<String>,
    /// Legs fitted (6, or 4 without the middle pair).
    #[arg(long)]
    pub legs: Option<usize>,
    /// Terrain: flat, slope:DEG, rocks (overrides the preset).
    #[arg(long)]
    pub terrain: Option<String>,
    /// Trunk and LSTM width (128 in the paper).
    #[arg(long, default_value_t = 128)]
    pub width: usize,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Builds the environment a preset describes.
pub fn make_env(preset: &Preset, seed: u64) -> anyhow::Result<HexapodEnv> {
    let h = &preset.hexapod;
    HexapodEnv::new(HexapodEnvConfig {
        legs: h.legs,
        terrain: parse_terrain(&h.terrain, seed)?,
        max_ticks: h.max_ticks,
        yaw_step: h.yaw_step,
        action_rate: h.train_action_rate,
        ..Default::default()
    })
}

/// Runs `ganglion train`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let Target::Hexapod(a) = args.target;
    let mut preset = Preset::named(&a.preset)?;
    if let Some(n) = a.episodes {
        preset.hexapod.episodes = n;
    }
    if let Some(l) = a.legs {
        preset.hexapod.legs = l;
    }
    if let Some(t) = &a.terrain {
        preset.hexapod.terrain = t.clone();
    }
    let mode = match a.centralized.as_deref() {
        None => Mode::Distributed,
        Some(s) => Mode::parse(s)?,
    };
    let run_dir = a
        .run_dir
        .clone()
        .unwrap_or_else(|| default_run_dir(mode, a.seed));
    let mut opts = TrainOptions::new(preset.clone(), mode, a.seed);
    opts.schedule = if a.deterministic {
        Schedule::Deterministic
    } else {
        Schedule::Async
    };
    opts.hidden = a.width;
    opts.lstm = a.width;
    opts.progress = !a.quiet;
    let mut t = if a.resume {
        // The environment must match the checkpoint's preset.
        let env = make_env(&preset, a.seed)?;
        let mut t = HexapodTrainer::resume(env, opts, &run_dir)?;
        t.opts.progress = !a.quiet;
        t.opts.schedule = if a.deterministic {
            Schedule::Deterministic
        } else {
            Schedule::Async
        };
        t
    } else {
        HexapodTrainer::new(make_env(&preset, a.seed)?, opts)?
    };
    let summaries = t.run(&run_dir)?;
    let successes = summaries.iter().filter(|s| s.success).count();
    let last_eval = summaries.iter().rev().find_map(|s| s.eval_success);
    println!(
        "{}: {} episodes ({} this run, {} ended stabilized); last greedy evaluation {}; run dir {}",
        mode.name(),
        t.episode,
        summaries.len(),
        successes,
        last_eval.map_or("none".into(), |v| format!("{:.0} %", 100.0 * v)),
        run_dir.display()
    );
    Ok(())
}
