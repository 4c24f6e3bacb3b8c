//! Update-step time: ganglion's hand-written networks against candle-core (and, when a
//! Python with torch is available, PyTorch: `bench/torch-peer/peer.py`, run as a subprocess
//! after our own measurements) on the same networks, batches, losses and initial values.
//! Prints the median per step of each and the ratios candle / ours and PyTorch / ours.
//!
//! One thread on both sides: ours is single-threaded; candle's CPU matmul (gemm) runs on
//! `candle_core::utils::get_num_threads()` rayon threads, which reads `RAYON_NUM_THREADS` and
//! otherwise takes every core. `main` sets it to 1 before any candle call (gemm then runs on
//! the calling thread), sets flush-to-zero on that thread (MXCSR is per thread), and after
//! the runs checks from `/proc` that no other thread of the process used CPU; if one did, it
//! prints why and exits with an error instead of printing figures. The PyTorch peer checks
//! the same of its own process (one intra-op and one inter-op thread, flush-denormal, no CPU
//! time on other threads) and its column is left out, with the reason, if it fails.
//!
//! Same computation on every side: ours starts from candle's seeded initial values (and the
//! peer draws them from the same SplitMix64 seeds), with the same data, so the losses of the
//! first three steps, printed after the table, agree to float rounding (~1e-6 relative).

use candle_core::{DType, Device, Result, Tensor, Var};
use ganglion_host::nn::loss::{self, A3cCoefs, A3cTargets};
use ganglion_host::nn::{
    clip_global_norm, enable_flush_to_zero, Adam, Layout, LstmState, Mlp, Parameterized,
    RecurrentNet, SplitMix64,
};
use std::collections::BTreeMap;
use std::process::Command;
use std::time::Instant;

const B: usize = 89;
const T: usize = 128;
const H: usize = 128;
/// Case (d): the legs of one robot, one 128-step window each, as one batch.
const LEGS: usize = 6;

/// Median wall time of `iters` calls of `f` after `max(iters / 10, 2)` warm-up calls, and
/// the losses `f` returned on its first three calls (the sanity check that all sides
/// compute the same thing).
fn median_us(iters: usize, mut f: impl FnMut() -> f64) -> (f64, Vec<f64>) {
    let mut losses = Vec::new();
    for _ in 0..iters.div_ceil(10).max(2) {
        let l = f();
        if losses.len() < 3 {
            losses.push(l);
        }
    }
    let mut v: Vec<f64> = (0..iters)
        .map(|_| {
            let t = Instant::now();
            let l = f();
            let dt = t.elapsed().as_secs_f64() * 1e6;
            if losses.len() < 3 {
                losses.push(l);
            }
            dt
        })
        .collect();
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    (v[v.len() / 2], losses)
}

fn data(seed: u64, n: usize, lo: f64, hi: f64) -> Vec<f32> {
    let mut r = SplitMix64::new(seed);
    (0..n).map(|_| r.uniform(lo, hi) as f32).collect()
}

// ---------------------------------------------------------------- candle helpers

/// Adam / Nadam with tensor ops (TF's ApplyAdam; what candle-nn's optimizers do).
struct CAdam {
    vars: Vec<Var>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    t: i32,
    lr: f64,
    nesterov: bool,
}

impl CAdam {
    fn new(vars: Vec<Var>, lr: f64, nesterov: bool) -> Result<Self> {
        let m = vars
            .iter()
            .map(|v| v.zeros_like())
            .collect::<Result<Vec<_>>>()?;
        let v = m.clone();
        Ok(Self {
            vars,
            m,
            v,
            t: 0,
            lr,
            nesterov,
        })
    }
    fn step(&mut self, grads: &[Tensor]) -> Result<()> {
        self.t += 1;
        let (b1, b2) = (0.9f64, 0.999f64);
        let lr_t = self.lr * (1.0 - b2.powi(self.t)).sqrt() / (1.0 - b1.powi(self.t));
        let state = self.m.iter_mut().zip(self.v.iter_mut());
        for ((var, g), (m_i, v_i)) in self.vars.iter().zip(grads).zip(state) {
            let m = ((&*m_i * b1)? + (g * (1.0 - b1))?)?;
            let v = ((&*v_i * b2)? + (g.sqr()? * (1.0 - b2))?)?;
            let num = if self.nesterov {
                ((&m * b1)? + (g * (1.0 - b1))?)?
            } else {
                m.clone()
            };
            let upd = (num / (v.sqrt()? + 1e-8)?)?;
            let new = (var.as_tensor() - (upd * lr_t)?)?;
            var.set(&new)?;
            *m_i = m;
            *v_i = v;
        }
        Ok(())
    }
}

