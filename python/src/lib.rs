//! `ganglion._native`: the Rust half of the Python package `ganglion` (python/ganglion).
//!
//! It holds the robots (`Robot`: the hexapod's legs or the snake's windows as agents of one
//! simulated robot, the same environments the Rust trainers use), a batch of robots stepped on
//! Rust threads with the GIL released (`Robots`), and the firmware's fixed-point engine
//! (`FixedPoint`). The PettingZoo and Gymnasium classes are thin Python wrappers over these
//! (python/ganglion/envs.py), so every rule of the environments lives in the Rust crates.

use ganglion_host::env::hexapod::{HexapodEnv, RewardForm as HexapodReward};
use ganglion_host::env::snake::{SnakeEnv, SnakeEnvConfig};
use ganglion_host::env::threads::Pool;
use ganglion_host::env::MultiAgentEnv;
use ganglion_host::nn::SplitMix64;
use ganglion_host::snake::eval::Protocol;
use ganglion_host::snake::policy::Engine;
use ganglion_host::train::Preset;
use numpy::ndarray::{Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// A robot of either kind, behind the one environment interface.
enum Env {
    Hexapod(Box<HexapodEnv>),
    Snake(Box<SnakeEnv>),
}

impl Env {
    fn get(&self) -> &dyn MultiAgentEnv {
        match self {
            Env::Hexapod(e) => e.as_ref(),
            Env::Snake(e) => e.as_ref(),
        }
    }
    fn get_mut(&mut self) -> &mut dyn MultiAgentEnv {
        match self {
            Env::Hexapod(e) => e.as_mut(),
            Env::Snake(e) => e.as_mut(),
        }
    }
    fn fork(&self) -> Option<Env> {
        Some(match self {
            Env::Hexapod(e) => Env::Hexapod(Box::new(e.fork()?)),
            Env::Snake(e) => Env::Snake(Box::new(e.fork()?)),
        })
    }
}

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// The hexapod of `preset` (a name, e.g. `paper-hexapod`, or a TOML file) with the given
/// overrides, as `ganglion train hexapod` builds it.
#[allow(clippy::too_many_arguments)]
fn hexapod(
    preset: &str,
    legs: Option<usize>,
    terrain: Option<String>,
    reward: Option<String>,
    noise: Option<f32>,
    latency: Option<u32>,
    randomize: Option<bool>,
    clean: bool,
    max_ticks: Option<usize>,
    terrain_seed: u64,
) -> PyResult<Env> {
    let mut p = Preset::named(preset).map_err(value_error)?;
    if let Some(l) = legs {
        p.hexapod.legs = l;
    }
    if let Some(t) = terrain {
        p.hexapod.terrain = t;
    }
    if let Some(r) = reward {
        p.hexapod.reward = r;
    }
    if let Some(m) = max_ticks {
        p.hexapod.max_ticks = m;
    }
    let realism = ganglion_host::cmd::realism::RealismArgs {
        noise,
        latency,
        randomize,
        clean,
    };
    p.realism = realism.apply(&p.realism);
    let env = ganglion_host::cmd::train::make_env(&p, terrain_seed).map_err(value_error)?;
    if env.config().reward == HexapodReward::Code {
        // The code's reward at tick i uses a centred moving mean over ticks up to i + 4:
        // a step-wise environment cannot pay it when the tick happens.
        return Err(PyValueError::new_err(
            "reward \"code\" (the authors' filtered form) looks ahead 4 ticks and cannot be paid \
             step by step; use reward=\"paper\" (Eq. 18)",
        ));
    }
    Ok(Env::Hexapod(Box::new(env)))
}

fn snake(seconds: f64, reward: &str, starts: &str) -> PyResult<Env> {
    use ganglion_firmware::snake::train::RewardForm;
    let mut cfg = SnakeEnvConfig::default();
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(PyValueError::new_err(format!(
            "seconds = {seconds}: expected a positive number"
        )));
    }
    cfg.max_ticks = ((seconds / cfg.setting.params.dt).round() as usize).max(1);
    cfg.reward = match reward {
        "code" => RewardForm::Code,
        "paper" => RewardForm::Paper,
        r => {
            return Err(PyValueError::new_err(format!(
                "reward = {r:?}: expected \"code\" or \"paper\""
            )))
        }
    };
    cfg.starts = match starts {
        "arrays" => Protocol::Arrays,
        "random" => Protocol::Paper,
        s => {
            return Err(PyValueError::new_err(format!(
                "starts = {s:?}: expected \"arrays\" or \"random\""
            )))
        }
    };
    Ok(Env::Snake(Box::new(SnakeEnv::new(cfg))))
}

