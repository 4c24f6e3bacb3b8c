//! The hexapod network (and the centralized baselines built from the same trunk):
//! a residual MLP trunk, one LSTM layer trained with (truncated) backprop through time, and
//! linear heads.
//!
//! ```text
//! x ─ dense0 (linear) ─ a0 ─ dense1 relu ─ dense2 relu ─ dense3 relu ─ dense4 (linear) ─(+a0)─ relu ─ r
//! r ─ dense5 relu ─ lstm ─ h ─┬─ policy  (logits; softmax per head in the loss)
//!                             ├─ value   (linear, 1)
//!                             └─ aux     (logits; sigmoid + BCE in the loss)
//! ```
//!
//! The LSTM is TensorFlow's `BasicLSTMCell`: z = [x, h_prev] K + b with K `[in + n, 4n]`,
//! gate blocks in the order i, g (TF's "j"), f, o;
//! c = σ(f) c_prev + σ(i) tanh(g); h = σ(o) tanh(c). TF adds a constant forget bias of 1
//! inside the cell; here it is folded into the initial value of the f block of `lstm.bias`
//! (so the stored bias is the whole bias, and the firmware needs no extra constant).
//!
//! One forward pass runs `steps` ticks of `batch` agents (the legs of one robot acting
//! together, or one leg's training window), each from its own initial state. Rows are
//! time-major (row `t * batch + b` is agent `b` at tick `t`): the trunk, the LSTM's input
//! projection and the heads are one product each over all `steps * batch` rows; the
//! recurrence runs tick by tick, one `[batch, 128] x [128, 512]` product per tick.

use super::layers::{
    activate, activate_backward, dense_backward, dense_forward, matmul_acc, sigmoid, tanh_exp,
    LayerActivation,
};
use super::matmul::{matmul, Op};
use super::params::{glorot_uniform, Layout, SplitMix64};
use super::Float;

/// Shape of a [`RecurrentNet`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecurrentConfig {
    /// Observation size (7 per leg; 42 for the centralized baselines).
    pub inputs: usize,
    /// Trunk width (128).
    pub hidden: usize,
    /// LSTM width (128).
    pub lstm: usize,
    /// Sizes of the categorical policy heads, whose logits are concatenated in the policy
    /// output: `[3]` per leg, `[729]` joint, `[3; 6]` factored.
    pub policy_heads: Vec<usize>,
    /// Number of auxiliary sigmoid outputs (2 per leg: too-high, on-ground; 0 = none).
    pub aux: usize,
}

impl RecurrentConfig {
    /// The paper's per-leg hexapod network: 7 inputs, 128 wide, one 3-way head, 2 aux.
    pub fn hexapod() -> Self {
        Self {
            inputs: 7,
            hidden: 128,
            lstm: 128,
            policy_heads: vec![3],
            aux: 2,
        }
    }
    /// Centralized baseline with one 3^6 = 729-way joint-action head (and the 12 auxiliary
    /// outputs of the six legs, so it learns from the same signals).
    pub fn centralized_joint() -> Self {
        Self {
            inputs: 42,
            hidden: 128,
            lstm: 128,
            policy_heads: vec![729],
            aux: 12,
        }
    }
    /// Centralized baseline with six factored 3-way heads (one per leg), 12 aux outputs.
    pub fn centralized_factored() -> Self {
        Self {
            inputs: 42,
            hidden: 128,
            lstm: 128,
            policy_heads: vec![3; 6],
            aux: 12,
        }
    }
    /// Total policy logits per tick.
    pub fn policy_outputs(&self) -> usize {
        self.policy_heads.iter().sum()
    }
}

const N_DENSE: usize = 6;
const DENSE_ACTS: [LayerActivation; N_DENSE] = [
    LayerActivation::Identity,
    LayerActivation::Relu,
    LayerActivation::Relu,
    LayerActivation::Relu,
    LayerActivation::Identity,
    LayerActivation::Relu,
];

/// Recurrent state of the LSTM (one agent).
#[derive(Clone, Debug, PartialEq)]
pub struct LstmState<T: Float = f32> {
    /// Hidden output h.
    pub h: Vec<T>,
    /// Cell c.
    pub c: Vec<T>,
}

