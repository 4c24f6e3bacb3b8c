//! Matrix-vector kernels over the row-blocked weight layout of BLOB.md, and the dense layer.
//!
//! On 32-bit ARM (Cortex-M4/M7) the inner loops are hand-written with the dual 16x16 MAC:
//! `SMLAD` (int8 and int16 weights into i32) and `SMLALD` (int16 weights into i64), with
//! `SXTB16` unpacking two int8 weights at a time. Elsewhere a portable loop computes the same
//! sums in the same wrapping i32 / i64 arithmetic, so results are bit-identical.
//!
//! int8 layout: for each block of 4 rows and group of 4 columns, 16 bytes: row r's weights
//! `w[k], w[k+2], w[k+1], w[k+3]`. `SXTB16 w` gives the halfword pair (w[k], w[k+1]) and
//! `SXTB16 w, ROR #8` gives (w[k+2], w[k+3]); each pairs with one 32-bit load of activations.

use super::fixed::{requant_clamp, rq_i64, sat16};

/// Accumulate `acc[r] = sum_k W[r][k] x[k]` for an int8 matrix in row-blocked layout.
///
/// `cols_p` = padded column count (multiple of 4); `x` must hold at least `cols_p` values;
/// `acc` gets one value per padded row (`acc.len()` blocks of 4 are computed, at most as many
/// as `w` holds). Sums wrap in i32 exactly as `SMLAD` does.
pub fn matvec_i8(w: &[u8], x: &[i16], cols_p: usize, acc: &mut [i32]) {
    let groups = cols_p / 4;
    if groups == 0 {
        acc.fill(0);
        return;
    }
    let Some(x) = x.get(..cols_p) else {
        acc.fill(0);
        return;
    };
    for (blk, a4) in w.chunks_exact(16 * groups).zip(acc.chunks_exact_mut(4)) {
        let r = block_i8(blk, x, groups);
        a4.copy_from_slice(&r);
    }
}

#[cfg(not(target_arch = "arm"))]
#[inline(always)]
fn block_i8(blk: &[u8], x: &[i16], _groups: usize) -> [i32; 4] {
    block_i8_portable(blk, x)
}

/// The portable reference for one 4-row block.
#[inline(always)]
pub(crate) fn block_i8_portable(blk: &[u8], x: &[i16]) -> [i32; 4] {
    let mut a = [0i32; 4];
    for (g, xg) in blk.chunks_exact(16).zip(x.chunks_exact(4)) {
        let (x0, x1, x2, x3) = match xg {
            [x0, x1, x2, x3] => (*x0 as i32, *x1 as i32, *x2 as i32, *x3 as i32),
            _ => (0, 0, 0, 0),
        };
        for (ar, w) in a.iter_mut().zip(g.chunks_exact(4)) {
            if let [b0, b1, b2, b3] = w {
                // Stored order w[k], w[k+2], w[k+1], w[k+3].
                let (w0, w2, w1, w3) = (
                    *b0 as i8 as i32,
                    *b1 as i8 as i32,
                    *b2 as i8 as i32,
                    *b3 as i8 as i32,
                );
                *ar = ar
                    .wrapping_add((w0 * x0).wrapping_add(w1 * x1))
                    .wrapping_add((w2 * x2).wrapping_add(w3 * x3));
            }
        }
    }
    a
}

#[cfg(target_arch = "arm")]
#[inline(always)]
fn block_i8(blk: &[u8], x: &[i16], groups: usize) -> [i32; 4] {
    // LDRD needs word-aligned activations; weights use LDR, which tolerates misalignment on
    // ARMv7E-M. The slices' lengths were checked by the caller (blk = 16 * groups bytes,
    // x >= 4 * groups values).
    if (x.as_ptr() as usize) & 3 != 0 || blk.len() < 16 * groups || x.len() < 4 * groups {
        return block_i8_portable(blk, x);
    }
    // SAFETY: the asm reads exactly 16 * groups bytes from `blk` and 4 * groups i16 from `x`,
    // both checked above; it writes only its register operands.
    unsafe { block_i8_asm(blk.as_ptr(), x.as_ptr(), groups) }
}

