//! One LSTM step in fixed point (int8 weights, int16 gates in Q3.12, Q15 gate outputs from the
//! tables, int16 cell state with a power-of-two scale, Q15 hidden state).

use super::dense::{le_i32s, matvec_i8, MAX_ROWS};
use super::fixed::{rq_i32, sat16};
use super::tables::{interp_i16, SIGMOID_Q15, TANH_Q15};
use ganglion_protocol::blob::pad4;

/// Parameter sections of an LSTM op, as BLOB.md lists them.
#[derive(Clone, Copy, Debug)]
pub struct LstmParams<'a> {
    /// int32 bias per gate row (scale of the input part).
    pub bias: &'a [u8],
    /// Input-part multipliers.
    pub mult_x: &'a [u8],
    /// Input-part shifts.
    pub shift_x: &'a [u8],
    /// Recurrent-part multipliers.
    pub mult_h: &'a [u8],
    /// Recurrent-part shifts.
    pub shift_h: &'a [u8],
    /// Input weights, row-blocked int8, 4m x n.
    pub wx: &'a [u8],
    /// Recurrent weights, row-blocked int8, 4m x m.
    pub wh: &'a [u8],
}

/// Scratch for one LSTM step.
#[repr(C, align(8))]
pub struct LstmScratch {
    /// Input-part accumulators.
    pub acc_x: [i32; MAX_ROWS],
    /// Recurrent-part accumulators.
    pub acc_h: [i32; MAX_ROWS],
}

impl LstmScratch {
    /// Zeroed scratch.
    pub const fn new() -> LstmScratch {
        LstmScratch {
            acc_x: [0; MAX_ROWS],
            acc_h: [0; MAX_ROWS],
        }
    }
}

impl Default for LstmScratch {
    fn default() -> Self {
        Self::new()
    }
}

/// One step: reads `x` (width `in_dim`, padded to 4) and the state `h`, `c` (width `hidden`),
/// writes the new `h`, `c`. `cell_frac` = fractional bits of the cell state.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
pub fn lstm_step(
    p: &LstmParams<'_>,
    x: &[i16],
    in_dim: usize,
    hidden: usize,
    cell_frac: u8,
    h: &mut [i16],
    c: &mut [i16],
    s: &mut LstmScratch,
) {
    let g = 4 * hidden;
    let (Some(acc_x), Some(acc_h)) = (s.acc_x.get_mut(..g), s.acc_h.get_mut(..g)) else {
        return;
    };
    matvec_i8(p.wx, x, pad4(in_dim), acc_x);
    matvec_i8(p.wh, h, pad4(hidden), acc_h);
    // Gate pre-activations in Q3.12, in place of the input-part accumulators.
    gates_q12(acc_x, acc_h, p);
    let f = cell_frac.min(15) as u32;
    let (gi, rest) = acc_x.split_at(hidden);
    let (gf, rest) = rest.split_at(hidden);
    let (gg, go) = rest.split_at(hidden);
    // All of the cell arithmetic fits in i32 (gates and states are int16, products of two
    // Q15 values are below 2^30), so it is done there: the same values as in i64, cheaper on
    // a 32-bit core.
    let (rc, sc) = (1i32 << (29 - f), 30 - f);
    for (((((hj, cj), i), fg), gv), o) in h
        .iter_mut()
        .zip(c.iter_mut())
        .zip(gi)
        .zip(gf)
        .zip(gg)
        .zip(go)
    {
        let i = sigmoid(*i);
        let fv = sigmoid(*fg);
        let gt = tanh(*gv);
        let o = sigmoid(*o);
        // c' = f c + i g: f c keeps the cell scale after >> 15; i g is Q30, >> (30 - F).
        let cn = ((fv * *cj as i32 + (1 << 14)) >> 15) + ((i * gt + rc) >> sc);
        let cn = cn.clamp(i16::MIN as i32, i16::MAX as i32);
        *cj = cn as i16;
        // tanh wants Q3.12.
        let c12 = if f >= 12 {
            let k = f - 12;
            if k == 0 {
                cn
            } else {
                (cn + (1 << (k - 1))) >> k
            }
        } else {
            cn << (12 - f)
        };
        let t = tanh(c12);
        *hj = ((o * t + (1 << 14)) >> 15).clamp(i16::MIN as i32, i16::MAX as i32) as i16;
    }
}

/// `tables::sigmoid_q15` without its final clamp: the table holds 16384..=32767, so v and
/// 32768 - v are already in 0..=32767. Equal to it for every i32 (tested exhaustively over
/// the int16 range).
#[inline(always)]
fn sigmoid(x: i32) -> i32 {
    let v = interp_i16(&SIGMOID_Q15, abs_sat(x));
    if x < 0 {
        32768 - v
    } else {
        v
    }
}

