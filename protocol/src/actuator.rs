//! Actuator frames in the MIT mini-cheetah convention (CubeMars / T-motor "MIT mode").
//!
//! Command (8 bytes, big-endian bit-packed): position 16 bit, velocity 12, kp 12, kd 12,
//! feed-forward torque 12. Reply (6 bytes): module id, position 16, velocity 12, torque 12.
//! Values map linearly onto `[min, max]` of each field's range. Unlike the reference
//! firmware, which truncates, we clamp and *round*, so the error is at most half an LSB.

/// Per-module ranges of the fixed-point fields.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Limits {
    /// Position range, rad (symmetric: -p_max..p_max).
    pub p_max: f32,
    /// Velocity range, rad/s (symmetric).
    pub v_max: f32,
    /// Largest stiffness, N m / rad (range 0..kp_max).
    pub kp_max: f32,
    /// Largest damping, N m s / rad (range 0..kd_max).
    pub kd_max: f32,
    /// Torque range, N m (symmetric).
    pub t_max: f32,
}

impl Limits {
    /// The MIT mini-cheetah ranges: ±12.5 rad, ±65 rad/s, kp 0..500, kd 0..5, ±18 N m (the
    /// default, and the ranges of the paper's modules in both robots).
    pub const MIT: Limits = Limits {
        p_max: 12.5,
        v_max: 65.0,
        kp_max: 500.0,
        kd_max: 5.0,
        t_max: 18.0,
    };
}

impl Default for Limits {
    /// [`Limits::MIT`].
    fn default() -> Self {
        Self::MIT
    }
}

/// An impedance command: tau = kp (p_des - p) + kd (v_des - v) + t_ff.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Command {
    /// Desired position, rad.
    pub p_des: f32,
    /// Desired velocity, rad/s.
    pub v_des: f32,
    /// Stiffness.
    pub kp: f32,
    /// Damping.
    pub kd: f32,
    /// Feed-forward torque, N m.
    pub t_ff: f32,
}

/// A module's reply.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Feedback {
    /// The module id that answered.
    pub module: u8,
    /// Position, rad.
    pub p: f32,
    /// Velocity, rad/s.
    pub v: f32,
    /// Torque (or current scaled to torque), N m.
    pub t: f32,
}

/// Special frames (8 bytes, all 0xFF but the last).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Special {
    /// Enter motor mode (last byte 0xFC).
    EnterMotorMode,
    /// Exit motor mode (0xFD).
    ExitMotorMode,
    /// Set the current position as zero (0xFE).
    SetZero,
}

impl Special {
    /// The 8 data bytes.
    pub const fn bytes(self) -> [u8; 8] {
        let last = match self {
            Special::EnterMotorMode => 0xFC,
            Special::ExitMotorMode => 0xFD,
            Special::SetZero => 0xFE,
        };
        [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, last]
    }

    /// Recognise a special frame.
    pub fn parse(data: &[u8]) -> Option<Special> {
        match data {
            [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFC] => Some(Special::EnterMotorMode),
            [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFD] => Some(Special::ExitMotorMode),
            [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFE] => Some(Special::SetZero),
            _ => None,
        }
    }
}

/// Why actuator bytes could not be decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CodecError {
    /// The frame has the wrong number of data bytes.
    BadLength {
        /// Expected length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// A command frame that is one of the special frames.
    Special(Special),
}

impl core::fmt::Display for CodecError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            CodecError::BadLength { expected, got } => {
                write!(f, "actuator frame of {got} bytes, expected {expected}")
            }
            CodecError::Special(s) => write!(f, "special frame {s:?}, not a command"),
        }
    }
}

// core::error::Error (Rust 1.81): the firmware gets `?` and `dyn Error` without std.
impl core::error::Error for CodecError {}

/// Float to an unsigned `bits`-wide integer over `[min, max]`, clamped and rounded.
pub fn float_to_uint(x: f32, min: f32, max: f32, bits: u32) -> u16 {
    let full = ((1u32 << bits) - 1) as f32;
    let span = max - min;
    // Also catches a NaN span.
    if span.is_nan() || span <= 0.0 {
        return 0;
    }
    // NaN maps to the middle of the range rather than to an extreme.
    let x = if x.is_nan() { (min + max) * 0.5 } else { x };
    let q = ((x - min) / span * full + 0.5) as i64; // `as` saturates; +0.5 then floor = round
    q.clamp(0, full as i64) as u16
}

/// Unsigned `bits`-wide integer back to a float over `[min, max]`.
pub fn uint_to_float(u: u16, min: f32, max: f32, bits: u32) -> f32 {
    let full = ((1u32 << bits) - 1) as f32;
    (u as f32) * (max - min) / full + min
}

/// Size of one least-significant bit of a field.
pub fn lsb(min: f32, max: f32, bits: u32) -> f32 {
    (max - min) / ((1u32 << bits) - 1) as f32
}

impl Command {
    /// Pack into the 8 command bytes, clamping every field into its range.
    pub fn encode(&self, l: &Limits) -> [u8; 8] {
        let p = float_to_uint(self.p_des, -l.p_max, l.p_max, 16);
        let v = float_to_uint(self.v_des, -l.v_max, l.v_max, 12);
        let kp = float_to_uint(self.kp, 0.0, l.kp_max, 12);
        let kd = float_to_uint(self.kd, 0.0, l.kd_max, 12);
        let t = float_to_uint(self.t_ff, -l.t_max, l.t_max, 12);
        [
            (p >> 8) as u8,
            (p & 0xFF) as u8,
            (v >> 4) as u8,
            (((v & 0xF) << 4) | (kp >> 8)) as u8,
            (kp & 0xFF) as u8,
            (kd >> 4) as u8,
            (((kd & 0xF) << 4) | (t >> 8)) as u8,
            (t & 0xFF) as u8,
        ]
    }

