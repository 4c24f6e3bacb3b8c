//! Checkpoints of the hexapod trainer: what [`HexapodTrainer::checkpoint`] saves (weights,
//! optimizer, counters, RNG states, replay pools and the JSON metadata [`META_FORMAT`]),
//! [`HexapodTrainer::resume`] from it, and [`load_policy`] (the greedy policy alone, for
//! evaluation and export). A child module of the trainer because save and resume read and
//! restore its private state (acting network, RNGs); nothing else does.

use serde::{Deserialize, Serialize};
use std::path::Path;

use super::{net_config, FloatPolicy, HexapodTrainer, TrainMode, TrainOptions};
use crate::env::MultiAgentEnv;
use crate::nn::{Parameterized, RecurrentNet, SplitMix64};
use crate::train::checkpoint::{self, Checkpoint, CheckpointError, NamedTensor};
use crate::train::config::Preset;
use crate::train::pool::AgentEpisode;
use crate::train::TrainError;

/// `meta.json` of a checkpoint: everything resume needs that is not a tensor (the tensors
/// are in the safetensors files), so a resumed run continues bit for bit.
#[derive(Serialize, Deserialize)]
struct Meta {
    format: String,
    mode: TrainMode,
    seed: u64,
    hidden: usize,
    lstm: usize,
    agents: usize,
    obs_size: usize,
    actions: usize,
    aux_size: usize,
    episode: u64,
    counters: (u64, u64, u64),
    rng_env: u64,
    rng_act: u64,
    worker_rngs: Vec<u64>,
    pools: Vec<Vec<PoolEntryMeta>>,
    preset: Preset,
}

/// One pooled episode's shape (its arrays are tensors of `state.safetensors`).
#[derive(Serialize, Deserialize)]
struct PoolEntryMeta {
    ticks: usize,
    terminal: bool,
}

/// Metadata format tag of hexapod checkpoints.
pub(crate) const META_FORMAT: &str = "ganglion-hexapod-train/1";

impl<E: MultiAgentEnv> HexapodTrainer<E> {
    /// The checkpoint of the current state.
    pub fn checkpoint(&self) -> Checkpoint {
        let mut state = Vec::new();
        let mut pools = Vec::new();
        for (w, worker) in self.workers.iter().enumerate() {
            let mut pm = Vec::new();
            for (e, ep) in worker.pool.episodes.iter().enumerate() {
                let p = |f: &str| format!("pool.{w}.{e}.{f}");
                let mut put = |f: &str, d: Vec<f32>| {
                    state.push(NamedTensor {
                        name: p(f),
                        shape: vec![d.len()],
                        data: d,
                    })
                };
                put("obs", ep.obs.clone());
                put("actions", ep.actions.iter().map(|&a| a as f32).collect());
                put("rewards", ep.rewards.clone());
                put("value_weights", ep.value_weights.clone());
                put("aux_labels", ep.aux_labels.clone());
                put("states", ep.states.clone());
                put("final_obs", ep.final_obs.clone());
                put("final_state", ep.final_state.clone());
                put("aux_weights", ep.aux_weights.clone());
                pm.push(PoolEntryMeta {
                    ticks: ep.len(),
                    terminal: ep.terminal,
                });
            }
            pools.push(pm);
        }
        let meta = Meta {
            format: META_FORMAT.into(),
            mode: self.opts.mode,
            seed: self.opts.seed,
            hidden: self.opts.hidden,
            lstm: self.opts.lstm,
            agents: self.env.agents(),
            obs_size: self.env.obs_size(),
            actions: self.env.actions(),
            aux_size: self.env.aux_size(),
            episode: self.episode,
            counters: self.global.counters(),
            rng_env: self.rng_env.0,
            rng_act: self.rng_act.0,
            worker_rngs: self.workers.iter().map(|w| w.rng.0).collect(),
            pools,
            preset: self.opts.preset.clone(),
        };
        Checkpoint {
            net: self.opts.mode.name().into(),
            layout: self.global.layout().clone(),
            params: self.global.params(),
            optimizer: self.global.optimizer_state(),
            state,
            meta: serde_json::to_value(&meta).unwrap_or(serde_json::Value::Null),
        }
    }

