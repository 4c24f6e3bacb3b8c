//! Matrix-vector kernels over the row-blocked weight layout of BLOB.md, and the dense layer.
//!
//! On 32-bit ARM (Cortex-M4/M7) the inner loops are hand-written with the dual 16x16 MAC:
//! `SMLAD` (int8 and int16 weights into i32) and `SMLALD` (int16 weights into i64), with
//! `SXTB16` unpacking two int8 weights at a time. The int8 mat-vec, the requantization and
//! the LSTM gate pre-activations are whole assembly functions (`arm`): per 16 MACs one LDRD
//! of activations, one LDM of 4 weight words, 8 SXTB16, 8 SMLAD (1.13 instructions per MAC
//! in the loop; a 128x128 layer with its requantization is 1.31 on QEMU's Cortex-M7).
//! Elsewhere a portable loop computes the same sums in the same wrapping i32 / i64
//! arithmetic, so results are bit-identical.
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
///
/// On ARM with word-aligned `w` and `x` this is one call of the hand-written kernel
/// `arm::ganglion_matvec_i8`; otherwise (and on the host) [`matvec_i8_portable`], which
/// gives the same sums bit for bit.
// Calls the hand-written ARM kernel (see `arm`); portable code elsewhere.
#[cfg_attr(target_arch = "arm", allow(unsafe_code))]
pub fn matvec_i8(w: &[u8], x: &[i16], cols_p: usize, acc: &mut [i32]) {
    #[cfg(target_arch = "arm")]
    {
        let groups = cols_p / 4;
        let blocks = if groups == 0 {
            0
        } else {
            (w.len() / (16 * groups)).min(acc.len() / 4)
        };
        if blocks > 0
            && x.len() >= cols_p
            && (x.as_ptr() as usize) & 3 == 0
            && (w.as_ptr() as usize) & 3 == 0
        {
            // SAFETY: the kernel reads 16 * groups * blocks bytes of `w` (<= w.len()), for each
            // block the first 4 * groups values of `x` (<= cols_p <= x.len()), and writes
            // 4 * blocks values of `acc` (<= acc.len()); `w` and `x` are word-aligned for its
            // LDM / LDRD (checked above), `acc` is an i32 slice. It touches nothing else.
            unsafe {
                arm::ganglion_matvec_i8(
                    w.as_ptr(),
                    x.as_ptr(),
                    groups as u32,
                    blocks as u32,
                    acc.as_mut_ptr(),
                );
            }
            return;
        }
    }
    matvec_i8_portable(w, x, cols_p, acc);
}

/// The portable reference of [`matvec_i8`]: the same sums in wrapping i32 arithmetic, on any
/// target (the ARM kernel must equal it; on-target tests compare the two).
pub fn matvec_i8_portable(w: &[u8], x: &[i16], cols_p: usize, acc: &mut [i32]) {
    for_each_block(w, x, cols_p, 16, acc, |blk, x, _| block_i8_portable(blk, x));
}

