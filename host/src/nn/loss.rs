//! A3C loss building blocks: each computes a loss over a batch (or a sequence) and ADDS its
//! gradient w.r.t. the network outputs (logits, values) into a caller-owned buffer, ready
//! for the networks' `backward`.
//!
//! Conventions, following the authors' TensorFlow code: losses are SUMS over samples (no
//! mean), the coefficient of each term is applied inside the function (so the gradient is
//! of `coef · term`), and the policy terms work on logits with an exact log-softmax (the
//! authors clip probabilities to [1e-15, 1] before the log; the exact form has the same
//! value wherever that clip is inactive and a gradient everywhere).
//! Loss values are returned as `f64`.

use super::layers::{log_softmax, sigmoid, softmax};
use super::recurrent::RecurrentOutput;
use super::Float;

/// Value of the policy terms.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PolicyLoss {
    /// Σ_b −A_b log π(a_b | s_b).
    pub policy: f64,
    /// Σ_b H(π(· | s_b)) (summed over heads); the loss contains −β · entropy.
    pub entropy: f64,
}

/// Advantage policy gradient and entropy bonus over rows of concatenated categorical heads.
///
/// `logits`: `[batch, Σheads]`; `heads`: the size of each head (`[9]` snake, `[3]` leg,
/// `[729]` joint, `[3; 6]` factored); `actions`: `[batch, heads.len()]` chosen indices;
/// `advantages`: `[batch]` (treated as constants); loss = Σ_b −A_b Σ_h log π_h(a_bh) −
/// `entropy_coef` · Σ_b Σ_h H_h. ADDS d loss / d logits into `d_logits`.
///
/// Panics if an action is out of range for its head.
pub fn policy_loss<T: Float>(
    logits: &[T],
    heads: &[usize],
    actions: &[usize],
    advantages: &[T],
    entropy_coef: f64,
    d_logits: &mut [T],
) -> PolicyLoss {
    let width: usize = heads.iter().sum();
    let nh = heads.len();
    let beta = T::from_f64(entropy_coef);
    let widest = heads.iter().copied().max().unwrap_or(0);
    // Stack scratch for the common small heads; the 729-way head uses the heap once per call.
    let mut small = [T::ZERO; 32];
    let mut big = Vec::new();
    let scratch: &mut [T] = if 2 * widest <= small.len() {
        &mut small[..]
    } else {
        big.resize(2 * widest, T::ZERO);
        &mut big[..]
    };
    let mut out = PolicyLoss::default();
    for (b, ((zr, dr), &adv)) in logits
        .chunks_exact(width)
        .zip(d_logits.chunks_exact_mut(width))
        .zip(advantages)
        .enumerate()
    {
        let mut off = 0;
        for (h, &k) in heads.iter().enumerate() {
            let a = actions[b * nh + h];
            assert!(a < k, "action {a} out of range for a {k}-way head");
            let z = &zr[off..off + k];
            let d = &mut dr[off..off + k];
            let (p, lp) = scratch.split_at_mut(widest);
            let (p, lp) = (&mut p[..k], &mut lp[..k]);
            softmax(z, p);
            log_softmax(z, lp);
            let ent = p
                .iter()
                .zip(lp.iter())
                .fold(T::ZERO, |s, (&p, &l)| s - p * l);
            out.policy -= (adv * lp[a]).to_f64();
            out.entropy += ent.to_f64();
            // d(−A log p_a)/dz_j = −A (1[j=a] − p_j);  dH/dz_j = −p_j (log p_j + H).
            for j in 0..k {
                let onehot = if j == a { T::ONE } else { T::ZERO };
                let dpg = -adv * (onehot - p[j]);
                let dent = -p[j] * (lp[j] + ent);
                d[j] += dpg - beta * dent;
            }
            off += k;
        }
    }
    out
}

