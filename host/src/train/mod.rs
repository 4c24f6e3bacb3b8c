//! The trainer: A3C with body parts as workers.
//!
//! - [`a3c`]: the generic core, independent of robot and network: the shared [`a3c::Global`]
//!   network (weights + Adam/Nadam + clipping, behind a mutex), the [`a3c::Worker`] trait
//!   (one body part: local copy, gradient), and [`a3c::run_workers`] (one thread per worker,
//!   asynchronous or deterministic round-robin pushes). A non-finite update is skipped.
//! - [`pool`]: per-agent replay pools of the latest episodes and contiguous sequences.
//! - [`hexapod`]: the online hexapod trainer (distributed legs, centralized baselines),
//!   checkpoint save/resume;
//!   - [`sequence_worker`]: its A3C worker (one leg: gradient of a pooled window through
//!     the LSTM);
//!   - [`evaluate`]: greedy evaluation (float policy, success rates, ticks to stabilize).
//! - [`checkpoint`]: safetensors weights + optimizer + state + JSON metadata, atomic.
//! - [`metrics`]: per-episode CSV.
//! - [`config`]: TOML presets (`paper-hexapod`, `stable-hexapod`, `paper-snake`,
//!   `lookahead-snake`).
//! - [`plot`]: SVG curves from one or several run directories.

pub(crate) mod a3c;
pub mod checkpoint;
pub(crate) mod config;
pub(crate) mod evaluate;
pub mod hexapod;
pub mod metrics;
pub(crate) mod plot;
pub(crate) mod pool;
pub(crate) mod sequence_worker;
pub(crate) mod tensorboard;

pub use a3c::{PushOutcome, Schedule, UpdateStats};
pub use config::{Preset, PresetError};

use crate::error::Error;
use checkpoint::CheckpointError;

/// Why a training run (hexapod or snake) could not start, resume or write its run directory.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The environment has no agents, observations or actions.
    #[error("the environment has no agents, observations or actions")]
    EmptyEnvironment,
    /// A file of the run could not be read or written, or a setting is not usable (the
    /// error names it).
    #[error(transparent)]
    File(#[from] Error),
    /// The joint action space of the centralized baseline is too large to learn.
    #[error("joint action space too large: {actions}^{agents} actions (at most 100000)")]
    JointTooLarge {
        /// Actions per agent.
        actions: usize,
        /// Agents.
        agents: usize,
    },
    /// The checkpoint could not be written, read or resumed (the error names it).
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The snake database holds no trial.
    #[error("{}: empty database", path.display())]
    EmptyDatabase {
        /// The database.
        path: std::path::PathBuf,
    },
    /// The preset could not be had or written (the error names it).
    #[error(transparent)]
    Preset(#[from] PresetError),
}

/// A progress bar over `total` items starting at `pos` (hidden when `show` is false), with
/// the rate, the ETA and a message slot for the recent reward.
pub(crate) fn progress_bar(
    total: u64,
    pos: u64,
    show: bool,
    label: &str,
) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(total);
    let style = indicatif::ProgressStyle::with_template(
        "{prefix} [{elapsed_precise}] {bar:30} {pos}/{len} ({per_sec}, eta {eta}) {msg}",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    bar.set_style(style);
    bar.set_prefix(label.to_string());
    bar.set_position(pos);
    bar
}
