//! The in-process hexapod environment: the simulator's rapier3d world
//! ([`ganglion_hil_sim::hexapod::HexapodWorld`], direct calls, no frames) driven by the
//! firmware's own gait code ([`ganglion_firmware::hexapod::HexapodGait`]: CPG, IK, leveling
//! estimator, 7-value observations), so what is trained is what the controller runs.
//!
//! Episode protocol (docs/ARCHITECTURE.md §3, SPEC B6/B7):
//! - start: the B7 random stance (rejection-sampled by the firmware's
//!   `random_initial_pose`), redrawn until at least 3 fitted feet lie within 1 cm of the
//!   lowest one (the B7 sampler does not check it); the robot is yawed by
//!   `episode · yaw_step` (π/4 between episodes), dropped onto the terrain and left to
//!   settle for `settle_ticks` ticks holding that pose, so the episode starts from rest on
//!   its feet;
//! - each tick: sense (joint angles and torques, IMU) → the gait's observation of every
//!   fitted leg → actions → one CPG step → joint commands (MIT impedance, `kp`, `kd`) → one
//!   physics tick (0.02 s);
//! - a leg is done when it has acted ≥ 10 ticks and (10 VE)² < 5e-3, i.e. |VE| < 7.07 mm;
//!   the episode ends **stabilized** when every fitted leg is done, or unstabilized after
//!   `max_ticks` (250).
//!
//! "Stabilizing" therefore means: within 250 ticks (5 s), the controller's own vertical
//! error of every leg, VE_l = PE_l + BE_l (posture from the IMU plus height over the stance
//! plane against h* = 0.18 m), is under 7.07 mm. With shoulders 0.27 m apart across and
//! 0.194 m along, that bounds the body's tilt to about 3° and its height error to 7 mm.
//!
//! Labels (B6): too-high from VE (0.5 within ±15 mm); on-ground from the simulator's foot
//! contact (1/0: the authors estimated the foot force from torques through the robot's
//! Jacobian; the simulator knows the contact exactly, which is a cleaner training label).
//! Rewards (B6): the firmware's filtered reward r_i = (−0.02 + clip(Δf/dt, ±5)) · on_ground_i
//! over the episode, with Z_n included (the authors' dead-bootstrap bug fixed) and dt the
//! control tick.

use ganglion_firmware::hexapod::train as fwtrain;
use ganglion_firmware::hexapod::{HexapodGait, HexapodOptions, CONTROL_DT, JOINTS, LEGS};
use ganglion_hil_sim::hexapod::{HexapodParams, HexapodWorld, Terrain};
use ganglion_hil_sim::realism::HexapodRealism;
use ganglion_hil_sim::world::HexapodSetup;
use ganglion_protocol::actuator::Command;
use ganglion_protocol::robot::HexapodDescription;

use super::{EpisodeProgress, MultiAgentEnv};
use crate::nn::SplitMix64;

/// Settings of [`HexapodEnv`].
#[derive(Clone, Debug)]
pub struct HexapodEnvConfig {
    /// 6 legs, or 4 (middle pair removed).
    pub legs: usize,
    /// Ground (parsed from the CLI's spellings by `Terrain`'s `FromStr`).
    pub terrain: Terrain,
    /// Seed of the rocks' heights (the run's seed: the same rocks every episode).
    pub terrain_seed: u64,
    /// Tick limit of an episode.
    pub max_ticks: usize,
    /// Yaw added per episode, rad.
    pub yaw_step: f32,
    /// Yaw of episode 0, rad (episode e starts at `yaw0 + e · yaw_step`).
    pub yaw0: f32,
    /// Redraw a start until at least 3 fitted feet lie within 1 cm of the lowest (ours);
    /// `false` takes the authors' sampler's draws as they come (SPEC B7: its shared signs
    /// already put 3 feet down).
    pub level_starts: bool,
    /// Action magnitude, rad/s (1 training, 0.3 deployed).
    pub action_rate: f32,
    /// Module stiffness sent with every command, N m/rad (default: the robot description's,
    /// which the firmware sends).
    pub kp: f32,
    /// Module damping, N m s/rad (default: the robot description's).
    pub kd: f32,
    /// Ticks of settling (holding the start pose) before the episode's first tick.
    pub settle_ticks: usize,
    /// Physics sub-steps per tick.
    pub substeps: u32,
    /// Sensor noise and quantisation, latency, randomised bodies and pushes (hil-sim's model;
    /// default: none, the exact world).
    pub realism: HexapodRealism,
    /// The on-ground labels from the foot forces that the sensed joint torques imply
    /// (`fwtrain::foot_force_up`, as the robot must estimate them) instead of the simulator's
    /// exact contacts.
    pub estimate_contact: bool,
    /// The reward: the authors' code's filtered, squared, clipped form (SPEC B6) or the
    /// paper's Eq. 18.
    pub reward: RewardForm,
    /// Weight of the measured joint angles in the observation: 0.3 blends them with the last
    /// command (the authors' code, SPEC B5), 1.0 takes them as measured.
    pub measurement_weight: f32,
    /// The CPG walks (from the start's CPG state onto its limit cycle) and the episode runs
    /// all `max_ticks` (nothing to stabilise into): leveling while walking (issue #13 item 4).
    pub walking: bool,
}