/// The block loop of the mat-vecs: `acc[4b..4b + 4] = block(block b, x[..cols_p], groups)`
/// for each block of 4 rows (`tile * groups` bytes of `w`, `tile` the bytes of a 4 x 4 tile)
/// that both `w` and `acc` hold; all of `acc` zero when `cols_p < 4` or `x` is shorter.
#[inline(always)]
fn for_each_block<A: Copy + Default>(
    w: &[u8],
    x: &[i16],
    cols_p: usize,
    tile: usize,
    acc: &mut [A],
    block: impl Fn(&[u8], &[i16], usize) -> [A; 4],
) {
    let groups = cols_p / 4;
    let Some(x) = x.get(..cols_p).filter(|_| groups > 0) else {
        acc.fill(A::default());
        return;
    };
    for (blk, a4) in w.chunks_exact(tile * groups).zip(acc.chunks_exact_mut(4)) {
        a4.copy_from_slice(&block(blk, x, groups));
    }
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

/// The hand-written Cortex-M4/M7 kernels (ARMv7E-M DSP extension).
///
/// They are whole functions in `global_asm!` rather than `asm!` blocks because the int8
/// mat-vec needs 14 registers live in its inner loop (4 accumulators, 4 weight words, 2
/// activation words, a temporary, 2 pointers, a counter): every core register but SP and PC,
/// including r6/r7 (reserved by LLVM inside `asm!`), saved and restored here.
// The kernels are `global_asm!` functions declared in an `unsafe extern` block.
#[allow(unsafe_code)]
#[cfg(target_arch = "arm")]
pub mod arm {
    /// One group of 4 columns for one block of 4 rows: 1 LDRD of activations (x[k..k+2] in
    /// r2, x[k+2..k+4] in r3), 1 LDM of the 4 rows' weight words (r4-r7), per row 2 SXTB16
    /// and 2 SMLAD into r8-r11. 18 instructions for 16 MACs.
    macro_rules! group_i8 {
        () => {
            concat!(
                "ldrd r2, r3, [r1], #8\n",
                "ldmia r0!, {{r4, r5, r6, r7}}\n",
                "sxtb16 r12, r4\n",
                "sxtb16 r4, r4, ror #8\n",
                "smlad r8, r12, r2, r8\n",
                "smlad r8, r4, r3, r8\n",
                "sxtb16 r12, r5\n",
                "sxtb16 r5, r5, ror #8\n",
                "smlad r9, r12, r2, r9\n",
                "smlad r9, r5, r3, r9\n",
                "sxtb16 r12, r6\n",
                "sxtb16 r6, r6, ror #8\n",
                "smlad r10, r12, r2, r10\n",
                "smlad r10, r6, r3, r10\n",
                "sxtb16 r12, r7\n",
                "sxtb16 r7, r7, ror #8\n",
                "smlad r11, r12, r2, r11\n",
                "smlad r11, r7, r3, r11\n",
            )
        };
    }

    /// The fast row of the requantization: r8 = shift byte - 33 (checked in 0..=29, i.e.
    /// S in 33..=62), r9 = acc + bias, r12 = M. Leaves rq(acc + bias, M, S) in r9.
    ///
    /// With h = (acc M) >> 32 (SMMUL) and t = S - 32, BLOB.md's (acc M + 2^(S-1)) >> S equals
    /// (h + 2^(t-1)) >> t (see `fixed::rq_i32`), and that equals ceil((h >> (t-1)) / 2) =
    /// h' - (h' >> 1) with h' = h >> (t-1): two instructions, no rounding constant.
    macro_rules! rq_fast {
        () => {
            concat!(
                "smmul r9, r9, r12\n",
                "asr r9, r9, r8\n",
                "sub r9, r9, r9, asr #1\n",
            )
        };
    }

    /// The requantization loop with a given clamp of r9 (then stored as int16).
    macro_rules! requant_loop {
        ($clamp:expr) => {
            concat!(
                "2:\n",
                "ldrb r8, [r3], #1\n",
                "sub r8, r8, #33\n",
                "cmp r8, #29\n",
                "bhi 9f\n",
                "ldr r9, [r0], #4\n",
                "ldr r12, [r1], #4\n",
                "add r9, r9, r12\n",
                "ldr r12, [r2], #4\n",
                rq_fast!(),
                $clamp,
                "strh r9, [r4], #2\n",
                "subs r5, r5, #1\n",
                "bne 2b\n",
                "b 9f\n",
            )
        };
    }

    core::arch::global_asm!(
        ".syntax unified",
        ".thumb",
        // ganglion_matvec_i8(w r0, x r1, groups r2, blocks r3, acc [sp]): see matvec_i8.
        ".section .text.ganglion_matvec_i8,\"ax\",%progbits",
        ".global ganglion_matvec_i8",
        ".type ganglion_matvec_i8,%function",
        ".thumb_func",
        ".p2align 2",
        "ganglion_matvec_i8:",
        "push {{r4, r5, r6, r7, r8, r9, r10, r11, lr}}",
        "ldr r12, [sp, #36]",
        "lsrs r4, r2, #3",
        "and r5, r2, #7",
        // Frame: [sp] x, [sp+4] blocks left, [sp+8] octets (8 groups), [sp+12] single groups
        // left over, [sp+16] acc pointer.
        "push {{r1, r3, r4, r5, r12}}",
        "1:",
        "ldr r1, [sp]",
        "mov r8, #0",
        "mov r9, #0",
        "mov r10, #0",
        "mov r11, #0",
        "ldr lr, [sp, #8]",
        "cmp lr, #0",
        "beq 3f",
        // Eight groups (32 columns, 128 MACs) per iteration: the loop costs 2 per 128 MACs.
        "2:",
        group_i8!(),
        group_i8!(),
        group_i8!(),
        group_i8!(),
        group_i8!(),
        group_i8!(),
        group_i8!(),
        group_i8!(),
        "subs lr, lr, #1",
        "bne 2b",
        "3:",
        "ldr lr, [sp, #12]",
        "cmp lr, #0",
        "beq 5f",
        "4:",
        group_i8!(),
        "subs lr, lr, #1",
        "bne 4b",
        "5:",
        "ldr r12, [sp, #16]",
        "stmia r12!, {{r8, r9, r10, r11}}",
        "str r12, [sp, #16]",
        "ldr r3, [sp, #4]",
        "subs r3, r3, #1",
        "str r3, [sp, #4]",
        "bne 1b",
        "add sp, sp, #20",
        "pop {{r4, r5, r6, r7, r8, r9, r10, r11, pc}}",
        ".size ganglion_matvec_i8, . - ganglion_matvec_i8",
        //
        // ganglion_requant_i32(acc r0, bias r1, mult r2, shift r3, y [sp], n [sp+4],
        // mode [sp+8], lo [sp+12], hi [sp+16]) -> rows done: see requant_rows.
        ".section .text.ganglion_requant_i32,\"ax\",%progbits",
        ".global ganglion_requant_i32",
        ".type ganglion_requant_i32,%function",
        ".thumb_func",
        ".p2align 2",
        "ganglion_requant_i32:",
        "push {{r4, r5, r6, r7, r8, r9, lr}}",
        "ldr r4, [sp, #28]",
        "ldr r5, [sp, #32]",
        "ldr r7, [sp, #36]",
        "ldr r6, [sp, #40]",
        "mov lr, r5",
        "cmp r7, #1",
        "beq 11f",
        "bhi 12f",
        // Mode 0: no activation, saturate to int16.
        requant_loop!("ssat r9, #16, r9\n"),
        // Mode 1: ReLU, [0, 32767].
        "11:",
        requant_loop!("usat r9, #15, r9\n"),
        // Mode 2: [lo r6, hi r7] (hi >= lo).
        "12:",
        "ldr r7, [sp, #44]",
        requant_loop!(concat!(
            "cmp r9, r6\n",
            "it lt\n",
            "movlt r9, r6\n",
            "cmp r9, r7\n",
            "it gt\n",
            "movgt r9, r7\n",
        )),
        "9:",
        "sub r0, lr, r5",
        "pop {{r4, r5, r6, r7, r8, r9, pc}}",
        ".size ganglion_requant_i32, . - ganglion_requant_i32",
        //
        // ganglion_lstm_gates(ax r0, ah r1, bias r2, mult_x r3, shift_x [sp], mult_h [sp+4],
        // shift_h [sp+8], n [sp+12]) -> rows done: see lstm::gates_q12.
        ".section .text.ganglion_lstm_gates,\"ax\",%progbits",
        ".global ganglion_lstm_gates",
        ".type ganglion_lstm_gates,%function",
        ".thumb_func",
        ".p2align 2",
        "ganglion_lstm_gates:",
        "push {{r4, r5, r6, r7, r8, r9, r10, r11, lr}}",
        "ldr r4, [sp, #36]",
        "ldr r5, [sp, #40]",
        "ldr r6, [sp, #44]",
        "ldr r7, [sp, #48]",
        "mov lr, r7",
        "2:",
        "ldrb r8, [r4], #1",
        "sub r8, r8, #33",
        "cmp r8, #29",
        "bhi 9f",
        "ldrb r10, [r6], #1",
        "sub r10, r10, #33",
        "cmp r10, #29",
        "bhi 9f",
        "ldr r9, [r0]",
        "ldr r12, [r2], #4",
        "add r9, r9, r12",
        "ldr r12, [r3], #4",
        rq_fast!(),
        "mov r11, r9",
        "mov r8, r10",
        "ldr r9, [r1], #4",
        "ldr r12, [r5], #4",
        rq_fast!(),
        // Both parts are within +-2^29 here, so their i32 sum is exact.
        "add r9, r9, r11",
        "ssat r9, #16, r9",
        "str r9, [r0], #4",
        "subs r7, r7, #1",
        "bne 2b",
        "9:",
        "sub r0, lr, r7",
        "pop {{r4, r5, r6, r7, r8, r9, r10, r11, pc}}",
        ".size ganglion_lstm_gates, . - ganglion_lstm_gates",
    );

    unsafe extern "C" {
        /// `blocks` blocks of 4 rows x `4 groups` columns: for block b, acc[4b..4b+4] =
        /// the 4 rows' sums over x[..4 groups]. `w` and `x` word-aligned; `groups`,
        /// `blocks` >= 1.
        pub fn ganglion_matvec_i8(
            w: *const u8,
            x: *const i16,
            groups: u32,
            blocks: u32,
            acc: *mut i32,
        );
        /// Requantize rows while their shift is in 33..=62; returns how many were done (the
        /// caller does the next one on the general path and calls again). `mode` 0: no
        /// clamp (int16 saturation), 1: [0, 32767], 2: [lo, hi] with hi >= lo. `n` >= 1.
        pub fn ganglion_requant_i32(
            acc: *const i32,
            bias: *const u8,
            mult: *const u8,
            shift: *const u8,
            y: *mut i16,
            n: u32,
            mode: u32,
            lo: i32,
            hi: i32,
        ) -> u32;
        /// LSTM gate pre-activations in place of `ax` while both shifts are in 33..=62;
        /// returns how many rows were done. `n` >= 1.
        pub fn ganglion_lstm_gates(
            ax: *mut i32,
            ah: *const i32,
            bias: *const u8,
            mult_x: *const u8,
            shift_x: *const u8,
            mult_h: *const u8,
            shift_h: *const u8,
            n: u32,
        ) -> u32;
    }
}

/// Accumulate `acc[r] = sum_k W[r][k] x[k]` for an int16 matrix in row-blocked layout (each
/// row's 4 weights of a group in natural order), in i64 (`SMLALD` on ARM).
pub fn matvec_i16(w: &[u8], x: &[i16], cols_p: usize, acc: &mut [i64]) {
    for_each_block(w, x, cols_p, 32, acc, block_i16);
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

// SMLALD through `asm!` (`pair_i16_asm`).
#[allow(unsafe_code)]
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
// An `asm!` block; the caller checks the lengths.
#[allow(unsafe_code)]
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

/// The requantization sections of a layer, as BLOB.md lists them: per output row an int32
/// bias (little-endian), an int32 multiplier M and a shift byte S.
#[derive(Clone, Copy, Debug, Default)]
pub struct Requant<'a> {
    /// int32 bias per row, in accumulator units.
    pub bias: &'a [u8],
    /// int32 multiplier M per row.
    pub mult: &'a [u8],
    /// Shift S per row.
    pub shift: &'a [u8],
}

impl<'a> Requant<'a> {
    /// Row `i` alone (empty sections past the end).
    #[inline]
    pub fn row(&self, i: usize) -> Requant<'a> {
        Requant {
            bias: self.bias.get(4 * i..4 * i + 4).unwrap_or(&[]),
            mult: self.mult.get(4 * i..4 * i + 4).unwrap_or(&[]),
            shift: self.shift.get(i..i + 1).unwrap_or(&[]),
        }
    }

    /// (bias, M, S) of each row in turn.
    #[inline(always)]
    pub fn iter(&self) -> impl Iterator<Item = (i32, i32, u8)> + 'a {
        le_i32s(self.bias)
            .zip(le_i32s(self.mult))
            .zip(self.shift.iter().copied())
            .map(|((b, m), s)| (b, m, s))
    }
}

