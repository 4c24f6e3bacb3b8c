//! Training environments: robots whose body parts are the agents.
//!
//! [`MultiAgentEnv`] is the seam between the trainer and a robot: several agents (hexapod
//! legs) act at once in ONE shared robot, each with its own observation, action, reward and
//! auxiliary labels. The trainer never looks inside; the hexapod implementation
//! ([`hexapod::HexapodEnv`]) is the simulator world plus the firmware's gait code.

use crate::nn::SplitMix64;

pub mod hexapod;
pub mod snake;
pub mod threads;
pub mod toy;

/// Where an environment's episode is; every environment keeps one and steps it the same way
/// ([`EpisodeProgress::tick`], then [`EpisodeProgress::end_step`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EpisodeProgress {
    /// Ticks done.
    pub ticks: usize,
    /// The episode is over (succeeded, or out of ticks).
    pub done: bool,
    /// It ended because the task was achieved.
    pub success: bool,
}

impl EpisodeProgress {
    /// Counts one tick; returns the ticks done, this one included.
    pub fn tick(&mut self) -> usize {
        self.ticks += 1;
        self.ticks
    }

    /// Closes the tick: the task is achieved (`succeeded`) or not; the episode is over when
    /// it is, or at `max_ticks`. Returns whether it is over.
    pub fn end_step(&mut self, succeeded: bool, max_ticks: usize) -> bool {
        self.success = succeeded;
        self.done = succeeded || self.ticks >= max_ticks;
        self.done
    }
}

/// A robot whose body parts are agents acting in lockstep.
pub trait MultiAgentEnv: Send {
    /// Number of agents (fitted legs).
    fn agents(&self) -> usize;
    /// Observation size per agent.
    fn obs_size(&self) -> usize;
    /// Discrete actions per agent.
    fn actions(&self) -> usize;
    /// Auxiliary labels per agent (0 if none).
    fn aux_size(&self) -> usize;
    /// Starts episode number `episode` (0-based), drawing its random start from `rng`.
    fn reset(&mut self, episode: u64, rng: &mut SplitMix64);
    /// Writes the current observations, `[agents, obs_size]`.
    fn observe(&self, obs: &mut [f32]);
    /// Writes the current auxiliary labels, `[agents, aux_size]`, values in {0, 0.5, 1}
    /// (0.5 = undecided).
    fn labels(&self, labels: &mut [f32]);
    /// Applies one action per agent for one control tick. Returns `true` when the episode
    /// is over (stabilized, or out of ticks).
    fn step(&mut self, actions: &[usize]) -> bool;
    /// Where the current episode is (ticks done, ended, succeeded).
    fn progress(&self) -> EpisodeProgress;
    /// Ticks done in the current episode.
    fn ticks(&self) -> usize {
        self.progress().ticks
    }
    /// Whether the episode ended because the task was achieved (a terminal state, not a
    /// time limit).
    fn success(&self) -> bool {
        self.progress().success
    }
    /// The rewards of the current episode so far, per agent, one per tick done
    /// (`[agents][ticks]`). Computed over the whole trajectory, because the hexapod's
    /// reward (SPEC B6) uses a centred moving mean.
    fn episode_rewards(&self) -> Vec<Vec<f32>>;
    /// Each agent's reward of tick `tick` of the current episode into `out` (what
    /// `episode_rewards()[agent][tick]` holds; 0 where there is none). The default computes
    /// the whole episode's rewards, O(ticks); environments with a per-tick reward override it
    /// with O(1) work, so a learner paid tick by tick (the Python environments) is not
    /// quadratic in the episode length.
    fn tick_rewards(&self, tick: usize, out: &mut [f32]) {
        pick_tick(&self.episode_rewards(), tick, out);
    }
    /// A fresh environment with the same settings (for evaluating starts on several cores),
    /// or `None` if this one cannot be copied (the evaluation then runs on one core).
    fn fork(&self) -> Option<Self>
    where
        Self: Sized,
    {
        None
    }
}

/// `out[agent] = rewards[agent][tick]`, 0 where that tick has no reward yet.
pub(crate) fn pick_tick(rewards: &[Vec<f32>], tick: usize, out: &mut [f32]) {
    for (o, r) in out.iter_mut().zip(rewards) {
        *o = r.get(tick).copied().unwrap_or(0.0);
    }
}
