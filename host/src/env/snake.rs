//! The snake as a [`MultiAgentEnv`]: one agent per gait window, stepping the simulated snake
//! online (the paper trained it offline from a database; this is the same robot, observation
//! and action for online learners, e.g. from Python).
//!
//! Every tick the six windows see the firmware's observation (`SnakeGait::observe`, SPEC A8:
//! phase, shape, projected torques) and each picks one of the 9 shape changes; the gait applies
//! them (`SnakeGait::apply_actions`, the learned loop's limit rule) and the simulator steps one
//! π/160 s tick, exactly as `snake::sim::run_actions` runs a learned policy in `eval snake`.
//! The reward is shared by the windows (as in the paper): the offline trainer's per-step form
//! of the centroid's progress from the start, the authors' squared distance or the paper's
//! Eq. 11, computed from the motion capture after each tick. An episode is a fixed number of
//! ticks (nothing to "succeed" at: the task is to go far).

use super::{EpisodeProgress, MultiAgentEnv};
use crate::nn::SplitMix64;
use crate::snake::eval::{array_seed, paper_setting, placements, Protocol};
use crate::snake::sim::{self, Placement, SimSetting};
use ganglion_firmware::snake::train::{distance_rewards, rewards, RewardForm, TrainingOptions};
use ganglion_firmware::snake::{SnakeGait, WINDOWS};
use ganglion_hil_sim::snake::SnakeWorld;

/// Observation entries per window.
pub const SNAKE_OBS: usize = 7;
/// Actions per window (3 amplitude changes × 3 spatial-frequency changes).
pub const SNAKE_ACTIONS: usize = 9;

/// Settings of [`SnakeEnv`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SnakeEnvConfig {
    /// The simulated snake, its peg arrays and the learned loop's gait options (default:
    /// `eval snake`'s calibrated setting).
    pub setting: SimSetting,
    /// Ticks per episode (default 30 s, `eval snake`'s run length).
    pub max_ticks: usize,
    /// The reward: the authors' squared distance (default) or the paper's Eq. 11.
    pub reward: RewardForm,
    /// Where episodes start: [`Protocol::Arrays`], a new peg array per episode with the snake
    /// at its centre heading +x; [`Protocol::Paper`], a random start (centroid and heading)
    /// in the episode's array, clear of pegs (`eval snake --protocol paper`'s draw).
    pub starts: Protocol,
}

impl Default for SnakeEnvConfig {
    fn default() -> Self {
        let setting = SimSetting::default();
        SnakeEnvConfig {
            setting,
            max_ticks: (30.0 / setting.params.dt).round() as usize,
            reward: RewardForm::Code,
            starts: Protocol::Arrays,
        }
    }
}

/// The snake's six gait windows as agents of one simulated robot.
pub struct SnakeEnv {
    cfg: SnakeEnvConfig,
    gait: SnakeGait,
    world: SnakeWorld,
    obs: [[f32; SNAKE_OBS]; WINDOWS],
    /// Centroid positions: the start, then one per tick done.
    positions: Vec<[f32; 2]>,
    rewards: Vec<f32>,
    progress: EpisodeProgress,
    placement: Placement,
}

impl SnakeEnv {
    /// An environment in the episode of peg array 0 (call [`MultiAgentEnv::reset`] to draw
    /// one).
    pub fn new(cfg: SnakeEnvConfig) -> SnakeEnv {
        let setting = match cfg.starts {
            Protocol::Paper => paper_setting(&cfg.setting),
            Protocol::Arrays => cfg.setting,
        };
        let cfg = SnakeEnvConfig { setting, ..cfg };
        let gait = SnakeGait::new(cfg.setting.learned_gait);
        let placement = Placement::from(array_seed(0, 0));
        let world = sim::world(&cfg.setting, &gait, placement);
        let mut env = SnakeEnv {
            cfg,
            gait,
            world,
            obs: [[0.0; SNAKE_OBS]; WINDOWS],
            positions: Vec::new(),
            rewards: Vec::new(),
            progress: EpisodeProgress::default(),
            placement,
        };
        env.begin();
        env
    }

    /// The settings (after the paper protocol widened the array, if it did).
    pub fn config(&self) -> &SnakeEnvConfig {
        &self.cfg
    }

    /// Where the current episode started.
    pub fn placement(&self) -> Placement {
        self.placement
    }

    /// The simulated world of the current episode.
    pub fn world(&self) -> &SnakeWorld {
        &self.world
    }

    /// The centroid after the last tick (the start before the first), m.
    pub fn position(&self) -> [f32; 2] {
        self.positions.last().copied().unwrap_or([0.0; 2])
    }

    fn start(&mut self, at: Placement) {
        self.placement = at;
        self.gait = SnakeGait::new(self.cfg.setting.learned_gait);
        self.world = sim::world(&self.cfg.setting, &self.gait, at);
        self.begin();
    }

    /// The episode's bookkeeping from the world just built (a fresh gait, at `placement`).
    fn begin(&mut self) {
        let p = self.world.mocap();
        self.positions.clear();
        self.positions.push([p[0] as f32, p[1] as f32]);
        self.rewards.clear();
        self.progress = EpisodeProgress::default();
        self.obs = self.gait.observe(&sim::sensed_torques(&self.world));
    }
}