/// Value loss `coef · Σ_b w_b (R_b − V_b)²` (the authors' form; w = per-sample weight, e.g.
/// the hexapod's `train_value` mask, 1 if `None`). ADDS its gradient into `d_values`.
/// Returns Σ_b w_b (R_b − V_b)² (without `coef`).
pub fn value_loss<T: Float>(
    values: &[T],
    targets: &[T],
    weights: Option<&[T]>,
    coef: f64,
    d_values: &mut [T],
) -> f64 {
    let c2 = T::from_f64(2.0 * coef);
    let mut loss = 0.0;
    for (b, ((&v, &r), d)) in values
        .iter()
        .zip(targets)
        .zip(d_values.iter_mut())
        .enumerate()
    {
        let w = weights.map_or(T::ONE, |w| w[b]);
        let e = v - r;
        loss += (w * e * e).to_f64();
        *d += c2 * w * e;
    }
    loss
}

/// Binary cross-entropy on logits, `coef · Σ w · BCE(σ(z), y)` with soft labels allowed
/// (the hexapod's 0.5 labels), computed in the stable form max(z,0) − z y + ln(1 + e^−|z|).
/// `logits`, `labels` and `weights` (1 if `None`) have the same shape. ADDS
/// `coef · w (σ(z) − y)` into `d_logits`; returns Σ w · BCE (without `coef`).
pub fn bce_with_logits<T: Float>(
    logits: &[T],
    labels: &[T],
    weights: Option<&[T]>,
    coef: f64,
    d_logits: &mut [T],
) -> f64 {
    let c = T::from_f64(coef);
    let mut loss = 0.0;
    for (i, ((&z, &y), d)) in logits
        .iter()
        .zip(labels)
        .zip(d_logits.iter_mut())
        .enumerate()
    {
        let w = weights.map_or(T::ONE, |w| w[i]);
        let l = z.max(T::ZERO) - z * y + (T::ONE + (-z.abs()).exp()).ln();
        loss += (w * l).to_f64();
        *d += c * w * (sigmoid(z) - y);
    }
    loss
}

/// Discounted returns R_t = r_t + γ R_{t+1}, R_T = `bootstrap` (0 for a terminal end).
pub fn discounted_returns<T: Float>(rewards: &[T], gamma: f64, bootstrap: T, out: &mut [T]) {
    let g = T::from_f64(gamma);
    let mut acc = bootstrap;
    for (o, &r) in out.iter_mut().zip(rewards).rev() {
        acc = r + g * acc;
        *o = acc;
    }
}

/// n-step returns R_t = Σ_{k<m} γ^k r_{t+k} + γ^m V_{t+m} with m = min(n, T − t) and
/// V_T = `bootstrap`. `n` ≥ T gives [`discounted_returns`]; n = 1 gives TD(0) targets.
pub fn n_step_returns<T: Float>(
    rewards: &[T],
    values: &[T],
    bootstrap: T,
    gamma: f64,
    n: usize,
    out: &mut [T],
) {
    let tn = rewards.len();
    let g = T::from_f64(gamma);
    let n = n.max(1);
    for t in 0..tn.min(out.len()) {
        let end = (t + n).min(tn);
        let mut acc = if end == tn { bootstrap } else { values[end] };
        for k in (t..end).rev() {
            acc = rewards[k] + g * acc;
        }
        out[t] = acc;
    }
}

/// Generalised advantage estimation: δ_t = r_t + γ V_{t+1} − V_t (V_T = `bootstrap`),
/// A_t = δ_t + γλ A_{t+1}; writes A into `advantages` and, if given, A + V (the λ-return
/// value targets) into `returns`. λ = 1 is what the authors' code computes (discounted
/// TD errors).
pub fn gae<T: Float>(
    rewards: &[T],
    values: &[T],
    bootstrap: T,
    gamma: f64,
    lambda: f64,
    advantages: &mut [T],
    returns: Option<&mut [T]>,
) {
    let tn = rewards.len();
    let g = T::from_f64(gamma);
    let gl = T::from_f64(gamma * lambda);
    let mut acc = T::ZERO;
    for t in (0..tn).rev() {
        let next = if t + 1 == tn {
            bootstrap
        } else {
            values[t + 1]
        };
        let delta = rewards[t] + g * next - values[t];
        acc = delta + gl * acc;
        advantages[t] = acc;
    }
    if let Some(r) = returns {
        for ((r, &a), &v) in r.iter_mut().zip(advantages.iter()).zip(values) {
            *r = a + v;
        }
    }
}