impl<T: Float> LstmState<T> {
    /// The zero state of width `n`.
    pub fn zeros(n: usize) -> Self {
        Self {
            h: vec![T::ZERO; n],
            c: vec![T::ZERO; n],
        }
    }
}

/// The residual-MLP + LSTM network with policy, value and auxiliary heads.
///
/// Parameters, in order: `dense{0..5}.kernel/bias`, `lstm.kernel` `[hidden + lstm, 4 lstm]`,
/// `lstm.bias` `[4 lstm]`, `policy.kernel/bias` `[lstm, Σheads]`, `value.kernel/bias`
/// `[lstm, 1]`, `aux.kernel/bias` `[lstm, aux]` (absent when aux = 0).
#[derive(Clone, Debug, PartialEq)]
pub struct RecurrentNet<T: Float = f32> {
    cfg: RecurrentConfig,
    layout: Layout,
    /// Flat parameters.
    pub params: Vec<T>,
    dense: [(usize, usize); N_DENSE],
    lstm_k: usize,
    lstm_b: usize,
    heads: [(usize, usize); 3],
}

/// Preallocated buffers for up to `max_batch` agents over up to `max_steps` ticks.
#[derive(Clone, Debug)]
pub struct RecurrentWorkspace<T: Float = f32> {
    steps: usize,
    batch: usize,
    max_steps: usize,
    max_batch: usize,
    x: Vec<T>,
    /// a[i] = output of dense i (post-activation); a[6] = r (relu of the residual sum).
    a: Vec<Vec<T>>,
    /// Post-activation gates [steps * batch, 4n] (i, g, f, o).
    gates: Vec<T>,
    /// c[t] for t = 0..=steps, `batch` rows each (c[0] = initial).
    c: Vec<T>,
    /// h[t] for t = 0..=steps, `batch` rows each (h[0] = initial).
    h: Vec<T>,
    tanh_c: Vec<T>,
    /// Head outputs.
    policy: Vec<T>,
    value: Vec<T>,
    aux: Vec<T>,
    // Backward scratch.
    dh: Vec<T>,
    dz: Vec<T>,
    d1: Vec<T>,
    d2: Vec<T>,
    d_a0: Vec<T>,
    dh_next: Vec<T>,
    dc_next: Vec<T>,
}

/// Views of the head outputs of a forward pass.
#[derive(Clone, Copy, Debug)]
pub struct RecurrentOutput<'a, T: Float = f32> {
    /// Policy logits `[steps * batch, Σheads]` (row `t * batch + b`).
    pub policy_logits: &'a [T],
    /// Values `[steps * batch]`.
    pub value: &'a [T],
    /// Auxiliary logits `[steps * batch, aux]` (apply a sigmoid for probabilities).
    pub aux_logits: &'a [T],
}

impl<T: Float> RecurrentWorkspace<T> {
    /// Ticks of the last forward pass.
    pub fn steps(&self) -> usize {
        self.steps
    }
    /// Agents of the last forward pass.
    pub fn batch(&self) -> usize {
        self.batch
    }
    /// The most agents a forward pass may run in this workspace.
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }
    fn width(&self) -> usize {
        self.h.len() / ((self.max_steps + 1) * self.max_batch)
    }
    /// The LSTM state of agent 0 after the last tick of the last forward pass.
    pub fn final_state(&self) -> LstmState<T> {
        let mut s = LstmState::zeros(self.width());
        self.final_state_into(0, &mut s);
        s
    }
    /// Writes the LSTM state of agent `b` after the last tick of the last forward pass into
    /// `out` (no allocation: the acting loop calls it every tick).
    pub fn final_state_into(&self, b: usize, out: &mut LstmState<T>) {
        assert!(b < self.batch, "agent {b} of a batch of {}", self.batch);
        let n = self.width();
        let r = (self.steps * self.batch + b) * n;
        out.h.copy_from_slice(&self.h[r..r + n]);
        out.c.copy_from_slice(&self.c[r..r + n]);
    }
    /// Head outputs of the last forward pass.
    pub fn output(&self) -> RecurrentOutput<'_, T> {
        let rows = self.steps * self.batch;
        let cap = (self.max_steps * self.max_batch).max(1);
        let np = self.policy.len() / cap;
        let na = self.aux.len() / cap;
        RecurrentOutput {
            policy_logits: &self.policy[..rows * np],
            value: &self.value[..rows],
            aux_logits: &self.aux[..rows * na],
        }
    }
}