/// One robot's episode state beside its environment: the seeded stream its episodes are
/// drawn from and the rewards already paid.
struct Episode {
    env: Env,
    rng: SplitMix64,
    episode: u64,
    paid: usize,
    /// In a vector env: the episode ended, so the next step resets it (next-step autoreset).
    reset_next: bool,
}

/// What one step gives back.
struct StepOut {
    rewards: Vec<f32>,
    terminated: bool,
    truncated: bool,
}

impl Episode {
    fn new(env: Env) -> Episode {
        Episode {
            env,
            rng: SplitMix64::new(0),
            episode: 0,
            paid: 0,
            reset_next: false,
        }
    }

    fn reset(&mut self, seed: Option<u64>) {
        if let Some(s) = seed {
            self.rng = SplitMix64::new(s);
            self.episode = 0;
        }
        let e = self.episode;
        self.env.get_mut().reset(e, &mut self.rng);
        self.episode += 1;
        self.paid = 0;
        self.reset_next = false;
    }

    fn step(&mut self, actions: &[usize]) -> StepOut {
        let env = self.env.get_mut();
        let done = env.step(actions);
        // Each agent's reward of this tick: its episode rewards' entry for the tick (both
        // forms allowed here are causal: the entry for a tick is final once it is done).
        let mut rewards = vec![0.0; env.agents()];
        env.tick_rewards(self.paid, &mut rewards);
        self.paid += 1;
        let success = env.success();
        StepOut {
            rewards,
            terminated: done && success,
            truncated: done && !success,
        }
    }

    fn observe(&self, out: &mut [f32]) {
        self.env.get().observe(out);
    }
}

fn check_actions(env: &dyn MultiAgentEnv, actions: &[i64]) -> PyResult<Vec<usize>> {
    if actions.len() != env.agents() {
        return Err(PyValueError::new_err(format!(
            "{} actions for {} agents",
            actions.len(),
            env.agents()
        )));
    }
    actions
        .iter()
        .map(|&a| {
            usize::try_from(a)
                .ok()
                .filter(|a| *a < env.actions())
                .ok_or_else(|| {
                    PyValueError::new_err(format!(
                        "action {a}: expected 0..{} (exclusive)",
                        env.actions()
                    ))
                })
        })
        .collect()
}

/// One simulated robot whose body parts are agents (hexapod legs or snake windows).
#[pyclass(module = "ganglion._native")]
struct Robot {
    ep: Episode,
}

#[pymethods]
impl Robot {
    /// The hexapod of a preset (`paper-hexapod`, `stable-hexapod` or a TOML file), with the
    /// CLI's overrides: legs (6 or 4), terrain (`flat`, `slope:10`, `rocks`, ...), reward
    /// (`paper`; the code's form looks ahead and is refused), noise, latency, randomize,
    /// clean (realism off), max_ticks, and the seed of the rocks.
    #[staticmethod]
    #[pyo3(signature = (preset="paper-hexapod", legs=None, terrain=None, reward=None, noise=None, latency=None, randomize=None, clean=false, max_ticks=None, terrain_seed=0))]
    #[allow(clippy::too_many_arguments)]
    fn hexapod(
        preset: &str,
        legs: Option<usize>,
        terrain: Option<String>,
        reward: Option<String>,
        noise: Option<f32>,
        latency: Option<u32>,
        randomize: Option<bool>,
        clean: bool,
        max_ticks: Option<usize>,
        terrain_seed: u64,
    ) -> PyResult<Robot> {
        let env = hexapod(
            preset,
            legs,
            terrain,
            reward.or_else(|| Some("paper".into())),
            noise,
            latency,
            randomize,
            clean,
            max_ticks,
            terrain_seed,
        )?;
        Ok(Robot {
            ep: Episode::new(env),
        })
    }

