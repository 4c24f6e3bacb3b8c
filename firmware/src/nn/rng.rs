//! Seeded sampling: a xoshiro128++ generator (seeded by SplitMix64) whose whole state can be
//! read and restored, so a run replays exactly.

use super::engine::Output;

/// xoshiro128++: 128 bits of state, 32-bit outputs, fast on a Cortex-M.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rng {
    s: [u32; 4],
}

impl Rng {
    /// A generator from a 64-bit seed (SplitMix64 expands it; any seed is fine, 0 included).
    pub const fn new(seed: u64) -> Rng {
        const fn splitmix(z: u64) -> u64 {
            let mut x = z;
            x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            x ^ (x >> 31)
        }
        let a = splitmix(seed.wrapping_add(0x9E37_79B9_7F4A_7C15));
        let b = splitmix(seed.wrapping_add(0x9E37_79B9_7F4A_7C15_u64.wrapping_mul(2)));
        let s = [a as u32, (a >> 32) as u32, b as u32, (b >> 32) as u32];
        Rng::from_state(s)
    }

    /// Restore a state taken with [`Rng::state`] (an all-zero state is replaced by a fixed one).
    pub const fn from_state(s: [u32; 4]) -> Rng {
        if s[0] | s[1] | s[2] | s[3] == 0 {
            Rng { s: [1, 0, 0, 0] }
        } else {
            Rng { s }
        }
    }

    /// The state, for checkpoints and telemetry.
    pub const fn state(&self) -> [u32; 4] {
        self.s
    }

    /// Next 32 random bits.
    pub fn next_u32(&mut self) -> u32 {
        let s = &mut self.s;
        let r = s[0].wrapping_add(s[3]).rotate_left(7).wrapping_add(s[0]);
        let t = s[1] << 9;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(11);
        r
    }

    /// Uniform in [0, 1) with 32 bits of resolution (f64: exact on every platform).
    pub fn uniform(&mut self) -> f64 {
        self.next_u32() as f64 / 4294967296.0
    }
}

/// Draw an action from the Q15 probabilities of `out` (integer arithmetic only, so the draw
/// is the same on host and MCU). Returns `out.argmax` when the network has no softmax head.
pub fn sample(out: &Output, rng: &mut Rng) -> usize {
    let n = out.n_actions;
    let probs = out.probs_q15.get(..n).unwrap_or(&[]);
    let total: u32 = probs.iter().map(|p| (*p).max(0) as u32).sum();
    if total == 0 {
        return out.argmax;
    }
    // Uniform in [0, total) by a 32x32 -> 64 multiply (no modulo bias worth speaking of).
    let u = ((rng.next_u32() as u64 * total as u64) >> 32) as u32;
    let mut cum = 0u32;
    for (k, p) in probs.iter().enumerate() {
        cum += (*p).max(0) as u32;
        if u < cum {
            return k;
        }
    }
    out.argmax
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replayable_and_well_spread() {
        let mut a = Rng::new(42);
        let first: [u32; 4] = [a.next_u32(), a.next_u32(), a.next_u32(), a.next_u32()];
        let mut b = Rng::new(42);
        assert_eq!(
            first,
            [b.next_u32(), b.next_u32(), b.next_u32(), b.next_u32()]
        );
        let mut c = Rng::from_state(b.state());
        assert_eq!(b.next_u32(), c.next_u32());
        let mean: f64 = (0..10_000).map(|_| a.uniform()).sum::<f64>() / 10_000.0;
        assert!((mean - 0.5).abs() < 0.02);
    }

    #[test]
    fn sampling_follows_probabilities() {
        let mut out = Output::new();
        out.n_actions = 3;
        out.probs_q15[..3].copy_from_slice(&[16384, 8192, 8192]);
        let mut rng = Rng::new(7);
        let mut counts = [0usize; 3];
        for _ in 0..30_000 {
            counts[sample(&out, &mut rng)] += 1;
        }
        assert!(
            (counts[0] as f64 / 30_000.0 - 0.5).abs() < 0.02,
            "{counts:?}"
        );
        assert!(
            (counts[1] as f64 / 30_000.0 - 0.25).abs() < 0.02,
            "{counts:?}"
        );
        out.probs_q15[..3].copy_from_slice(&[0, 0, 32767]);
        assert!((0..100).all(|_| sample(&out, &mut rng) == 2));
    }
}
