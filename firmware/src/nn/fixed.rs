//! Fixed-point primitives: requantization by a 32-bit multiplier and a right shift, with
//! rounding (half up) and saturation, as BLOB.md defines it.

/// `(acc * m + 2^(s-1)) >> s`, not saturated. `s` is at most 62 (the blob parser checks it).
///
/// The product of two i32 fits in 62 bits plus sign and the rounding term in 61, so the sum
/// never overflows an i64.
#[inline(always)]
pub fn rq_i32(acc: i32, m: i32, s: u8) -> i64 {
    let p = acc as i64 * m as i64;
    if s > 32 {
        // The usual case. With p = H 2^32 + L (L < 2^32) and 2^(s-1) a multiple of 2^32,
        // (p + 2^(s-1)) >> s == (H + 2^(t-1)) >> t with t = s - 32: one 32-bit add and shift
        // (a variable 64-bit shift costs a branchy sequence on Cortex-M). |H| <= 2^30, so the
        // add cannot overflow.
        let t = (s as u32 - 32).min(30);
        let h = (p >> 32) as i32;
        (h.wrapping_add(1 << (t - 1)) >> t) as i64
    } else if s == 0 {
        p
    } else {
        let s = (s as u32).min(62);
        (p + (1i64 << (s - 1))) >> s
    }
}

/// [`rq_i32`] for 64-bit accumulators (int16 x int16 layers), computed in i128.
#[inline(always)]
pub fn rq_i64(acc: i64, m: i32, s: u8) -> i64 {
    let p = acc as i128 * m as i128;
    let r = if s == 0 {
        p
    } else {
        let s = (s as u32).min(62);
        (p + (1i128 << (s - 1))) >> s
    };
    r.clamp(i64::MIN as i128, i64::MAX as i128) as i64
}

/// Saturate to int16.
#[inline(always)]
pub fn sat16(v: i64) -> i16 {
    v.clamp(i16::MIN as i64, i16::MAX as i64) as i16
}

/// Saturate an i64 to i32.
#[inline(always)]
pub fn sat32(v: i64) -> i32 {
    v.clamp(i32::MIN as i64, i32::MAX as i64) as i32
}

/// Requantize and clamp to `[lo, hi]` (an int16 range: saturation and activation at once).
#[inline(always)]
pub fn requant_clamp(acc: i32, m: i32, s: u8, lo: i16, hi: i16) -> i16 {
    let v = rq_i32(acc, m, s);
    let v = if v > i32::MAX as i64 {
        i32::MAX
    } else if v < i32::MIN as i64 {
        i32::MIN
    } else {
        v as i32
    };
    v.clamp(lo as i32, hi.max(lo) as i32) as i16
}

/// Requantize and saturate to int16.
#[inline(always)]
pub fn requant(acc: i32, m: i32, s: u8) -> i16 {
    sat16(rq_i32(acc, m, s))
}

/// Rounding arithmetic right shift by `s` (0..=62) of an i64.
#[inline(always)]
pub fn rshift_round(v: i64, s: u32) -> i64 {
    if s == 0 {
        v
    } else {
        let s = s.min(62);
        (v + (1i64 << (s - 1))) >> s
    }
}

/// Encode a positive real multiplier `r` as (M, S) with `r ~ M / 2^S`, M in [2^30, 2^31)
/// where the shift range allows it. Used by the quantizer (host) and tests.
pub fn encode_multiplier(r: f64) -> (i32, u8) {
    if !(r.is_finite() && r > 0.0) {
        return (0, 0);
    }
    let (f, e) = libm::frexp(r); // r = f 2^e, f in [0.5, 1)
    let mut m = libm::round(f * 2147483648.0) as i64;
    let mut s = 31 - e as i64;
    if m >= 1 << 31 {
        m >>= 1;
        s -= 1;
    }
    if s < 0 {
        // r >= 2^31: the largest representable multiplier; outputs saturate anyway.
        return (i32::MAX, 0);
    }
    if s > 62 {
        let extra = (s - 62).min(63) as u32;
        m = rshift_round(m, extra);
        s = 62;
    }
    (m as i32, s as u8)
}

/// Quantize a real value to int16 with step `inv_scale^-1` (round half away from zero via
/// `libm::roundf`, saturate; NaN gives 0). f32 and libm so host and MCU agree bit for bit.
#[inline]
pub fn quantize_input(x: f32, inv_scale: f32) -> i16 {
    let v = libm::roundf(x * inv_scale);
    // `as` saturates and maps NaN to 0.
    (v as i32).clamp(i16::MIN as i32, i16::MAX as i32) as i16
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requant_rounds_half_up_and_saturates() {
        // M = 2^30, S = 31: multiply by 1/2.
        let (m, s) = (1 << 30, 31);
        assert_eq!(requant(3, m, s), 2); // 1.5 -> 2
        assert_eq!(requant(-3, m, s), -1); // -1.5 -> -1 (half up)
        assert_eq!(requant(5, m, s), 3);
        assert_eq!(requant(4, m, s), 2);
        assert_eq!(requant(1 << 20, m, s), i16::MAX);
        assert_eq!(requant(-(1 << 20), m, s), i16::MIN);
        assert_eq!(requant(i32::MIN, i32::MAX, 62), -1);
        assert_eq!(
            rq_i32(i32::MAX, i32::MAX, 0),
            i32::MAX as i64 * i32::MAX as i64
        );
    }

    #[test]
    fn requant_matches_exact_rational_rounding() {
        // Against floor(acc * M / 2^S + 1/2) computed in i128.
        let mut seed = 0x1234_5678_9abc_def0u64;
        for _ in 0..20_000 {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            let acc = (seed as i32) >> (seed >> 59);
            let m = ((seed >> 32) as i32).wrapping_abs().max(0);
            let s = ((seed >> 40) % 63) as u8;
            let exact = if s == 0 {
                acc as i128 * m as i128
            } else {
                let num = 2 * acc as i128 * m as i128 + (1i128 << s);
                num.div_euclid(1i128 << (s + 1))
            };
            assert_eq!(rq_i32(acc, m, s) as i128, exact, "acc {acc} m {m} s {s}");
            assert_eq!(rq_i64(acc as i64, m, s) as i128, exact);
        }
    }

    #[test]
    fn multiplier_encoding() {
        for &r in &[1.0, 0.5, 0.3, 1e-3, 1e-9, 3.7, 1234.5, 1e-17] {
            let (m, s) = encode_multiplier(r);
            let back = m as f64 / libm::pow(2.0, s as f64);
            assert!(
                (back - r).abs() <= r * 1e-9 + libm::pow(2.0, -62.0),
                "{r}: {m} {s}"
            );
        }
        assert_eq!(encode_multiplier(0.0), (0, 0));
        assert_eq!(encode_multiplier(1e12).0, i32::MAX);
    }

    #[test]
    fn input_quantization() {
        assert_eq!(quantize_input(0.5, 10.0), 5);
        assert_eq!(quantize_input(0.25, 2.0), 1); // 0.5 rounds away from zero
        assert_eq!(quantize_input(-0.25, 2.0), -1);
        assert_eq!(quantize_input(1e9, 1.0), i16::MAX);
        assert_eq!(quantize_input(f32::NAN, 1.0), 0);
        assert_eq!(quantize_input(f32::NEG_INFINITY, 1.0), i16::MIN);
    }
}