impl MultiAgentEnv for SnakeEnv {
    fn agents(&self) -> usize {
        WINDOWS
    }
    fn obs_size(&self) -> usize {
        SNAKE_OBS
    }
    fn actions(&self) -> usize {
        SNAKE_ACTIONS
    }
    fn aux_size(&self) -> usize {
        0
    }

    /// Draws the episode's peg array (and, with the paper's starts, its start) from `rng`.
    fn reset(&mut self, _episode: u64, rng: &mut SplitMix64) {
        let s = rng.next_u64();
        let at = match self.cfg.starts {
            Protocol::Arrays => Placement::from(array_seed(s, 0)),
            Protocol::Paper => placements(&self.cfg.setting, Protocol::Paper, s, 1)
                .first()
                .copied()
                .unwrap_or_else(|| Placement::from(array_seed(s, 0))),
        };
        self.start(at);
    }

    fn observe(&self, obs: &mut [f32]) {
        for (dst, src) in obs.chunks_exact_mut(SNAKE_OBS).zip(&self.obs) {
            dst.copy_from_slice(src);
        }
    }

    fn labels(&self, _labels: &mut [f32]) {}

    /// One tick: actions above 8 are taken as 4 (no change).
    fn step(&mut self, actions: &[usize]) -> bool {
        let mut a = [4u8; WINDOWS];
        for (d, &s) in a.iter_mut().zip(actions) {
            *d = if s < SNAKE_ACTIONS { s as u8 } else { 4 };
        }
        let theta = self.gait.apply_actions(&a);
        sim::step_world(&mut self.world, &self.cfg.setting, &theta);
        let p = self.world.mocap();
        self.positions.push([p[0] as f32, p[1] as f32]);
        // The offline trainer's reward on [start, previous, now]: P (or D) is measured from
        // the first entry, so the last entry is this tick's reward.
        let n = self.positions.len();
        let window = [
            self.positions[0],
            self.positions[n - 2],
            self.positions[n - 1],
        ];
        let mut out = [0.0f32; 3];
        let opts = TrainingOptions::default();
        match self.cfg.reward {
            RewardForm::Code => rewards(&window, &opts, &mut out),
            RewardForm::Paper => distance_rewards(&window, &opts, &mut out),
        }
        self.rewards.push(if n == 2 { out[1] } else { out[2] });
        self.obs = self.gait.observe(&sim::sensed_torques(&self.world));
        self.progress.tick();
        self.progress.end_step(false, self.cfg.max_ticks)
    }

    fn progress(&self) -> EpisodeProgress {
        self.progress
    }

    fn episode_rewards(&self) -> Vec<Vec<f32>> {
        vec![self.rewards.clone(); WINDOWS]
    }
    fn tick_rewards(&self, tick: usize, out: &mut [f32]) {
        out.fill(self.rewards.get(tick).copied().unwrap_or(0.0));
    }

    fn fork(&self) -> Option<Self> {
        Some(SnakeEnv::new(self.cfg))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::snake::sim::run_actions;

    /// The environment steps the same snake as `eval snake`'s learned loop: the same actions
    /// give the same observations and path as `run_actions`.
    #[test]
    fn the_env_is_eval_snakes_learned_loop() {
        let cfg = SnakeEnvConfig {
            max_ticks: 200,
            ..Default::default()
        };
        let mut env = SnakeEnv::new(cfg);
        env.reset(0, &mut SplitMix64::new(7));
        let at = env.placement();
        let choose = |k: usize, w: usize| (k * 7 + w * 3) % SNAKE_ACTIONS;
        let mut k = 0;
        let (_, log) = run_actions(&cfg.setting, at, 200, |_| {
            let mut a = [0u8; WINDOWS];
            for (w, a) in a.iter_mut().enumerate() {
                *a = choose(k, w) as u8;
            }
            k += 1;
            Ok::<_, ()>(a)
        })
        .unwrap();
        let mut obs = vec![0.0; WINDOWS * SNAKE_OBS];
        for (k, t) in log.iter().enumerate() {
            env.observe(&mut obs);
            let flat: Vec<f32> = t.obs.iter().flatten().copied().collect();
            assert_eq!(obs, flat, "tick {k}");
            let a: Vec<usize> = (0..WINDOWS).map(|w| choose(k, w)).collect();
            let done = env.step(&a);
            assert_eq!(done, k + 1 == 200);
            let p = env.position();
            assert_eq!(p, [t.pos[0] as f32, t.pos[1] as f32], "tick {k}");
        }
        let r = env.episode_rewards();
        assert_eq!(r.len(), WINDOWS);
        assert_eq!(r[0].len(), 200);
        assert!(r[0].iter().all(|v| v.is_finite() && v.abs() <= 1.0));
    }

    /// Seeded: the same seed gives the same episode, another seed another array.
    #[test]
    fn episodes_are_seeded() {
        let cfg = SnakeEnvConfig {
            max_ticks: 50,
            starts: Protocol::Paper,
            ..Default::default()
        };
        let run = |seed| {
            let mut env = SnakeEnv::new(cfg);
            env.reset(0, &mut SplitMix64::new(seed));
            for _ in 0..50 {
                env.step(&[0, 8, 4, 2, 6, 1]);
            }
            (env.placement(), env.position(), env.episode_rewards())
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3).0, run(4).0);
    }
}
