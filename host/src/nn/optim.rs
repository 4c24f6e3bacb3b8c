//! Optimizers (Adam, Nadam) and global-norm gradient clipping on flat parameter vectors.

use super::Float;

/// Adam, or with `nesterov` the Nadam variant, exactly as TensorFlow's `ApplyAdam` kernel
/// computes them (`tf.train.AdamOptimizer`, and `tf.contrib.opt.NadamOptimizer` which the
/// authors' hexapod code uses):
///
/// ```text
/// t += 1;  lr_t = lr · sqrt(1 − β2^t) / (1 − β1^t)
/// m = β1 m + (1 − β1) g;   v = β2 v + (1 − β2) g²
/// Adam:  θ −= lr_t · m / (sqrt(v) + ε)
/// Nadam: θ −= lr_t · (β1 m + (1 − β1) g) / (sqrt(v) + ε)
/// ```
///
/// The state (`m`, `v`, `t`) is public so checkpoints can save and restore it exactly.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam<T: Float = f32> {
    /// Learning rate.
    pub lr: T,
    /// First-moment decay.
    pub beta1: T,
    /// Second-moment decay.
    pub beta2: T,
    /// Denominator epsilon.
    pub eps: T,
    /// Use the Nesterov (Nadam) update.
    pub nesterov: bool,
    /// First moments.
    pub m: Vec<T>,
    /// Second moments.
    pub v: Vec<T>,
    /// Steps taken.
    pub t: u64,
}

impl<T: Float> Adam<T> {
    /// Adam for `n` parameters with TensorFlow's defaults (β1 0.9, β2 0.999, ε 1e-8).
    pub fn new(n: usize, lr: f64) -> Self {
        Self {
            lr: T::from_f64(lr),
            beta1: T::from_f64(0.9),
            beta2: T::from_f64(0.999),
            eps: T::from_f64(1e-8),
            nesterov: false,
            m: vec![T::ZERO; n],
            v: vec![T::ZERO; n],
            t: 0,
        }
    }

    /// Nadam for `n` parameters (same defaults).
    pub fn nadam(n: usize, lr: f64) -> Self {
        Self {
            nesterov: true,
            ..Self::new(n, lr)
        }
    }

    /// One update of `params` with `grads` (same length as the optimizer state).
    pub fn step(&mut self, params: &mut [T], grads: &[T]) {
        assert!(
            params.len() == self.m.len() && grads.len() == self.m.len(),
            "length mismatch"
        );
        self.t += 1;
        let t = self.t.min(i32::MAX as u64) as i32;
        let (b1, b2) = (self.beta1, self.beta2);
        let lr_t = self.lr * (T::ONE - b2.powi(t)).sqrt() / (T::ONE - b1.powi(t));
        let (c1, c2) = (T::ONE - b1, T::ONE - b2);
        let eps = self.eps;
        let nesterov = self.nesterov;
        for (((p, &g), m), v) in params
            .iter_mut()
            .zip(grads)
            .zip(&mut self.m)
            .zip(&mut self.v)
        {
            *m = b1 * *m + c1 * g;
            *v = b2 * *v + c2 * g * g;
            flush_denormal(m);
            flush_denormal(v);
            let num = if nesterov { b1 * *m + c1 * g } else { *m };
            *p -= lr_t * num / (v.sqrt() + eps);
        }
    }
}

/// On x86_64 the MXCSR FTZ/DAZ bits ([`super::enable_flush_to_zero`]) make denormals free;
/// elsewhere the decaying moments are flushed explicitly so they never become denormal
/// (denormal arithmetic is 10-100x slower on many CPUs).
#[inline(always)]
fn flush_denormal<T: Float>(x: &mut T) {
    #[cfg(not(target_arch = "x86_64"))]
    if x.abs() < T::MIN_POSITIVE {
        *x = T::ZERO;
    }
    #[cfg(target_arch = "x86_64")]
    let _ = x;
}

/// Global L2 norm of a gradient vector (accumulated in f64 so the result does not depend on
/// the vector's length in any surprising way).
pub(crate) fn global_norm<T: Float>(grads: &[T]) -> f64 {
    grads
        .iter()
        .map(|g| g.to_f64() * g.to_f64())
        .sum::<f64>()
        .sqrt()
}

/// `tf.clip_by_global_norm` on one or more gradient vectors: if their joint L2 norm exceeds
/// `max_norm`, scales all of them by `max_norm / norm`. Returns the norm before clipping
/// (a non-finite norm leaves the gradients untouched, so the caller can skip the update).
pub fn clip_global_norm<T: Float>(grads: &mut [&mut [T]], max_norm: f64) -> f64 {
    let norm = grads
        .iter()
        .map(|g| global_norm(g).powi(2))
        .sum::<f64>()
        .sqrt();
    if norm.is_finite() && norm > max_norm {
        let s = T::from_f64(max_norm / norm);
        for g in grads.iter_mut() {
            g.iter_mut().for_each(|v| *v *= s);
        }
    }
    norm
}