/// One group of 4 columns for 4 rows: 2 activation words, 4 weight words, 8 SMLAD.
#[cfg(target_arch = "arm")]
macro_rules! group_i8 {
    () => {
        concat!(
            "ldrd {x01}, {x23}, [{xp}], #8\n",
            "ldr {w}, [{wp}], #4\n",
            "sxtb16 {t}, {w}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {a0}, {t}, {x01}, {a0}\n",
            "smlad {a0}, {w}, {x23}, {a0}\n",
            "ldr {w}, [{wp}], #4\n",
            "sxtb16 {t}, {w}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {a1}, {t}, {x01}, {a1}\n",
            "smlad {a1}, {w}, {x23}, {a1}\n",
            "ldr {w}, [{wp}], #4\n",
            "sxtb16 {t}, {w}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {a2}, {t}, {x01}, {a2}\n",
            "smlad {a2}, {w}, {x23}, {a2}\n",
            "ldr {w}, [{wp}], #4\n",
            "sxtb16 {t}, {w}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {a3}, {t}, {x01}, {a3}\n",
            "smlad {a3}, {w}, {x23}, {a3}\n",
        )
    };
}

#[cfg(target_arch = "arm")]
#[inline(always)]
unsafe fn block_i8_asm(mut wp: *const u8, mut xp: *const i16, groups: usize) -> [i32; 4] {
    let (mut a0, mut a1, mut a2, mut a3) = (0i32, 0i32, 0i32, 0i32);
    let quads = groups / 4;
    let rest = groups % 4;
    if quads > 0 {
        // Four groups (16 columns) per iteration: the loop branch costs 2 per 64 MACs.
        core::arch::asm!(
            "2:",
            group_i8!(),
            group_i8!(),
            group_i8!(),
            group_i8!(),
            "subs {n}, {n}, #1",
            "bne 2b",
            wp = inout(reg) wp,
            xp = inout(reg) xp,
            n = inout(reg) quads => _,
            x01 = out(reg) _,
            x23 = out(reg) _,
            w = out(reg) _,
            t = out(reg) _,
            a0 = inout(reg) a0,
            a1 = inout(reg) a1,
            a2 = inout(reg) a2,
            a3 = inout(reg) a3,
            options(nostack, readonly),
        );
    }
    if rest > 0 {
        core::arch::asm!(
            "2:",
            group_i8!(),
            "subs {n}, {n}, #1",
            "bne 2b",
            wp = inout(reg) wp => _,
            xp = inout(reg) xp => _,
            n = inout(reg) rest => _,
            x01 = out(reg) _,
            x23 = out(reg) _,
            w = out(reg) _,
            t = out(reg) _,
            a0 = inout(reg) a0,
            a1 = inout(reg) a1,
            a2 = inout(reg) a2,
            a3 = inout(reg) a3,
            options(nostack, readonly),
        );
    }
    [a0, a1, a2, a3]
}

/// Accumulate `acc[r] = sum_k W[r][k] x[k]` for an int16 matrix in row-blocked layout (each
/// row's 4 weights of a group in natural order), in i64 (`SMLALD` on ARM).
pub fn matvec_i16(w: &[u8], x: &[i16], cols_p: usize, acc: &mut [i64]) {
    let groups = cols_p / 4;
    let Some(x) = x.get(..cols_p) else {
        acc.fill(0);
        return;
    };
    if groups == 0 {
        acc.fill(0);
        return;
    }
    for (blk, a4) in w.chunks_exact(32 * groups).zip(acc.chunks_exact_mut(4)) {
        let r = block_i16(blk, x, groups);
        a4.copy_from_slice(&r);
    }
}

/// The portable reference for one 4-row int16 block.
#[inline(always)]
pub(crate) fn block_i16_portable(blk: &[u8], x: &[i16]) -> [i64; 4] {
    let mut a = [0i64; 4];
    for (g, xg) in blk.chunks_exact(32).zip(x.chunks_exact(4)) {
        for (ar, w) in a.iter_mut().zip(g.chunks_exact(8)) {
            let mut s = 0i64;
            for (wb, xv) in w.chunks_exact(2).zip(xg.iter()) {
                let wv = match wb {
                    [lo, hi] => i16::from_le_bytes([*lo, *hi]) as i64,
                    _ => 0,
                };
                s += wv * *xv as i64;
            }
            *ar = ar.wrapping_add(s);
        }
    }
    a
}

#[cfg(not(target_arch = "arm"))]
#[inline(always)]
fn block_i16(blk: &[u8], x: &[i16], _groups: usize) -> [i64; 4] {
    block_i16_portable(blk, x)
}