/// A row accumulator of the mat-vecs (i32 for int8 weights, i64 for int16) and its
/// requantization to an int16 output.
pub trait Accumulator: Copy + Default {
    /// `clamp(sat16(rq(self + bias, m, s)))`, the sum wrapping as the accumulator does.
    fn requant(self, bias: i32, m: i32, s: u8, clamp: Clamp) -> i16;
}

impl Accumulator for i32 {
    #[inline(always)]
    fn requant(self, bias: i32, m: i32, s: u8, clamp: Clamp) -> i16 {
        requant_clamp(self.wrapping_add(bias), m, s, clamp.lo, clamp.hi)
    }
}

impl Accumulator for i64 {
    #[inline(always)]
    fn requant(self, bias: i32, m: i32, s: u8, clamp: Clamp) -> i16 {
        let v = sat16(rq_i64(self.wrapping_add(bias as i64), m, s));
        v.clamp(clamp.lo, clamp.hi)
    }
}

/// Requantize accumulators: `y[r] = clamp(sat16(rq(acc[r] + bias[r], M[r], S[r])))`.
///
/// As many rows as the shortest of `acc`, `rq` and `y` give. On ARM, rows with a shift in
/// 33..=62 (all of them in practice) go through `arm::ganglion_requant_i32` (15
/// instructions a row); the others, and every row on the host, through
/// [`requant_rows_portable`]'s arithmetic: the results are the same bit for bit.
#[inline]
// Calls the hand-written ARM kernel (see `arm`); portable code elsewhere.
#[cfg_attr(target_arch = "arm", allow(unsafe_code))]
pub fn requant_rows(acc: &[i32], rq: &Requant<'_>, clamp: Clamp, y: &mut [i16]) {
    #[cfg(target_arch = "arm")]
    {
        let n = y
            .len()
            .min(acc.len())
            .min(rq.bias.len() / 4)
            .min(rq.mult.len() / 4)
            .min(rq.shift.len());
        let hi = clamp.hi.max(clamp.lo);
        let mode = match (clamp.lo, hi) {
            (i16::MIN, i16::MAX) => 0,
            (0, i16::MAX) => 1,
            _ => 2,
        };
        let mut i = 0usize;
        while i < n {
            // SAFETY: the kernel reads at most n - i entries of acc, bias (4 bytes each), mult
            // (4 bytes each), shift, from index i, and writes as many of y: all within the
            // slices since n is the shortest length. LDR/LDRH tolerate any alignment.
            let done = unsafe {
                arm::ganglion_requant_i32(
                    acc.as_ptr().add(i),
                    rq.bias.as_ptr().add(4 * i),
                    rq.mult.as_ptr().add(4 * i),
                    rq.shift.as_ptr().add(i),
                    y.as_mut_ptr().add(i),
                    (n - i) as u32,
                    mode,
                    i32::from(clamp.lo),
                    i32::from(hi),
                )
            } as usize;
            i += done;
            if i < n {
                // A row with a shift outside 33..=62: the general path.
                requant_rows_portable(
                    acc.get(i..i + 1).unwrap_or(&[]),
                    &rq.row(i),
                    clamp,
                    y.get_mut(i..i + 1).unwrap_or(&mut []),
                );
                i += 1;
            }
        }
    }
    #[cfg(not(target_arch = "arm"))]
    requant_rows_portable(acc, rq, clamp, y);
}

