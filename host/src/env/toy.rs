//! A tiny leveling task with the hexapod's interface, for fast trainer tests and smoke runs.
//!
//! Every agent has a scalar vertical error `e` (m), drawn in ±`start_error` at reset. Its
//! action {0, 1, 2} moves `e` by (a − 1) · `rate` · dt; a bias pushes every error up a
//! little each tick, so doing nothing is not enough. Observation (3): 10 e, the previous
//! action − 1, and the mean error of the other agents × 10 (a coupling, as the shared body
//! gives the legs). Labels (2): too-high = 1[e > 0] (0.5 within ±1.5 mm) and on-ground = 1.
//! Reward per tick: −0.02 + (|e_prev| − |e|)/dt, clipped to ±5. The episode ends stabilized
//! when every |e| < `threshold` after at least 5 ticks, or after `max_ticks`.

use super::{EpisodeProgress, MultiAgentEnv};
use crate::nn::SplitMix64;

/// The toy leveling task.
#[derive(Clone, Debug)]
pub struct LevelToy {
    /// Agents.
    pub n: usize,
    /// Tick limit.
    pub max_ticks: usize,
    /// Initial error range, m.
    pub start_error: f32,
    /// Action rate, m/s.
    pub rate: f32,
    /// Control period, s.
    pub dt: f32,
    /// Success threshold on |e|, m.
    pub threshold: f32,
    /// Upward drift per tick, m.
    pub drift: f32,
    /// If set, the reward of this episode's first tick is NaN (fault-injection tests).
    pub nan_episode: Option<u64>,
    e: Vec<f32>,
    last: Vec<usize>,
    rewards: Vec<Vec<f32>>,
    progress: EpisodeProgress,
    episode: u64,
}

impl LevelToy {
    /// `n` agents with the default constants.
    pub fn new(n: usize) -> Self {
        Self {
            n,
            max_ticks: 40,
            start_error: 0.06,
            rate: 0.5,
            dt: 0.02,
            threshold: 0.006,
            drift: 0.000_5,
            nan_episode: None,
            e: vec![0.0; n],
            last: vec![1; n],
            rewards: vec![vec![]; n],
            progress: EpisodeProgress::default(),
            episode: 0,
        }
    }
}

impl MultiAgentEnv for LevelToy {
    fn agents(&self) -> usize {
        self.n
    }
    fn obs_size(&self) -> usize {
        3
    }
    fn actions(&self) -> usize {
        3
    }
    fn aux_size(&self) -> usize {
        2
    }
    fn reset(&mut self, episode: u64, rng: &mut SplitMix64) {
        for e in &mut self.e {
            *e = rng.uniform(-self.start_error as f64, self.start_error as f64) as f32;
        }
        self.last.iter_mut().for_each(|a| *a = 1);
        self.rewards.iter_mut().for_each(Vec::clear);
        self.progress = EpisodeProgress::default();
        self.episode = episode;
    }
    fn observe(&self, obs: &mut [f32]) {
        let total: f32 = self.e.iter().sum();
        for (i, o) in obs.chunks_exact_mut(3).enumerate() {
            let others = if self.n > 1 {
                (total - self.e[i]) / (self.n - 1) as f32
            } else {
                0.0
            };
            o[0] = 10.0 * self.e[i];
            o[1] = self.last[i] as f32 - 1.0;
            o[2] = 10.0 * others;
        }
    }
    fn labels(&self, labels: &mut [f32]) {
        for (l, &e) in labels.chunks_exact_mut(2).zip(&self.e) {
            l[0] = if e.abs() < 0.0015 {
                0.5
            } else if e > 0.0 {
                1.0
            } else {
                0.0
            };
            l[1] = 1.0;
        }
    }
    fn step(&mut self, actions: &[usize]) -> bool {
        for (i, &a) in actions.iter().enumerate().take(self.n) {
            let prev = self.e[i].abs();
            self.e[i] += (a as f32 - 1.0) * self.rate * self.dt + self.drift;
            let mut r = -0.02 + ((prev - self.e[i].abs()) / self.dt).clamp(-5.0, 5.0);
            if self.nan_episode == Some(self.episode) && self.progress.ticks == 0 {
                r = f32::NAN;
            }
            self.rewards[i].push(r);
            self.last[i] = a;
        }
        let ticks = self.progress.tick();
        let level = ticks >= 5 && self.e.iter().all(|e| e.abs() < self.threshold);
        self.progress.end_step(level, self.max_ticks)
    }
    fn progress(&self) -> EpisodeProgress {
        self.progress
    }
    fn episode_rewards(&self) -> Vec<Vec<f32>> {
        self.rewards.clone()
    }
    fn fork(&self) -> Option<Self> {
        Some(self.clone())
    }
}
