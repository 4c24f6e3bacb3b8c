//! The layer kernels: hand-written loops over contiguous row-major buffers with a batch
//! dimension. Nothing here allocates; callers own the buffers (see the networks'
//! workspaces).
//!
//! Dense kernels are stored `[in, out]` row-major (TensorFlow's layout, and the authors'
//! JSON export). Every product goes through [`super::matmul::matmul`] (the `gemm` crate,
//! chosen by measurement over hand loops and `matrixmultiply`); the element-wise parts
//! (activations, softmax, bias sums) are loops here.
//! Backward functions ADD into their outputs (`dx`, `dw`, `db`), so gradients from several
//! consumers (residual connections, several heads, batches) accumulate without copies.

use super::matmul::{matmul, Op};
use super::Float;

/// Element-wise activation functions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayerActivation {
    /// y = x.
    Identity,
    /// y = max(x, 0).
    Relu,
    /// y = min(max(x, 0), 6) (the authors' snake networks).
    Relu6,
    /// y = 1 / (1 + e^-x).
    Sigmoid,
    /// y = tanh x.
    Tanh,
}

impl LayerActivation {
    /// Short name (used in layer descriptions).
    pub fn name(self) -> &'static str {
        match self {
            LayerActivation::Identity => "identity",
            LayerActivation::Relu => "relu",
            LayerActivation::Relu6 => "relu6",
            LayerActivation::Sigmoid => "sigmoid",
            LayerActivation::Tanh => "tanh",
        }
    }
}

/// Numerically safe logistic function: one e^{-|x|} ∈ (0, 1], no overflow; branch-free
/// (a select), so loops over it vectorise.
#[inline(always)]
pub fn sigmoid<T: Float>(x: T) -> T {
    let e = (-x.abs()).exp_fast();
    let inv = T::ONE / (T::ONE + e);
    if x >= T::ZERO {
        inv
    } else {
        e * inv
    }
}

/// tanh x through one `exp`: `sign(x) (1 - 2 / (e^{2|x|} + 1))`.
///
/// The LSTM cell takes two tanh per unit and tick, and glibc's `tanhf` (through `expm1f`)
/// was 19 % of a hexapod update; `expf` is several times cheaper. The absolute error stays
/// within a few units of the type's epsilon (1.2e-7 in f32), which is what the cell's sums
/// see; the relative error grows only below |x| ~ 1e-3, where the value itself is tiny.
/// Saturates to ±1 without overflow (e^{2|x|} = ∞ gives 1 − 0).
#[inline(always)]
pub fn tanh_exp<T: Float>(x: T) -> T {
    let a = x.abs();
    let t = T::ONE - (T::ONE + T::ONE) / ((a + a).exp_fast() + T::ONE);
    if x < T::ZERO {
        -t
    } else {
        t
    }
}

/// Applies `act` in place.
pub(crate) fn activate<T: Float>(act: LayerActivation, v: &mut [T]) {
    let six = T::from_f64(6.0);
    match act {
        LayerActivation::Identity => {}
        LayerActivation::Relu => v.iter_mut().for_each(|x| *x = x.max(T::ZERO)),
        LayerActivation::Relu6 => v.iter_mut().for_each(|x| *x = x.max(T::ZERO).min(six)),
        LayerActivation::Sigmoid => v.iter_mut().for_each(|x| *x = sigmoid(*x)),
        LayerActivation::Tanh => v.iter_mut().for_each(|x| *x = x.tanh()),
    }
}

/// Turns `d` (gradient w.r.t. the activation's output `y`) into the gradient w.r.t. its
/// input, in place, using only the output (every supported activation's derivative is a
/// function of its output). ReLU/ReLU6 have derivative 0 at their kinks.
pub(crate) fn activate_backward<T: Float>(act: LayerActivation, y: &[T], d: &mut [T]) {
    let six = T::from_f64(6.0);
    match act {
        LayerActivation::Identity => {}
        LayerActivation::Relu => d.iter_mut().zip(y).for_each(|(g, &y)| {
            if y <= T::ZERO {
                *g = T::ZERO
            }
        }),
        LayerActivation::Relu6 => d.iter_mut().zip(y).for_each(|(g, &y)| {
            if y <= T::ZERO || y >= six {
                *g = T::ZERO
            }
        }),
        LayerActivation::Sigmoid => d
            .iter_mut()
            .zip(y)
            .for_each(|(g, &y)| *g *= y * (T::ONE - y)),
        LayerActivation::Tanh => d.iter_mut().zip(y).for_each(|(g, &y)| *g *= T::ONE - y * y),
    }
}

