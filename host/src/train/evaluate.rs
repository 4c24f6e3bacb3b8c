//! Greedy evaluation of hexapod policies: the [`EvalPolicy`] interface, the float network
//! acting greedily ([`FloatPolicy`], any mode), success rates and ticks to stabilize over
//! random starts ([`evaluate`], [`EvalResult`]), and the first episode whose evaluation
//! reached a success rate (`episodes_to_success`).
//!
//! Separate from training so the evaluators (`ganglion eval hexapod`, the demo, the export's
//! calibration roll-outs) do not depend on the trainer's internals; the trainer uses it for
//! its periodic evaluation ([`super::hexapod::HexapodTrainer::evaluate_now`]).

use serde::Serialize;

use super::hexapod::{EpisodeSummary, TrainMode};
use crate::env::MultiAgentEnv;
use crate::nn::loss::argmax;
use crate::nn::{LstmState, RecurrentNet, RecurrentWorkspace, SplitMix64};

/// A policy driving every agent of an environment (for evaluation).
pub trait EvalPolicy {
    /// Called at the start of every episode.
    fn reset(&mut self, agents: usize);
    /// Greedy actions for all agents from all observations (`[agents, obs]`).
    fn act(&mut self, obs: &[f32], actions: &mut [usize]);
}

/// A float network (per-leg or centralized) acting greedily.
#[derive(Debug)]
pub struct FloatPolicy {
    net: RecurrentNet,
    mode: TrainMode,
    ws: RecurrentWorkspace,
    states: Vec<LstmState>,
    actions_per_agent: usize,
}

impl FloatPolicy {
    /// Wraps a network of the given mode; `actions_per_agent` is 3 for the hexapod.
    pub fn new(net: RecurrentNet, mode: TrainMode, actions_per_agent: usize) -> Self {
        let ws = net.workspace(1);
        Self {
            net,
            mode,
            ws,
            states: vec![],
            actions_per_agent,
        }
    }

    /// The network.
    pub fn net(&self) -> &RecurrentNet {
        &self.net
    }
}

/// A joint action index (base `k`, agent 0 the least significant digit) as one action per
/// agent; shared with the trainer, which acts with the same decoding.
pub(super) fn decode_joint(mut idx: usize, k: usize, out: &mut [usize]) {
    for a in out.iter_mut() {
        *a = idx % k;
        idx /= k;
    }
}

impl EvalPolicy for FloatPolicy {
    fn reset(&mut self, agents: usize) {
        let n = if self.mode == TrainMode::Distributed {
            agents
        } else {
            1
        };
        self.states = (0..n).map(|_| self.net.zero_state()).collect();
    }
    fn act(&mut self, obs: &[f32], actions: &mut [usize]) {
        let agents = actions.len();
        match self.mode {
            TrainMode::Distributed => {
                // All legs in one batched step (one product per layer per tick).
                if self.ws.max_batch() < agents {
                    self.ws = self.net.batch_workspace(1, agents);
                }
                let out = self.net.forward_batch(obs, 1, &self.states, &mut self.ws);
                let np = out.policy_logits.len() / agents.max(1);
                for (a, z) in actions.iter_mut().zip(out.policy_logits.chunks_exact(np)) {
                    *a = argmax(z);
                }
                for (l, st) in self.states.iter_mut().enumerate() {
                    self.ws.final_state_into(l, st);
                }
            }
            TrainMode::Joint729 | TrainMode::Factored => {
                let out = self.net.forward(obs, 1, &self.states[0], &mut self.ws);
                if self.mode == TrainMode::Joint729 {
                    decode_joint(argmax(out.policy_logits), self.actions_per_agent, actions);
                } else {
                    for (a, z) in actions
                        .iter_mut()
                        .zip(out.policy_logits.chunks_exact(self.actions_per_agent))
                    {
                        *a = argmax(z);
                    }
                }
                self.states[0] = self.ws.final_state();
            }
        }
    }
}

/// Result of an evaluation over random starts.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct EvalResult {
    /// Starts evaluated.
    pub starts: usize,
    /// Starts that stabilized.
    pub successes: usize,
    /// Ticks to stabilize of each successful start.
    pub ticks_to_stabilize: Vec<usize>,
}

impl EvalResult {
    /// Fraction of starts that stabilized.
    pub fn success_rate(&self) -> f64 {
        if self.starts == 0 {
            0.0
        } else {
            self.successes as f64 / self.starts as f64
        }
    }
    /// Mean ticks to stabilize over the successful starts (NaN if none).
    pub fn mean_ticks(&self) -> f64 {
        if self.ticks_to_stabilize.is_empty() {
            f64::NAN
        } else {
            self.ticks_to_stabilize.iter().sum::<usize>() as f64
                / self.ticks_to_stabilize.len() as f64
        }
    }
}

/// Runs `policy` greedily from `starts` random starts of `env` (episode indices from
/// `first_episode`, so the yaw rotation goes on), drawing the starts from `rng`.
pub fn evaluate<E: MultiAgentEnv + ?Sized, P: EvalPolicy + ?Sized>(
    env: &mut E,
    policy: &mut P,
    starts: usize,
    first_episode: u64,
    rng: &mut SplitMix64,
) -> EvalResult {
    let (na, no) = (env.agents(), env.obs_size());
    let mut obs = vec![0.0; na * no];
    let mut actions = vec![0usize; na];
    let mut res = EvalResult {
        starts,
        ..Default::default()
    };
    for k in 0..starts {
        env.reset(first_episode + k as u64, rng);
        policy.reset(na);
        loop {
            env.observe(&mut obs);
            policy.act(&obs, &mut actions);
            if env.step(&actions) {
                break;
            }
        }
        if env.success() {
            res.successes += 1;
            res.ticks_to_stabilize.push(env.ticks());
        }
    }
    res
}

/// The first training episode whose greedy evaluation reached `rate` (e.g. 0.9: "episodes
/// to 90 %"), if any; episodes without an evaluation do not count.
pub(crate) fn episodes_to_success(summaries: &[EpisodeSummary], rate: f64) -> Option<u64> {
    summaries
        .iter()
        .find(|s| s.eval_success.is_some_and(|v| v >= rate))
        .map(|s| s.episode)
}
