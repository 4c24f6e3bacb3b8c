//! The MIT actuator codec: decoding arbitrary bytes never panics, and decode -> encode ->
//! decode is stable.
#![no_main]

use ganglion_protocol::actuator::{Command, Feedback, Limits, Special};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let l = Limits::default();
    if let Ok(c) = Command::decode(data, &l) {
        let e = c.encode(&l);
        let c2 = Command::decode(&e, &l).unwrap();
        assert_eq!(c2.encode(&l), e);
    }
    if let Ok(f) = Feedback::decode(data, &l) {
        let e = f.encode(&l);
        let f2 = Feedback::decode(&e, &l).unwrap();
        assert_eq!(f2.encode(&l), e);
    }
    let _ = Special::parse(data);
    // Arbitrary floats (NaN, inf) through the encoder.
    if data.len() >= 20 {
        let f = |i: usize| f32::from_le_bytes([data[i], data[i + 1], data[i + 2], data[i + 3]]);
        let c = Command {
            p_des: f(0),
            v_des: f(4),
            kp: f(8),
            kd: f(12),
            t_ff: f(16),
        };
        let e = c.encode(&l);
        assert!(Command::decode(&e, &l).is_ok());
    }
});