fn var(seed: u64, shape: (usize, usize), scale: f64) -> Result<Var> {
    let v = data(seed, shape.0 * shape.1, -scale, scale);
    Var::from_tensor(&Tensor::from_vec(v, shape, &Device::Cpu)?)
}

fn dense(x: &Tensor, k: &Var, b: &Var) -> Result<Tensor> {
    x.matmul(k.as_tensor())?.broadcast_add(b.as_tensor())
}

fn sigmoid(x: &Tensor) -> Result<Tensor> {
    (x.neg()?.exp()? + 1.0)?.recip()
}

fn log_softmax(z: &Tensor) -> Result<Tensor> {
    let m = z.max_keepdim(1)?.detach();
    let zs = z.broadcast_sub(&m)?;
    let lse = zs.exp()?.sum_keepdim(1)?.log()?;
    zs.broadcast_sub(&lse)
}

fn one_hot(actions: &[usize], n: usize) -> Result<Tensor> {
    let mut v = vec![0f32; actions.len() * n];
    for (i, &a) in actions.iter().enumerate() {
        v[i * n + a] = 1.0;
    }
    Tensor::from_vec(v, (actions.len(), n), &Device::Cpu)
}

/// Σ −A log π(a) − β Σ H, with advantages and one-hot actions as constants.
fn pg_entropy(z: &Tensor, onehot: &Tensor, adv: &Tensor, beta: f64) -> Result<Tensor> {
    let lp = log_softmax(z)?;
    let p = lp.exp()?;
    let lpa = (&lp * onehot)?.sum_keepdim(1)?;
    let pg = (lpa * adv)?.sum_all()?.neg()?;
    let ent = (p * &lp)?.sum_all()?.neg()?;
    pg - (ent * beta)?
}

// ---------------------------------------------------------------- snake

struct CSnake {
    actor: Vec<Var>,
    critic: Vec<Var>,
    acts_c: Vec<bool>,
    oa: CAdam,
    oc: CAdam,
    x: Tensor,
    onehot: Tensor,
    ret: Tensor,
}

impl CSnake {
    fn new(critic_sizes: &[usize]) -> Result<Self> {
        let mut actor = Vec::new();
        for (i, w) in [7usize, 9, 9, 9, 9].windows(2).enumerate() {
            actor.push(var(10 + i as u64, (w[0], w[1]), 0.5)?);
            actor.push(Var::zeros((1, w[1]), DType::F32, &Device::Cpu)?);
        }
        let mut critic = Vec::new();
        for (i, w) in critic_sizes.windows(2).enumerate() {
            critic.push(var(20 + i as u64, (w[0], w[1]), 0.3)?);
            critic.push(Var::zeros((1, w[1]), DType::F32, &Device::Cpu)?);
        }
        let mut r = SplitMix64::new(4);
        let actions: Vec<usize> = (0..B).map(|_| (r.next_u64() % 9) as usize).collect();
        Ok(Self {
            oa: CAdam::new(actor.clone(), 1e-4, false)?,
            oc: CAdam::new(critic.clone(), 1e-4, false)?,
            acts_c: vec![true; critic_sizes.len() - 1],
            actor,
            critic,
            x: Tensor::from_vec(data(1, B * 7, -1.0, 1.0), (B, 7), &Device::Cpu)?,
            onehot: one_hot(&actions, 9)?,
            ret: Tensor::from_vec(data(2, B, -1.0, 1.0), (B, 1), &Device::Cpu)?,
        })
    }
    fn step(&mut self, paper_critic: bool) -> Result<f32> {
        let mut h = self.x.clone();
        for l in 0..4 {
            h = dense(&h, &self.actor[2 * l], &self.actor[2 * l + 1])?;
            if l < 3 {
                h = h.clamp(0f32, 6f32)?;
            }
        }
        let z = h;
        let nl = self.acts_c.len();
        let mut v = self.x.clone();
        for l in 0..nl {
            v = dense(&v, &self.critic[2 * l], &self.critic[2 * l + 1])?;
            if paper_critic {
                v = v.clamp(0f32, 6f32)?;
            } else if l + 1 < nl {
                v = v.relu()?;
            }
        }
        let adv = (&self.ret - &v)?.detach();
        let lp = pg_entropy(&z, &self.onehot, &adv, 0.01)?;
        let lv = ((&self.ret - &v)?.sqr()?.sum_all()? * 0.5)?;
        let total = (lp + lv)?;
        let g = total.backward()?;
        let ga: Vec<Tensor> = self
            .actor
            .iter()
            .map(|v| g.get(v).unwrap().clone())
            .collect();
        let gc: Vec<Tensor> = self
            .critic
            .iter()
            .map(|v| g.get(v).cloned().unwrap_or_else(|| v.zeros_like().unwrap()))
            .collect();
        self.oa.step(&ga)?;
        self.oc.step(&gc)?;
        total.to_scalar::<f32>()
    }
}

