//! One LSTM step in fixed point (int8 weights, int16 gates in Q3.12, Q15 gate outputs from the
//! tables, int16 cell state with a power-of-two scale, Q15 hidden state).

use super::dense::{le_i32s, matvec_i8, MAX_ROWS};
use super::fixed::{rq_i32, rshift_round, sat16};
use super::tables::{sigmoid_q15, tanh_q15};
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
    let mut q = le_i32s(p.bias)
        .zip(le_i32s(p.mult_x))
        .zip(p.shift_x.iter())
        .zip(le_i32s(p.mult_h))
        .zip(p.shift_h.iter());
    for (ax, ah) in acc_x.iter_mut().zip(acc_h.iter()) {
        let Some(((((b, mx), sx), mh), sh)) = q.next() else {
            break;
        };
        let v = rq_i32(ax.wrapping_add(b), mx, *sx) + rq_i32(*ah, mh, *sh);
        *ax = sat16(v) as i32;
    }
    let f = cell_frac.min(15) as u32;
    let (gi, rest) = acc_x.split_at(hidden);
    let (gf, rest) = rest.split_at(hidden);
    let (gg, go) = rest.split_at(hidden);
    for (((((hj, cj), i), fg), gv), o) in h
        .iter_mut()
        .zip(c.iter_mut())
        .zip(gi)
        .zip(gf)
        .zip(gg)
        .zip(go)
    {
        let i = sigmoid_q15(*i) as i64;
        let fv = sigmoid_q15(*fg) as i64;
        let gt = tanh_q15(*gv) as i64;
        let o = sigmoid_q15(*o) as i64;
        // c' = f c + i g: f c keeps the cell scale after >> 15; i g is Q30, >> (30 - F).
        let cn = rshift_round(fv * *cj as i64, 15) + rshift_round(i * gt, 30 - f);
        let cn = sat16(cn);
        *cj = cn;
        // tanh wants Q3.12.
        let c12 = if f >= 12 {
            rshift_round(cn as i64, f - 12)
        } else {
            (cn as i64) << (12 - f)
        };
        let t = tanh_q15(c12 as i32) as i64;
        *hj = sat16(rshift_round(o * t, 15));
    }
}