    /// The snake among pegs: `seconds` per episode, reward `code` (the authors' squared
    /// distance) or `paper` (Eq. 11), starts `arrays` (a new peg array per episode, at its
    /// centre) or `random` (a random clear start in the episode's array).
    #[staticmethod]
    #[pyo3(signature = (seconds=30.0, reward="code", starts="arrays"))]
    fn snake(seconds: f64, reward: &str, starts: &str) -> PyResult<Robot> {
        Ok(Robot {
            ep: Episode::new(snake(seconds, reward, starts)?),
        })
    }

    /// Agents (legs or windows).
    #[getter]
    fn agents(&self) -> usize {
        self.ep.env.get().agents()
    }
    /// Observation entries per agent.
    #[getter]
    fn obs_size(&self) -> usize {
        self.ep.env.get().obs_size()
    }
    /// Discrete actions per agent.
    #[getter]
    fn actions(&self) -> usize {
        self.ep.env.get().actions()
    }
    /// Auxiliary labels per agent (the hexapod's too-high and on-ground; 0 for the snake).
    #[getter]
    fn aux_size(&self) -> usize {
        self.ep.env.get().aux_size()
    }
    /// Ticks done in the current episode.
    #[getter]
    fn ticks(&self) -> usize {
        self.ep.env.get().ticks()
    }

    /// Starts an episode (from `seed`'s stream, or the next of the current stream) and
    /// returns the observations, `[agents, obs_size]`.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> Bound<'py, PyArray2<f32>> {
        self.ep.reset(seed);
        self.observe(py)
    }

    /// The current observations, `[agents, obs_size]`.
    fn observe<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        let env = self.ep.env.get();
        let mut v = vec![0.0f32; env.agents() * env.obs_size()];
        self.ep.observe(&mut v);
        to_2d(py, v, env.obs_size())
    }

    /// The current auxiliary labels, `[agents, aux_size]`, values 0, 0.5 (undecided) or 1.
    fn labels<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        let env = self.ep.env.get();
        let mut v = vec![0.0f32; env.agents() * env.aux_size()];
        env.labels(&mut v);
        to_2d(py, v, env.aux_size())
    }

    /// One control tick with one action per agent. Returns (observations, rewards per agent,
    /// terminated: the task was achieved, truncated: out of ticks).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: Vec<i64>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<f32>>,
        bool,
        bool,
    )> {
        let a = check_actions(self.ep.env.get(), &actions)?;
        if self.ep.env.get().progress().done {
            return Err(PyValueError::new_err(
                "the episode is over: call reset() before stepping again",
            ));
        }
        let out = py.allow_threads(|| self.ep.step(&a));
        Ok((
            self.observe(py),
            out.rewards.into_pyarray(py),
            out.terminated,
            out.truncated,
        ))
    }

    /// Every agent's rewards of the current episode so far, `[agents][ticks]`, as the
    /// environment computes them over the whole trajectory (what the step rewards add up to).
    fn episode_rewards(&self) -> Vec<Vec<f32>> {
        self.ep.env.get().episode_rewards()
    }
}