// ---------------------------------------------------------------- hexapod

/// Inputs and targets of one hexapod update: `legs` agents over `T` ticks, rows time-major
/// (row `t * legs + b`). `legs = 1` is case (c), one sequence from the zero state; `legs > 1`
/// is case (d), every leg from its own initial state.
struct HexData {
    legs: usize,
    x: Vec<f32>,
    actions: Vec<usize>,
    adv: Vec<f32>,
    ret: Vec<f32>,
    labels: Vec<f32>,
    init: Vec<LstmState>,
}

impl HexData {
    fn new(legs: usize) -> Self {
        let rows = T * legs;
        // Case (c) keeps the seeds it always had; case (d) draws its own.
        let s = if legs == 1 {
            [6, 5, 7, 8]
        } else {
            [9, 10, 11, 12]
        };
        let mut r = SplitMix64::new(s[1]);
        let init = if legs == 1 {
            vec![LstmState::zeros(H)]
        } else {
            let (h, c) = (data(13, legs * H, -0.5, 0.5), data(14, legs * H, -0.5, 0.5));
            (0..legs)
                .map(|b| LstmState {
                    h: h[b * H..(b + 1) * H].to_vec(),
                    c: c[b * H..(b + 1) * H].to_vec(),
                })
                .collect()
        };
        Self {
            legs,
            x: data(s[0], rows * 7, -1.0, 1.0),
            actions: (0..rows).map(|_| (r.next_u64() % 3) as usize).collect(),
            adv: data(s[2], rows, -1.0, 1.0),
            ret: data(s[3], rows, -1.0, 1.0),
            labels: (0..rows * 2).map(|i| [0.0, 0.5, 1.0][i % 3]).collect(),
            init,
        }
    }
    fn rows(&self) -> usize {
        T * self.legs
    }
}

/// The hexapod network's initial values (the same on all three sides): trunk kernels
/// uniform in ±sqrt(6 / (in + out)) (Glorot), LSTM kernel ±0.1, heads ±0.2, biases 0.
/// (`name`, shape, values) in `RecurrentNet`'s layout order.
fn hex_init() -> Vec<(String, (usize, usize), Vec<f32>)> {
    let mut v = Vec::new();
    for i in 0..6u64 {
        let n_in = if i == 0 { 7 } else { H };
        let a = (6.0 / (n_in + H) as f64).sqrt();
        v.push((
            format!("dense{i}.kernel"),
            (n_in, H),
            data(30 + i, n_in * H, -a, a),
        ));
        v.push((format!("dense{i}.bias"), (1, H), vec![0.0; H]));
    }
    v.push((
        "lstm.kernel".into(),
        (2 * H, 4 * H),
        data(40, 2 * H * 4 * H, -0.1, 0.1),
    ));
    v.push(("lstm.bias".into(), (1, 4 * H), vec![0.0; 4 * H]));
    for (i, (name, m)) in [("policy", 3usize), ("value", 1), ("aux", 2)]
        .into_iter()
        .enumerate()
    {
        v.push((
            format!("{name}.kernel"),
            (H, m),
            data(50 + i as u64, H * m, -0.2, 0.2),
        ));
        v.push((format!("{name}.bias"), (1, m), vec![0.0; m]));
    }
    v
}

