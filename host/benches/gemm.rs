//! The matrix products of the paper's networks, three ways side by side in one run: the
//! hand-written loops ganglion used before (below, compiled for the baseline x86-64
//! target: SSE2, no FMA), `matrixmultiply` (bluss; packs panels, picks AVX2/FMA kernels at
//! run time; already in the tree through nalgebra) and `gemm` (the crate candle and faer use;
//! one thread). Prints µs per product and GFLOP/s; the best of 7 batches.
//!
//! Shapes (`m x k x n`, `C[m,n] += A[m,k] B[k,n]`): the hexapod network on a 129-step
//! window (the trunk's 128x128 layers, the LSTM's input projection 128x512, and the two
//! backward products: weights `x^T dy` and inputs `dy K^T`), the LSTM's recurrent product
//! for one sequence (m = 1) and for the six legs at once (m = 6), the acting trunk for six
//! legs, and the snake critic (89 x 64 x 64).
//!
//! Run: `cargo bench -p ganglion-host --bench gemm`.
// A bench binary: no public API to document.
#![allow(missing_docs)]
// The two crates' entry points are raw-pointer FFI-style functions.
#![allow(unsafe_code)]

use former::{dense_forward, dot, matmul_acc, weight_grad};
use ganglion_host::nn::SplitMix64;
use std::hint::black_box;
use std::time::Instant;

/// How `A` is stored: row-major `[m, k]`, or the transpose of a row-major `[k, m]` (the
/// weight gradient's `x^T`).
#[derive(Clone, Copy, PartialEq)]
enum Lhs {
    Plain,
    Transposed,
}

/// How `B` is stored: row-major `[k, n]`, or the transpose of a row-major `[n, k]` (the
/// input gradient's `K^T`).
#[derive(Clone, Copy, PartialEq)]
enum Rhs {
    Plain,
    Transposed,
}

struct Case {
    name: &'static str,
    m: usize,
    k: usize,
    n: usize,
    lhs: Lhs,
    rhs: Rhs,
}

fn best_us(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut best = f64::INFINITY;
    for _ in 0..7 {
        let t = Instant::now();
        for _ in 0..reps {
            f();
        }
        best = best.min(t.elapsed().as_secs_f64() * 1e6 / reps as f64);
    }
    best
}

/// The loops `ganglion_host::nn::layers` used before it moved to `gemm` (f32 only), kept
/// here as the baseline of the comparison.
mod former {
    /// Dot product with eight independent accumulators (lets the compiler use SIMD despite
    /// floating-point non-associativity; the summation order is fixed, so results are
    /// deterministic).
    #[inline]
    pub fn dot(a: &[f32], b: &[f32]) -> f32 {
        let n = a.len().min(b.len());
        let (a, b) = (&a[..n], &b[..n]);
        let mut acc = [0.0f32; 8];
        let ca = a.chunks_exact(8);
        let cb = b.chunks_exact(8);
        let (ra, rb) = (ca.remainder(), cb.remainder());
        for (x, y) in ca.zip(cb) {
            for k in 0..8 {
                acc[k] += x[k] * y[k];
            }
        }
        let mut s =
            ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
        for (x, y) in ra.iter().zip(rb) {
            s += *x * *y;
        }
        s
    }

    /// y += a * x.
    #[inline]
    pub fn axpy(a: f32, x: &[f32], y: &mut [f32]) {
        for (yv, xv) in y.iter_mut().zip(x) {
            *yv += a * *xv;
        }
    }

    /// Dense forward for `batch` rows: `y[b] = x[b] K + bias` (overwrites `y`).
    ///
    /// `x`: `[batch, n_in]`, `k`: `[n_in, n_out]`, `bias`: `[n_out]`, `y`: `[batch, n_out]`.
    pub fn dense_forward(
        x: &[f32],
        k: &[f32],
        bias: &[f32],
        y: &mut [f32],
        batch: usize,
        n_in: usize,
        n_out: usize,
    ) {
        for yr in y.chunks_exact_mut(n_out).take(batch) {
            yr.copy_from_slice(bias);
        }
        matmul_acc(x, k, y, batch, n_in, n_out);
    }

    /// `y[b] += x[b] K` without bias (the LSTM's recurrent half).
    pub fn matmul_acc(
        x: &[f32],
        k: &[f32],
        y: &mut [f32],
        batch: usize,
        n_in: usize,
        n_out: usize,
    ) {
        for (xr, yr) in x
            .chunks_exact(n_in)
            .zip(y.chunks_exact_mut(n_out))
            .take(batch)
        {
            for (&xi, kr) in xr.iter().zip(k.chunks_exact(n_out)) {
                if xi != 0.0f32 {
                    axpy(xi, kr, yr);
                }
            }
        }
    }

    /// The weight gradient of the former dense backward: ADDS `x^T dy` into `dk`.
    pub fn weight_grad(
        x: &[f32],
        dy: &[f32],
        dk: &mut [f32],
        batch: usize,
        n_in: usize,
        n_out: usize,
    ) {
        for (xr, dyr) in x.chunks_exact(n_in).zip(dy.chunks_exact(n_out)).take(batch) {
            for (&xi, dkr) in xr.iter().zip(dk.chunks_exact_mut(n_out)) {
                if xi != 0.0f32 {
                    axpy(xi, dyr, dkr);
                }
            }
        }
    }
}

