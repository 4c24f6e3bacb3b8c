//! Gradient checks: analytic backward passes against central finite differences, in f64.
//!
//! Tolerance: relative error |a − n| / max(|a|, |n|, 1e-5) ≤ 1e-4 for every parameter
//! checked. n is the fourth-order central difference
//! (f(θ−2h) − 8 f(θ−h) + 8 f(θ+h) − f(θ+2h)) / 12h with h = 1e-5: its truncation error is
//! O(h⁴) and its rounding noise about ε·|L|/h ≈ 1e-10 for these losses, so the bound leaves
//! room only for genuine bugs (or an input landing within 2h of a ReLU kink). Gradients
//! below 1e-5 in magnitude are thereby compared absolutely, at 1e-9.

use ganglion_host::nn::loss::{self, A3cCoefs, A3cTargets};
use ganglion_host::nn::{
    LayerActivation, LstmState, Mlp, Parameterized, RecurrentConfig, RecurrentNet, SplitMix64,
};

const H: f64 = 1e-5;
const TOL: f64 = 1e-4;

fn rel_err(a: f64, n: f64) -> f64 {
    (a - n).abs() / a.abs().max(n.abs()).max(1e-5)
}

fn randv(rng: &mut SplitMix64, n: usize, lo: f64, hi: f64) -> Vec<f64> {
    (0..n).map(|_| rng.uniform(lo, hi)).collect()
}

/// Compares `grads` with finite differences of `f` on the parameter indices `idx`.
fn check(
    name: &str,
    params: &mut [f64],
    grads: &[f64],
    idx: &[usize],
    mut f: impl FnMut(&[f64]) -> f64,
) {
    let mut worst = (0.0f64, 0usize);
    let mut nonzero = 0;
    for &i in idx {
        let p0 = params[i];
        let mut at = |d: f64| {
            params[i] = p0 + d;
            let l = f(params);
            params[i] = p0;
            l
        };
        let num = (at(-2.0 * H) - 8.0 * at(-H) + 8.0 * at(H) - at(2.0 * H)) / (12.0 * H);
        let e = rel_err(grads[i], num);
        if grads[i].abs() > 1e-6 {
            nonzero += 1;
        }
        if e > worst.0 {
            worst = (e, i);
        }
        assert!(
            e <= TOL,
            "{name}: param {i}: analytic {} numeric {num} rel err {e}",
            grads[i]
        );
    }
    assert!(
        nonzero > 0,
        "{name}: every checked gradient is zero: the check proves nothing"
    );
    eprintln!(
        "{name}: {} params, {nonzero} non-zero, worst rel err {:.2e} (param {})",
        idx.len(),
        worst.0,
        worst.1
    );
}

/// Loss = Σ c ⊙ output for an Mlp; returns (loss, grads).
fn mlp_linear_loss(net: &Mlp<f64>, x: &[f64], batch: usize, c: &[f64]) -> (f64, Vec<f64>) {
    let mut ws = net.workspace(batch);
    let y = net.forward(x, batch, &mut ws).to_vec();
    let l = y.iter().zip(c).map(|(a, b)| a * b).sum();
    let mut g = net.zero_grads();
    net.backward(&mut ws, c, &mut g, None);
    (l, g)
}

#[test]
fn dense_with_every_activation() {
    use LayerActivation::*;
    for (k, act) in [Identity, Relu, Relu6, Sigmoid, Tanh]
        .into_iter()
        .enumerate()
    {
        let mut rng = SplitMix64::new(10 + k as u64);
        let mut net = Mlp::<f64>::new("t", &[5, 4], &[act], &mut rng);
        // Biases and inputs spread so ReLU6 sees both kinks' sides and its linear part.
        let nb = net.params.len();
        net.params[nb - 4..].copy_from_slice(&[0.3, -0.2, 2.0, 6.5]);
        let x = randv(&mut rng, 6 * 5, -3.0, 3.0);
        let c = randv(&mut rng, 6 * 4, -1.0, 1.0);
        let (_, g) = mlp_linear_loss(&net, &x, 6, &c);
        let idx: Vec<usize> = (0..net.params.len()).collect();
        let proto = net.clone();
        let mut p = net.params.clone();
        check(&format!("dense+{}", act.name()), &mut p, &g, &idx, |p| {
            let mut n = proto.clone();
            n.params.copy_from_slice(p);
            mlp_linear_loss(&n, &x, 6, &c).0
        });
    }
}