struct CHex {
    legs: usize,
    vars: Vec<Var>,
    opt: CAdam,
    x: Tensor,
    onehot: Tensor,
    adv: Tensor,
    ret: Tensor,
    labels: Tensor,
    h0: Tensor,
    c0: Tensor,
}

impl CHex {
    fn new(d: &HexData) -> Result<Self> {
        let cpu = &Device::Cpu;
        let vars = hex_init()
            .into_iter()
            .map(|(_, shape, v)| Var::from_tensor(&Tensor::from_vec(v, shape, cpu)?))
            .collect::<Result<Vec<_>>>()?;
        let rows = d.rows();
        let (h0, c0): (Vec<f32>, Vec<f32>) = (
            d.init.iter().flat_map(|s| s.h.iter().copied()).collect(),
            d.init.iter().flat_map(|s| s.c.iter().copied()).collect(),
        );
        Ok(Self {
            legs: d.legs,
            opt: CAdam::new(vars.clone(), 1.0 / 6000.0, true)?,
            vars,
            x: Tensor::from_vec(d.x.clone(), (rows, 7), cpu)?,
            onehot: one_hot(&d.actions, 3)?,
            adv: Tensor::from_vec(d.adv.clone(), (rows, 1), cpu)?,
            ret: Tensor::from_vec(d.ret.clone(), (rows, 1), cpu)?,
            labels: Tensor::from_vec(d.labels.clone(), (rows, 2), cpu)?,
            h0: Tensor::from_vec(h0, (d.legs, H), cpu)?,
            c0: Tensor::from_vec(c0, (d.legs, H), cpu)?,
        })
    }
    fn step(&mut self) -> Result<f32> {
        let v = &self.vars;
        let nb = self.legs;
        let a0 = dense(&self.x, &v[0], &v[1])?;
        let mut h = a0.clone();
        for l in 1..4 {
            h = dense(&h, &v[2 * l], &v[2 * l + 1])?.relu()?;
        }
        let a4 = dense(&h, &v[8], &v[9])?;
        let r = (a4 + &a0)?.relu()?;
        let a5 = dense(&r, &v[10], &v[11])?.relu()?;
        let k = v[12].as_tensor();
        let kx = k.narrow(0, 0, H)?;
        let kh = k.narrow(0, H, H)?;
        let zx = a5.matmul(&kx)?.broadcast_add(v[13].as_tensor())?;
        let mut hs = Vec::with_capacity(T);
        let mut ht = self.h0.clone();
        let mut ct = self.c0.clone();
        for t in 0..T {
            // Rows t * nb .. (t + 1) * nb: every leg at tick t.
            let z = (zx.narrow(0, t * nb, nb)? + ht.matmul(&kh)?)?;
            let i = sigmoid(&z.narrow(1, 0, H)?)?;
            let g = z.narrow(1, H, H)?.tanh()?;
            let f = sigmoid(&z.narrow(1, 2 * H, H)?)?;
            let o = sigmoid(&z.narrow(1, 3 * H, H)?)?;
            ct = ((f * &ct)? + (i * g)?)?;
            ht = (o * ct.tanh()?)?;
            hs.push(ht.clone());
        }
        let hseq = Tensor::cat(&hs, 0)?;
        let logits = dense(&hseq, &v[14], &v[15])?;
        let value = dense(&hseq, &v[16], &v[17])?;
        let aux = dense(&hseq, &v[18], &v[19])?;
        let lp = pg_entropy(&logits, &self.onehot, &self.adv, 0.01)?;
        let lv = (&self.ret - &value)?.sqr()?.sum_all()?;
        // BCE with logits: max(z,0) − z y + ln(1 + e^−|z|).
        let bce = ((aux.relu()? - (&aux * &self.labels)?)?
            + (aux.abs()?.neg()?.exp()? + 1.0)?.log()?)?
        .sum_all()?;
        let total = ((lp + (lv * 0.5)?)? + (bce * 0.5)?)?;
        let gs = total.backward()?;
        let mut grads: Vec<Tensor> = self
            .vars
            .iter()
            .map(|x| gs.get(x).unwrap().clone())
            .collect();
        // Global-norm clip at 40.
        let mut sq = 0f32;
        for g in &grads {
            sq += g.sqr()?.sum_all()?.to_scalar::<f32>()?;
        }
        let norm = sq.sqrt() as f64;
        if norm > 40.0 {
            grads = grads
                .iter()
                .map(|g| g * (40.0 / norm))
                .collect::<Result<Vec<_>>>()?;
        }
        self.opt.step(&grads)?;
        total.to_scalar::<f32>()
    }
}

