//! Payloads of the single-frame sensor and clock messages: SYNC, IMU, motion capture.
//!
//! Each fits one classic 8-byte frame, little-endian, fixed point with the resolution given
//! on each field, so an IMU or a motion-capture bridge on a small MCU can produce them
//! without floating point.

use crate::frame::{Frame, FrameError, Id};
use crate::ids;

/// Why a sensor payload could not be decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SensorError {
    /// Wrong data length.
    BadLength {
        /// Expected.
        expected: usize,
        /// Got.
        got: usize,
    },
    /// A quaternion far from unit length.
    NotUnit,
}

impl core::fmt::Display for SensorError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            SensorError::BadLength { expected, got } => {
                write!(f, "sensor frame of {got} bytes, expected {expected}")
            }
            SensorError::NotUnit => write!(f, "IMU quaternion is not of unit length"),
        }
    }
}

// core::error::Error (Rust 1.81): the firmware gets `?` and `dyn Error` without std.
impl core::error::Error for SensorError {}

fn take<const N: usize>(data: &[u8]) -> Result<[u8; N], SensorError> {
    data.try_into().map_err(|_| SensorError::BadLength {
        expected: N,
        got: data.len(),
    })
}

fn i16_at(b: &[u8], i: usize) -> i16 {
    match b.get(i..i + 2) {
        Some([x, y]) => i16::from_le_bytes([*x, *y]),
        _ => 0,
    }
}

fn i32_at(b: &[u8], i: usize) -> i32 {
    match b.get(i..i + 4) {
        Some([a, b, c, d]) => i32::from_le_bytes([*a, *b, *c, *d]),
        _ => 0,
    }
}

fn q(x: f32, scale: f32) -> i16 {
    let v = x * scale;
    if v.is_nan() {
        0
    } else {
        libm::roundf(v).clamp(i16::MIN as f32, i16::MAX as f32) as i16
    }
}

/// SYNC from the time master: the tick to run now.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sync {
    /// Master tick counter.
    pub tick: u32,
    /// Master time, microseconds (wraps after 71 minutes).
    pub time_us: u32,
}

impl Sync {
    /// The frame on [`ids::SYNC`].
    pub fn to_frame(&self) -> Result<Frame, FrameError> {
        let [a, b, c, d] = self.tick.to_le_bytes();
        let [e, f, g, h] = self.time_us.to_le_bytes();
        Frame::new(Id::Standard(ids::SYNC), &[a, b, c, d, e, f, g, h])
    }
    /// Decode the 8 data bytes.
    pub fn decode(data: &[u8]) -> Result<Sync, SensorError> {
        let b = take::<8>(data)?;
        Ok(Sync {
            tick: i32_at(&b, 0) as u32,
            time_us: i32_at(&b, 4) as u32,
        })
    }
}

/// Body orientation from the IMU: unit quaternion (w, x, y, z) rotating body to world,
/// Q14 (1.0 = 16384), on [`ids::IMU`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuAttitude {
    /// Quaternion (w, x, y, z).
    pub quat: [f32; 4],
}

const Q14: f32 = 16384.0;

impl ImuAttitude {
    /// The frame.
    pub fn to_frame(&self) -> Result<Frame, FrameError> {
        let mut b = [0u8; 8];
        for (c, v) in b.chunks_exact_mut(2).zip(self.quat) {
            c.copy_from_slice(&q(v, Q14).to_le_bytes());
        }
        Frame::new(Id::Standard(ids::IMU), &b)
    }
    /// Decode and renormalise (rejects a quaternion whose norm is off by more than 5 %).
    pub fn decode(data: &[u8]) -> Result<ImuAttitude, SensorError> {
        let b = take::<8>(data)?;
        let mut quat = [0.0f32; 4];
        for (i, v) in quat.iter_mut().enumerate() {
            *v = i16_at(&b, 2 * i) as f32 / Q14;
        }
        let n = libm::sqrtf(quat.iter().map(|v| v * v).sum());
        if !(0.95..=1.05).contains(&n) {
            return Err(SensorError::NotUnit);
        }
        for v in quat.iter_mut() {
            *v /= n;
        }
        Ok(ImuAttitude { quat })
    }
}

