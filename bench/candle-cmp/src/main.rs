//! Update-step time: ganglion's hand-written networks against candle-core on the same
//! networks, batches and losses. Prints the median per step and the ratio candle / ours.
//!
//! One thread on both sides: ours is single-threaded; candle's CPU matmul (gemm) runs on
//! `candle_core::utils::get_num_threads()` rayon threads, which reads `RAYON_NUM_THREADS` and
//! otherwise takes every core. `main` sets it to 1 before any candle call (gemm then runs on
//! the calling thread), sets flush-to-zero on that thread (MXCSR is per thread), and after
//! the runs checks from `/proc` that no other thread of the process used CPU; if one did, it
//! prints why and exits with an error instead of printing figures.

use candle_core::{DType, Device, Result, Tensor, Var};
use ganglion_host::nn::loss::{self, A3cCoefs, A3cTargets};
use ganglion_host::nn::{
    clip_global_norm, enable_flush_to_zero, Adam, LstmState, Mlp, Parameterized, RecurrentNet,
    SplitMix64,
};
use std::time::Instant;

const B: usize = 89;
const T: usize = 128;
const H: usize = 128;

fn median_us(iters: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..iters.div_ceil(10).max(2) {
        f();
    }
    let mut v: Vec<f64> = (0..iters)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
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

struct CHex {
    vars: Vec<Var>,
    opt: CAdam,
    x: Tensor,
    onehot: Tensor,
    adv: Tensor,
    ret: Tensor,
    labels: Tensor,
}

impl CHex {
    fn new() -> Result<Self> {
        let mut vars = Vec::new();
        for i in 0..6 {
            let n_in = if i == 0 { 7 } else { H };
            vars.push(var(30 + i, (n_in, H), (6.0 / (n_in + H) as f64).sqrt())?);
            vars.push(Var::zeros((1, H), DType::F32, &Device::Cpu)?);
        }
        vars.push(var(40, (2 * H, 4 * H), 0.1)?); // lstm kernel [x, h] -> i g f o
        vars.push(Var::zeros((1, 4 * H), DType::F32, &Device::Cpu)?);
        for (i, m) in [3usize, 1, 2].into_iter().enumerate() {
            vars.push(var(50 + i as u64, (H, m), 0.2)?);
            vars.push(Var::zeros((1, m), DType::F32, &Device::Cpu)?);
        }
        let mut r = SplitMix64::new(5);
        let actions: Vec<usize> = (0..T).map(|_| (r.next_u64() % 3) as usize).collect();
        let labels: Vec<f32> = (0..T * 2).map(|i| [0.0, 0.5, 1.0][i % 3]).collect();
        Ok(Self {
            opt: CAdam::new(vars.clone(), 1.0 / 6000.0, true)?,
            vars,
            x: Tensor::from_vec(data(6, T * 7, -1.0, 1.0), (T, 7), &Device::Cpu)?,
            onehot: one_hot(&actions, 3)?,
            adv: Tensor::from_vec(data(7, T, -1.0, 1.0), (T, 1), &Device::Cpu)?,
            ret: Tensor::from_vec(data(8, T, -1.0, 1.0), (T, 1), &Device::Cpu)?,
            labels: Tensor::from_vec(labels, (T, 2), &Device::Cpu)?,
        })
    }
    fn step(&mut self) -> Result<f32> {
        let v = &self.vars;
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
        let mut ht = Tensor::zeros((1, H), DType::F32, &Device::Cpu)?;
        let mut ct = ht.clone();
        for t in 0..T {
            let z = (zx.narrow(0, t, 1)? + ht.matmul(&kh)?)?;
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

fn ours_snake(critic: Mlp) -> impl FnMut() {
    let mut rng = SplitMix64::new(1);
    let mut actor = Mlp::snake_actor(&mut rng);
    let mut critic = critic;
    let (mut wa, mut wc) = (actor.workspace(B), critic.workspace(B));
    let mut oa = Adam::new(actor.layout().len(), 1e-4);
    let mut oc = Adam::new(critic.layout().len(), 1e-4);
    let (mut ga, mut gc) = (actor.zero_grads(), critic.zero_grads());
    let (mut dz, mut dv, mut adv) = (vec![0f32; B * 9], vec![0f32; B], vec![0f32; B]);
    let obs = data(1, B * 7, -1.0, 1.0);
    let ret = data(2, B, -1.0, 1.0);
    let actions: Vec<usize> = (0..B).map(|_| (rng.next_u64() % 9) as usize).collect();
    move || {
        let v = critic.forward(&obs, B, &mut wc);
        for ((a, &r), &v) in adv.iter_mut().zip(&ret).zip(v) {
            *a = r - v;
        }
        dv.fill(0.0);
        loss::value_loss(v, &ret, None, 0.5, &mut dv);
        let z = actor.forward(&obs, B, &mut wa);
        dz.fill(0.0);
        loss::policy_loss(z, &[9], &actions, &adv, 0.01, &mut dz);
        ga.fill(0.0);
        gc.fill(0.0);
        actor.backward(&mut wa, &dz, &mut ga, None);
        critic.backward(&mut wc, &dv, &mut gc, None);
        oa.step(&mut actor.params, &ga);
        oc.step(&mut critic.params, &gc);
    }
}

fn ours_hex() -> impl FnMut() {
    let mut net = RecurrentNet::hexapod(&mut SplitMix64::new(2));
    let mut ws = net.workspace(T);
    let mut opt = Adam::nadam(net.layout().len(), 1.0 / 6000.0);
    let mut g = net.zero_grads();
    let x = data(6, T * 7, -1.0, 1.0);
    let mut r = SplitMix64::new(5);
    let actions: Vec<usize> = (0..T).map(|_| (r.next_u64() % 3) as usize).collect();
    let adv = data(7, T, -1.0, 1.0);
    let ret = data(8, T, -1.0, 1.0);
    let labels: Vec<f32> = (0..T * 2).map(|i| [0.0, 0.5, 1.0][i % 3]).collect();
    let (mut dp, mut dv, mut da) = (vec![0f32; T * 3], vec![0f32; T], vec![0f32; T * 2]);
    move || {
        let out = net.forward(&x, T, &LstmState::zeros(H), &mut ws);
        let tg = A3cTargets {
            actions: &actions,
            advantages: &adv,
            returns: &ret,
            value_weights: None,
            aux_labels: &labels,
            aux_weights: None,
        };
        dp.fill(0.0);
        dv.fill(0.0);
        da.fill(0.0);
        loss::a3c_loss(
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
    }
}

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
    println!(
        "update step, median of {iters} (hexapod: {}) iterations; candle threads {threads}, flush-to-zero {ftz}",
        (iters / 10).max(5)
    );
    let cpu0 = cpu_ns();
    let rows: Vec<(&str, f64, f64)> = vec![
        {
            let mut o = ours_snake(Mlp::snake_critic(&mut SplitMix64::new(3)));
            let mut c = CSnake::new(&[7, 64, 64, 1])?;
            let to = median_us(iters, &mut o);
            let tc = median_us(iters, || {
                c.step(false).unwrap();
            });
            ("snake actor 7-9-9-9-9 + critic 7-64-64-1, batch 89", to, tc)
        },
        {
            let mut o = ours_snake(Mlp::paper_snake_critic(&mut SplitMix64::new(3)));
            let mut c = CSnake::new(&[7, 1, 1, 1, 1])?;
            let to = median_us(iters, &mut o);
            let tc = median_us(iters, || {
                c.step(true).unwrap();
            });
            ("snake actor + paper critic 7-1-1-1-1, batch 89", to, tc)
        },
        {
            let mut o = ours_hex();
            let mut c = CHex::new()?;
            let n = (iters / 10).max(5);
            let to = median_us(n, &mut o);
            let tc = median_us(n, || {
                c.step().unwrap();
            });
            ("hexapod residual + LSTM128, 128-step sequence", to, tc)
        },
    ];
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
    println!(
        "{:<52} {:>12} {:>12} {:>8}",
        "network", "ours [us]", "candle [us]", "ratio"
    );
    for (name, to, tc) in rows {
        println!("{name:<52} {to:>12.1} {tc:>12.1} {:>7.1}x", tc / to);
    }
    Ok(())
}