#[test]
fn mlp_input_gradient() {
    let mut rng = SplitMix64::new(3);
    let net = Mlp::<f64>::new(
        "t",
        &[4, 6, 3],
        &[LayerActivation::Tanh, LayerActivation::Sigmoid],
        &mut rng,
    );
    let mut x = randv(&mut rng, 2 * 4, -1.0, 1.0);
    let c = randv(&mut rng, 2 * 3, -1.0, 1.0);
    let mut ws = net.workspace(2);
    net.forward(&x, 2, &mut ws);
    let mut g = net.zero_grads();
    let mut dx = vec![0.0; 8];
    net.backward(&mut ws, &c, &mut g, Some(&mut dx));
    let idx: Vec<usize> = (0..8).collect();
    check("mlp dL/dx", &mut x, &dx, &idx, |x| {
        let mut ws = net.workspace(2);
        net.forward(x, 2, &mut ws)
            .iter()
            .zip(&c)
            .map(|(a, b)| a * b)
            .sum()
    });
}

fn actor_loss(net: &Mlp<f64>, x: &[f64], acts: &[usize], adv: &[f64]) -> (f64, Vec<f64>) {
    let b = acts.len();
    let mut ws = net.workspace(b);
    let z = net.forward(x, b, &mut ws).to_vec();
    let mut d = vec![0.0; z.len()];
    let pl = loss::policy_loss(&z, &[9], acts, adv, 0.01, &mut d);
    let mut g = net.zero_grads();
    net.backward(&mut ws, &d, &mut g, None);
    (pl.policy - 0.01 * pl.entropy, g)
}

#[test]
fn snake_actor_policy_gradient_and_entropy() {
    let mut rng = SplitMix64::new(7);
    let net = Mlp::<f64>::snake_actor(&mut rng);
    let b = 16;
    let x = randv(&mut rng, b * 7, -2.0, 2.0);
    let acts: Vec<usize> = (0..b).map(|i| (i * 5) % 9).collect();
    let adv = randv(&mut rng, b, -1.0, 1.0);
    let (_, g) = actor_loss(&net, &x, &acts, &adv);
    let idx: Vec<usize> = (0..net.params.len()).collect();
    let mut p = net.params.clone();
    check("snake actor", &mut p, &g, &idx, |p| {
        let mut n = net.clone();
        n.params.copy_from_slice(p);
        actor_loss(&n, &x, &acts, &adv).0
    });
}

fn critic_loss(net: &Mlp<f64>, x: &[f64], r: &[f64]) -> (f64, Vec<f64>) {
    let b = r.len();
    let mut ws = net.workspace(b);
    let v = net.forward(x, b, &mut ws).to_vec();
    let mut d = vec![0.0; b];
    let l = loss::value_loss(&v, r, None, 0.5, &mut d);
    let mut g = net.zero_grads();
    net.backward(&mut ws, &d, &mut g, None);
    (0.5 * l, g)
}

#[test]
fn snake_critics_value_loss() {
    let mut rng = SplitMix64::new(8);
    let b = 12;
    let x = randv(&mut rng, b * 7, 0.0, 1.0);
    let r = randv(&mut rng, b, -1.0, 3.0);
    let ours = Mlp::<f64>::snake_critic(&mut rng);
    let mut paper = Mlp::<f64>::paper_snake_critic(&mut rng);
    // Keep the authors' width-1 ReLU6 chain alive (positive weights, biases inside (0, 6)),
    // otherwise every gradient is exactly 0, which is that critic's failure mode.
    for s in paper.layout().specs().to_vec() {
        for v in &mut paper.params[s.range()] {
            *v = if s.name.ends_with("bias") {
                0.4
            } else {
                v.abs() * 0.5 + 0.1
            };
        }
    }
    for (name, net) in [
        ("snake critic 7-64-64-1", ours),
        ("paper critic 7-1-1-1-1", paper),
    ] {
        let (_, g) = critic_loss(&net, &x, &r);
        let idx: Vec<usize> = (0..net.params.len()).collect();
        let mut p = net.params.clone();
        check(name, &mut p, &g, &idx, |p| {
            let mut n = net.clone();
            n.params.copy_from_slice(p);
            critic_loss(&n, &x, &r).0
        });
    }
}

struct SeqData {
    x: Vec<f64>,
    steps: usize,
    init: LstmState<f64>,
    actions: Vec<usize>,
    adv: Vec<f64>,
    ret: Vec<f64>,
    vw: Vec<f64>,
    labels: Vec<f64>,
    aw: Vec<f64>,
}