// ---------------------------------------------------------------- ours (same steps)

/// Overwrites tensor `name` of a flat parameter vector (ours start from candle's values).
fn set(layout: &Layout, params: &mut [f32], name: &str, v: &[f32]) {
    let t = layout
        .tensor_mut(params, name)
        .unwrap_or_else(|| panic!("no tensor {name}"));
    assert_eq!(t.len(), v.len(), "{name}");
    t.copy_from_slice(v);
}

/// An MLP holding `CSnake`'s initial values: kernels uniform in ±`scale` (seeds
/// `seed0 + i`), zero biases.
fn with_candle_init(mut net: Mlp, prefix: &str, seed0: u64, scale: f64) -> Mlp {
    let layout = net.layout().clone();
    let sizes = net.sizes().to_vec();
    for (i, w) in sizes.windows(2).enumerate() {
        let k = data(seed0 + i as u64, w[0] * w[1], -scale, scale);
        set(
            &layout,
            &mut net.params,
            &format!("{prefix}.dense{i}.kernel"),
            &k,
        );
        let b = vec![0.0; w[1]];
        set(
            &layout,
            &mut net.params,
            &format!("{prefix}.dense{i}.bias"),
            &b,
        );
    }
    net
}

fn ours_snake(critic: Mlp) -> impl FnMut() -> f64 {
    let mut actor = with_candle_init(Mlp::snake_actor(&mut SplitMix64::new(1)), "actor", 10, 0.5);
    let mut critic = with_candle_init(critic, "critic", 20, 0.3);
    let (mut wa, mut wc) = (actor.workspace(B), critic.workspace(B));
    let mut oa = Adam::new(actor.layout().len(), 1e-4);
    let mut oc = Adam::new(critic.layout().len(), 1e-4);
    let (mut ga, mut gc) = (actor.zero_grads(), critic.zero_grads());
    let (mut dz, mut dv, mut adv) = (vec![0f32; B * 9], vec![0f32; B], vec![0f32; B]);
    let obs = data(1, B * 7, -1.0, 1.0);
    let ret = data(2, B, -1.0, 1.0);
    let mut r = SplitMix64::new(4);
    let actions: Vec<usize> = (0..B).map(|_| (r.next_u64() % 9) as usize).collect();
    move || {
        let v = critic.forward(&obs, B, &mut wc);
        for ((a, &r), &v) in adv.iter_mut().zip(&ret).zip(v) {
            *a = r - v;
        }
        dv.fill(0.0);
        let lv = loss::value_loss(v, &ret, None, 0.5, &mut dv);
        let z = actor.forward(&obs, B, &mut wa);
        dz.fill(0.0);
        let lp = loss::policy_loss(z, &[9], &actions, &adv, 0.01, &mut dz);
        ga.fill(0.0);
        gc.fill(0.0);
        actor.backward(&mut wa, &dz, &mut ga, None);
        critic.backward(&mut wc, &dv, &mut gc, None);
        oa.step(&mut actor.params, &ga);
        oc.step(&mut critic.params, &gc);
        lp.policy - 0.01 * lp.entropy + 0.5 * lv
    }
}