impl<T: Float> RecurrentNet<T> {
    /// A network of shape `cfg`: Glorot-uniform kernels, zero biases except the forget-gate
    /// bias (1, TensorFlow's `forget_bias`).
    pub fn new(cfg: RecurrentConfig, rng: &mut SplitMix64) -> Self {
        assert!(cfg.inputs > 0 && cfg.hidden > 0 && cfg.lstm > 0 && !cfg.policy_heads.is_empty());
        let (hd, n) = (cfg.hidden, cfg.lstm);
        let mut layout = Layout::new();
        let mut dense = [(0, 0); N_DENSE];
        for (i, d) in dense.iter_mut().enumerate() {
            let n_in = if i == 0 { cfg.inputs } else { hd };
            let k = layout.push(format!("dense{i}.kernel"), &[n_in, hd]);
            let b = layout.push(format!("dense{i}.bias"), &[hd]);
            *d = (k, b);
        }
        let lstm_k = layout.push("lstm.kernel", &[hd + n, 4 * n]);
        let lstm_b = layout.push("lstm.bias", &[4 * n]);
        let mut heads = [(0, 0); 3];
        let np = cfg.policy_outputs();
        heads[0] = (
            layout.push("policy.kernel", &[n, np]),
            layout.push("policy.bias", &[np]),
        );
        heads[1] = (
            layout.push("value.kernel", &[n, 1]),
            layout.push("value.bias", &[1]),
        );
        if cfg.aux > 0 {
            heads[2] = (
                layout.push("aux.kernel", &[n, cfg.aux]),
                layout.push("aux.bias", &[cfg.aux]),
            );
        }
        let mut params = vec![T::ZERO; layout.len()];
        for (i, &(k, _)) in dense.iter().enumerate() {
            let n_in = if i == 0 { cfg.inputs } else { hd };
            glorot_uniform(&mut params[k..k + n_in * hd], n_in, hd, rng);
        }
        glorot_uniform(
            &mut params[lstm_k..lstm_k + (hd + n) * 4 * n],
            hd + n,
            4 * n,
            rng,
        );
        params[lstm_b + 2 * n..lstm_b + 3 * n]
            .iter_mut()
            .for_each(|v| *v = T::ONE);
        let head_sizes = [np, 1, cfg.aux];
        for (&(k, _), &m) in heads.iter().zip(&head_sizes) {
            if m > 0 {
                glorot_uniform(&mut params[k..k + n * m], n, m, rng);
            }
        }
        Self {
            cfg,
            layout,
            params,
            dense,
            lstm_k,
            lstm_b,
            heads,
        }
    }

    /// The paper's per-leg hexapod network ([`RecurrentConfig::hexapod`]).
    pub fn hexapod(rng: &mut SplitMix64) -> Self {
        Self::new(RecurrentConfig::hexapod(), rng)
    }

    /// Names, shapes and offsets of the parameters.
    pub fn layout_ref(&self) -> &Layout {
        &self.layout
    }

    /// Its shape.
    pub fn config(&self) -> &RecurrentConfig {
        &self.cfg
    }

    /// The zero initial LSTM state.
    pub fn zero_state(&self) -> LstmState<T> {
        LstmState::zeros(self.cfg.lstm)
    }

    fn dense_dims(&self, i: usize) -> (usize, usize) {
        (
            if i == 0 {
                self.cfg.inputs
            } else {
                self.cfg.hidden
            },
            self.cfg.hidden,
        )
    }