/// |x|, saturated to `i32::MAX` (as `tables` does).
#[inline(always)]
fn abs_sat(x: i32) -> i32 {
    x.unsigned_abs().min(i32::MAX as u32) as i32
}

/// `tables::tanh_q15` without its final clamp (the table holds 0..=32767).
#[inline(always)]
fn tanh(x: i32) -> i32 {
    let v = interp_i16(&TANH_Q15, abs_sat(x));
    if x < 0 {
        -v
    } else {
        v
    }
}

/// Gate pre-activations `sat16(rq(ax + bias, Mx, Sx) + rq(ah, Mh, Sh))` in Q3.12, written in
/// place of the input-part accumulators `ax` (as many rows as the shortest input gives).
///
/// On ARM, rows whose two shifts are both in 33..=62 (all of them in practice) go through
/// the hand-written `dense::arm::ganglion_lstm_gates`; the others, and every row on
/// the host, through [`gates_q12_portable`]'s arithmetic, with the same results bit for bit.
// Calls the hand-written ARM gate kernel; portable code elsewhere.
#[cfg_attr(target_arch = "arm", allow(unsafe_code))]
pub fn gates_q12(ax: &mut [i32], ah: &[i32], p: &LstmParams<'_>) {
    #[cfg(target_arch = "arm")]
    {
        let n = ax
            .len()
            .min(ah.len())
            .min(p.bias.len() / 4)
            .min(p.mult_x.len() / 4)
            .min(p.shift_x.len())
            .min(p.mult_h.len() / 4)
            .min(p.shift_h.len());
        let mut i = 0usize;
        while i < n {
            // SAFETY: the kernel reads at most n - i entries of every input from index i (4
            // bytes each for bias and multipliers) and rewrites as many of ax: all within the
            // slices since n is the shortest length. LDR/LDRB tolerate any alignment.
            let done = unsafe {
                super::dense::arm::ganglion_lstm_gates(
                    ax.as_mut_ptr().add(i),
                    ah.as_ptr().add(i),
                    p.bias.as_ptr().add(4 * i),
                    p.mult_x.as_ptr().add(4 * i),
                    p.shift_x.as_ptr().add(i),
                    p.mult_h.as_ptr().add(4 * i),
                    p.shift_h.as_ptr().add(i),
                    (n - i) as u32,
                )
            } as usize;
            i += done;
            if i < n {
                // A row with a shift outside 33..=62: the general path.
                fn q(b: &[u8], k: usize, i: usize) -> &[u8] {
                    b.get(k * i..k * i + k).unwrap_or(&[])
                }
                let one = LstmParams {
                    bias: q(p.bias, 4, i),
                    mult_x: q(p.mult_x, 4, i),
                    shift_x: q(p.shift_x, 1, i),
                    mult_h: q(p.mult_h, 4, i),
                    shift_h: q(p.shift_h, 1, i),
                    wx: &[],
                    wh: &[],
                };
                gates_q12_portable(
                    ax.get_mut(i..i + 1).unwrap_or(&mut []),
                    ah.get(i..i + 1).unwrap_or(&[]),
                    &one,
                );
                i += 1;
            }
        }
    }
    #[cfg(not(target_arch = "arm"))]
    gates_q12_portable(ax, ah, p);
}

/// The portable reference of [`gates_q12`].
pub fn gates_q12_portable(ax: &mut [i32], ah: &[i32], p: &LstmParams<'_>) {
    let mut q = le_i32s(p.bias)
        .zip(le_i32s(p.mult_x))
        .zip(p.shift_x.iter())
        .zip(le_i32s(p.mult_h))
        .zip(p.shift_h.iter());
    for (ax, ah) in ax.iter_mut().zip(ah.iter()) {
        let Some(((((b, mx), sx), mh), sh)) = q.next() else {
            break;
        };
        let v = rq_i32(ax.wrapping_add(b), mx, *sx) + rq_i32(*ah, mh, *sh);
        *ax = sat16(v) as i32;
    }
}

#[cfg(test)]
mod tests {
    use super::super::tables::{sigmoid_q15, tanh_q15};
    use super::*;

    #[test]
    fn fast_nonlinearities_equal_the_tables() {
        let check = |x: i32| {
            assert_eq!(sigmoid(x), sigmoid_q15(x) as i32, "sigmoid({x})");
            assert_eq!(tanh(x), tanh_q15(x) as i32, "tanh({x})");
        };
        for v in -70000..=70000 {
            check(v);
        }
        for x in (i32::MIN as i64..=i32::MAX as i64).step_by(78_976_187) {
            check(x as i32);
        }
        for v in [i32::MIN, i32::MIN + 1, i32::MAX, 1 << 27, -(1 << 27)] {
            check(v);
        }
    }
}
