//! The link-message decoders: never panic; whatever decodes re-encodes to the same bytes.
#![no_main]

use ganglion_protocol::msg::{CtrlMsg, HostMsg};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut buf = [0u8; 4096];
    if let Ok(m) = HostMsg::decode(data) {
        let n = m.encode(&mut buf).unwrap();
        // Floats: NaN != NaN, so compare the re-encoded bytes.
        let back = HostMsg::decode(&buf[..n]).unwrap();
        let mut buf2 = [0u8; 4096];
        let n2 = back.encode(&mut buf2).unwrap();
        assert_eq!(&buf[..n], &buf2[..n2]);
    }
    if let Ok(m) = CtrlMsg::decode(data) {
        let n = m.encode(&mut buf).unwrap();
        let back = CtrlMsg::decode(&buf[..n]).unwrap();
        // Floats: NaN != NaN, so compare the bytes.
        let mut buf2 = [0u8; 4096];
        let n2 = back.encode(&mut buf2).unwrap();
        assert_eq!(&buf[..n], &buf2[..n2]);
    }
});