/// Which reward the environment pays.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RewardForm {
    /// The authors' code (`fwtrain::rewards`, with the bootstrap fixed).
    Code,
    /// The paper's Eq. 18 (`fwtrain::rewards_paper`).
    Paper,
}

impl Default for HexapodEnvConfig {
    fn default() -> Self {
        Self {
            legs: 6,
            terrain: Terrain::Flat,
            terrain_seed: 0,
            max_ticks: 250,
            yaw_step: core::f32::consts::FRAC_PI_4,
            yaw0: 0.0,
            level_starts: true,
            action_rate: 1.0,
            kp: HexapodDescription::MODULE_KP,
            kd: HexapodDescription::MODULE_KD,
            settle_ticks: 25,
            // hil-sim's default (9): the step count its stability and step-size convergence
            // test covers. 8 kicked joints to 31 rad/s at touchdown (issue #21 item 12).
            substeps: HexapodParams::default().substeps,
            realism: HexapodRealism::CLEAN,
            estimate_contact: false,
            reward: RewardForm::Code,
            measurement_weight: HexapodOptions::training(HexapodDescription::PAPER)
                .measurement_weight,
            walking: false,
        }
    }
}

/// The hexapod as a [`MultiAgentEnv`]: one agent per fitted leg.
pub struct HexapodEnv {
    cfg: HexapodEnvConfig,
    desc: HexapodDescription,
    legs: Vec<usize>,
    world: Option<HexapodWorld>,
    gait: HexapodGait,
    obs: [[f32; 7]; LEGS],
    /// Z = (10 VE)² per fitted agent, Z_0..Z_t.
    z: Vec<Vec<f32>>,
    /// On-ground label per agent per tick.
    ground: Vec<Vec<f32>>,
    progress: EpisodeProgress,
    /// True roll and pitch (rad) and body height above the ground under it (m) at the last
    /// tick (for reports).
    pub truth: (f32, f32, f32),
}

impl std::fmt::Debug for HexapodEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HexapodEnv")
            .field("cfg", &self.cfg)
            .field("ticks", &self.progress.ticks)
            .finish()
    }
}