    /// Kernel and bias of trunk layer `i` (0..6).
    pub fn dense_layer(&self, i: usize) -> (&[T], &[T]) {
        let (k, b) = self.dense[i];
        let (n_in, n_out) = self.dense_dims(i);
        (
            &self.params[k..k + n_in * n_out],
            &self.params[b..b + n_out],
        )
    }

    /// A workspace for one agent's sequences of up to `max_steps` ticks.
    pub fn workspace(&self, max_steps: usize) -> RecurrentWorkspace<T> {
        self.batch_workspace(max_steps, 1)
    }

    /// A workspace for up to `max_batch` agents over up to `max_steps` ticks.
    pub fn batch_workspace(&self, max_steps: usize, max_batch: usize) -> RecurrentWorkspace<T> {
        let (hd, n, z) = (self.cfg.hidden, self.cfg.lstm, T::ZERO);
        let s = max_steps * max_batch;
        let s1 = (max_steps + 1) * max_batch;
        RecurrentWorkspace {
            steps: 0,
            batch: 1,
            max_steps,
            max_batch,
            x: vec![z; s * self.cfg.inputs],
            a: (0..=N_DENSE).map(|_| vec![z; s * hd]).collect(),
            gates: vec![z; s * 4 * n],
            c: vec![z; s1 * n],
            h: vec![z; s1 * n],
            tanh_c: vec![z; s * n],
            policy: vec![z; s * self.cfg.policy_outputs()],
            value: vec![z; s],
            aux: vec![z; s * self.cfg.aux],
            dh: vec![z; s * n],
            dz: vec![z; s * 4 * n],
            d1: vec![z; s * hd],
            d2: vec![z; s * hd],
            d_a0: vec![z; s * hd],
            dh_next: vec![z; max_batch * n],
            dc_next: vec![z; max_batch * n],
        }
    }