fn to_2d(py: Python<'_>, v: Vec<f32>, cols: usize) -> Bound<'_, PyArray2<f32>> {
    let rows = v.len().checked_div(cols).unwrap_or(0);
    Array2::from_shape_vec((rows, cols), v)
        .unwrap_or_else(|_| Array2::zeros((rows, cols)))
        .into_pyarray(py)
}

/// N robots of one kind, stepped together on Rust threads with the GIL released. A robot whose
/// episode ended is reset at its next step (Gymnasium's next-step autoreset): that step returns
/// its new episode's first observations, reward 0 and neither flag.
#[pyclass(module = "ganglion._native")]
struct Robots {
    eps: Vec<Episode>,
    /// Robots, agents per robot and observation width (kept apart from `eps`, which is
    /// empty while a step runs and after the robots were lost).
    n: usize,
    agents: usize,
    obs_size: usize,
    threads: usize,
    /// `threads - 1` persistent threads (the caller's thread steps the first chunk); taken
    /// out while a step runs without the GIL. `None` after a robot's step panicked (the
    /// robots it held are lost).
    pool: Option<Pool<StepJob>>,
}

/// The error of a vector env whose robots were lost (a robot's step panicked: a bug).
fn lost() -> PyErr {
    pyo3::exceptions::PyRuntimeError::new_err(
        "a robot's step panicked on its thread and the vector env lost its robots: make a new one",
    )
}

/// One thread's share of a vector step: robots, their actions, and what the step gave.
struct StepJob {
    eps: Vec<Episode>,
    acts: Vec<Vec<usize>>,
    outs: Vec<StepOut>,
}

/// A vector step of one chunk: each robot steps, or resets if its episode ended last step.
fn step_job(j: &mut StepJob) {
    j.outs.clear();
    for (ep, a) in j.eps.iter_mut().zip(&j.acts) {
        j.outs.push(if ep.reset_next {
            ep.reset(None);
            StepOut {
                rewards: vec![0.0; a.len()],
                terminated: false,
                truncated: false,
            }
        } else {
            let o = ep.step(a);
            ep.reset_next = o.terminated || o.truncated;
            o
        });
    }
}

#[pymethods]
impl Robots {
    /// `n` copies of `robot` (its settings, fresh episodes), stepped on `threads` threads
    /// (default: the machine's cores).
    #[new]
    #[pyo3(signature = (robot, n, threads=None))]
    fn new(robot: &Robot, n: usize, threads: Option<usize>) -> PyResult<Robots> {
        if n == 0 {
            return Err(PyValueError::new_err("n = 0: expected at least one robot"));
        }
        let eps = (0..n)
            .map(|_| {
                robot
                    .ep
                    .env
                    .fork()
                    .map(Episode::new)
                    .ok_or_else(|| PyValueError::new_err("this robot cannot be copied"))
            })
            .collect::<PyResult<Vec<_>>>()?;
        let threads = threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
            .clamp(1, n);
        let (agents, obs_size) = (robot.ep.env.get().agents(), robot.ep.env.get().obs_size());
        Ok(Robots {
            eps,
            n,
            agents,
            obs_size,
            threads,
            pool: Some(Pool::new(threads - 1, step_job)),
        })
    }

    /// Robots.
    fn __len__(&self) -> usize {
        self.n
    }

    /// Starts every robot's episode; robot i's stream is seeded with `seeds[i]` (or continues).
    /// Returns the observations, `[n, agents, obs_size]`.
    #[pyo3(signature = (seeds=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seeds: Option<Vec<u64>>,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        if self.pool.is_none() {
            return Err(lost());
        }
        if let Some(s) = &seeds {
            if s.len() != self.eps.len() {
                return Err(PyValueError::new_err(format!(
                    "{} seeds for {} robots",
                    s.len(),
                    self.eps.len()
                )));
            }
        }
        for (i, ep) in self.eps.iter_mut().enumerate() {
            ep.reset(seeds.as_ref().and_then(|s| s.get(i).copied()));
        }
        Ok(self.observe(py))
    }

    /// One tick of every robot; `actions` is `[n, agents]`. Returns (observations
    /// `[n, agents, obs]`, rewards `[n, agents]`, terminated `[n]`, truncated `[n]`).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, i64>,
    ) -> PyResult<(
        Bound<'py, PyArray3<f32>>,
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
    )> {
        if self.pool.is_none() {
            return Err(lost());
        }
        let a = actions.as_array();
        if a.nrows() != self.eps.len() {
            return Err(PyValueError::new_err(format!(
                "actions for {} robots, expected {}",
                a.nrows(),
                self.eps.len()
            )));
        }
        let mut acts = Vec::with_capacity(self.eps.len());
        for (row, ep) in a.rows().into_iter().zip(&self.eps) {
            let r: Vec<i64> = row.iter().copied().collect();
            acts.push(check_actions(ep.env.get(), &r)?);
        }
        let agents = self.agents;
        let pool = self.pool.take().ok_or_else(lost)?;
        // Chunks of `per` robots, moved to the pool's threads and back.
        let per = self.eps.len().div_ceil(self.threads);
        let mut eps = std::mem::take(&mut self.eps);
        let mut jobs = Vec::with_capacity(self.threads);
        while !eps.is_empty() {
            let rest = eps.split_off(per.min(eps.len()));
            let rest_acts = acts.split_off(per.min(acts.len()));
            jobs.push(StepJob {
                eps,
                acts,
                outs: Vec::new(),
            });
            eps = rest;
            acts = rest_acts;
        }
        let (pool, done) = py.allow_threads(move || {
            let done = pool.run(jobs);
            (pool, done)
        });
        let jobs = done.map_err(|_| lost())?;
        self.pool = Some(pool);
        let mut outs = Vec::with_capacity(self.threads * per);
        for j in jobs {
            self.eps.extend(j.eps);
            outs.extend(j.outs);
        }
        let rewards: Vec<f32> = outs
            .iter()
            .flat_map(|o| o.rewards.iter().copied())
            .collect();
        let term: Vec<bool> = outs.iter().map(|o| o.terminated).collect();
        let trunc: Vec<bool> = outs.iter().map(|o| o.truncated).collect();
        Ok((
            self.observe(py),
            to_2d(py, rewards, agents),
            term.into_pyarray(py),
            trunc.into_pyarray(py),
        ))
    }

    /// Every robot's observations, `[n, agents, obs_size]`.
    fn observe<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<f32>> {
        let (agents, obs) = (self.agents, self.obs_size);
        let mut v = vec![0.0f32; self.eps.len() * agents * obs];
        for (ep, dst) in self.eps.iter().zip(v.chunks_exact_mut(agents * obs)) {
            ep.observe(dst);
        }
        let n = self.eps.len();
        Array3::from_shape_vec((n, agents, obs), v)
            .unwrap_or_else(|_| Array3::zeros((n, agents, obs)))
            .into_pyarray(py)
    }
}