impl HexapodEnv {
    /// An environment (the world is built at the first reset).
    pub fn new(cfg: HexapodEnvConfig) -> Result<Self, crate::error::Error> {
        let desc = match cfg.legs {
            6 => HexapodDescription::PAPER,
            4 => HexapodDescription::four_legged(),
            n => return Err(crate::error::Error::config("legs", n, "6 or 4")),
        };
        let legs = (0..LEGS).filter(|&l| desc.legs_present[l]).collect();
        let mut o = HexapodOptions::training(desc);
        o.action_step = cfg.action_rate;
        o.measurement_weight = cfg.measurement_weight;
        o.walking = cfg.walking;
        Ok(Self {
            gait: HexapodGait::new(o),
            cfg,
            desc,
            legs,
            world: None,
            obs: [[0.0; 7]; LEGS],
            z: vec![],
            ground: vec![],
            progress: EpisodeProgress::default(),
            truth: (0.0, 0.0, 0.0),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &HexapodEnvConfig {
        &self.cfg
    }

    /// The simulated world of the current episode.
    pub fn world(&self) -> Option<&HexapodWorld> {
        self.world.as_ref()
    }

    fn gait_options(&self) -> HexapodOptions {
        let mut o = HexapodOptions::training(self.desc);
        o.action_step = self.cfg.action_rate;
        o.measurement_weight = self.cfg.measurement_weight;
        o.walking = self.cfg.walking;
        o
    }

    fn command(&mut self, q: &[f32; JOINTS]) {
        let (kp, kd) = (self.cfg.kp, self.cfg.kd);
        if let Some(w) = self.world.as_mut() {
            for (j, &p) in q.iter().enumerate() {
                w.set_command(
                    j,
                    Command {
                        p_des: p,
                        v_des: 0.0,
                        kp,
                        kd,
                        t_ff: 0.0,
                    },
                );
            }
        }
    }

    fn sense(&mut self) {
        let Some(w) = self.world.as_mut() else { return };
        let mut q = [0.0f32; JOINTS];
        let mut t = [0.0f32; JOINTS];
        for (j, s) in w.joints().iter().enumerate() {
            q[j] = s.p;
            t[j] = s.t;
        }
        let (quat, _) = w.imu();
        self.obs = self.gait.observe(&q, &t, quat);
        let (r, p) = w.roll_pitch();
        let h = w.body_height_above_ground().unwrap_or(w.body_position()[2]);
        self.truth = (r, p, h);
        let ve = self.gait.vertical_errors();
        for (a, &l) in self.legs.iter().enumerate() {
            self.z[a].push(fwtrain::z_err(ve[l]));
        }
    }

    fn ground_labels(&self) -> Vec<f32> {
        if self.cfg.estimate_contact {
            // As the robot must: the gait's label from the foot force its sensed torques imply.
            let g = self.gait.on_ground_labels();
            return self.legs.iter().map(|&l| g[l]).collect();
        }
        let w = self.world.as_ref();
        self.legs
            .iter()
            .map(|&l| {
                if w.is_some_and(|w| w.foot_contact(l)) {
                    1.0
                } else {
                    0.0
                }
            })
            .collect()
    }
}

impl MultiAgentEnv for HexapodEnv {
    fn agents(&self) -> usize {
        self.legs.len()
    }
    fn obs_size(&self) -> usize {
        7
    }
    fn actions(&self) -> usize {
        3
    }
    fn aux_size(&self) -> usize {
        2
    }

    fn reset(&mut self, episode: u64, rng: &mut SplitMix64) {
        let mut fw = SplitMix64::new(rng.next_u64());
        // B7 pose, redrawn until ≥ 3 fitted feet are within 1 cm of the lowest.
        let pose = loop {
            let p = fwtrain::random_initial_pose(&mut fw);
            let zs: Vec<f32> = self
                .legs
                .iter()
                .map(|&l| {
                    self.desc
                        .foot_position(l, [p.q[3 * l], p.q[3 * l + 1], p.q[3 * l + 2]])[2]
                })
                .collect();
            let low = zs.iter().copied().fold(f32::MAX, f32::min);
            if !self.cfg.level_starts || zs.iter().filter(|&&z| z < low + 0.01).count() >= 3 {
                break p;
            }
        };
        let mut q = [[0.0f32; 3]; LEGS];
        for (l, leg) in q.iter_mut().enumerate() {
            leg.copy_from_slice(&pose.q[3 * l..3 * l + 3]);
        }
        let setup = HexapodSetup {
            desc: self.desc,
            terrain: self.cfg.terrain,
            terrain_seed: self.cfg.terrain_seed,
            dt: CONTROL_DT,
            substeps: self.cfg.substeps,
            realism: self.cfg.realism,
        };
        let yaw = (self.cfg.yaw0 as f64 + episode as f64 * self.cfg.yaw_step as f64)
            .rem_euclid(core::f64::consts::TAU) as f32;
        // hil-sim's one placement (dropped to the terrain's clearance), then settle.
        self.world = Some(setup.build(&q, yaw, rng.next_u64()));
        self.gait = HexapodGait::with_state(self.gait_options(), pose.cpg);
        let hold = self.gait.commands();
        self.command(&hold);
        for _ in 0..self.cfg.settle_ticks {
            if let Some(w) = self.world.as_mut() {
                w.step();
            }
        }
        // The estimator starts from this state (its median buffer starts at h*).
        self.gait = HexapodGait::with_state(self.gait_options(), pose.cpg);
        self.z = vec![vec![]; self.legs.len()];
        self.ground = vec![vec![]; self.legs.len()];
        self.progress = EpisodeProgress::default();
        self.sense();
    }

    fn observe(&self, obs: &mut [f32]) {
        for (o, &l) in obs.chunks_exact_mut(7).zip(&self.legs) {
            o.copy_from_slice(&self.obs[l]);
        }
    }

    fn labels(&self, labels: &mut [f32]) {
        let ve = self.gait.vertical_errors();
        let g = self.ground_labels();
        for ((lab, &l), &gl) in labels.chunks_exact_mut(2).zip(&self.legs).zip(&g) {
            lab[0] = fwtrain::too_high_label(ve[l]);
            lab[1] = gl;
        }
    }

    fn step(&mut self, actions: &[usize]) -> bool {
        if self.progress.done {
            return true;
        }
        let g = self.ground_labels();
        for (a, gl) in g.into_iter().enumerate() {
            self.ground[a].push(gl);
        }
        let mut acts = [1u8; LEGS];
        for (&l, &a) in self.legs.iter().zip(actions) {
            acts[l] = a.min(2) as u8;
        }
        let q = self.gait.step(&acts);
        self.command(&q);
        if let Some(w) = self.world.as_mut() {
            w.step();
        }
        let ticks = self.progress.tick();
        self.sense();
        let all_done = !self.cfg.walking
            && self
                .z
                .iter()
                .all(|z| z.last().is_some_and(|&v| fwtrain::leg_done(v, ticks)));
        self.progress.end_step(all_done, self.cfg.max_ticks)
    }

    fn progress(&self) -> EpisodeProgress {
        self.progress
    }

    fn episode_rewards(&self) -> Vec<Vec<f32>> {
        self.z
            .iter()
            .zip(&self.ground)
            .map(|(z, g)| {
                let mut out = vec![0.0; g.len()];
                match self.cfg.reward {
                    RewardForm::Code => fwtrain::rewards(z, g, CONTROL_DT, true, &mut out),
                    RewardForm::Paper => fwtrain::rewards_paper(z, g, CONTROL_DT, &mut out),
                }
                out
            })
            .collect()
    }
    fn tick_rewards(&self, tick: usize, out: &mut [f32]) {
        match self.cfg.reward {
            // Eq. 18's reward of tick i reads Z_i, Z_{i+1} and the label of i alone: the same
            // function on those entries gives the same value without the episode's others.
            RewardForm::Paper => {
                for ((o, z), g) in out.iter_mut().zip(&self.z).zip(&self.ground) {
                    let mut r = [0.0f32];
                    if let (Some(z), Some(g)) = (z.get(tick..tick + 2), g.get(tick..tick + 1)) {
                        fwtrain::rewards_paper(z, g, CONTROL_DT, &mut r);
                    }
                    *o = r[0];
                }
            }
            // The code's form filters Z over ticks on both sides: the whole episode's.
            RewardForm::Code => super::pick_tick(&self.episode_rewards(), tick, out),
        }
    }
    fn fork(&self) -> Option<Self> {
        // The settings were accepted once, so building from them again succeeds.
        HexapodEnv::new(self.cfg.clone()).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The training environment and the bus simulator run the physics at the step count that
    /// hil-sim's stability and step-size convergence test covers (its default). They ran 8
    /// until issue #21 item 12, which that test fails (touchdown kicks of 31 rad/s).
    #[test]
    fn training_and_bus_run_the_tested_substeps() {
        let tested = HexapodParams::default().substeps;
        let mut env = HexapodEnv::new(HexapodEnvConfig::default()).unwrap();
        env.reset(0, &mut SplitMix64::new(1));
        assert_eq!(
            env.world().unwrap().params().substeps,
            tested,
            "training env"
        );
        let bus = ganglion_bus::mem::MemBus::new(Default::default());
        let sim = ganglion_rig::hexapod::HexapodSim::new(bus.endpoint("robot"), Default::default());
        assert_eq!(sim.world().params().substeps, tested, "bus simulator");
    }

    #[test]
    fn episode_protocol_on_six_and_four_legs() {
        for legs in [6, 4] {
            let mut env = HexapodEnv::new(HexapodEnvConfig {
                legs,
                max_ticks: 20,
                ..Default::default()
            })
            .unwrap();
            assert_eq!(env.agents(), legs);
            let mut rng = SplitMix64::new(1);
            env.reset(0, &mut rng);
            let w = env.world().unwrap();
            assert!(w.feet_down() >= 3, "{} feet down", w.feet_down());
            let mut obs = vec![0.0; legs * 7];
            let mut lab = vec![0.0; legs * 2];
            let mut done = false;
            while !done {
                env.observe(&mut obs);
                env.labels(&mut lab);
                assert!(obs.iter().all(|v| v.is_finite()));
                assert!(lab.iter().all(|&v| v == 0.0 || v == 0.5 || v == 1.0));
                done = env.step(&vec![1; legs]);
            }
            assert!(env.ticks() <= 20);
            let r = env.episode_rewards();
            assert_eq!(r.len(), legs);
            assert!(r
                .iter()
                .all(|r| r.len() == env.ticks() && r.iter().all(|v| v.is_finite())));
        }
    }

    /// The on-ground label a robot can have (the foot force its sensed torques imply) agrees
    /// with the simulator's exact contacts on most decided ticks, with and without realism;
    /// realism changes the episode and repeats by seed.
    #[test]
    fn estimated_contact_agrees_with_the_exact_one() {
        for realism in [HexapodRealism::CLEAN, HexapodRealism::REALISTIC] {
            let cfg = HexapodEnvConfig {
                max_ticks: 60,
                realism,
                estimate_contact: true,
                ..Default::default()
            };
            let (mut agree, mut decided, mut undecided) = (0, 0, 0);
            for ep in 0..4 {
                let mut env = HexapodEnv::new(cfg.clone()).unwrap();
                env.reset(ep, &mut SplitMix64::new(ep + 1));
                let mut k = 0usize;
                loop {
                    let est = env.ground_labels();
                    let w = env.world().unwrap();
                    for (&l, &e) in env.legs.iter().zip(&est) {
                        let exact = w.foot_contact(l);
                        if e == 0.5 {
                            undecided += 1;
                        } else {
                            decided += 1;
                            agree += ((e == 1.0) == exact) as usize;
                        }
                    }
                    k += 1;
                    if env.step(&[k % 3, 1, (k / 2) % 3, 1, 2, 0]) {
                        break;
                    }
                }
            }
            let rate = agree as f64 / decided.max(1) as f64;
            println!(
                "realism {}: estimated on-ground agrees with the exact contact on {:.1} % of {decided} decided leg-ticks ({undecided} undecided)",
                !realism.is_clean(),
                100.0 * rate
            );
            assert!(rate > 0.85, "{rate}");
        }
        let run = |seed: u64| {
            let cfg = HexapodEnvConfig {
                max_ticks: 30,
                realism: HexapodRealism::REALISTIC,
                estimate_contact: true,
                ..Default::default()
            };
            let mut env = HexapodEnv::new(cfg).unwrap();
            env.reset(0, &mut SplitMix64::new(seed));
            let mut obs = vec![0.0; 42];
            let mut trace = vec![];
            for t in 0..30 {
                env.observe(&mut obs);
                trace.extend(obs.iter().map(|v| v.to_bits()));
                if env.step(&[t % 3, 0, 2, 1, 1, 0]) {
                    break;
                }
            }
            trace
        };
        assert_eq!(run(5), run(5), "realism repeats by seed");
        assert_ne!(run(5), run(6));
    }

    /// The paper's reward and the measured joint angles are selectable: the same episode
    /// pays differently and observes differently, every value finite.
    #[test]
    fn reward_and_joint_angle_forms() {
        let run = |reward: RewardForm, w: f32| {
            let mut env = HexapodEnv::new(HexapodEnvConfig {
                max_ticks: 30,
                reward,
                measurement_weight: w,
                ..Default::default()
            })
            .unwrap();
            env.reset(0, &mut SplitMix64::new(4));
            let mut obs = vec![0.0; 42];
            let mut first = vec![];
            for t in 0..30 {
                env.observe(&mut obs);
                if t == 5 {
                    first = obs.clone();
                }
                if env.step(&[t % 3, 0, 2, 1, 1, 0]) {
                    break;
                }
            }
            (env.episode_rewards(), first)
        };
        let (code, o_blend) = run(RewardForm::Code, 0.3);
        let (paper, o_same) = run(RewardForm::Paper, 0.3);
        let (_, o_measured) = run(RewardForm::Code, 1.0);
        assert_eq!(
            o_blend, o_same,
            "the reward does not change what is observed"
        );
        assert_ne!(o_blend, o_measured);
        assert_ne!(code, paper);
        assert!(paper.iter().flatten().all(|v| v.is_finite()));
    }

    /// `tick_rewards` (paid tick by tick) is the episode's rewards entry for that tick, for
    /// both forms: each tick as it is done for the paper's, and the final episode's for the
    /// code's (whose entries change as later ticks come in).
    #[test]
    fn tick_rewards_are_the_episode_rewards() {
        for reward in [RewardForm::Paper, RewardForm::Code] {
            let mut env = HexapodEnv::new(HexapodEnvConfig {
                max_ticks: 40,
                reward,
                ..Default::default()
            })
            .unwrap();
            env.reset(0, &mut SplitMix64::new(9));
            let mut paid = vec![];
            for t in 0..40 {
                let done = env.step(&[t % 3, 2, 0, 1, (t / 2) % 3, 0]);
                let mut r = [0.0; 6];
                env.tick_rewards(t, &mut r);
                paid.push(r);
                if done {
                    break;
                }
            }
            let all = env.episode_rewards();
            for (t, r) in paid.iter().enumerate() {
                for (leg, v) in r.iter().enumerate() {
                    if reward == RewardForm::Paper {
                        assert_eq!(*v, all[leg][t], "tick {t} leg {leg}");
                    }
                }
            }
            let mut last = [0.0; 6];
            for t in 0..paid.len() {
                env.tick_rewards(t, &mut last);
                let want: Vec<f32> = all.iter().map(|r| r[t]).collect();
                assert_eq!(last.to_vec(), want, "tick {t}");
            }
            assert!(paid.iter().flatten().any(|v| *v != 0.0));
        }
    }

    /// Walking runs every tick of the episode (nothing to stabilise into), the CPG moves the
    /// legs, and the body's height above the ground under it is reported.
    #[test]
    fn walking_runs_the_whole_episode() {
        let mut env = HexapodEnv::new(HexapodEnvConfig {
            max_ticks: 40,
            walking: true,
            ..Default::default()
        })
        .unwrap();
        env.reset(0, &mut SplitMix64::new(3));
        let q0 = env.gait.commands();
        let mut n = 0;
        while !env.step(&[1; 6]) {
            n += 1;
        }
        assert_eq!(n + 1, 40);
        assert!(!env.success());
        let moved = env
            .gait
            .commands()
            .iter()
            .zip(&q0)
            .any(|(a, b)| (a - b).abs() > 0.05);
        assert!(moved, "the CPG did not walk");
        let h = env.truth.2;
        assert!((0.05..0.35).contains(&h), "height above ground {h}");
    }

    #[test]
    fn same_seed_same_episode() {
        let run = || {
            let mut env = HexapodEnv::new(HexapodEnvConfig {
                max_ticks: 15,
                ..Default::default()
            })
            .unwrap();
            let mut rng = SplitMix64::new(9);
            env.reset(3, &mut rng);
            let mut obs = vec![0.0; 42];
            let mut trace = vec![];
            for t in 0..15 {
                env.observe(&mut obs);
                trace.extend(obs.iter().map(|v| v.to_bits()));
                if env.step(&[t % 3, 0, 2, 1, 1, 0]) {
                    break;
                }
            }
            trace
        };
        assert_eq!(run(), run());
    }
}
