//! Multi-layer perceptrons: the snake actor and critics.

use super::layers::{activate, activate_backward, dense_backward, dense_forward, LayerActivation};
use super::params::{glorot_uniform, Layout, SplitMix64};
use super::Float;

/// A chain of dense layers, each followed by an activation.
///
/// Parameters: `{prefix}.dense{i}.kernel` `[in, out]` and `{prefix}.dense{i}.bias` `[out]`,
/// for i = 0 (input side) upwards.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp<T: Float = f32> {
    sizes: Vec<usize>,
    acts: Vec<LayerActivation>,
    layout: Layout,
    /// Flat parameters (see [`Mlp::layout`]).
    pub params: Vec<T>,
    offs: Vec<(usize, usize)>,
}

/// Preallocated activations and deltas for [`Mlp::forward`] / [`Mlp::backward`].
#[derive(Clone, Debug)]
pub struct MlpWorkspace<T: Float = f32> {
    /// acts[0] = input copy, acts[i + 1] = output of layer i.
    acts: Vec<Vec<T>>,
    d_a: Vec<T>,
    d_b: Vec<T>,
    batch: usize,
    max_batch: usize,
}

impl<T: Float> MlpWorkspace<T> {
    /// Rows of the last forward pass.
    pub fn batch(&self) -> usize {
        self.batch
    }
    /// The output of the last forward pass (`[batch, out]`).
    pub fn output(&self) -> &[T] {
        let last = self.acts.last().map(|v| v.as_slice()).unwrap_or(&[]);
        let n = last.len().checked_div(self.max_batch).unwrap_or(0);
        &last[..self.batch * n]
    }
}

impl<T: Float> Mlp<T> {
    /// A network with layer widths `sizes` (`sizes[0]` = inputs) and one activation per
    /// layer (`acts.len() == sizes.len() - 1`), Glorot-uniform kernels and zero biases.
    pub fn new(
        prefix: &str,
        sizes: &[usize],
        acts: &[LayerActivation],
        rng: &mut SplitMix64,
    ) -> Self {
        assert!(
            sizes.len() >= 2 && acts.len() == sizes.len() - 1,
            "one activation per layer"
        );
        let mut layout = Layout::new();
        let mut offs = Vec::new();
        for (i, w) in sizes.windows(2).enumerate() {
            let k = layout.push(format!("{prefix}.dense{i}.kernel"), &[w[0], w[1]]);
            let b = layout.push(format!("{prefix}.dense{i}.bias"), &[w[1]]);
            offs.push((k, b));
        }
        let mut params = vec![T::ZERO; layout.len()];
        for (w, &(k, _)) in sizes.windows(2).zip(&offs) {
            glorot_uniform(&mut params[k..k + w[0] * w[1]], w[0], w[1], rng);
        }
        Self {
            sizes: sizes.to_vec(),
            acts: acts.to_vec(),
            layout,
            params,
            offs,
        }
    }

    /// The paper's snake actor: 7 -> 9 -> 9 -> 9 (ReLU6) -> 9 logits (softmax in the loss).
    /// Tensor `actor.dense0` is the authors' `layer4`, then `layer3`, `layer2`, `ap`.
    pub fn snake_actor(rng: &mut SplitMix64) -> Self {
        use LayerActivation::*;
        Self::new(
            "actor",
            &[7, 9, 9, 9, 9],
            &[Relu6, Relu6, Relu6, Identity],
            rng,
        )
    }

    /// The authors' critic: 7 -> 1 -> 1 -> 1 -> 1 with ReLU6 on every layer, output included.
    ///
    /// Kept for the `paper-snake` preset only. It cannot learn: V is clamped to [0, 6] (the
    /// returns of the tanh reward can be negative), and a chain of width-1 ReLU6 layers dies
    /// as soon as one unit's pre-activation is negative on all inputs: every gradient below
    /// it is then exactly 0. The authors' trained critic outputs 0 on every logged state.
    pub fn paper_snake_critic(rng: &mut SplitMix64) -> Self {
        use LayerActivation::*;
        Self::new(
            "critic",
            &[7, 1, 1, 1, 1],
            &[Relu6, Relu6, Relu6, Relu6],
            rng,
        )
    }

    /// Our default snake critic: 7 -> 64 -> 64 (ReLU) -> 1 linear, which can represent
    /// negative returns and has no single-unit bottleneck that can die.
    pub fn snake_critic(rng: &mut SplitMix64) -> Self {
        use LayerActivation::*;
        Self::new("critic", &[7, 64, 64, 1], &[Relu, Relu, Identity], rng)
    }