    /// Runs `steps` ticks of one agent: `x` is `[steps, inputs]`, `init` the LSTM state
    /// before the first tick. Keeps everything [`RecurrentNet::backward`] needs in `ws`.
    /// For step-by-step inference call it with `steps = 1` and feed
    /// [`RecurrentWorkspace::final_state`] back.
    pub fn forward<'w>(
        &self,
        x: &[T],
        steps: usize,
        init: &LstmState<T>,
        ws: &'w mut RecurrentWorkspace<T>,
    ) -> RecurrentOutput<'w, T> {
        self.forward_batch(x, steps, core::slice::from_ref(init), ws)
    }

    /// Runs `steps` ticks of `init.len()` agents at once, agent `b` starting from `init[b]`:
    /// `x` is `[steps * batch, inputs]`, time-major (row `t * batch + b`), and so are the
    /// outputs. Every agent's result equals its own [`RecurrentNet::forward`] up to
    /// rounding (the products' summation order depends on the batch). For a robot's legs
    /// acting together call it with `steps = 1` and read the states back with
    /// [`RecurrentWorkspace::final_state_into`].
    pub fn forward_batch<'w>(
        &self,
        x: &[T],
        steps: usize,
        init: &[LstmState<T>],
        ws: &'w mut RecurrentWorkspace<T>,
    ) -> RecurrentOutput<'w, T> {
        let batch = init.len();
        assert!(
            steps <= ws.max_steps && batch <= ws.max_batch && batch > 0,
            "{steps} ticks x {batch} agents > workspace {} x {}",
            ws.max_steps,
            ws.max_batch
        );
        let cfg = &self.cfg;
        let (ni, hd, n) = (cfg.inputs, cfg.hidden, cfg.lstm);
        let rows = steps * batch;
        assert!(x.len() >= rows * ni);
        ws.steps = steps;
        ws.batch = batch;
        ws.x[..rows * ni].copy_from_slice(&x[..rows * ni]);
        // Trunk, batched over time and agents.
        for i in 0..N_DENSE {
            let (n_in, n_out) = self.dense_dims(i);
            let (k, b) = self.dense_layer(i);
            let (lo, hi) = ws.a.split_at_mut(i);
            let input: &[T] = if i == 0 {
                &ws.x[..rows * ni]
            } else {
                &lo[i - 1][..rows * n_in]
            };
            // dense5 reads r = a[6], not a[4].
            let (y0, y_rest) = hi.split_at_mut(1);
            let input = if i == 5 {
                &y_rest[0][..rows * hd]
            } else {
                input
            };
            let y = &mut y0[0][..rows * n_out];
            dense_forward(input, k, b, y, rows, n_in, n_out);
            activate(DENSE_ACTS[i], y);
            if i == 4 {
                // r = relu(a4 + a0), stored in a[6].
                let (a4, rest) = hi.split_at_mut(2);
                let r = &mut rest[0][..rows * hd];
                r.copy_from_slice(&a4[0][..rows * hd]);
                for (rv, &a0) in r.iter_mut().zip(&lo[0][..rows * hd]) {
                    *rv = (*rv + a0).max(T::ZERO);
                }
            }
        }
        // LSTM: input projection for all rows, then the recurrence.
        let n4 = 4 * n;
        let kx = &self.params[self.lstm_k..self.lstm_k + hd * n4];
        let kh = &self.params[self.lstm_k + hd * n4..self.lstm_k + (hd + n) * n4];
        let lb = &self.params[self.lstm_b..self.lstm_b + n4];
        dense_forward(
            &ws.a[5][..rows * hd],
            kx,
            lb,
            &mut ws.gates[..rows * n4],
            rows,
            hd,
            n4,
        );
        for (b, s0) in init.iter().enumerate() {
            assert!(
                s0.h.len() == n && s0.c.len() == n,
                "LSTM state of width {n}"
            );
            ws.h[b * n..(b + 1) * n].copy_from_slice(&s0.h);
            ws.c[b * n..(b + 1) * n].copy_from_slice(&s0.c);
        }
        let bn = batch * n;
        for t in 0..steps {
            let g = &mut ws.gates[t * batch * n4..(t + 1) * batch * n4];
            matmul_acc(&ws.h[t * bn..(t + 1) * bn], kh, g, batch, n, n4);
            let (c_prev, c_next) = ws.c[t * bn..(t + 2) * bn].split_at_mut(bn);
            let h_next = &mut ws.h[(t + 1) * bn..(t + 2) * bn];
            let tc = &mut ws.tanh_c[t * bn..(t + 1) * bn];
            for ((((g, c_prev), c_next), h_next), tc) in g
                .chunks_exact_mut(n4)
                .zip(c_prev.chunks_exact(n))
                .zip(c_next.chunks_exact_mut(n))
                .zip(h_next.chunks_exact_mut(n))
                .zip(tc.chunks_exact_mut(n))
            {
                // Simple passes (each vectorises): the gates' activations in place, then
                // c = σ(f) c_prev + σ(i) tanh(g), h = σ(o) tanh(c).
                let (gi, rest) = g.split_at_mut(n);
                let (gg, rest) = rest.split_at_mut(n);
                let (gf, go) = rest.split_at_mut(n);
                for gate in [&mut *gi, &mut *gf, &mut *go] {
                    gate.iter_mut().for_each(|v| *v = sigmoid(*v));
                }
                for v in gg.iter_mut() {
                    *v = tanh_exp(*v);
                }
                for ((((c, &cp), &i_), &g_), &f_) in
                    c_next.iter_mut().zip(c_prev).zip(&*gi).zip(&*gg).zip(&*gf)
                {
                    *c = f_ * cp + i_ * g_;
                }
                for (((h, th), &c), &o_) in
                    h_next.iter_mut().zip(tc.iter_mut()).zip(&*c_next).zip(&*go)
                {
                    *th = tanh_exp(c);
                    *h = o_ * *th;
                }
            }
        }
        // Heads, batched over all rows, reading h[1..=steps].
        let hs = &ws.h[bn..(steps + 1) * bn];
        let outs: [&mut [T]; 3] = [&mut ws.policy, &mut ws.value, &mut ws.aux];
        let sizes = [cfg.policy_outputs(), 1, cfg.aux];
        for ((&(k, b), out), &m) in self.heads.iter().zip(outs).zip(&sizes) {
            if m > 0 {
                let kk = &self.params[k..k + n * m];
                let bb = &self.params[b..b + m];
                dense_forward(hs, kk, bb, &mut out[..rows * m], rows, n, m);
            }
        }
        ws.output()
    }

    /// Backward pass of the last forward (backprop through time over the whole sequence,
    /// every agent of the batch).
    ///
    /// `d_policy` `[rows, Σheads]`, `d_value` `[rows]`, `d_aux` `[rows, aux]` (rows =
    /// steps × batch, time-major as the outputs) are the gradients of the loss w.r.t. the
    /// head outputs (logits / value). ADDS dL/dθ, summed over the agents, into `grads`.
    /// `truncate = Some(k)` cuts the gradient flowing through the recurrent state at every
    /// k-th tick boundary (truncated BPTT in chunks of k ticks; the forward pass is
    /// unchanged); `None` backpropagates through the whole sequence.
    pub fn backward(
        &self,
        ws: &mut RecurrentWorkspace<T>,
        d_policy: &[T],
        d_value: &[T],
        d_aux: &[T],
        grads: &mut [T],
        truncate: Option<usize>,
    ) {
        assert_eq!(
            grads.len(),
            self.layout.len(),
            "gradient buffer has the wrong length"
        );
        let cfg = &self.cfg;
        let (ni, hd, n) = (cfg.inputs, cfg.hidden, cfg.lstm);
        let n4 = 4 * n;
        let (s, nb) = (ws.steps, ws.batch);
        let rows = s * nb;
        let bn = nb * n;
        let z = T::ZERO;
        // Heads -> dh[row] (gradient w.r.t. h_{t+1} of each agent from the heads).
        ws.dh[..rows * n].iter_mut().for_each(|v| *v = z);
        let sizes = [cfg.policy_outputs(), 1, cfg.aux];
        let douts = [d_policy, d_value, d_aux];
        for ((&(k, b), dout), &m) in self.heads.iter().zip(douts).zip(&sizes) {
            if m == 0 {
                continue;
            }
            assert!(dout.len() >= rows * m, "head gradient too short");
            let (gk, gb) = grads.split_at_mut(b);
            dense_backward(
                &ws.h[bn..(s + 1) * bn],
                &self.params[k..k + n * m],
                &dout[..rows * m],
                &mut gk[k..k + n * m],
                Some(&mut gb[..m]),
                Some(&mut ws.dh[..rows * n]),
                rows,
                n,
                m,
            );
        }
        // LSTM, backward through time; dh_next/dc_next hold one row per agent.
        let kh_off = self.lstm_k + hd * n4;
        let kh = &self.params[kh_off..kh_off + n * n4];
        ws.dh_next[..bn].iter_mut().for_each(|v| *v = z);
        ws.dc_next[..bn].iter_mut().for_each(|v| *v = z);
        for t in (0..s).rev() {
            let span = t * nb..(t + 1) * nb;
            let g = &ws.gates[span.start * n4..span.end * n4];
            let c_prev = &ws.c[t * bn..(t + 1) * bn];
            let tc = &ws.tanh_c[t * bn..(t + 1) * bn];
            let dht = &ws.dh[t * bn..(t + 1) * bn];
            let dz = &mut ws.dz[span.start * n4..span.end * n4];
            for (((((g, c_prev), tc), dht), dz), (dh_next, dc_next)) in g
                .chunks_exact(n4)
                .zip(c_prev.chunks_exact(n))
                .zip(tc.chunks_exact(n))
                .zip(dht.chunks_exact(n))
                .zip(dz.chunks_exact_mut(n4))
                .zip(
                    ws.dh_next[..bn]
                        .chunks_exact(n)
                        .zip(ws.dc_next[..bn].chunks_exact_mut(n)),
                )
            {
                let (gi, rest) = g.split_at(n);
                let (gg, rest) = rest.split_at(n);
                let (gf, go) = rest.split_at(n);
                let (dzi, rest) = dz.split_at_mut(n);
                let (dzg, rest) = rest.split_at_mut(n);
                let (dzf, dzo) = rest.split_at_mut(n);
                for j in 0..n {
                    let dh = dht[j] + dh_next[j];
                    let (i_, g_, f_, o_) = (gi[j], gg[j], gf[j], go[j]);
                    let th = tc[j];
                    let dc = dc_next[j] + dh * o_ * (T::ONE - th * th);
                    dzo[j] = dh * th * o_ * (T::ONE - o_);
                    dzi[j] = dc * g_ * i_ * (T::ONE - i_);
                    dzg[j] = dc * i_ * (T::ONE - g_ * g_);
                    dzf[j] = dc * c_prev[j] * f_ * (T::ONE - f_);
                    dc_next[j] = dc * f_;
                }
            }
            let cut = truncate.is_some_and(|k| k > 0 && t % k == 0);
            if cut || t == 0 {
                ws.dh_next[..bn].iter_mut().for_each(|v| *v = z);
                ws.dc_next[..bn].iter_mut().for_each(|v| *v = z);
            } else {
                // dh_{t} = dz_t Kh^T, one row per agent.
                let dz = &ws.dz[span.start * n4..span.end * n4];
                matmul(
                    nb,
                    n4,
                    n,
                    dz,
                    Op::Plain,
                    kh,
                    Op::Transposed,
                    &mut ws.dh_next[..bn],
                    false,
                );
            }
        }
        // LSTM parameter gradients: dKx = r5^T dz, dKh = h_prev^T dz, db = Σ dz; and d a5.
        {
            let (gk, gb) = grads.split_at_mut(self.lstm_b);
            let (gkx, gkh) = gk[self.lstm_k..].split_at_mut(hd * n4);
            let d_a5 = &mut ws.d1[..rows * hd];
            d_a5.iter_mut().for_each(|v| *v = z);
            dense_backward(
                &ws.a[5][..rows * hd],
                &self.params[self.lstm_k..self.lstm_k + hd * n4],
                &ws.dz[..rows * n4],
                gkx,
                Some(&mut gb[..n4]),
                Some(d_a5),
                rows,
                hd,
                n4,
            );
            dense_backward(
                &ws.h[..rows * n],
                kh,
                &ws.dz[..rows * n4],
                &mut gkh[..n * n4],
                None,
                None,
                rows,
                n,
                n4,
            );
        }
        // Trunk, backward. ws.d1 holds dL/d a5 (post-activation).
        let RecurrentWorkspace {
            x, a, d1, d2, d_a0, ..
        } = ws;
        let mut cur = &mut d1[..rows * hd];
        let mut nxt = &mut d2[..rows * hd];
        for i in (0..N_DENSE).rev() {
            let (n_in, n_out) = self.dense_dims(i);
            let y = &a[i][..rows * n_out];
            if i == 4 {
                // cur = dL/d r (post-relu residual sum): through the relu, then to a4 and a0.
                activate_backward(LayerActivation::Relu, &a[6][..rows * hd], cur);
                d_a0[..rows * hd].copy_from_slice(cur);
            } else {
                activate_backward(DENSE_ACTS[i], y, cur);
            }
            let (ko, bo) = self.dense[i];
            let (gk, gb) = grads.split_at_mut(bo);
            let input: &[T] = match i {
                0 => &x[..rows * ni],
                5 => &a[6][..rows * hd],
                _ => &a[i - 1][..rows * hd],
            };
            // The first layer's input gradient is not needed.
            let dx = if i == 0 {
                None
            } else {
                nxt.iter_mut().for_each(|v| *v = z);
                Some(&mut *nxt)
            };
            dense_backward(
                input,
                &self.params[ko..ko + n_in * n_out],
                cur,
                &mut gk[ko..ko + n_in * n_out],
                Some(&mut gb[..n_out]),
                dx,
                rows,
                n_in,
                n_out,
            );
            if i == 1 {
                // nxt = dL/d a0 from the main path; add the residual path.
                for (v, &r) in nxt.iter_mut().zip(&d_a0[..rows * hd]) {
                    *v += r;
                }
            }
            if i > 0 {
                core::mem::swap(&mut cur, &mut nxt);
            }
        }
    }
}