#[cfg(target_arch = "arm")]
#[inline(always)]
fn block_i16(blk: &[u8], x: &[i16], groups: usize) -> [i64; 4] {
    // LDRD on weights and activations needs both word-aligned.
    if (x.as_ptr() as usize) & 3 != 0
        || (blk.as_ptr() as usize) & 3 != 0
        || blk.len() < 32 * groups
        || x.len() < 4 * groups
    {
        return block_i16_portable(blk, x);
    }
    // SAFETY: each pass reads 32 * groups bytes of `blk` (rows 0-1 from offset 0, rows 2-3
    // from offset 16, stride 32) and 4 * groups i16 of `x`; lengths checked above.
    unsafe {
        let (a0, a1) = pair_i16_asm(blk.as_ptr(), x.as_ptr(), groups);
        let (a2, a3) = pair_i16_asm(blk.as_ptr().add(16), x.as_ptr(), groups);
        [a0, a1, a2, a3]
    }
}

/// Two rows of an int16 block: per group 1 LDRD of activations, 2 LDRD of weights, 4 SMLALD.
#[cfg(target_arch = "arm")]
#[inline(always)]
unsafe fn pair_i16_asm(wp: *const u8, xp: *const i16, groups: usize) -> (i64, i64) {
    let (mut l0, mut h0, mut l1, mut h1) = (0u32, 0u32, 0u32, 0u32);
    core::arch::asm!(
        "2:",
        "ldrd {x01}, {x23}, [{xp}], #8",
        "ldrd {w01}, {w23}, [{wp}]",
        "smlald {l0}, {h0}, {w01}, {x01}",
        "smlald {l0}, {h0}, {w23}, {x23}",
        "ldrd {w01}, {w23}, [{wp}, #8]",
        "smlald {l1}, {h1}, {w01}, {x01}",
        "smlald {l1}, {h1}, {w23}, {x23}",
        "adds {wp}, {wp}, #32",
        "subs {n}, {n}, #1",
        "bne 2b",
        wp = inout(reg) wp => _,
        xp = inout(reg) xp => _,
        n = inout(reg) groups => _,
        x01 = out(reg) _,
        x23 = out(reg) _,
        w01 = out(reg) _,
        w23 = out(reg) _,
        l0 = inout(reg) l0,
        h0 = inout(reg) h0,
        l1 = inout(reg) l1,
        h1 = inout(reg) h1,
        options(nostack, readonly),
    );
    (
        (((h0 as u64) << 32) | l0 as u64) as i64,
        (((h1 as u64) << 32) | l1 as u64) as i64,
    )
}

/// Output clamp of a fused activation, in output LSBs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Clamp {
    /// Lowest output value.
    pub lo: i16,
    /// Highest output value.
    pub hi: i16,
}

impl Clamp {
    /// No activation.
    pub const NONE: Clamp = Clamp {
        lo: i16::MIN,
        hi: i16::MAX,
    };
}

/// The little-endian i32 values of a section.
#[inline(always)]
pub(crate) fn le_i32s(b: &[u8]) -> impl Iterator<Item = i32> + '_ {
    // try_into a [u8; 4] compiles to one (unaligned-tolerant) word load on ARMv7E-M.
    b.chunks_exact(4)
        .map(|c| <[u8; 4]>::try_from(c).map_or(0, i32::from_le_bytes))
}

/// Requantize accumulators: `y[r] = clamp(sat16(rq(acc[r] + bias[r], M[r], S[r])))`.
#[inline]
pub fn requant_rows(
    acc: &[i32],
    bias: &[u8],
    mult: &[u8],
    shift: &[u8],
    clamp: Clamp,
    y: &mut [i16],
) {
    for ((((y, a), b), m), s) in y
        .iter_mut()
        .zip(acc)
        .zip(le_i32s(bias))
        .zip(le_i32s(mult))
        .zip(shift)
    {
        *y = requant_clamp(a.wrapping_add(b), m, *s, clamp.lo, clamp.hi);
    }
}

/// [`requant_rows`] for 64-bit accumulators.
#[inline]
pub fn requant_rows_i64(
    acc: &[i64],
    bias: &[u8],
    mult: &[u8],
    shift: &[u8],
    clamp: Clamp,
    y: &mut [i16],
) {
    for ((((y, a), b), m), s) in y
        .iter_mut()
        .zip(acc)
        .zip(le_i32s(bias))
        .zip(le_i32s(mult))
        .zip(shift)
    {
        let v = sat16(rq_i64(a.wrapping_add(b as i64), m, *s));
        *y = v.clamp(clamp.lo, clamp.hi);
    }
}