/// The portable reference of [`requant_rows`], and the requantization of 64-bit
/// accumulators everywhere.
#[inline]
pub fn requant_rows_portable<A: Accumulator>(
    acc: &[A],
    rq: &Requant<'_>,
    clamp: Clamp,
    y: &mut [i16],
) {
    for ((y, a), (b, m, s)) in y.iter_mut().zip(acc).zip(rq.iter()) {
        *y = a.requant(b, m, s, clamp);
    }
}

/// A mat-vec kernel: `acc[r] = sum_k W[r][k] x[k]` over `cols_p` padded columns.
pub type MatVec<A> = fn(w: &[u8], x: &[i16], cols_p: usize, acc: &mut [A]);

/// A requantization of accumulator rows to int16 outputs ([`requant_rows`]).
pub type RequantRows<A> = fn(acc: &[A], rq: &Requant<'_>, clamp: Clamp, y: &mut [i16]);

/// A weight storage type of the dense layers, with its mat-vec: `i8` (int8 weights, i32
/// sums) or `i16` (int16 weights, i64 sums), laid out row-blocked as BLOB.md describes (see
/// [`pack`]); stored as its little-endian bytes.
pub trait Weight: Copy + Default + Into<i16> {
    /// The row accumulator.
    type Acc: Accumulator;
    /// Where a row's 4 weights of a group of columns are stored: offsets from the group's
    /// first column, in storage order.
    const GROUP_ORDER: [usize; 4];
    /// The mat-vec ([`matvec_i8`], [`matvec_i16`]).
    const MATVEC: MatVec<Self::Acc>;
    /// The requantization of its sums (the ARM kernel's [`requant_rows`] for i32, the
    /// portable loop for i64).
    const REQUANT_ROWS: RequantRows<Self::Acc>;
}

impl Weight for i8 {
    type Acc = i32;
    // Interleaved for SXTB16 (module docs).
    const GROUP_ORDER: [usize; 4] = [0, 2, 1, 3];
    const MATVEC: MatVec<i32> = matvec_i8;
    const REQUANT_ROWS: RequantRows<i32> = requant_rows;
}

impl Weight for i16 {
    type Acc = i64;
    const GROUP_ORDER: [usize; 4] = [0, 1, 2, 3];
    const MATVEC: MatVec<i64> = matvec_i16;
    const REQUANT_ROWS: RequantRows<i64> = requant_rows_portable;
}

/// Largest padded row count of one matrix (LSTM gates: 4 x 128).
pub const MAX_ROWS: usize = 4 * ganglion_protocol::blob::MAX_LSTM_HIDDEN;

/// A dense layer with `W` weights (`dense::<i8>`, `dense::<i16>`):
/// `y = clamp(requant(W x + b))`, `x` padded to `pad4(in_dim)` values, `y.len()` outputs;
/// `bias`, `mult`, `shift` are the layer's [`Requant`] sections.
// The sections come as separate slices rather than a `Requant`: a struct built by the
// caller costs ~19 instructions a call on the Cortex-M7 (stores, then loads through a
// pointer), a tenth of a small layer; inside, it is scalarized away.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
pub fn dense<W: Weight>(
    w: &[u8],
    bias: &[u8],
    mult: &[u8],
    shift: &[u8],
    x: &[i16],
    in_dim: usize,
    clamp: Clamp,
    acc: &mut [W::Acc; MAX_ROWS],
    y: &mut [i16],
) {
    let cols_p = ganglion_protocol::blob::pad4(in_dim);
    let rows_p = ganglion_protocol::blob::pad4(y.len()).min(MAX_ROWS);
    let acc = acc.get_mut(..rows_p).unwrap_or(&mut []);
    (W::MATVEC)(w, x, cols_p, acc);
    let rq = Requant { bias, mult, shift };
    (W::REQUANT_ROWS)(acc, &rq, clamp, y);
}

/// Lay out a row-major `rows x cols` matrix in the row-blocked blob order of its weight type
/// (int8 interleaved, int16 in natural order). `out` must hold
/// `size_of::<W>() * pad4(rows) * pad4(cols)` bytes; returns false when it does not.
pub fn pack<W: Weight>(w: &[W], rows: usize, cols: usize, out: &mut [u8]) -> bool {
    let bytes = size_of::<W>();
    let (rp, cp) = (
        ganglion_protocol::blob::pad4(rows),
        ganglion_protocol::blob::pad4(cols),
    );
    if out.len() != bytes * rp * cp || w.len() != rows * cols {
        return false;
    }
    let get = |r: usize, c: usize| -> W {
        if r < rows && c < cols {
            w.get(r * cols + c).copied().unwrap_or_default()
        } else {
            W::default()
        }
    };
    let mut it = out.chunks_exact_mut(bytes);
    for b in 0..rp / 4 {
        for g in 0..cp / 4 {
            for r in 0..4 {
                for k in W::GROUP_ORDER {
                    if let Some(o) = it.next() {
                        // The low bytes of the sign-extended value: an int8's own byte.
                        let le = get(4 * b + r, 4 * g + k).into().to_le_bytes();
                        for (o, byte) in o.iter_mut().zip(le) {
                            *o = byte;
                        }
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

    /// `W::MATVEC` over random `rows x cols` matrices (weights `weight(u32)`) and inputs:
    /// the exact sums, and 0 in the padding rows.
    fn check_matvec<W: Weight>(seed: u64, shapes: &[(usize, usize)], weight: fn(u32) -> W)
    where
        W::Acc: Into<i64>,
    {
        let mut rng = Rng::new(seed);
        for &(rows, cols) in shapes {
            let w: Vec<W> = (0..rows * cols).map(|_| weight(rng.next_u32())).collect();
            let (rp, cp) = (crate::nn::pad4(rows), crate::nn::pad4(cols));
            let x: Vec<i16> = (0..cp)
                .map(|i| if i < cols { rng.next_u32() as i16 } else { 0 })
                .collect();
            let mut packed = vec![0u8; size_of::<W>() * rp * cp];
            assert!(pack(&w, rows, cols, &mut packed));
            let mut acc = vec![W::Acc::default(); rp];
            (W::MATVEC)(&packed, &x, cp, &mut acc);
            for (r, a) in acc.iter().enumerate() {
                let e: i64 = (0..cols)
                    .filter(|_| r < rows)
                    .map(|c| i64::from(w[r * cols + c].into()) * x[c] as i64)
                    .sum();
                assert_eq!((*a).into(), e, "{rows}x{cols} row {r}");
            }
        }
    }

    #[test]
    fn matvec_i8_matches_naive_sums() {
        let shapes = [
            (1, 1),
            (3, 7),
            (9, 9),
            (16, 13),
            (128, 128),
            (512, 128),
            (5, 64),
        ];
        check_matvec(11, &shapes, |u| u as i8);
    }

    #[test]
    fn matvec_i16_matches_naive_sums() {
        check_matvec(12, &[(1, 1), (3, 7), (128, 128), (6, 20)], |u| u as i16);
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
        assert!(pack(&wq, rows, cols, &mut packed));
        let xq: Vec<i16> = xf.iter().map(|v| libm::round(v / sx) as i16).collect();
        let mut acc = [0i32; MAX_ROWS];
        let mut y = vec![0i16; rows];
        let (b, m, s) = (&bias, &mult, &shift);
        dense::<i8>(&packed, b, m, s, &xq, cols, Clamp::NONE, &mut acc, &mut y);
        let mut worst = 0f64;
        for r in 0..rows {
            let e: f64 = bf[r] + (0..cols).map(|c| wf[r * cols + c] * xf[c]).sum::<f64>();
            worst = worst.max((y[r] as f64 * sy - e).abs());
        }
        // int8 weights: relative error ~ 1/254 per weight, sqrt(24) random terms of size ~1.
        assert!(worst < 0.05, "worst abs error {worst}");
    }
}