/// Samples an index from probabilities `p` with a uniform number `u` in [0, 1)
/// (inverse CDF; the last index absorbs rounding).
pub fn sample_categorical<T: Float>(p: &[T], u: f64) -> usize {
    let mut acc = 0.0;
    for (i, &pi) in p.iter().enumerate() {
        acc += pi.to_f64();
        if u < acc {
            return i;
        }
    }
    p.len().saturating_sub(1)
}

/// Index of the largest value (first on ties).
pub fn argmax<T: Float>(v: &[T]) -> usize {
    let mut best = 0;
    for (i, &x) in v.iter().enumerate() {
        if x > v[best] {
            best = i;
        }
    }
    best
}

/// Targets of one A3C update of a [`super::RecurrentNet`] sequence (or batch).
#[derive(Clone, Copy, Debug)]
pub struct A3cTargets<'a, T: Float = f32> {
    /// `[steps, heads]` action indices.
    pub actions: &'a [usize],
    /// `[steps]` advantages.
    pub advantages: &'a [T],
    /// `[steps]` value targets.
    pub returns: &'a [T],
    /// `[steps]` value-loss weights (`train_value`), 1 if `None`.
    pub value_weights: Option<&'a [T]>,
    /// `[steps, aux]` auxiliary labels in [0, 1].
    pub aux_labels: &'a [T],
    /// `[steps, aux]` auxiliary weights (e.g. the decaying on-ground weight), 1 if `None`.
    pub aux_weights: Option<&'a [T]>,
}

/// Loss coefficients; [`A3cCoefs::default`] is the authors' hexapod setting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct A3cCoefs {
    /// Entropy bonus β (0.01).
    pub entropy: f64,
    /// Value-loss weight (0.5).
    pub value: f64,
    /// Auxiliary BCE weight (0.5).
    pub aux: f64,
}

impl Default for A3cCoefs {
    fn default() -> Self {
        Self {
            entropy: 0.01,
            value: 0.5,
            aux: 0.5,
        }
    }
}

/// The terms of an A3C loss.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct A3cLoss {
    /// policy − β entropy + c_v value + c_a aux.
    pub total: f64,
    /// Σ −A log π.
    pub policy: f64,
    /// Σ H.
    pub entropy: f64,
    /// Σ w (R − V)².
    pub value: f64,
    /// Σ w BCE.
    pub aux: f64,
}

/// The hexapod's whole loss (policy − 0.01 entropy + 0.5 value + 0.5 aux BCE, by default)
/// on the outputs of a [`super::RecurrentNet`] forward pass. ADDS the gradients w.r.t. the
/// outputs into `d_policy` `[steps, Σheads]`, `d_value` `[steps]`, `d_aux` `[steps, aux]`
/// (zero them first), which go straight into `RecurrentNet::backward`.
pub fn a3c_loss<T: Float>(
    heads: &[usize],
    out: &RecurrentOutput<'_, T>,
    tg: &A3cTargets<'_, T>,
    coefs: &A3cCoefs,
    d_policy: &mut [T],
    d_value: &mut [T],
    d_aux: &mut [T],
) -> A3cLoss {
    let pl = policy_loss(
        out.policy_logits,
        heads,
        tg.actions,
        tg.advantages,
        coefs.entropy,
        d_policy,
    );
    let vl = value_loss(
        out.value,
        tg.returns,
        tg.value_weights,
        coefs.value,
        d_value,
    );
    let al = if out.aux_logits.is_empty() {
        0.0
    } else {
        bce_with_logits(
            out.aux_logits,
            tg.aux_labels,
            tg.aux_weights,
            coefs.aux,
            d_aux,
        )
    };
    A3cLoss {
        total: pl.policy - coefs.entropy * pl.entropy + coefs.value * vl + coefs.aux * al,
        policy: pl.policy,
        entropy: pl.entropy,
        value: vl,
        aux: al,
    }
}