    /// Layer widths, inputs first.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }
    /// LayerActivation of each layer.
    pub fn activations(&self) -> &[LayerActivation] {
        &self.acts
    }
    /// Number of inputs.
    pub fn inputs(&self) -> usize {
        self.sizes[0]
    }
    /// Number of outputs.
    pub fn outputs(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }
    /// Kernel `[in, out]` and bias of layer `i`.
    pub fn layer(&self, i: usize) -> (&[T], &[T]) {
        let (k, b) = self.offs[i];
        let (n_in, n_out) = (self.sizes[i], self.sizes[i + 1]);
        (
            &self.params[k..k + n_in * n_out],
            &self.params[b..b + n_out],
        )
    }

    /// A workspace for batches of up to `max_batch` rows.
    pub fn workspace(&self, max_batch: usize) -> MlpWorkspace<T> {
        let widest = self.sizes.iter().copied().max().unwrap_or(0);
        MlpWorkspace {
            acts: self
                .sizes
                .iter()
                .map(|&n| vec![T::ZERO; n * max_batch])
                .collect(),
            d_a: vec![T::ZERO; widest * max_batch],
            d_b: vec![T::ZERO; widest * max_batch],
            batch: 0,
            max_batch,
        }
    }

    /// Forward pass over `batch` rows of `x` (`[batch, inputs]`); returns the output
    /// `[batch, outputs]` (kept in `ws` for [`Mlp::backward`]).
    ///
    /// Panics if `batch` exceeds the workspace's `max_batch`.
    pub fn forward<'w>(&self, x: &[T], batch: usize, ws: &'w mut MlpWorkspace<T>) -> &'w [T] {
        assert!(
            batch <= ws.max_batch,
            "batch {batch} > workspace {}",
            ws.max_batch
        );
        assert!(x.len() >= batch * self.inputs(), "input too short");
        ws.batch = batch;
        let n0 = self.sizes[0];
        ws.acts[0][..batch * n0].copy_from_slice(&x[..batch * n0]);
        for i in 0..self.acts.len() {
            let (n_in, n_out) = (self.sizes[i], self.sizes[i + 1]);
            let (k, b) = self.layer(i);
            let (lo, hi) = ws.acts.split_at_mut(i + 1);
            let y = &mut hi[0][..batch * n_out];
            dense_forward(&lo[i][..batch * n_in], k, b, y, batch, n_in, n_out);
            activate(self.acts[i], y);
        }
        ws.output()
    }

    /// Backward pass of the last forward: `dy` = dL/d(output) (`[batch, outputs]`);
    /// ADDS dL/dθ into `grads` (layout [`Mlp::layout`]) and, if given, dL/dx into `dx`.
    pub fn backward(
        &self,
        ws: &mut MlpWorkspace<T>,
        dy: &[T],
        grads: &mut [T],
        dx: Option<&mut [T]>,
    ) {
        assert_eq!(
            grads.len(),
            self.layout.len(),
            "gradient buffer has the wrong length"
        );
        let batch = ws.batch;
        let nl = self.acts.len();
        let n_last = self.sizes[nl];
        let MlpWorkspace { acts, d_a, d_b, .. } = ws;
        d_a[..batch * n_last].copy_from_slice(&dy[..batch * n_last]);
        let mut dx = dx;
        for i in (0..nl).rev() {
            let (n_in, n_out) = (self.sizes[i], self.sizes[i + 1]);
            let cur = &mut d_a[..batch * n_out];
            activate_backward(self.acts[i], &acts[i + 1][..batch * n_out], cur);
            let (ko, bo) = self.offs[i];
            let (gk, gb) = grads.split_at_mut(bo);
            let gk = &mut gk[ko..ko + n_in * n_out];
            let gb = &mut gb[..n_out];
            let k = &self.params[ko..ko + n_in * n_out];
            let xin = &acts[i][..batch * n_in];
            if i > 0 {
                let nxt = &mut d_b[..batch * n_in];
                nxt.iter_mut().for_each(|v| *v = T::ZERO);
                dense_backward(xin, k, cur, gk, Some(gb), Some(nxt), batch, n_in, n_out);
                core::mem::swap(d_a, d_b);
            } else {
                let dxi = dx.take().map(|d| &mut d[..batch * n_in]);
                dense_backward(xin, k, cur, gk, Some(gb), dxi, batch, n_in, n_out);
            }
        }
    }
}

super::params::impl_parameterized!(Mlp);
