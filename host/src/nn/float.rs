//! The scalar type the networks are generic over.
//!
//! Training runs in `f32`; the gradient checks instantiate the very same code with `f64` so
//! that finite differences are accurate enough to compare at a relative error of 1e-4
//! (in `f32`, central differences carry ~1e-3 of rounding noise at these sizes).

use core::fmt::Debug;
use core::ops::{Add, AddAssign, Div, DivAssign, Mul, MulAssign, Neg, Sub, SubAssign};

/// A real number type (`f32` or `f64`) with the few functions the layers need.
pub trait Float:
    Copy
    + Default
    + Debug
    + PartialOrd
    + Send
    + Sync
    + 'static
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + DivAssign
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// Smallest positive normal number (anything below is a denormal).
    const MIN_POSITIVE: Self;
    /// Conversion from `f64` (rounding to nearest).
    fn from_f64(v: f64) -> Self;
    /// Conversion to `f64` (exact).
    fn to_f64(self) -> f64;
    /// e^x.
    fn exp(self) -> Self;
    /// Natural logarithm.
    fn ln(self) -> Self;
    /// Hyperbolic tangent.
    fn tanh(self) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
    /// Absolute value.
    fn abs(self) -> Self;
    /// Larger of two values.
    fn max(self, o: Self) -> Self;
    /// Smaller of two values.
    fn min(self, o: Self) -> Self;
    /// Whether the value is neither infinite nor NaN.
    fn is_finite(self) -> bool;
    /// x^n for an integer n.
    fn powi(self, n: i32) -> Self;
    /// e^x by an inlined, branch-free formula the compiler can vectorise (the LSTM's gate
    /// activations); `f64` keeps the library's `exp`, so the gradient checks stay exact.
    fn exp_fast(self) -> Self;
}

/// e^x for f32 without a library call: x = n ln 2 + r with n = round(x / ln 2) (by the
/// 1.5·2^23 trick: float adds only), Cephes' degree-7 polynomial for e^r on
/// |r| ≤ ln2 / 2, and 2^n built in the exponent bits. Within 2 ulp of `f32::exp` on
/// [-87, 88] (tested); the input is clamped there, so the result is always a normal number
/// (no denormals with flush-to-zero, no overflow).
#[inline(always)]
fn exp_f32(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.clamp(-87.0, 88.0);
    let t = x * core::f32::consts::LOG2_E + MAGIC;
    let n = t - MAGIC;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.987_569_1e-4f32;
    let p = p * r + 1.398_2e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    // The low mantissa bits of t hold n (two's complement around MAGIC's bit pattern).
    let k = (t.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32);
    y * f32::from_bits(((k + 127) << 23) as u32)
}

macro_rules! impl_float {
    ($t:ty, $exp_fast:path) => {
        impl Float for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            const MIN_POSITIVE: Self = <$t>::MIN_POSITIVE;
            #[inline(always)]
            fn from_f64(v: f64) -> Self {
                v as $t
            }
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline(always)]
            fn exp(self) -> Self {
                <$t>::exp(self)
            }
            #[inline(always)]
            fn ln(self) -> Self {
                <$t>::ln(self)
            }
            #[inline(always)]
            fn tanh(self) -> Self {
                <$t>::tanh(self)
            }
            #[inline(always)]
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            #[inline(always)]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            #[inline(always)]
            fn max(self, o: Self) -> Self {
                <$t>::max(self, o)
            }
            #[inline(always)]
            fn min(self, o: Self) -> Self {
                <$t>::min(self, o)
            }
            #[inline(always)]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            #[inline(always)]
            fn powi(self, n: i32) -> Self {
                <$t>::powi(self, n)
            }
            #[inline(always)]
            fn exp_fast(self) -> Self {
                $exp_fast(self)
            }
        }
    };
}
impl_float!(f32, exp_f32);
impl_float!(f64, f64::exp);

/// The largest `err(x)` over `x = i * 1e-4` for `i` in `range` (the approximations' tests).
#[cfg(test)]
pub(crate) fn worst_on_grid(
    range: core::ops::RangeInclusive<i32>,
    err: impl Fn(f32) -> f64,
) -> f64 {
    range.map(|i| err(i as f32 * 1e-4)).fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_is_within_two_ulp_of_libm_and_saturates_to_normal_numbers() {
        let worst = worst_on_grid(-870_000..=880_000, |x| {
            let (a, b) = (x.exp_fast() as f64, (x as f64).exp());
            ((a - b) / b).abs()
        });
        assert!(worst < 2.5e-7, "worst relative error {worst}");
        assert!(f32::INFINITY.exp_fast().is_finite());
        assert!((-1e4f32).exp_fast() >= f32::MIN_POSITIVE);
        assert_eq!(0.3f64.exp_fast(), 0.3f64.exp());
    }
}