/// Case (c) with `legs = 1` (`forward_batch` of one agent is `forward`), case (d) with 6:
/// one forward/backward over all legs, gradients summed over them.
fn ours_hex(d: HexData) -> impl FnMut() -> f64 {
    let mut net = RecurrentNet::hexapod(&mut SplitMix64::new(2));
    let layout = net.layout().clone();
    for (name, _, v) in hex_init() {
        set(&layout, &mut net.params, &name, &v);
    }
    let mut ws = net.batch_workspace(T, d.legs);
    let mut opt = Adam::nadam(net.layout().len(), 1.0 / 6000.0);
    let mut g = net.zero_grads();
    let rows = d.rows();
    let (mut dp, mut dv, mut da) = (vec![0f32; rows * 3], vec![0f32; rows], vec![0f32; rows * 2]);
    move || {
        let out = net.forward_batch(&d.x, T, &d.init, &mut ws);
        let tg = A3cTargets {
            actions: &d.actions,
            advantages: &d.adv,
            returns: &d.ret,
            value_weights: None,
            aux_labels: &d.labels,
            aux_weights: None,
        };
        dp.fill(0.0);
        dv.fill(0.0);
        da.fill(0.0);
        let l = loss::a3c_loss(
            &[3],
            &out,
            &tg,
            &A3cCoefs::default(),
            &mut dp,
            &mut dv,
            &mut da,
        );
        g.fill(0.0);
        net.backward(&mut ws, &dp, &dv, &da, &mut g, None);
        clip_global_norm(&mut [&mut g[..]], 40.0);
        opt.step(&mut net.params, &g);
        l.total
    }
}

// ---------------------------------------------------------------- one thread

/// First field of a Linux `schedstat` file: CPU time the thread has run, ns.
fn schedstat_ns(path: &std::path::Path) -> Option<u64> {
    let s = std::fs::read_to_string(path).ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// CPU time of this thread and of all the process's threads, ns (`/proc`, Linux).
fn cpu_ns() -> Option<(u64, u64)> {
    let own = schedstat_ns("/proc/thread-self/schedstat".as_ref())?;
    let mut all = 0;
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        all += schedstat_ns(&task.ok()?.path().join("schedstat")).unwrap_or(0);
    }
    Some((own, all))
}

// ---------------------------------------------------------------- PyTorch peer

const PEER: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../torch-peer/peer.py");
const HOW_TO_TORCH: &str = "no PyTorch column: python3 cannot import torch. To add it: \
     cd bench/torch-peer && python3 -m venv .venv && .venv/bin/pip install torch numpy, \
     then run with TORCH_PYTHON=../torch-peer/.venv/bin/python (bench/torch-peer/README.md)";

/// One case as the peer printed it.
struct Peer {
    median_us: f64,
    losses: Vec<f64>,
}

