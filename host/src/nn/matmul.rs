//! The one matrix product every layer goes through: `C (+)= op(A) op(B)` on row-major
//! slices, computed by the `gemm` crate on one thread.
//!
//! Why `gemm`: measured side by side (`cargo bench -p ganglion-host --bench gemm`), it beats
//! both our former hand-written loops and `matrixmultiply` on every product of the paper's
//! networks, from the 129x128x512 products of a hexapod window (87 against 14-20 GFLOP/s
//! for the loops, which were compiled for baseline x86-64 without FMA) down to the snake
//! actor's 89x9x9 and the one-row recurrent product (4.2 against 6.5 µs): it picks AVX2/FMA
//! (or AVX-512, NEON) kernels at run time and has special paths for thin matrices.
//!
//! Determinism: with one thread the summation order depends only on the shapes and the
//! CPU's vector features, so a seeded run repeats bit for bit on one machine (and on any
//! machine with the same features); a machine without FMA rounds differently.

use super::Float;

/// How an operand is stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Op {
    /// As the product reads it: `A` row-major `[m, k]`, `B` row-major `[k, n]`.
    Plain,
    /// Transposed: `A` stored row-major `[k, m]` (e.g. `x^T` in a weight gradient), `B`
    /// stored row-major `[n, k]` (e.g. `K^T` in an input gradient).
    Transposed,
}

/// `c[m, n] = op(a)[m, k] · op(b)[k, n]`, plus the old `c` when `accumulate`.
///
/// All three are row-major; [`Op::Transposed`] reads an operand through its
/// transpose without copying. Panics if a slice is shorter than its shape (the lengths
/// are what makes the raw call below sound, so they are checked in release builds too).
#[allow(clippy::too_many_arguments)]
pub fn matmul<T: Float>(
    m: usize,
    k: usize,
    n: usize,
    a: &[T],
    la: Op,
    b: &[T],
    lb: Op,
    c: &mut [T],
    accumulate: bool,
) {
    assert!(
        a.len() >= m * k && b.len() >= k * n && c.len() >= m * n,
        "matmul {m}x{k}x{n}: operands of {}, {}, {} elements",
        a.len(),
        b.len(),
        c.len()
    );
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c[..m * n].iter_mut().for_each(|v| *v = T::ZERO);
        }
        return;
    }
    // (row stride, column stride) of each operand as the product reads it.
    let (a_rs, a_cs) = match la {
        Op::Plain => (k as isize, 1),
        Op::Transposed => (1, m as isize),
    };
    let (b_rs, b_cs) = match lb {
        Op::Plain => (n as isize, 1),
        Op::Transposed => (1, k as isize),
    };
    // SAFETY: `a` holds at least m*k elements and every index the strides above reach is
    // below m*k (row-major `[m,k]` or `[k,m]`); likewise `b` (k*n) and `c` (m*n), checked by
    // the assert. `c` is a unique borrow, so it aliases neither input. `T` is f32 or f64
    // (the only `Float` types), both of which `gemm` supports. One thread
    // (`Parallelism::None`): the trainer runs its workers on the cores already.
    #[allow(unsafe_code)]
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
            b_cs,
            b_rs,
            T::ONE,
            T::ONE,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, k: usize, n: usize, a: &[f64], ta: bool, b: &[f64], tb: bool) -> Vec<f64> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                for p in 0..k {
                    let av = if ta { a[p * m + i] } else { a[i * k + p] };
                    let bv = if tb { b[j * k + p] } else { b[p * n + j] };
                    c[i * n + j] += av * bv;
                }
            }
        }
        c
    }

    #[test]
    fn matches_the_definition_for_every_layout_and_accumulates() {
        let mut rng = crate::nn::SplitMix64::new(3);
        for &(m, k, n) in &[
            (1, 128, 512),
            (6, 7, 128),
            (129, 128, 3),
            (9, 89, 9),
            (5, 1, 4),
        ] {
            let a: Vec<f64> = (0..m * k).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let b: Vec<f64> = (0..k * n).map(|_| rng.uniform(-1.0, 1.0)).collect();
            for (ta, la) in [(false, Op::Plain), (true, Op::Transposed)] {
                for (tb, lb) in [(false, Op::Plain), (true, Op::Transposed)] {
                    let want = naive(m, k, n, &a, ta, &b, tb);
                    let mut c = vec![0.5; m * n];
                    matmul(m, k, n, &a, la, &b, lb, &mut c, false);
                    for (x, y) in c.iter().zip(&want) {
                        assert!((x - y).abs() < 1e-12, "{m}x{k}x{n}: {x} vs {y}");
                    }
                    matmul(m, k, n, &a, la, &b, lb, &mut c, true);
                    for (x, y) in c.iter().zip(&want) {
                        assert!((x - 2.0 * y).abs() < 1e-12);
                    }
                }
            }
        }
    }

    #[test]
    #[should_panic(expected = "matmul 2x3x4")]
    fn short_operands_panic_instead_of_reading_out_of_bounds() {
        let mut c = vec![0.0f32; 8];
        matmul(
            2,
            3,
            4,
            &[0.0; 5],
            Op::Plain,
            &[0.0; 12],
            Op::Plain,
            &mut c,
            false,
        );
    }
}