    /// Unpack 8 command bytes (what a module does).
    pub fn decode(data: &[u8], l: &Limits) -> Result<Command, CodecError> {
        let b: [u8; 8] = data.try_into().map_err(|_| CodecError::BadLength {
            expected: 8,
            got: data.len(),
        })?;
        if let Some(s) = Special::parse(&b) {
            return Err(CodecError::Special(s));
        }
        let [b0, b1, b2, b3, b4, b5, b6, b7] = b.map(u16::from);
        let p = (b0 << 8) | b1;
        let v = (b2 << 4) | (b3 >> 4);
        let kp = ((b3 & 0xF) << 8) | b4;
        let kd = (b5 << 4) | (b6 >> 4);
        let t = ((b6 & 0xF) << 8) | b7;
        Ok(Command {
            p_des: uint_to_float(p, -l.p_max, l.p_max, 16),
            v_des: uint_to_float(v, -l.v_max, l.v_max, 12),
            kp: uint_to_float(kp, 0.0, l.kp_max, 12),
            kd: uint_to_float(kd, 0.0, l.kd_max, 12),
            t_ff: uint_to_float(t, -l.t_max, l.t_max, 12),
        })
    }
}

impl Feedback {
    /// Pack into the 6 reply bytes.
    pub fn encode(&self, l: &Limits) -> [u8; 6] {
        let p = float_to_uint(self.p, -l.p_max, l.p_max, 16);
        let v = float_to_uint(self.v, -l.v_max, l.v_max, 12);
        let t = float_to_uint(self.t, -l.t_max, l.t_max, 12);
        [
            self.module,
            (p >> 8) as u8,
            (p & 0xFF) as u8,
            (v >> 4) as u8,
            (((v & 0xF) << 4) | (t >> 8)) as u8,
            (t & 0xFF) as u8,
        ]
    }

    /// Unpack 6 reply bytes.
    pub fn decode(data: &[u8], l: &Limits) -> Result<Feedback, CodecError> {
        let b: [u8; 6] = data.try_into().map_err(|_| CodecError::BadLength {
            expected: 6,
            got: data.len(),
        })?;
        let [id, b1, b2, b3, b4, b5] = b.map(u16::from);
        let p = (b1 << 8) | b2;
        let v = (b3 << 4) | (b4 >> 4);
        let t = ((b4 & 0xF) << 8) | b5;
        Ok(Feedback {
            module: id as u8,
            p: uint_to_float(p, -l.p_max, l.p_max, 16),
            v: uint_to_float(v, -l.v_max, l.v_max, 12),
            t: uint_to_float(t, -l.t_max, l.t_max, 12),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn within_lsb(x: f32, y: f32, min: f32, max: f32, bits: u32) -> bool {
        let clamped = x.clamp(min, max);
        (clamped - y).abs() <= lsb(min, max, bits) * 1.0001
    }

    proptest! {
        #[test]
        fn command_round_trip(p in -14.0f32..14.0, v in -70.0f32..70.0, kp in -10.0f32..510.0,
                              kd in -1.0f32..6.0, t in -20.0f32..20.0) {
            let l = Limits::default();
            let c = Command { p_des: p, v_des: v, kp, kd, t_ff: t };
            let d = Command::decode(&c.encode(&l), &l).unwrap();
            prop_assert!(within_lsb(p, d.p_des, -l.p_max, l.p_max, 16));
            prop_assert!(within_lsb(v, d.v_des, -l.v_max, l.v_max, 12));
            prop_assert!(within_lsb(kp, d.kp, 0.0, l.kp_max, 12));
            prop_assert!(within_lsb(kd, d.kd, 0.0, l.kd_max, 12));
            prop_assert!(within_lsb(t, d.t_ff, -l.t_max, l.t_max, 12));
        }

        #[test]
        fn feedback_round_trip(m in 1u8..64, p in -14.0f32..14.0, v in -70.0f32..70.0, t in -20.0f32..20.0) {
            let l = Limits { p_max: 4.0, v_max: 10.0, kp_max: 100.0, kd_max: 2.0, t_max: 7.0 };
            let f = Feedback { module: m, p, v, t };
            let d = Feedback::decode(&f.encode(&l), &l).unwrap();
            prop_assert_eq!(d.module, m);
            prop_assert!(within_lsb(p, d.p, -l.p_max, l.p_max, 16));
            prop_assert!(within_lsb(v, d.v, -l.v_max, l.v_max, 12));
            prop_assert!(within_lsb(t, d.t, -l.t_max, l.t_max, 12));
        }

        #[test]
        fn decode_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..12)) {
            let l = Limits::default();
            let _ = Command::decode(&bytes, &l);
            let _ = Feedback::decode(&bytes, &l);
        }
    }

    #[test]
    fn rounding_beats_truncation() {
        let l = Limits::default();
        // Zero maps exactly to the middle code and back to within half an LSB.
        let c = Command {
            p_des: 0.0,
            ..Default::default()
        };
        let d = Command::decode(&c.encode(&l), &l).unwrap();
        assert!(d.p_des.abs() <= lsb(-12.5, 12.5, 16) * 0.5 + 1e-6);
        assert_eq!(
            Special::parse(&Special::EnterMotorMode.bytes()),
            Some(Special::EnterMotorMode)
        );
        assert_eq!(
            Command::decode(&Special::SetZero.bytes(), &l),
            Err(CodecError::Special(Special::SetZero))
        );
        assert_eq!(float_to_uint(f32::NAN, -1.0, 1.0, 12), 2048);
        assert_eq!(float_to_uint(f32::INFINITY, -1.0, 1.0, 12), 4095);
    }
}