super::params::impl_parameterized!(RecurrentNet);

#[cfg(test)]
mod tests {
    use super::*;

    /// Three agents with their own inputs and initial states, run as one batch, give each
    /// agent's own outputs, final state and (summed) gradient.
    #[test]
    fn a_batch_of_agents_equals_the_agents_one_by_one() {
        let mut rng = SplitMix64::new(11);
        let net: RecurrentNet<f64> = RecurrentNet::new(
            RecurrentConfig {
                inputs: 7,
                hidden: 16,
                lstm: 12,
                policy_heads: vec![3],
                aux: 2,
            },
            &mut rng,
        );
        let (steps, nb, ni, n) = (5, 3, 7, 12);
        let inits: Vec<LstmState<f64>> = (0..nb)
            .map(|_| LstmState {
                h: (0..n).map(|_| rng.uniform(-0.5, 0.5)).collect(),
                c: (0..n).map(|_| rng.uniform(-0.5, 0.5)).collect(),
            })
            .collect();
        // Per agent, time-major within the agent.
        let xs: Vec<Vec<f64>> = (0..nb)
            .map(|_| (0..steps * ni).map(|_| rng.uniform(-1.0, 1.0)).collect())
            .collect();
        let dps: Vec<Vec<f64>> = (0..nb)
            .map(|_| (0..steps * 3).map(|_| rng.uniform(-1.0, 1.0)).collect())
            .collect();
        let dvs: Vec<Vec<f64>> = (0..nb)
            .map(|_| (0..steps).map(|_| rng.uniform(-1.0, 1.0)).collect())
            .collect();
        let das: Vec<Vec<f64>> = (0..nb)
            .map(|_| (0..steps * 2).map(|_| rng.uniform(-1.0, 1.0)).collect())
            .collect();
        // One by one.
        let mut ws1 = net.workspace(steps);
        let mut g1 = vec![0.0; net.layout.len()];
        let mut outs = vec![];
        let mut finals = vec![];
        for b in 0..nb {
            let o = net.forward(&xs[b], steps, &inits[b], &mut ws1);
            outs.push((
                o.policy_logits.to_vec(),
                o.value.to_vec(),
                o.aux_logits.to_vec(),
            ));
            finals.push(ws1.final_state());
            net.backward(&mut ws1, &dps[b], &dvs[b], &das[b], &mut g1, Some(2));
        }
        // As one batch: interleave to time-major rows t * nb + b.
        let inter = |v: &[Vec<f64>], w: usize| -> Vec<f64> {
            let mut out = vec![];
            for t in 0..steps {
                for vb in v {
                    out.extend_from_slice(&vb[t * w..(t + 1) * w]);
                }
            }
            out
        };
        let mut wsb = net.batch_workspace(steps, nb);
        let o = net.forward_batch(&inter(&xs, ni), steps, &inits, &mut wsb);
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * (1.0 + b.abs());
        for t in 0..steps {
            for (b, want) in outs.iter().enumerate() {
                let r = t * nb + b;
                for j in 0..3 {
                    assert!(close(o.policy_logits[r * 3 + j], want.0[t * 3 + j]));
                }
                assert!(close(o.value[r], want.1[t]));
                for j in 0..2 {
                    assert!(close(o.aux_logits[r * 2 + j], want.2[t * 2 + j]));
                }
            }
        }
        let mut st = LstmState::zeros(n);
        for (b, want) in finals.iter().enumerate() {
            wsb.final_state_into(b, &mut st);
            for (x, y) in st.h.iter().chain(&st.c).zip(want.h.iter().chain(&want.c)) {
                assert!(close(*x, *y));
            }
        }
        let mut gb = vec![0.0; net.layout.len()];
        net.backward(
            &mut wsb,
            &inter(&dps, 3),
            &inter(&dvs, 1),
            &inter(&das, 2),
            &mut gb,
            Some(2),
        );
        for (x, y) in gb.iter().zip(&g1) {
            assert!((x - y).abs() <= 1e-10 * (1.0 + y.abs()), "{x} vs {y}");
        }
    }
}