/// Dense forward for `batch` rows: `y[b] = x[b] K + bias` (overwrites `y`).
///
/// `x`: `[batch, n_in]`, `k`: `[n_in, n_out]`, `bias`: `[n_out]`, `y`: `[batch, n_out]`.
pub fn dense_forward<T: Float>(
    x: &[T],
    k: &[T],
    bias: &[T],
    y: &mut [T],
    batch: usize,
    n_in: usize,
    n_out: usize,
) {
    debug_assert!(k.len() == n_in * n_out && bias.len() == n_out);
    for yr in y.chunks_exact_mut(n_out).take(batch) {
        yr.copy_from_slice(bias);
    }
    matmul_acc(x, k, y, batch, n_in, n_out);
}

/// `y[b] += x[b] K` without bias (the LSTM's recurrent half).
pub fn matmul_acc<T: Float>(
    x: &[T],
    k: &[T],
    y: &mut [T],
    batch: usize,
    n_in: usize,
    n_out: usize,
) {
    matmul(batch, n_in, n_out, x, Op::Plain, k, Op::Plain, y, true);
}

/// Dense backward: given `dy = dL/dy` (`[batch, n_out]`), ADDS `x^T dy` into `dk`,
/// `sum_b dy[b]` into `db` (if given) and `dy K^T` into `dx` (if given).
#[allow(clippy::too_many_arguments)]
pub fn dense_backward<T: Float>(
    x: &[T],
    k: &[T],
    dy: &[T],
    dk: &mut [T],
    db: Option<&mut [T]>,
    dx: Option<&mut [T]>,
    batch: usize,
    n_in: usize,
    n_out: usize,
) {
    if batch == 0 {
        return;
    }
    matmul(
        n_in,
        batch,
        n_out,
        x,
        Op::Transposed,
        dy,
        Op::Plain,
        dk,
        true,
    );
    if let Some(db) = db {
        for dyr in dy.chunks_exact(n_out).take(batch) {
            for (b, &g) in db.iter_mut().zip(dyr) {
                *b += g;
            }
        }
    }
    if let Some(dx) = dx {
        matmul(
            batch,
            n_out,
            n_in,
            dy,
            Op::Plain,
            k,
            Op::Transposed,
            dx,
            true,
        );
    }
}

/// Row-wise softmax of `[rows, n]` logits into `p` (max-subtracted, so large logits are safe).
pub(crate) fn softmax_rows<T: Float>(logits: &[T], p: &mut [T], n: usize) {
    for (zr, pr) in logits.chunks_exact(n).zip(p.chunks_exact_mut(n)) {
        softmax(zr, pr);
    }
}

/// Softmax of one row.
pub fn softmax<T: Float>(z: &[T], p: &mut [T]) {
    let m = z
        .iter()
        .fold(z.first().copied().unwrap_or(T::ZERO), |a, &b| a.max(b));
    let mut s = T::ZERO;
    for (pv, &zv) in p.iter_mut().zip(z) {
        *pv = (zv - m).exp();
        s += *pv;
    }
    let inv = T::ONE / s;
    p.iter_mut().for_each(|v| *v *= inv);
}

/// Log-softmax of one row.
pub fn log_softmax<T: Float>(z: &[T], lp: &mut [T]) {
    let m = z
        .iter()
        .fold(z.first().copied().unwrap_or(T::ZERO), |a, &b| a.max(b));
    let s = z.iter().fold(T::ZERO, |s, &v| s + (v - m).exp());
    let lse = m + s.ln();
    for (o, &v) in lp.iter_mut().zip(z) {
        *o = v - lse;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tanh_through_exp_is_within_a_few_epsilon_of_libm() {
        let worst = crate::nn::float::worst_on_grid(-200_000..=200_000, |x| {
            (tanh_exp(x) as f64 - (x as f64).tanh()).abs()
        });
        assert!(worst < 3e-7, "worst absolute error {worst}");
        for x in [1e3f32, -1e3, f32::MAX, f32::MIN] {
            assert_eq!(tanh_exp(x).abs(), 1.0);
        }
        assert_eq!(tanh_exp(0.0f32), 0.0);
        let d = (tanh_exp(0.3f64) - 0.3f64.tanh()).abs();
        assert!(d < 1e-15, "f64: {d}");
    }
}
