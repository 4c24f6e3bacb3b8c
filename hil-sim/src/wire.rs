//! Payloads of the simulator's sensor and clock frames (all little-endian, classic 8-byte
//! frames). Defined here because the protocol crate has ids for them but no layout yet;
//! decoders return typed errors.
//!
//! | id | bytes | content |
//! |---|---|---|
//! | `ids::SYNC` | 4 | tick counter, u32 |
//! | `ids::IMU` | 8 | orientation quaternion w, x, y, z as i16 / 32767 |
//! | `ids::IMU_RATES` | 6 | body angular rates x, y, z as i16, 1 LSB = 1 mrad/s |
//! | `ids::MOCAP` | 8 | position x, y as i24, 1 LSB = 10 um; z as i16, 1 LSB = 0.1 mm |

use ganglion_protocol::frame::{Frame, Id};
use ganglion_protocol::ids;

/// Why a sensor payload could not be decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WireError {
    /// Wrong number of bytes.
    BadLength {
        /// Expected.
        expected: usize,
        /// Got.
        got: usize,
    },
}

impl core::fmt::Display for WireError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            WireError::BadLength { expected, got } => {
                write!(f, "sensor frame of {got} bytes, expected {expected}")
            }
        }
    }
}

impl std::error::Error for WireError {}

fn exact<const N: usize>(d: &[u8]) -> Result<[u8; N], WireError> {
    d.try_into().map_err(|_| WireError::BadLength {
        expected: N,
        got: d.len(),
    })
}

fn q(x: f64, lsb: f64, max: f64) -> i64 {
    (x / lsb).round().clamp(-max, max) as i64
}

/// SYNC frame carrying the tick counter.
pub fn sync_frame(tick: u32) -> Frame {
    frame(ids::SYNC, &tick.to_le_bytes())
}

/// Decode a SYNC payload.
pub fn decode_sync(d: &[u8]) -> Result<u32, WireError> {
    Ok(u32::from_le_bytes(exact::<4>(d)?))
}

/// IMU orientation frame (unit quaternion w, x, y, z).
pub fn imu_frame(quat: [f64; 4]) -> Frame {
    let mut b = [0u8; 8];
    for (c, v) in b.chunks_exact_mut(2).zip(quat) {
        c.copy_from_slice(&(q(v, 1.0 / 32767.0, 32767.0) as i16).to_le_bytes());
    }
    frame(ids::IMU, &b)
}

/// Decode an IMU orientation payload to (w, x, y, z).
pub fn decode_imu(d: &[u8]) -> Result<[f64; 4], WireError> {
    let b = exact::<8>(d)?;
    let mut out = [0.0; 4];
    for (o, c) in out.iter_mut().zip(b.chunks_exact(2)) {
        *o = i16::from_le_bytes([c[0], c[1]]) as f64 / 32767.0;
    }
    Ok(out)
}

/// IMU rates frame (rad/s, body frame).
pub fn imu_rates_frame(rates: [f64; 3]) -> Frame {
    let mut b = [0u8; 6];
    for (c, v) in b.chunks_exact_mut(2).zip(rates) {
        c.copy_from_slice(&(q(v, 1e-3, 32767.0) as i16).to_le_bytes());
    }
    frame(ids::IMU_RATES, &b)
}

/// Decode an IMU rates payload (rad/s).
pub fn decode_imu_rates(d: &[u8]) -> Result<[f64; 3], WireError> {
    let b = exact::<6>(d)?;
    let mut out = [0.0; 3];
    for (o, c) in out.iter_mut().zip(b.chunks_exact(2)) {
        *o = i16::from_le_bytes([c[0], c[1]]) as f64 * 1e-3;
    }
    Ok(out)
}

/// Motion-capture frame (m).
pub fn mocap_frame(p: [f64; 3]) -> Frame {
    let x = q(p[0], 1e-5, 8_388_607.0) as i32;
    let y = q(p[1], 1e-5, 8_388_607.0) as i32;
    let z = q(p[2], 1e-4, 32767.0) as i16;
    let (xb, yb, zb) = (x.to_le_bytes(), y.to_le_bytes(), z.to_le_bytes());
    frame(
        ids::MOCAP,
        &[xb[0], xb[1], xb[2], yb[0], yb[1], yb[2], zb[0], zb[1]],
    )
}

/// Decode a motion-capture payload (m).
pub fn decode_mocap(d: &[u8]) -> Result<[f64; 3], WireError> {
    let b = exact::<8>(d)?;
    let i24 = |a: u8, m: u8, h: u8| (i32::from_le_bytes([a, m, h, 0]) << 8) >> 8;
    Ok([
        i24(b[0], b[1], b[2]) as f64 * 1e-5,
        i24(b[3], b[4], b[5]) as f64 * 1e-5,
        i16::from_le_bytes([b[6], b[7]]) as f64 * 1e-4,
    ])
}

fn frame(id: u16, data: &[u8]) -> Frame {
    // Every id here is a constant below 0x800 and every payload at most 8 bytes.
    Frame::new(Id::Standard(id), data).unwrap_or_else(|_| unreachable!("valid sensor frame"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips() {
        assert_eq!(decode_sync(sync_frame(123456).data()), Ok(123456));
        let m = decode_mocap(mocap_frame([-1.23456, 2.5, 0.0255]).data()).unwrap();
        assert!(
            (m[0] + 1.23456).abs() < 1e-5
                && (m[1] - 2.5).abs() < 1e-5
                && (m[2] - 0.0255).abs() < 1e-4
        );
        let qq = decode_imu(imu_frame([0.9, 0.1, -0.3, 0.2]).data()).unwrap();
        assert!((qq[2] + 0.3).abs() < 1e-4);
        let r = decode_imu_rates(imu_rates_frame([0.5, -1.0, 30.0]).data()).unwrap();
        assert!((r[1] + 1.0).abs() < 1e-3 && (r[2] - 30.0).abs() < 1e-3);
        assert!(decode_mocap(&[0; 3]).is_err());
    }
}
