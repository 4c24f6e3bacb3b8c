//! The single-frame sensor and clock payloads (SYNC, IMU attitude, IMU rates, motion
//! capture): decoding arbitrary bytes never panics, and whatever decodes survives
//! encode -> decode (bit for bit where the format is exact, within its resolution where
//! the decoder scales or renormalises).
#![no_main]

use ganglion_protocol::sensors::{ImuAttitude, ImuRates, Mocap, Sync};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // SYNC carries two raw u32: the frame must come back byte for byte.
    if let Ok(s) = Sync::decode(data) {
        let f = s.to_frame().expect("SYNC fits a classic frame");
        assert_eq!(f.data(), data);
        assert_eq!(Sync::decode(f.data()), Ok(s));
    }
    // Rates are i16 / 1000 and a u16 counter: re-quantising must give the same words.
    if let Ok(r) = ImuRates::decode(data) {
        let f = r.to_frame().expect("IMU rates fit a classic frame");
        assert_eq!(f.data(), data);
    }
    // The decoder renormalises, so the re-encoded words may differ from the input by the
    // quantisation step; the result must still decode (norm within 5 %) to nearly the same.
    if let Ok(a) = ImuAttitude::decode(data) {
        assert!(a
            .quat
            .iter()
            .all(|v| v.is_finite() && v.abs() <= 1.0 + 1e-6));
        let f = a.to_frame().expect("IMU attitude fits a classic frame");
        let b = ImuAttitude::decode(f.data()).expect("a renormalised quaternion decodes");
        for (x, y) in a.quat.iter().zip(b.quat) {
            assert!(
                (x - y).abs() <= 2.0 / 16384.0,
                "{:?} -> {:?}",
                a.quat,
                b.quat
            );
        }
    }
    // Micrometres in an i32 become f32 metres (24-bit mantissa): the round trip is exact
    // only to f32 precision, so compare with a relative tolerance plus one micrometre.
    if let Ok(m) = Mocap::decode(data) {
        let f = m.to_frame().expect("mocap fits a classic frame");
        let n = Mocap::decode(f.data()).expect("8 bytes decode");
        for (x, y) in m.xy.iter().zip(n.xy) {
            assert!(
                (x - y).abs() <= 1e-6 * x.abs() + 2e-6,
                "{:?} -> {:?}",
                m.xy,
                n.xy
            );
        }
    }
    // Any floats (NaN, infinities, out of range) through the encoders: they saturate into
    // one 8-byte frame that the decoders accept (the attitude may be rejected as not unit).
    if data.len() >= 16 {
        let g = |i: usize| f32::from_le_bytes([data[i], data[i + 1], data[i + 2], data[i + 3]]);
        let quat = [g(0), g(4), g(8), g(12)];
        if let Ok(f) = (ImuAttitude { quat }).to_frame() {
            let _ = ImuAttitude::decode(f.data());
        } else {
            panic!("IMU attitude encoder failed on {quat:?}");
        }
        let r = ImuRates {
            gyro: [g(0), g(4), g(8)],
            seq: data[12] as u16,
        };
        let f = r.to_frame().expect("IMU rates fit a classic frame");
        assert_eq!(ImuRates::decode(f.data()).map(|d| d.seq), Ok(r.seq));
        let m = Mocap { xy: [g(0), g(4)] };
        let f = m.to_frame().expect("mocap fits a classic frame");
        assert!(Mocap::decode(f.data()).is_ok());
    }
});