fn seq_data(cfg: &RecurrentConfig, steps: usize, rng: &mut SplitMix64) -> SeqData {
    let nh = cfg.policy_heads.len();
    SeqData {
        x: randv(rng, steps * cfg.inputs, -1.5, 1.5),
        steps,
        init: LstmState {
            h: randv(rng, cfg.lstm, -0.5, 0.5),
            c: randv(rng, cfg.lstm, -1.0, 1.0),
        },
        actions: (0..steps * nh)
            .map(|i| (rng.next_u64() as usize + i) % cfg.policy_heads[i % nh])
            .collect(),
        adv: randv(rng, steps, -1.0, 1.0),
        ret: randv(rng, steps, -2.0, 2.0),
        vw: (0..steps)
            .map(|i| if i % 4 == 3 { 0.0 } else { 1.0 })
            .collect(),
        labels: (0..steps * cfg.aux)
            .map(|i| [0.0, 0.5, 1.0][i % 3])
            .collect(),
        aw: randv(rng, steps * cfg.aux, 0.0, 1.0),
    }
}

fn seq_loss(net: &RecurrentNet<f64>, d: &SeqData, truncate: Option<usize>) -> (f64, Vec<f64>) {
    let cfg = net.config().clone();
    let mut ws = net.workspace(d.steps);
    let out = net.forward(&d.x, d.steps, &d.init, &mut ws);
    let tg = A3cTargets {
        actions: &d.actions,
        advantages: &d.adv,
        returns: &d.ret,
        value_weights: Some(&d.vw),
        aux_labels: &d.labels,
        aux_weights: Some(&d.aw),
    };
    let mut dp = vec![0.0; d.steps * cfg.policy_outputs()];
    let mut dv = vec![0.0; d.steps];
    let mut da = vec![0.0; d.steps * cfg.aux];
    let l = loss::a3c_loss(
        &cfg.policy_heads,
        &out,
        &tg,
        &A3cCoefs::default(),
        &mut dp,
        &mut dv,
        &mut da,
    );
    let mut g = net.zero_grads();
    net.backward(&mut ws, &dp, &dv, &da, &mut g, truncate);
    (l.total, g)
}

fn check_recurrent(
    name: &str,
    cfg: RecurrentConfig,
    steps: usize,
    seed: u64,
    subset: Option<usize>,
) {
    let mut rng = SplitMix64::new(seed);
    let net = RecurrentNet::<f64>::new(cfg.clone(), &mut rng);
    let d = seq_data(&cfg, steps, &mut rng);
    let (_, g) = seq_loss(&net, &d, None);
    let n = net.params.len();
    let idx: Vec<usize> = match subset {
        None => (0..n).collect(),
        // Every tensor gets sampled: a few indices from each, chosen by the seeded RNG.
        Some(per) => net
            .layout()
            .specs()
            .iter()
            .flat_map(|s| {
                let r = s.range();
                (0..per.min(s.len())).map(move |k| r.start + (k * 7919 + 13) % s.len())
            })
            .collect(),
    };
    let mut p = net.params.clone();
    check(name, &mut p, &g, &idx, |p| {
        let mut m = net.clone();
        m.params.copy_from_slice(p);
        seq_loss(&m, &d, None).0
    });
}

#[test]
fn small_recurrent_all_losses_through_time() {
    let cfg = RecurrentConfig {
        inputs: 7,
        hidden: 6,
        lstm: 5,
        policy_heads: vec![3],
        aux: 2,
    };
    check_recurrent(
        "recurrent small (PG, entropy, value, BCE aux, BPTT 9 steps)",
        cfg,
        9,
        21,
        None,
    );
}

#[test]
fn small_recurrent_factored_heads() {
    let cfg = RecurrentConfig {
        inputs: 12,
        hidden: 5,
        lstm: 4,
        policy_heads: vec![3; 6],
        aux: 12,
    };
    check_recurrent("recurrent factored 6x3 heads", cfg, 5, 22, None);
}

#[test]
fn small_recurrent_joint_head_no_aux() {
    let cfg = RecurrentConfig {
        inputs: 6,
        hidden: 4,
        lstm: 4,
        policy_heads: vec![27],
        aux: 0,
    };
    check_recurrent("recurrent joint 27-way head, no aux", cfg, 4, 23, None);
}