    /// Continues from a checkpoint directory: weights, optimizer, counters, RNG states and
    /// replay pools. The preset and seed stored in the checkpoint replace `opts`'s (the
    /// episode budget and the progress flag are kept from `opts`).
    pub fn resume(env: E, mut opts: TrainOptions, dir: &Path) -> Result<Self, TrainError> {
        let c = checkpoint::locate(dir)?;
        let meta: Meta = checkpoint::read_meta(&c)?;
        if meta.format != META_FORMAT {
            return Err(CheckpointError::Format {
                path: c.join("meta.json"),
                found: meta.format,
                expected: META_FORMAT,
            }
            .into());
        }
        let mismatch = |what, checkpoint, run| CheckpointError::Mismatch {
            dir: c.clone(),
            what,
            checkpoint,
            run,
        };
        if meta.agents != env.agents() {
            return Err(mismatch("agents", meta.agents, env.agents()).into());
        }
        if meta.obs_size != env.obs_size() {
            return Err(mismatch("observation values", meta.obs_size, env.obs_size()).into());
        }
        let episodes = opts.preset.hexapod.episodes;
        opts.preset = meta.preset.clone();
        opts.preset.hexapod.episodes = episodes;
        opts.mode = meta.mode;
        opts.seed = meta.seed;
        opts.hidden = meta.hidden;
        opts.lstm = meta.lstm;
        let mut t = Self::new(env, opts)?;
        let ck = checkpoint::load(&c, t.global.layout())?;
        t.global
            .restore(&ck.params, &ck.optimizer, meta.counters)
            .map_err(|source| CheckpointError::Tensors {
                path: c.clone(),
                source,
            })?;
        t.episode = meta.episode;
        t.rng_env = SplitMix64(meta.rng_env);
        t.rng_act = SplitMix64(meta.rng_act);
        for stored in [meta.worker_rngs.len(), meta.pools.len()] {
            if stored != t.workers.len() {
                return Err(mismatch("workers", stored, t.workers.len()).into());
            }
        }
        let find = |name: String| -> Result<Vec<f32>, CheckpointError> {
            ck.state
                .iter()
                .find(|x| x.name == name)
                .map(|x| x.data.clone())
                .ok_or_else(|| CheckpointError::MissingState {
                    dir: c.clone(),
                    name,
                })
        };
        for (w, (worker, pm)) in t.workers.iter_mut().zip(&meta.pools).enumerate() {
            worker.rng = SplitMix64(meta.worker_rngs[w]);
            worker.pool.episodes.clear();
            let cfg = worker.config().clone();
            for (e, m) in pm.iter().enumerate() {
                let g = |f: &str| find(format!("pool.{w}.{e}.{f}"));
                let ep = AgentEpisode {
                    obs_size: cfg.inputs,
                    heads: cfg.policy_heads.len(),
                    aux: cfg.aux,
                    state_size: cfg.lstm,
                    obs: g("obs")?,
                    actions: g("actions")?.iter().map(|&a| a as usize).collect(),
                    rewards: g("rewards")?,
                    value_weights: g("value_weights")?,
                    aux_labels: g("aux_labels")?,
                    states: g("states")?,
                    terminal: m.terminal,
                    final_obs: g("final_obs")?,
                    final_state: g("final_state")?,
                    aux_weights: g("aux_weights")?,
                };
                if ep.len() != m.ticks {
                    return Err(CheckpointError::PoolLength {
                        dir: c.clone(),
                        name: format!("pool.{w}.{e}"),
                        stored: ep.len(),
                        ticks: m.ticks,
                    }
                    .into());
                }
                worker.pool.episodes.push_back(ep);
            }
        }
        Ok(t)
    }
}

/// Loads the greedy float policy of a checkpoint (any mode) and its mode.
pub(crate) fn load_policy(dir: &Path) -> Result<(FloatPolicy, TrainMode, usize), CheckpointError> {
    let c = checkpoint::locate(dir)?;
    let meta: Meta = checkpoint::read_meta(&c)?;
    let cfg = net_config(
        meta.mode,
        meta.agents,
        meta.obs_size,
        meta.actions,
        meta.aux_size,
        meta.hidden,
        meta.lstm,
    );
    let mut net = RecurrentNet::new(cfg, &mut SplitMix64::new(0));
    let (_, tensors) = checkpoint::load_weights(&c)?;
    let layout = net.layout().clone();
    checkpoint::fill_flat_from(
        &c.join("weights.safetensors"),
        &layout,
        &tensors,
        "",
        &mut net.params,
    )?;
    Ok((
        FloatPolicy::new(net, meta.mode, meta.actions),
        meta.mode,
        meta.agents,
    ))
}