fn main() {
    use Lhs::{Plain as A, Transposed as At};
    use Rhs::{Plain as B, Transposed as Bt};
    #[rustfmt::skip]
    let cases = [
        ("trunk layer fwd", 129, 128, 128, A, B),
        ("lstm input proj fwd", 129, 128, 512, A, B),
        ("lstm dW = x^T dz", 128, 129, 512, At, B),
        ("lstm dx = dz K^T", 129, 512, 128, A, Bt),
        ("trunk dW = x^T dy", 128, 129, 128, At, B),
        ("hexapod dense0 fwd", 129, 7, 128, A, B),
        ("policy head fwd", 129, 128, 3, A, B),
        ("value head dx", 129, 1, 128, A, Bt),
        ("recurrent, 1 seq", 1, 128, 512, A, B),
        ("lstm dh = dz Kh^T", 1, 512, 128, A, Bt),
        ("recurrent, 6 legs", 6, 128, 512, A, B),
        ("acting trunk 6 legs", 6, 128, 128, A, B),
        ("acting dense0 6 legs", 6, 7, 128, A, B),
        ("snake critic fwd", 89, 64, 64, A, B),
        ("snake actor 7->9", 89, 7, 9, A, B),
        ("snake actor fwd", 89, 9, 9, A, B),
        ("snake actor dW", 9, 89, 9, At, B),
        ("snake actor dx", 89, 9, 9, A, Bt),
        ("paper critic 7->1", 89, 7, 1, A, B),
        ("paper critic 1->1", 89, 1, 1, A, B),
        ("paper critic dW 7x1", 7, 89, 1, At, B),
        ("paper critic dx 1->7", 89, 1, 7, A, Bt),
    ]
    .map(|(name, m, k, n, lhs, rhs)| Case { name, m, k, n, lhs, rhs });
    println!("C[m,n] += A[m,k] B[k,n], f32, one thread; µs per product (GFLOP/s)");
    println!(
        "{:<22} {:>5} {:>5} {:>5} | {:>17} | {:>17} | {:>17}",
        "product", "m", "k", "n", "hand loops", "matrixmultiply", "gemm 0.19 (used)"
    );
    let mut rng = SplitMix64::new(7);
    for c in &cases {
        let (m, k, n) = (c.m, c.k, c.n);
        let a: Vec<f32> = (0..m * k).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        let b: Vec<f32> = (0..k * n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        let bias = vec![0.0f32; n];
        let mut out = vec![0.0f32; m * n];
        let flops = 2.0 * (m * k * n) as f64;
        let reps = (2e8 / flops).clamp(20.0, 20000.0) as usize;
        // Strides (row, column) of A and B as stored.
        let (rsa, csa) = match c.lhs {
            Lhs::Plain => (k as isize, 1),
            Lhs::Transposed => (1, m as isize),
        };
        let (rsb, csb) = match c.rhs {
            Rhs::Plain => (n as isize, 1),
            Rhs::Transposed => (1, k as isize),
        };
        let hand = best_us(reps, || match (c.lhs, c.rhs) {
            (Lhs::Plain, Rhs::Plain) if m == 1 || m == 6 => {
                matmul_acc(&a, &b, &mut out, m, k, n);
            }
            (Lhs::Plain, Rhs::Plain) => dense_forward(&a, &b, &bias, &mut out, m, k, n),
            // dW = x^T dy: x is `[k, m]` here (batch k), dy `[k, n]`.
            (Lhs::Transposed, Rhs::Plain) => weight_grad(&a, &b, &mut out, k, m, n),
            // dx = dy K^T: dy `[m, k]`, K `[n, k]` (the layer's `[n_in, n_out]`).
            (Lhs::Plain, Rhs::Transposed) => {
                for (dxr, dyr) in out.chunks_exact_mut(n).zip(a.chunks_exact(k)) {
                    for (d, kr) in dxr.iter_mut().zip(b.chunks_exact(k)) {
                        *d += dot(kr, dyr);
                    }
                }
            }
            (Lhs::Transposed, Rhs::Transposed) => unreachable!(),
        });
        black_box(&out);
        let mm = best_us(reps, || {
            // SAFETY: the pointers cover m*k, k*n and m*n elements with the given strides,
            // and `out` does not alias `a` or `b`.
            unsafe {
                matrixmultiply::sgemm(
                    m,
                    k,
                    n,
                    1.0,
                    a.as_ptr(),
                    rsa,
                    csa,
                    b.as_ptr(),
                    rsb,
                    csb,
                    1.0,
                    out.as_mut_ptr(),
                    n as isize,
                    1,
                )
            }
        });
        black_box(&out);
        let gm = best_us(reps, || {
            // SAFETY: as above; `gemm` reads `out` (read_dst) and writes it.
            unsafe {
                gemm::gemm(
                    m,
                    n,
                    k,
                    out.as_mut_ptr(),
                    1,
                    n as isize,
                    true,
                    a.as_ptr(),
                    csa,
                    rsa,
                    b.as_ptr(),
                    csb,
                    rsb,
                    1.0,
                    1.0,
                    false,
                    false,
                    false,
                    gemm::Parallelism::None,
                )
            }
        });
        black_box(&out);
        let g = |us: f64| flops / us / 1e3;
        println!(
            "{:<22} {:>5} {:>5} {:>5} | {:>8.2} ({:>5.1}) | {:>8.2} ({:>5.1}) | {:>8.2} ({:>5.1})",
            c.name,
            m,
            k,
            n,
            hand,
            g(hand),
            mm,
            g(mm),
            gm,
            g(gm)
        );
    }
}
