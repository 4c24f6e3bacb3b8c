//! Small dense symmetric positive-definite solver on fixed arrays (no allocation).

/// Solve `A x = b` in place for symmetric positive-definite `A` (only the lower triangle is
/// read; it is overwritten by the Cholesky factor). `b` becomes `x`. Returns false when `A`
/// is not positive definite (a pivot is not positive), leaving `b` unspecified.
pub(crate) fn cholesky_solve<const N: usize>(a: &mut [[f64; N]; N], b: &mut [f64; N]) -> bool {
    // Cholesky–Banachiewicz, row by row; N is at most a dozen here, so plain loops are
    // faster than any blocking scheme.
    for i in 0..N {
        for j in 0..=i {
            let mut s = a[i][j];
            for k in 0..j {
                s -= a[i][k] * a[j][k];
            }
            if i == j {
                if s <= 0.0 || !s.is_finite() {
                    return false;
                }
                a[i][i] = s.sqrt();
            } else {
                a[i][j] = s / a[j][j];
            }
        }
    }
    // Forward substitution L y = b.
    for i in 0..N {
        let mut s = b[i];
        for k in 0..i {
            s -= a[i][k] * b[k];
        }
        b[i] = s / a[i][i];
    }
    // Back substitution L^T x = y.
    for i in (0..N).rev() {
        let mut s = b[i];
        for k in i + 1..N {
            s -= a[k][i] * b[k];
        }
        b[i] = s / a[i][i];
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_spd_system() {
        let a0 = [[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]];
        let x = [1.0, -2.0, 0.5];
        let mut b = [0.0; 3];
        for i in 0..3 {
            for j in 0..3 {
                b[i] += a0[i][j] * x[j];
            }
        }
        let mut a = a0;
        assert!(cholesky_solve(&mut a, &mut b));
        for i in 0..3 {
            assert!((b[i] - x[i]).abs() < 1e-12);
        }
        let mut bad = [[-1.0, 0.0], [0.0, 1.0]];
        assert!(!cholesky_solve(&mut bad, &mut [1.0, 1.0]));
    }
}
