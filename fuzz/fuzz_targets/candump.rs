//! The candump log-line parser (`candump -L` text: the captures the tools write, and real
//! captures to replay): arbitrary text never panics, and a line that parses is formatted
//! back to a line that parses to the same timestamp, interface and frame. Frames built
//! from the bytes go through format -> parse unchanged.
#![no_main]

use ganglion_bus::candump::{format_line, parse_line};
use ganglion_protocol::frame::{fd_round_up, Frame, Id};
use libfuzzer_sys::fuzz_target;

fn check(line: &str) {
    if let Ok(l) = parse_line(line) {
        let again = format_line(l.ts_ns, &l.iface, &l.frame);
        assert_eq!(parse_line(&again).as_ref(), Ok(&l), "{line:?} -> {again:?}");
    }
}

fuzz_target!(|data: &[u8]| {
    // Log files are read as text: lossy decoding keeps invalid UTF-8 inputs useful
    // instead of discarding them (the replacement character is just another odd byte).
    let text = String::from_utf8_lossy(data);
    check(&text);
    for line in text.lines() {
        check(line);
    }
    // The writer side: any id, length, FD/BRS flag and timestamp the bus can produce.
    if data.len() >= 5 {
        let h = data[0];
        let raw = u32::from_le_bytes([data[1], data[2], data[3], data[4]]);
        let rest = &data[5..];
        let id = if h & 1 == 0 {
            Id::Standard((raw & 0x7FF) as u16)
        } else {
            Id::Extended(raw & 0x1FFF_FFFF)
        };
        let fd = h & 2 != 0;
        let n = rest.len().min(if fd { 64 } else { 8 });
        // FD lengths above 8 come in steps (12, 16, 20, 24, 32, 48, 64): pad with zeros.
        let mut d = [0u8; 64];
        d[..n].copy_from_slice(&rest[..n]);
        let f = if fd {
            Frame::new_fd(id, &d[..fd_round_up(n).unwrap_or(64)], h & 4 != 0)
        } else {
            Frame::new(id, &d[..n])
        }
        .expect("a valid length for the frame kind");
        // Timestamps of a real capture: microseconds, within 530 years of 1970 (u64 ns).
        let ts = (raw as u64 * 1_000_003 % 16_725_225_600_000_000) * 1000;
        let line = format_line(ts, "vcan0", &f);
        let l = parse_line(&line).expect("the writer's own line parses");
        assert_eq!(
            (l.ts_ns, l.iface.as_str(), l.frame),
            (ts, "vcan0", f),
            "{line}"
        );
    }
});
