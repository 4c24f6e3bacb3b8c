//! Arbitrary frame sequences into the reassembler (and the upload receiver behind it):
//! never panics; completed payloads fit the buffer.
#![no_main]

use ganglion_protocol::frame::{fd_round_up, Frame, Id};
use ganglion_protocol::transfer::{FrameKind, Reassembler, Segmenter};
use ganglion_protocol::upload::{ReceiverConfig, UploadReceiver};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut r: Reassembler<512, 2> = Reassembler::new();
    let mut rx: UploadReceiver<64> =
        UploadReceiver::new(ReceiverConfig::new(0, FrameKind::Classic));
    let mut bank = [0u8; 4096];
    // Each record: 1 byte header (bits 0-1 id choice, bit 2 fd, bits 3-7 length code), then data.
    let mut rest = data;
    while let Some((&h, tail)) = rest.split_first() {
        let fd = h & 4 != 0;
        let want = (h >> 3) as usize * 2 + 1;
        let n = want.min(tail.len()).min(if fd { 64 } else { 8 });
        let (body, next) = tail.split_at(n);
        rest = next;
        let id = [
            Id::Standard(0x180),
            Id::Standard(0x700),
            Id::Standard(0x101),
            Id::Extended(0x700),
        ][(h & 3) as usize];
        let f = if fd {
            let len = fd_round_up(body.len()).unwrap_or(64);
            let mut d = [0u8; 64];
            d[..body.len()].copy_from_slice(body);
            Frame::new_fd(id, &d[..len], true).unwrap()
        } else {
            Frame::new(id, body).unwrap()
        };
        if let Ok(Some(t)) = r.push(&f) {
            assert!(t.payload.len() <= 512);
        }
        let _ = rx.on_frame(&f, &mut bank);
        while rx.poll_transmit().is_some() {}
    }
    // Round trip of the input itself as one payload.
    let p = &data[..data.len().min(512)];
    for kind in [FrameKind::Classic, FrameKind::Fd { brs: true }] {
        let mut r2: Reassembler<512, 1> = Reassembler::new();
        let mut out = None;
        for f in Segmenter::new(Id::Standard(0x700), kind, 3, p) {
            if let Ok(Some(t)) = r2.push(&f) {
                out = Some(t.payload.to_vec());
            }
        }
        assert_eq!(out.as_deref(), Some(p));
    }
});