/// Body angular rates (rad/s, 1/1000 resolution) on [`ids::IMU_RATES`], with a sample counter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuRates {
    /// Angular rate about body x, y, z, rad/s.
    pub gyro: [f32; 3],
    /// Sample counter (detects lost frames).
    pub seq: u16,
}

impl ImuRates {
    /// The frame.
    pub fn to_frame(&self) -> Result<Frame, FrameError> {
        let mut b = [0u8; 8];
        let words = [self.gyro[0], self.gyro[1], self.gyro[2]].map(|v| q(v, 1000.0).to_le_bytes());
        for (c, v) in b
            .chunks_exact_mut(2)
            .zip(words.iter().chain([self.seq.to_le_bytes()].iter()))
        {
            c.copy_from_slice(v);
        }
        Frame::new(Id::Standard(ids::IMU_RATES), &b)
    }
    /// Decode.
    pub fn decode(data: &[u8]) -> Result<ImuRates, SensorError> {
        let b = take::<8>(data)?;
        Ok(ImuRates {
            gyro: [0, 1, 2].map(|i| i16_at(&b, 2 * i) as f32 / 1000.0),
            seq: i16_at(&b, 6) as u16,
        })
    }
}

/// Motion capture: the body centroid in the world plane, micrometres, on [`ids::MOCAP`].
/// A capture system that loses the markers sends nothing (the real logs have gaps).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mocap {
    /// x, y in metres.
    pub xy: [f32; 2],
}

impl Mocap {
    /// The frame (positions beyond ±2147 m saturate).
    pub fn to_frame(&self) -> Result<Frame, FrameError> {
        let mut b = [0u8; 8];
        for (c, v) in b.chunks_exact_mut(4).zip(self.xy) {
            let um = libm::round(v as f64 * 1e6).clamp(i32::MIN as f64, i32::MAX as f64) as i32;
            c.copy_from_slice(&um.to_le_bytes());
        }
        Frame::new(Id::Standard(ids::MOCAP), &b)
    }
    /// Decode.
    pub fn decode(data: &[u8]) -> Result<Mocap, SensorError> {
        let b = take::<8>(data)?;
        Ok(Mocap {
            xy: [i32_at(&b, 0) as f32 * 1e-6, i32_at(&b, 4) as f32 * 1e-6],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips() {
        let s = Sync {
            tick: 123_456,
            time_us: 7,
        };
        assert_eq!(Sync::decode(s.to_frame().unwrap().data()), Ok(s));
        let h = 0.5f32.sqrt();
        let a = ImuAttitude {
            quat: [h, 0.0, h, 0.0],
        };
        let d = ImuAttitude::decode(a.to_frame().unwrap().data()).unwrap();
        for (x, y) in a.quat.iter().zip(d.quat) {
            assert!((x - y).abs() < 1e-4);
        }
        let r = ImuRates {
            gyro: [0.1, -2.0, 30.0],
            seq: 9,
        };
        let d = ImuRates::decode(r.to_frame().unwrap().data()).unwrap();
        assert_eq!(d.seq, 9);
        assert!((d.gyro[2] - 30.0).abs() < 1e-3);
        let m = Mocap {
            xy: [-0.474_756, 0.179_350],
        };
        let d = Mocap::decode(m.to_frame().unwrap().data()).unwrap();
        assert!((d.xy[0] - m.xy[0]).abs() < 1e-6);
        assert_eq!(ImuAttitude::decode(&[0; 8]), Err(SensorError::NotUnit));
        assert_eq!(
            Mocap::decode(&[0; 3]),
            Err(SensorError::BadLength {
                expected: 8,
                got: 3
            })
        );
    }
}