/// Steps `robot`'s copy for `ticks` ticks in Rust alone (no Python between ticks), with
/// seeded random actions and a reset at each episode end, on this thread; returns ticks per
/// second of wall time. The reference the Python step rates are compared with.
#[pyfunction]
fn rust_ticks_per_second(py: Python<'_>, robot: &Robot, ticks: usize) -> PyResult<f64> {
    let mut ep = robot
        .ep
        .env
        .fork()
        .map(Episode::new)
        .ok_or_else(|| PyValueError::new_err("this robot cannot be copied"))?;
    Ok(py.allow_threads(|| {
        ep.reset(Some(1));
        let env = ep.env.get();
        let (agents, n) = (env.agents(), env.actions());
        let mut rng = SplitMix64::new(2);
        let mut obs = vec![0.0f32; agents * env.obs_size()];
        let t0 = std::time::Instant::now();
        for _ in 0..ticks {
            let a: Vec<usize> = (0..agents)
                .map(|_| (rng.next_u64() % n as u64) as usize)
                .collect();
            let o = ep.step(&a);
            ep.observe(&mut obs);
            if o.terminated || o.truncated {
                ep.reset(None);
            }
        }
        ticks as f64 / t0.elapsed().as_secs_f64().max(1e-9)
    }))
}

/// The firmware's fixed-point engine on a policy blob (.gnw bytes): the probabilities the
/// controller computes, from Python.
#[pyclass(module = "ganglion._native")]
struct FixedPoint {
    engine: Engine,
    actions: usize,
}

#[pymethods]
impl FixedPoint {
    /// Loads and validates a blob (its CRC, layout and signature trailer, if any).
    #[new]
    fn new(blob: &[u8]) -> PyResult<FixedPoint> {
        let engine = Engine::new(blob).map_err(|e| value_error(format!("policy blob: {e}")))?;
        let actions = engine.bank().plan().map_or(0, |p| p.n_actions());
        if actions == 0 {
            return Err(PyValueError::new_err(
                "policy blob: it has no softmax head, so no actions to give probabilities of",
            ));
        }
        Ok(FixedPoint { engine, actions })
    }

    /// Observation width.
    #[getter]
    fn inputs(&self) -> usize {
        self.engine.input_dim()
    }

    /// Actions (the softmax head's width).
    #[getter]
    fn actions(&self) -> usize {
        self.actions
    }

    /// The probabilities of each row of `obs` (`[N, inputs]`), `[N, actions]`: each row from a
    /// fresh agent state, as `ganglion policy probs` computes them.
    fn probs<'py>(
        &mut self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let o = obs.as_array();
        if o.ncols() != self.inputs() {
            return Err(PyValueError::new_err(format!(
                "observations of {} entries, the policy takes {}",
                o.ncols(),
                self.inputs()
            )));
        }
        let rows: Vec<Vec<f32>> = o.rows().into_iter().map(|r| r.to_vec()).collect();
        let engine = &mut self.engine;
        let mut out = Vec::with_capacity(rows.len() * self.actions);
        let res: Result<(), String> = py.allow_threads(|| {
            for r in &rows {
                let (p, _) = engine.probs(r).map_err(|e| e.to_string())?;
                out.extend_from_slice(&p);
            }
            Ok(())
        });
        res.map_err(value_error)?;
        Ok(to_2d(py, out, self.actions))
    }
}