/// Largest padded row count of one matrix (LSTM gates: 4 x 128).
pub const MAX_ROWS: usize = 4 * ganglion_protocol::blob::MAX_LSTM_HIDDEN;

/// A dense int8 layer: `y = clamp(requant(W x + b))`. `x` padded to `pad4(in)` values.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
pub fn dense_i8(
    w: &[u8],
    bias: &[u8],
    mult: &[u8],
    shift: &[u8],
    x: &[i16],
    in_dim: usize,
    clamp: Clamp,
    acc: &mut [i32; MAX_ROWS],
    y: &mut [i16],
) {
    let cols_p = ganglion_protocol::blob::pad4(in_dim);
    let rows_p = ganglion_protocol::blob::pad4(y.len()).min(MAX_ROWS);
    let acc = acc.get_mut(..rows_p).unwrap_or(&mut []);
    matvec_i8(w, x, cols_p, acc);
    requant_rows(acc, bias, mult, shift, clamp, y);
}

/// A dense int16-weight layer.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
pub fn dense_i16(
    w: &[u8],
    bias: &[u8],
    mult: &[u8],
    shift: &[u8],
    x: &[i16],
    in_dim: usize,
    clamp: Clamp,
    acc: &mut [i64; MAX_ROWS],
    y: &mut [i16],
) {
    let cols_p = ganglion_protocol::blob::pad4(in_dim);
    let rows_p = ganglion_protocol::blob::pad4(y.len()).min(MAX_ROWS);
    let acc = acc.get_mut(..rows_p).unwrap_or(&mut []);
    matvec_i16(w, x, cols_p, acc);
    requant_rows_i64(acc, bias, mult, shift, clamp, y);
}

/// Lay out a row-major `rows x cols` int8 matrix in the row-blocked, interleaved blob order.
/// `out` must hold `pad4(rows) * pad4(cols)` bytes; returns false when it does not.
pub fn pack_i8(w: &[i8], rows: usize, cols: usize, out: &mut [u8]) -> bool {
    let (rp, cp) = (
        ganglion_protocol::blob::pad4(rows),
        ganglion_protocol::blob::pad4(cols),
    );
    if out.len() != rp * cp || w.len() != rows * cols {
        return false;
    }
    let get = |r: usize, c: usize| -> u8 {
        if r < rows && c < cols {
            w.get(r * cols + c).map_or(0, |v| *v as u8)
        } else {
            0
        }
    };
    let mut it = out.iter_mut();
    for b in 0..rp / 4 {
        for g in 0..cp / 4 {
            for r in 0..4 {
                let row = 4 * b + r;
                let k = 4 * g;
                for c in [k, k + 2, k + 1, k + 3] {
                    if let Some(o) = it.next() {
                        *o = get(row, c);
                    }
                }
            }
        }
    }
    true
}

