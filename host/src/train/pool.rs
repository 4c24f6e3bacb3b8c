//! Per-agent replay pools: the `capacity` most recent episodes of one agent, and contiguous
//! training sequences drawn from them.

use std::collections::VecDeque;

use crate::nn::SplitMix64;

/// One agent's record of one episode.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AgentEpisode {
    /// Observation size.
    pub obs_size: usize,
    /// Policy heads (actions per tick).
    pub heads: usize,
    /// Auxiliary outputs per tick.
    pub aux: usize,
    /// LSTM width (0 = a feed-forward network: no recurrent state stored).
    pub state_size: usize,
    /// `[ticks, obs_size]` observations.
    pub obs: Vec<f32>,
    /// `[ticks, heads]` actions taken.
    pub actions: Vec<usize>,
    /// `[ticks]` rewards.
    pub rewards: Vec<f32>,
    /// `[ticks]` value-loss weights (0 where the action was overridden by exploration).
    pub value_weights: Vec<f32>,
    /// `[ticks, aux]` auxiliary labels in [0, 1].
    pub aux_labels: Vec<f32>,
    /// `[ticks, 2 state_size]` LSTM state (h then c) *before* each tick, as while acting.
    pub states: Vec<f32>,
    /// Whether the episode ended in a terminal state (no bootstrap after the last tick).
    pub terminal: bool,
    /// The observation after the last tick (for the bootstrap value when not terminal).
    pub final_obs: Vec<f32>,
    /// The LSTM state after the last tick.
    pub final_state: Vec<f32>,
    /// Weight of each auxiliary output for this episode (e.g. the on-ground decay).
    pub aux_weights: Vec<f32>,
}

impl AgentEpisode {
    /// An empty record.
    pub fn new(obs_size: usize, heads: usize, aux: usize, state_size: usize) -> Self {
        Self {
            obs_size,
            heads,
            aux,
            state_size,
            aux_weights: vec![1.0; aux],
            ..Default::default()
        }
    }
    /// Ticks recorded.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }
    /// Whether nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }
}

/// A contiguous window of one episode, ready for one update.
#[derive(Clone, Copy, Debug)]
pub struct Sequence<'a> {
    /// The episode.
    pub episode: &'a AgentEpisode,
    /// First tick.
    pub start: usize,
    /// Ticks.
    pub len: usize,
}

impl Sequence<'_> {
    /// Whether the sequence ends at the episode's terminal end (bootstrap 0).
    pub fn ends_terminal(&self) -> bool {
        self.start + self.len == self.episode.len() && self.episode.terminal
    }
    /// Observation after the last tick of the window (for the bootstrap value).
    pub fn next_obs(&self) -> &[f32] {
        let e = self.episode;
        let end = self.start + self.len;
        if end == e.len() {
            &e.final_obs
        } else {
            &e.obs[end * e.obs_size..(end + 1) * e.obs_size]
        }
    }
    /// LSTM state before the first tick (h, c).
    pub fn init_state(&self) -> (&[f32], &[f32]) {
        let n = self.episode.state_size;
        let s = &self.episode.states[self.start * 2 * n..(self.start + 1) * 2 * n];
        s.split_at(n)
    }
}

/// The `capacity` most recent episodes of one agent.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Pool {
    /// Maximum number of episodes kept.
    pub capacity: usize,
    /// Episodes, oldest first.
    pub episodes: VecDeque<AgentEpisode>,
}

impl Pool {
    /// An empty pool.
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            episodes: VecDeque::new(),
        }
    }
    /// Adds an episode, dropping the oldest beyond the capacity (empty episodes are ignored).
    pub fn push(&mut self, ep: AgentEpisode) {
        if ep.is_empty() {
            return;
        }
        self.episodes.push_back(ep);
        while self.episodes.len() > self.capacity {
            self.episodes.pop_front();
        }
    }
    /// A contiguous window of up to `len` ticks: an episode uniformly at random, then a
    /// start uniformly among the windows that fit. `None` if the pool is empty.
    pub fn sample(&self, len: usize, rng: &mut SplitMix64) -> Option<Sequence<'_>> {
        if self.episodes.is_empty() {
            return None;
        }
        let i = (rng.next_u64() % self.episodes.len() as u64) as usize;
        let ep = &self.episodes[i];
        let len = len.min(ep.len()).max(1);
        let starts = (ep.len() - len + 1) as u64;
        let start = (rng.next_u64() % starts) as usize;
        Some(Sequence {
            episode: ep,
            start,
            len,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ep(n: usize, tag: f32) -> AgentEpisode {
        let mut e = AgentEpisode::new(1, 1, 0, 1);
        for t in 0..n {
            e.obs.push(tag + t as f32);
            e.actions.push(0);
            e.rewards.push(0.0);
            e.value_weights.push(1.0);
            e.states.extend([t as f32, -(t as f32)]);
        }
        e.final_obs = vec![tag + n as f32];
        e.final_state = vec![0.0, 0.0];
        e.terminal = true;
        e
    }

    #[test]
    fn keeps_the_latest_episodes_and_samples_contiguous_windows() {
        let mut p = Pool::new(6);
        for k in 0..10 {
            p.push(ep(50 + k, 1000.0 * k as f32));
        }
        assert_eq!(p.episodes.len(), 6);
        assert_eq!(p.episodes[0].obs[0], 4000.0);
        let mut rng = SplitMix64::new(3);
        for _ in 0..100 {
            let s = p.sample(20, &mut rng).unwrap();
            assert_eq!(s.len, 20);
            assert!(s.start + s.len <= s.episode.len());
            let (h, c) = s.init_state();
            assert_eq!((h[0], c[0]), (s.start as f32, -(s.start as f32)));
            assert_eq!(s.next_obs()[0], s.episode.obs[0] + (s.start + 20) as f32);
        }
        // Windows longer than the episode are cut to the episode.
        let s = p.sample(500, &mut rng).unwrap();
        assert_eq!((s.start, s.len), (0, s.episode.len()));
        assert!(s.ends_terminal());
    }
}