/// The blob (`.gnw` bytes) of a PyTorch state dict of one of the paper's networks, and the
/// quantization report. `tensors` are (name, shape, row-major values); `arch` is
/// `snake-actor` or `hexapod` (names: `host/src/nn/torch.rs`). Calibration: the given
/// observation rows (snake, `[N, 7]`), else greedy roll-outs of the float network in the
/// robot (`episodes` of them: the hexapod of `preset`, or the snake's default setting).
#[pyfunction]
#[pyo3(signature = (tensors, arch, calibration=None, policy_id=1, version=1, preset="paper-hexapod", episodes=2, seed=0))]
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
fn export<'py>(
    py: Python<'py>,
    tensors: Vec<(String, Vec<usize>, Vec<f32>)>,
    arch: &str,
    calibration: Option<PyReadonlyArray2<'py, f32>>,
    policy_id: u32,
    version: u32,
    preset: &str,
    episodes: usize,
    seed: u64,
) -> PyResult<(Bound<'py, pyo3::types::PyBytes>, Vec<(String, f64)>)> {
    use ganglion_host::nn::torch::{self, Tensor, TorchArch};
    let arch: TorchArch = arch.parse().map_err(value_error)?;
    let tensors: Vec<Tensor> = tensors
        .into_iter()
        .map(|(name, shape, data)| Tensor { name, shape, data })
        .collect();
    let calib: Option<Vec<Vec<f32>>> = calibration.map(|c| {
        c.as_array()
            .rows()
            .into_iter()
            .map(|r| r.to_vec())
            .collect()
    });
    let preset = preset.to_string();
    let res: Result<(Vec<u8>, Vec<(String, f64)>), String> = py.allow_threads(move || match arch {
        TorchArch::SnakeActor => {
            let actor = torch::snake_actor(&tensors).map_err(|e| e.to_string())?;
            let calib = match calib {
                Some(c) => c,
                None => {
                    let mut env = SnakeEnv::new(SnakeEnvConfig {
                        max_ticks: 500,
                        ..Default::default()
                    });
                    ganglion_host::snake::policy::rollout_calibration(
                        &actor,
                        &mut env,
                        episodes.max(1),
                        seed,
                        5,
                    )
                }
            };
            let fnet = actor.to_firmware_floatnet().map_err(|e| e.to_string())?;
            let (blob, _, parity) =
                ganglion_host::snake::policy::quantize_actor(&fnet, &calib, policy_id, version)
                    .map_err(|e| format!("{}", ganglion_host::Chain(&e)))?;
            Ok((
                blob,
                vec![
                    ("samples".into(), parity.n as f64),
                    ("argmax_agreement".into(), parity.argmax_agreement),
                    ("max_prob_error".into(), parity.max_prob_error),
                ],
            ))
        }
        TorchArch::Hexapod => {
            if calib.is_some() {
                return Err("the hexapod calibrates on sequences of its own roll-outs: \
                                leave calibration out"
                    .into());
            }
            let net = torch::hexapod(&tensors).map_err(|e| e.to_string())?;
            let p = Preset::named(&preset).map_err(|e| e.to_string())?;
            let mut env =
                ganglion_host::cmd::train::make_env(&p, seed).map_err(|e| format!("{e:#}"))?;
            let (blob, rep) = ganglion_host::hexport::export_recurrent(
                net, &mut env, episodes, seed, policy_id, version,
            )
            .map_err(|e| format!("{}", ganglion_host::Chain(&e)))?;
            Ok((
                blob,
                vec![
                    ("samples".into(), rep.samples as f64),
                    ("argmax_agreement".into(), rep.argmax_agreement),
                    ("max_prob_error".into(), rep.max_prob_error),
                ],
            ))
        }
    });
    let (blob, report) = res.map_err(value_error)?;
    Ok((pyo3::types::PyBytes::new(py, &blob), report))
}

/// The native module.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Robot>()?;
    m.add_class::<Robots>()?;
    m.add_class::<FixedPoint>()?;
    m.add_function(wrap_pyfunction!(rust_ticks_per_second, m)?)?;
    m.add_function(wrap_pyfunction!(export, m)?)?;
    Ok(())
}