/// Lay out a row-major `rows x cols` int16 matrix in the row-blocked blob order.
pub fn pack_i16(w: &[i16], rows: usize, cols: usize, out: &mut [u8]) -> bool {
    let (rp, cp) = (
        ganglion_protocol::blob::pad4(rows),
        ganglion_protocol::blob::pad4(cols),
    );
    if out.len() != 2 * rp * cp || w.len() != rows * cols {
        return false;
    }
    let get = |r: usize, c: usize| -> i16 {
        if r < rows && c < cols {
            w.get(r * cols + c).copied().unwrap_or(0)
        } else {
            0
        }
    };
    let mut it = out.chunks_exact_mut(2);
    for b in 0..rp / 4 {
        for g in 0..cp / 4 {
            for r in 0..4 {
                for c in 4 * g..4 * g + 4 {
                    if let Some(o) = it.next() {
                        o.copy_from_slice(&get(4 * b + r, c).to_le_bytes());
                    }
                }
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::Rng;
    use std::vec;
    use std::vec::Vec;

    fn rand_mat(rng: &mut Rng, n: usize) -> Vec<i8> {
        (0..n).map(|_| rng.next_u32() as i8).collect()
    }

    #[test]
    fn matvec_i8_matches_naive_sums() {
        let mut rng = Rng::new(11);
        for &(rows, cols) in &[
            (1, 1),
            (3, 7),
            (9, 9),
            (16, 13),
            (128, 128),
            (512, 128),
            (5, 64),
        ] {
            let w = rand_mat(&mut rng, rows * cols);
            let x: Vec<i16> = (0..crate::nn::pad4(cols))
                .map(|i| if i < cols { rng.next_u32() as i16 } else { 0 })
                .collect();
            let mut packed = vec![0u8; crate::nn::pad4(rows) * crate::nn::pad4(cols)];
            assert!(pack_i8(&w, rows, cols, &mut packed));
            let mut acc = vec![0i32; crate::nn::pad4(rows)];
            matvec_i8(&packed, &x, crate::nn::pad4(cols), &mut acc);
            for r in 0..rows {
                let e: i64 = (0..cols)
                    .map(|c| w[r * cols + c] as i64 * x[c] as i64)
                    .sum();
                assert_eq!(acc[r] as i64, e, "{rows}x{cols} row {r}");
            }
            for a in &acc[rows..] {
                assert_eq!(*a, 0);
            }
        }
    }

    #[test]
    fn matvec_i16_matches_naive_sums() {
        let mut rng = Rng::new(12);
        for &(rows, cols) in &[(1, 1), (3, 7), (128, 128), (6, 20)] {
            let w: Vec<i16> = (0..rows * cols).map(|_| rng.next_u32() as i16).collect();
            let x: Vec<i16> = (0..crate::nn::pad4(cols))
                .map(|i| if i < cols { rng.next_u32() as i16 } else { 0 })
                .collect();
            let mut packed = vec![0u8; 2 * crate::nn::pad4(rows) * crate::nn::pad4(cols)];
            assert!(pack_i16(&w, rows, cols, &mut packed));
            let mut acc = vec![0i64; crate::nn::pad4(rows)];
            matvec_i16(&packed, &x, crate::nn::pad4(cols), &mut acc);
            for r in 0..rows {
                let e: i64 = (0..cols)
                    .map(|c| w[r * cols + c] as i64 * x[c] as i64)
                    .sum();
                assert_eq!(acc[r], e);
            }
        }
    }

    #[test]
    fn dense_i8_against_float() {
        // Per-channel int8 weights, int16 activations: compare with the real-valued layer.
        let mut rng = Rng::new(5);
        let (rows, cols) = (32usize, 24usize);
        let wf: Vec<f64> = (0..rows * cols)
            .map(|_| rng.uniform() * 2.0 - 1.0)
            .collect();
        let bf: Vec<f64> = (0..rows).map(|_| rng.uniform() - 0.5).collect();
        let xf: Vec<f64> = (0..cols).map(|_| rng.uniform() * 4.0 - 2.0).collect();
        let (sx, sy) = (2.0 / 32767.0, 16.0 / 32767.0);
        let mut wq = vec![0i8; rows * cols];
        let (mut bias, mut mult, mut shift) = (Vec::new(), Vec::new(), Vec::new());
        for r in 0..rows {
            let mx = (0..cols)
                .map(|c| wf[r * cols + c].abs())
                .fold(0.0, f64::max);
            let sw = mx / 127.0;
            for c in 0..cols {
                wq[r * cols + c] = libm::round(wf[r * cols + c] / sw) as i8;
            }
            bias.extend_from_slice(&(libm::round(bf[r] / (sx * sw)) as i32).to_le_bytes());
            let (m, s) = super::super::fixed::encode_multiplier(sx * sw / sy);
            mult.extend_from_slice(&m.to_le_bytes());
            shift.push(s);
        }
        let mut packed = vec![0u8; crate::nn::pad4(rows) * crate::nn::pad4(cols)];
        assert!(pack_i8(&wq, rows, cols, &mut packed));
        let xq: Vec<i16> = xf.iter().map(|v| libm::round(v / sx) as i16).collect();
        let mut acc = [0i32; MAX_ROWS];
        let mut y = vec![0i16; rows];
        dense_i8(
            &packed,
            &bias,
            &mult,
            &shift,
            &xq,
            cols,
            Clamp::NONE,
            &mut acc,
            &mut y,
        );
        let mut worst = 0f64;
        for r in 0..rows {
            let e: f64 = bf[r] + (0..cols).map(|c| wf[r * cols + c] * xf[c]).sum::<f64>();
            worst = worst.max((y[r] as f64 * sy - e).abs());
        }
        // int8 weights: relative error ~ 1/254 per weight, sqrt(24) random terms of size ~1.
        assert!(worst < 0.05, "worst abs error {worst}");
    }
}