/// The Python to run the peer with: `TORCH_PYTHON`, else `python3` if it imports torch.
fn torch_python() -> Option<String> {
    if let Ok(p) = std::env::var("TORCH_PYTHON") {
        return Some(p);
    }
    let ok = Command::new("python3")
        .args(["-c", "import torch"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    ok.then(|| "python3".to_string())
}

/// Runs the peer (after our own measurements, so the two never compete) and checks that it
/// ran on one thread with flush-to-zero. `Err` says why there is no PyTorch column.
fn run_peer(
    python: &str,
    iters: usize,
) -> std::result::Result<(String, BTreeMap<String, Peer>), String> {
    let out = Command::new(python)
        .arg(PEER)
        .arg(iters.to_string())
        .stderr(std::process::Stdio::inherit())
        .output()
        .map_err(|e| format!("cannot run {python} {PEER}: {e}"))?;
    if !out.status.success() {
        return Err(format!("{python} {PEER} failed ({})", out.status));
    }
    let mut cases = BTreeMap::new();
    let mut check = None;
    let mut version = String::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        if let Some(name) = v["case"].as_str() {
            if v["threads"].as_u64() != Some(1) {
                return Err(format!("torch ran {name} on {} threads", v["threads"]));
            }
            version = v["torch"].as_str().unwrap_or("?").to_string();
            let losses = v["loss"]
                .as_array()
                .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
                .unwrap_or_default();
            let median_us = v["median_us"].as_f64().ok_or("case without median_us")?;
            cases.insert(name.to_string(), Peer { median_us, losses });
        } else if v["check"].as_str() == Some("threads") {
            check = Some(v);
        }
    }
    let c = check.ok_or("the peer printed no thread check")?;
    let own = c["cpu_ms_measuring_thread"].as_f64().unwrap_or(0.0);
    let other = c["cpu_ms_other_threads"].as_f64().unwrap_or(f64::INFINITY);
    let summary = format!(
        "PyTorch {version}: threads {}, interop threads {}, flush-denormal {}; CPU time {own:.1} ms on the measuring thread, {other:.1} ms on other threads",
        c["threads"], c["interop_threads"], c["flush_denormal"]
    );
    if c["threads"].as_u64() != Some(1)
        || c["interop_threads"].as_u64() != Some(1)
        || c["flush_denormal"].as_bool() != Some(true)
        || other * 100.0 > own + other
    {
        return Err(format!("not a one-thread PyTorch run ({summary})"));
    }
    Ok((summary, cases))
}

// ---------------------------------------------------------------- main

/// One line of the table.
struct Row {
    label: &'static str,
    name: &'static str,
    /// The peer's case name.
    peer: &'static str,
    ours: (f64, Vec<f64>),
    candle: Option<(f64, Vec<f64>)>,
}

fn fmt_losses(l: &[f64]) -> String {
    l.iter()
        .map(|x| format!("{x:>11.5}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn main() -> Result<()> {
    // Before any candle call and while this is the only thread (setting the environment is
    // only sound then): candle reads the variable on every matmul, rayon when its pool starts.
    if std::env::var("RAYON_NUM_THREADS").as_deref() != Ok("1") {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let threads = candle_core::utils::get_num_threads();
    // Both sides run on this thread, so this is the thread whose denormals must flush.
    let ftz = enable_flush_to_zero();
    let iters: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(200);
    let n_hex = (iters / 10).max(5);
    println!(
        "update step, median of {iters} (hexapod: {n_hex}) iterations; candle threads {threads}, flush-to-zero {ftz}",
    );
    let cpu0 = cpu_ns();
    let time_candle =
        |n: usize, f: &mut dyn FnMut() -> Result<f32>| median_us(n, || f().unwrap() as f64);
    let mut rows: Vec<Row> = Vec::new();
    {
        let mut o = ours_snake(Mlp::snake_critic(&mut SplitMix64::new(3)));
        let mut c = CSnake::new(&[7, 64, 64, 1])?;
        rows.push(Row {
            label: "(a)",
            name: "snake actor 7-9-9-9-9 + critic 7-64-64-1, batch 89",
            peer: "snake_critic64",
            ours: median_us(iters, &mut o),
            candle: Some(time_candle(iters, &mut || c.step(false))),
        });
    }
    {
        let mut o = ours_snake(Mlp::paper_snake_critic(&mut SplitMix64::new(3)));
        let mut c = CSnake::new(&[7, 1, 1, 1, 1])?;
        rows.push(Row {
            label: "(b)",
            name: "snake actor + paper critic 7-1-1-1-1, batch 89",
            peer: "snake_paper_critic",
            ours: median_us(iters, &mut o),
            candle: Some(time_candle(iters, &mut || c.step(true))),
        });
    }
    for (legs, label, name, peer, peer_fused, name_fused) in [
        (
            1,
            "(c)",
            "hexapod residual + LSTM128, 128-step sequence",
            "hexapod_seq128",
            "hexapod_seq128_nn_lstm",
            "  (c), PyTorch with its fused torch.nn.LSTM",
        ),
        (
            LEGS,
            "(d)",
            "hexapod, 6 legs x 128 steps as one batch",
            "hexapod_6legs",
            "hexapod_6legs_nn_lstm",
            "  (d), PyTorch with its fused torch.nn.LSTM",
        ),
    ] {
        let mut o = ours_hex(HexData::new(legs));
        let mut c = CHex::new(&HexData::new(legs))?;
        let ours = median_us(n_hex, &mut o);
        rows.push(Row {
            label,
            name,
            peer,
            ours: ours.clone(),
            candle: Some(time_candle(n_hex, &mut || c.step())),
        });
        rows.push(Row {
            label: "",
            name: name_fused,
            peer: peer_fused,
            ours,
            candle: None,
        });
    }
    // A figure is only "one thread against one thread" if no other thread did any of the work.
    let (Some((own0, all0)), Some((own1, all1))) = (cpu0, cpu_ns()) else {
        eprintln!("cannot read /proc/self/task/*/schedstat: cannot show the runs were one thread");
        std::process::exit(2);
    };
    let (own, all) = (own1 - own0, all1 - all0);
    let other = all.saturating_sub(own);
    println!(
        "CPU time: {:.1} ms on the measuring thread, {:.1} ms on other threads",
        own as f64 * 1e-6,
        other as f64 * 1e-6
    );
    if threads != 1 || !ftz || other * 100 > all {
        eprintln!(
            "not a one-thread comparison (candle threads {threads}, flush-to-zero {ftz}, {:.1} % of the CPU time on other threads): no figures",
            100.0 * other as f64 / all.max(1) as f64
        );
        std::process::exit(1);
    }
    // Our process has finished measuring: now the peer, alone.
    let peer = match torch_python() {
        Some(py) => run_peer(&py, iters),
        None => Err(HOW_TO_TORCH.to_string()),
    };
    let (peer_note, cases) = match peer {
        Ok((summary, cases)) => (summary, Some(cases)),
        Err(why) => (why, None),
    };
    println!("{peer_note}");
    let get = |k: &str| cases.as_ref().and_then(|c| c.get(k));
    let dash = |v: Option<f64>, w: usize, suffix: &str| match v {
        Some(v) => format!("{v:>w$.1}{suffix}", w = w - suffix.len()),
        None => format!("{:>w$}", "-"),
    };
    println!(
        "{:<3} {:<50} {:>10} {:>11} {:>12} {:>12} {:>13}",
        "", "network", "ours [us]", "candle [us]", "PyTorch [us]", "candle/ours", "PyTorch/ours"
    );
    for r in &rows {
        let to = r.ours.0;
        let tc = r.candle.as_ref().map(|c| c.0);
        let tp = get(r.peer).map(|p| p.median_us);
        println!(
            "{:<3} {:<50} {:>10.1} {} {} {} {}",
            r.label,
            r.name,
            to,
            dash(tc, 11, ""),
            dash(tp, 12, ""),
            dash(tc.map(|c| c / to), 12, "x"),
            dash(tp.map(|p| p / to), 13, "x"),
        );
    }
    // Same computation on every side: same initial values and data, so the first steps'
    // losses agree up to float rounding (summation order differs between the libraries).
    println!(
        "loss of the first three update steps (every side starts from the same values and data):"
    );
    let mut worst = 0f64;
    for r in &rows {
        let mut sides: Vec<(String, &[f64])> = Vec::new();
        if let Some(c) = &r.candle {
            sides.push(("ours".into(), &r.ours.1));
            sides.push(("candle".into(), &c.1));
        }
        if let Some(p) = get(r.peer) {
            let what = if r.candle.is_some() { "" } else { " nn.LSTM" };
            sides.push((format!("PyTorch{what}"), &p.losses));
        }
        for (side, l) in &sides {
            let rel = l
                .iter()
                .zip(&r.ours.1)
                .map(|(x, y)| (x - y).abs() / y.abs().max(1e-9))
                .fold(
                    if l.len() == r.ours.1.len() {
                        0.0
                    } else {
                        f64::INFINITY
                    },
                    f64::max,
                );
            worst = worst.max(rel);
            println!(
                "{:<3} {side:<16} {}   rel. diff. to ours {rel:.1e}",
                r.label,
                fmt_losses(l)
            );
        }
    }
    println!(
        "largest relative difference to ours: {worst:.1e} ({})",
        if worst < 1e-3 {
            "the same computation"
        } else {
            "DIFFERENT computations?"
        }
    );
    Ok(())
}