#[test]
fn hexapod_network_full_size_sampled() {
    // The real 7-128-...-LSTM128 network over 24 ticks; 6 parameters of every tensor.
    check_recurrent(
        "hexapod network (sampled)",
        RecurrentConfig::hexapod(),
        24,
        24,
        Some(6),
    );
}

#[test]
fn truncated_bptt_equals_chunks_with_constant_boundary_state() {
    let cfg = RecurrentConfig {
        inputs: 7,
        hidden: 6,
        lstm: 5,
        policy_heads: vec![3],
        aux: 2,
    };
    let mut rng = SplitMix64::new(30);
    let net = RecurrentNet::<f64>::new(cfg.clone(), &mut rng);
    let d = seq_data(&cfg, 12, &mut rng);
    let (_, g_trunc) = seq_loss(&net, &d, Some(4));
    let (_, g_full) = seq_loss(&net, &d, None);
    // Chunks of 4 ticks, each starting from the state the full forward pass reached.
    let mut g_sum = net.zero_grads();
    let mut state = d.init.clone();
    for c in 0..3 {
        let r = c * 4..c * 4 + 4;
        let rows = |v: &Vec<f64>, w: usize| v[r.start * w..r.end * w].to_vec();
        let sub = SeqData {
            x: rows(&d.x, cfg.inputs),
            steps: 4,
            init: state.clone(),
            actions: rows(&d.actions.iter().map(|&a| a as f64).collect(), 1)
                .iter()
                .map(|&a| a as usize)
                .collect(),
            adv: rows(&d.adv, 1),
            ret: rows(&d.ret, 1),
            vw: rows(&d.vw, 1),
            labels: rows(&d.labels, cfg.aux),
            aw: rows(&d.aw, cfg.aux),
        };
        let (_, g) = seq_loss(&net, &sub, None);
        g_sum.iter_mut().zip(&g).for_each(|(a, b)| *a += b);
        let mut ws = net.workspace(4);
        net.forward(&sub.x, 4, &state, &mut ws);
        state = ws.final_state();
    }
    let max_diff = g_trunc
        .iter()
        .zip(&g_sum)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        max_diff < 1e-10,
        "truncated BPTT differs from chunked: {max_diff}"
    );
    let full_diff = g_trunc
        .iter()
        .zip(&g_full)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        full_diff > 1e-6,
        "truncation changed nothing: the recurrent path is not exercised"
    );
}

#[test]
fn loss_gradients_wrt_outputs() {
    // policy_loss / value_loss / bce_with_logits against finite differences on the outputs.
    let mut rng = SplitMix64::new(40);
    let heads = [3usize, 4];
    let b = 5;
    let mut z = randv(&mut rng, b * 7, -2.0, 2.0);
    let acts: Vec<usize> = (0..b * 2).map(|i| i % heads[i % 2]).collect();
    let adv = randv(&mut rng, b, -1.0, 1.0);
    let mut dz = vec![0.0; z.len()];
    loss::policy_loss(&z, &heads, &acts, &adv, 0.3, &mut dz);
    let idx: Vec<usize> = (0..z.len()).collect();
    check("policy+entropy wrt logits", &mut z, &dz, &idx, |z| {
        let mut d = vec![0.0; z.len()];
        let l = loss::policy_loss(z, &heads, &acts, &adv, 0.3, &mut d);
        l.policy - 0.3 * l.entropy
    });
    let mut a = randv(&mut rng, 8, -3.0, 3.0);
    let y = [0.0, 0.5, 1.0, 1.0, 0.0, 0.5, 0.2, 1.0];
    let w = randv(&mut rng, 8, 0.0, 2.0);
    let mut da = vec![0.0; 8];
    loss::bce_with_logits(&a, &y, Some(&w), 0.7, &mut da);
    check(
        "bce wrt logits",
        &mut a,
        &da,
        &(0..8).collect::<Vec<_>>(),
        |a| 0.7 * loss::bce_with_logits(a, &y, Some(&w), 0.7, &mut [0.0; 8]),
    );
    let mut v = randv(&mut rng, 6, -1.0, 1.0);
    let r = randv(&mut rng, 6, -1.0, 1.0);
    let mut dv = vec![0.0; 6];
    loss::value_loss(&v, &r, Some(&w[..6]), 0.5, &mut dv);
    check(
        "value wrt values",
        &mut v,
        &dv,
        &(0..6).collect::<Vec<_>>(),
        |v| 0.5 * loss::value_loss(v, &r, Some(&w[..6]), 0.5, &mut [0.0; 6]),
    );
}
