//! SLCAN, the Lawicel serial-line CAN protocol: classic CAN frames as ASCII lines over a
//! UART. It is what Linux's `slcan` line discipline, `slcand` and can-utils speak, and what
//! USB-CAN adapters such as the CANable and the Lawicel CANUSB speak on their serial port;
//! the emulated board (`firmware/boards/qemu-mps2`, `ganglion pil`) speaks it on its UART.
//!
//! ```text
//!   tIIILDD..DD[TTTT]\r       standard id (3 hex), length L (0-8), L data bytes (2 hex each),
//!                             optional timestamp (4 hex, ms; Lawicel's `Z1` mode)
//!   TIIIIIIIILDD..DD[TTTT]\r  extended id (8 hex)
//!   rIIIL\r  RIIIIIIIIL\r     remote frames (the protocol does not use them; decoded, not sent)
//!   \r                        acknowledgement of a command;  \x07 (BELL): refusal
//!   S8\r O\r C\r V\r ...      adapter commands (bit rate 1 Mbit/s, open, close, version)
//! ```
//!
//! Hand-written: the line format is a few dozen lines of hex, and the crates on crates.io
//! (`slcan`, `mini-slcan`, `serial-can`) are single releases, tied to a serial-port crate or
//! to embedded-can's frame type; this one works on [`Frame`] with no allocation and returns
//! an error for every malformed line, as a decoder of bus input must.
//!
//! # Lockstep (Ganglion's extension)
//! Two more commands let a host run an emulated controller in lockstep with a simulator (the
//! controller's clock is the bus's, so a seeded run repeats byte for byte):
//! - `>TTTTTTTTTTTTTTTT\r` (16 hex, ns): the time of the frames that follow, and of the
//!   next poll. The image answers nothing.
//! - `!\r`: poll the node at that time. The image answers with every frame the node sent
//!   (`t`/`T` lines), then `!CCCCCCCC KKKKKKKK DDDDDDDDDDDDDDDD\r`: the poll's cost in
//!   emulated clock counts (8 hex), the ticks the node has run (8 hex), and its next
//!   deadline in ns (16 hex, or `-` for none).
//!
//! - `?\r`: the image's counters. It answers `=` and up to 20 counters (8 hex each, a space
//!   before each): the node's statistics, in the order the image documents.
//!
//! Lines starting with `>`, `!`, `?` or `=` are not Lawicel commands, so a standard tool on the same
//! line (`slcand`) never sends them; the image acts on `>` and `!` only when it was booted for
//! lockstep. On its own loop it answers `?` too, and from then on sends `=` after every tick.

use crate::frame::{Frame, Id};

/// Longest line this module writes or accepts, CR included: the lockstep counters answer
/// (a frame is at most 31: `T`, 8 id digits, the length, 16 data digits, a timestamp, CR).
pub const MAX_LINE: usize = 1 + MAX_COUNTERS * 9 + 1;

/// Most counters one `=` answer carries.
pub const MAX_COUNTERS: usize = 20;

/// Carriage return: ends every line.
pub const CR: u8 = b'\r';
/// BELL: an adapter's refusal of a command (also ends a line).
pub const BELL: u8 = 0x07;

/// What went wrong with a line.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SlcanError {
    /// Longer than [`MAX_LINE`] (the rest, up to the next CR, is skipped).
    TooLong,
    /// A character that is not a hex digit where one was expected.
    BadHex,
    /// A frame line whose length digit is over 8 or does not match its data.
    BadLength,
    /// An identifier out of range (standard over 0x7FF, extended over 0x1FFFFFFF).
    BadId,
    /// A CAN FD frame: SLCAN carries classic frames only.
    FdFrame,
    /// The output buffer is shorter than the line.
    BufferTooSmall,
}

impl core::fmt::Display for SlcanError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            SlcanError::TooLong => "SLCAN line too long",
            SlcanError::BadHex => "SLCAN line has a non-hex character",
            SlcanError::BadLength => "SLCAN frame length does not match its data",
            SlcanError::BadId => "SLCAN identifier out of range",
            SlcanError::FdFrame => "SLCAN carries classic CAN frames only (not FD)",
            SlcanError::BufferTooSmall => "buffer too small for the SLCAN line",
        })
    }
}

impl core::error::Error for SlcanError {}

const HEX: &[u8; 16] = b"0123456789ABCDEF";

fn hex_digit(c: u8) -> Result<u32, SlcanError> {
    match c {
        b'0'..=b'9' => Ok(u32::from(c - b'0')),
        b'a'..=b'f' => Ok(u32::from(c - b'a' + 10)),
        b'A'..=b'F' => Ok(u32::from(c - b'A' + 10)),
        _ => Err(SlcanError::BadHex),
    }
}

/// The hex number in `digits` (at most 16 digits).
pub fn parse_hex(digits: &[u8]) -> Result<u64, SlcanError> {
    if digits.is_empty() || digits.len() > 16 {
        return Err(SlcanError::BadHex);
    }
    digits
        .iter()
        .try_fold(0u64, |v, &c| Ok((v << 4) | u64::from(hex_digit(c)?)))
}

/// A writer into a fixed buffer that fails instead of overflowing.
struct Out<'a> {
    buf: &'a mut [u8],
    n: usize,
}

impl Out<'_> {
    fn byte(&mut self, b: u8) -> Result<(), SlcanError> {
        let slot = self.buf.get_mut(self.n).ok_or(SlcanError::BufferTooSmall)?;
        *slot = b;
        self.n += 1;
        Ok(())
    }
    /// `v`'s low `digits` hex digits, most significant first.
    fn hex(&mut self, v: u64, digits: u32) -> Result<(), SlcanError> {
        for k in (0..digits).rev() {
            let d = ((v >> (4 * k)) & 0xF) as usize;
            self.byte(HEX.get(d).copied().unwrap_or(b'0'))?;
        }
        Ok(())
    }
}

/// Write `frame` as one SLCAN line (CR included) into `out`; returns its length.
pub fn encode(frame: &Frame, out: &mut [u8]) -> Result<usize, SlcanError> {
    if frame.is_fd() {
        return Err(SlcanError::FdFrame);
    }
    let mut w = Out { buf: out, n: 0 };
    match frame.id() {
        Id::Standard(raw) => {
            w.byte(b't')?;
            w.hex(u64::from(raw), 3)?;
        }
        Id::Extended(raw) => {
            w.byte(b'T')?;
            w.hex(u64::from(raw), 8)?;
        }
    }
    w.hex(frame.len() as u64, 1)?;
    for &b in frame.data() {
        w.hex(u64::from(b), 2)?;
    }
    w.byte(CR)?;
    Ok(w.n)
}

/// Write the lockstep time command `>T\r` (see the module docs); returns its length.
pub fn encode_time(now_ns: u64, out: &mut [u8]) -> Result<usize, SlcanError> {
    let mut w = Out { buf: out, n: 0 };
    w.byte(b'>')?;
    w.hex(now_ns, 16)?;
    w.byte(CR)?;
    Ok(w.n)
}

/// Write the counters answer `= C1 C2 ...\r` (at most [`MAX_COUNTERS`]); returns its length.
pub fn encode_counters(values: &[u32], out: &mut [u8]) -> Result<usize, SlcanError> {
    if values.len() > MAX_COUNTERS {
        return Err(SlcanError::TooLong);
    }
    let mut w = Out { buf: out, n: 0 };
    w.byte(b'=')?;
    for &v in values {
        w.byte(b' ')?;
        w.hex(u64::from(v), 8)?;
    }
    w.byte(CR)?;
    Ok(w.n)
}

/// Write the lockstep poll's answer `!C K D\r` (see the module docs); returns its length.
pub fn encode_polled(
    counts: u32,
    ticks: u32,
    deadline_ns: Option<u64>,
    out: &mut [u8],
) -> Result<usize, SlcanError> {
    let mut w = Out { buf: out, n: 0 };
    w.byte(b'!')?;
    w.hex(u64::from(counts), 8)?;
    w.byte(b' ')?;
    w.hex(u64::from(ticks), 8)?;
    w.byte(b' ')?;
    match deadline_ns {
        Some(d) => w.hex(d, 16)?,
        None => w.byte(b'-')?,
    }
    w.byte(CR)?;
    Ok(w.n)
}

/// One decoded line.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Line {
    /// A data frame, with its timestamp (ms, 0-59999) if the sender appended one.
    Frame {
        /// The frame.
        frame: Frame,
        /// Lawicel `Z1` timestamp, ms.
        timestamp_ms: Option<u16>,
    },
    /// A remote frame (identifier and requested length).
    Remote {
        /// Identifier.
        id: Id,
        /// Requested length, 0-8.
        len: u8,
    },
    /// An empty line: an adapter's acknowledgement.
    Ack,
    /// BELL: an adapter's refusal.
    Refused,
    /// Lockstep: the time of what follows, ns.
    Time(u64),
    /// Lockstep: poll now (host to image).
    Poll,
    /// Lockstep: a poll's answer (image to host).
    Polled {
        /// The poll's cost, in the emulated board's clock counts.
        counts: u32,
        /// Ticks the node has run.
        ticks: u32,
        /// The node's next deadline, ns.
        deadline_ns: Option<u64>,
    },
    /// Lockstep: the counters, please (host to image).
    CountersPlease,
    /// Lockstep: the counters (image to host).
    Counters {
        /// The values (the first `len`).
        values: [u32; MAX_COUNTERS],
        /// How many.
        len: u8,
    },
    /// Any other command, its letter first (e.g. `S8`, `O`, `C`, `V`, `Z1`, `z`).
    Command(Command),
}

/// A line that is not a frame, as received (CR stripped).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Command {
    bytes: [u8; MAX_LINE],
    len: u8,
}

impl Command {
    /// The line's bytes.
    pub fn bytes(&self) -> &[u8] {
        self.bytes.get(..usize::from(self.len)).unwrap_or(&[])
    }
    /// Its command letter.
    pub fn letter(&self) -> u8 {
        self.bytes().first().copied().unwrap_or(0)
    }
}

impl core::fmt::Debug for Command {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "Command(")?;
        for &b in self.bytes() {
            write!(f, "{}", char::from(b).escape_default())?;
        }
        write!(f, ")")
    }
}

/// Decode one line (`line` without its CR or BELL; `refusal`: it ended with BELL).
pub fn decode_line(line: &[u8], refusal: bool) -> Result<Line, SlcanError> {
    if refusal {
        return Ok(Line::Refused);
    }
    let Some((&kind, rest)) = line.split_first() else {
        return Ok(Line::Ack);
    };
    if line.len() >= MAX_LINE {
        return Err(SlcanError::TooLong);
    }
    let id_digits = match kind {
        b't' | b'r' => 3,
        b'T' | b'R' => 8,
        b'>' => return parse_hex(rest).map(Line::Time),
        b'!' if rest.is_empty() => return Ok(Line::Poll),
        b'?' if rest.is_empty() => return Ok(Line::CountersPlease),
        b'=' => {
            let mut values = [0u32; MAX_COUNTERS];
            let mut len = 0;
            for field in rest.split(|&c| c == b' ').skip(1) {
                let slot = values.get_mut(len).ok_or(SlcanError::TooLong)?;
                if field.len() != 8 {
                    return Err(SlcanError::BadLength);
                }
                *slot = parse_hex(field)? as u32;
                len += 1;
            }
            if rest.first() != Some(&b' ') && !rest.is_empty() {
                return Err(SlcanError::BadLength);
            }
            return Ok(Line::Counters {
                values,
                len: len as u8,
            });
        }
        b'!' => {
            let (Some(c), Some(b' '), Some(k), Some(b' '), Some(d)) = (
                rest.get(..8),
                rest.get(8),
                rest.get(9..17),
                rest.get(17),
                rest.get(18..),
            ) else {
                return Err(SlcanError::BadLength);
            };
            let counts = parse_hex(c)? as u32;
            let ticks = parse_hex(k)? as u32;
            let deadline_ns = if d == b"-" { None } else { Some(parse_hex(d)?) };
            return Ok(Line::Polled {
                counts,
                ticks,
                deadline_ns,
            });
        }
        _ => {
            let mut c = Command {
                bytes: [0; MAX_LINE],
                len: line.len() as u8,
            };
            if let Some(dst) = c.bytes.get_mut(..line.len()) {
                dst.copy_from_slice(line);
            }
            return Ok(Line::Command(c));
        }
    };
    let id_hex = rest.get(..id_digits).ok_or(SlcanError::BadLength)?;
    let raw = parse_hex(id_hex)? as u32;
    let id = if id_digits == 3 {
        u16::try_from(raw).ok().and_then(Id::standard)
    } else {
        Id::extended(raw)
    }
    .ok_or(SlcanError::BadId)?;
    let len_digit = rest.get(id_digits).copied().ok_or(SlcanError::BadLength)?;
    let len = hex_digit(len_digit).map_err(|_| SlcanError::BadLength)? as usize;
    if len > 8 {
        return Err(SlcanError::BadLength);
    }
    let tail = rest.get(id_digits + 1..).unwrap_or(&[]);
    if kind == b'r' || kind == b'R' {
        return match tail.len() {
            0 | 4 => Ok(Line::Remote { id, len: len as u8 }),
            _ => Err(SlcanError::BadLength),
        };
    }
    let (data_hex, stamp) = match tail.len().checked_sub(2 * len) {
        Some(0) => (tail, None),
        Some(4) => (tail.get(..2 * len).unwrap_or(&[]), tail.get(2 * len..)),
        _ => return Err(SlcanError::BadLength),
    };
    let mut data = [0u8; 8];
    for (d, pair) in data.iter_mut().zip(data_hex.chunks_exact(2)) {
        let (Some(&hi), Some(&lo)) = (pair.first(), pair.get(1)) else {
            return Err(SlcanError::BadLength);
        };
        *d = ((hex_digit(hi)? << 4) | hex_digit(lo)?) as u8;
    }
    let frame =
        Frame::new(id, data.get(..len).unwrap_or(&[])).map_err(|_| SlcanError::BadLength)?;
    let timestamp_ms = match stamp {
        Some(s) => Some(parse_hex(s)? as u16),
        None => None,
    };
    Ok(Line::Frame {
        frame,
        timestamp_ms,
    })
}

/// Splits a byte stream into lines and decodes them: feed it bytes as they arrive.
///
/// A line over [`MAX_LINE`] is reported once as [`SlcanError::TooLong`] and skipped up to its
/// CR, so one garbled line never desynchronises the ones after it.
#[derive(Clone, Debug)]
pub struct Decoder {
    buf: [u8; MAX_LINE],
    len: usize,
    overflow: bool,
}

impl Default for Decoder {
    fn default() -> Self {
        Decoder::new()
    }
}

impl Decoder {
    /// An empty decoder.
    pub const fn new() -> Decoder {
        Decoder {
            buf: [0; MAX_LINE],
            len: 0,
            overflow: false,
        }
    }

    /// Bytes of an unfinished line held.
    pub fn pending(&self) -> usize {
        self.len
    }

    /// Take one byte; a CR or BELL completes a line, which is returned decoded. LF is
    /// ignored (some tools end lines with CR LF).
    pub fn push(&mut self, b: u8) -> Option<Result<Line, SlcanError>> {
        match b {
            CR | BELL => {
                let overflow = core::mem::replace(&mut self.overflow, false);
                let n = core::mem::replace(&mut self.len, 0);
                if overflow {
                    return Some(Err(SlcanError::TooLong));
                }
                Some(decode_line(self.buf.get(..n).unwrap_or(&[]), b == BELL))
            }
            b'\n' => None,
            _ => {
                match self.buf.get_mut(self.len) {
                    Some(slot) if !self.overflow => {
                        *slot = b;
                        self.len += 1;
                    }
                    _ => self.overflow = true,
                }
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn line(f: &Frame) -> String {
        let mut b = [0u8; MAX_LINE];
        let n = encode(f, &mut b).unwrap();
        String::from_utf8(b[..n].to_vec()).unwrap()
    }

    fn decode_all(bytes: &[u8]) -> Vec<Result<Line, SlcanError>> {
        let mut d = Decoder::new();
        bytes.iter().filter_map(|&b| d.push(b)).collect()
    }

    #[test]
    fn lines_match_the_lawicel_format() {
        let f = Frame::new(Id::standard(0x123).unwrap(), &[0xDE, 0xAD, 0x01]).unwrap();
        assert_eq!(line(&f), "t1233DEAD01\r");
        let e = Frame::new(Id::extended(0x1ABC_DEF0).unwrap(), &[]).unwrap();
        assert_eq!(line(&e), "T1ABCDEF00\r");
        let full = Frame::new(Id::standard(0x7FF).unwrap(), &[0xFF; 8]).unwrap();
        assert_eq!(line(&full).len(), 1 + 3 + 1 + 16 + 1);
        // What candump -L / slcan adapters send, lower case and with a timestamp.
        let got = decode_all(b"t1233dead01\rt12330102031A2B\r");
        assert_eq!(
            got[0],
            Ok(Line::Frame {
                frame: f,
                timestamp_ms: None
            })
        );
        match got[1] {
            Ok(Line::Frame {
                frame,
                timestamp_ms,
            }) => {
                assert_eq!(frame.data(), &[1, 2, 3]);
                assert_eq!(timestamp_ms, Some(0x1A2B));
            }
            ref other => panic!("{other:?}"),
        }
    }

    #[test]
    fn commands_acks_and_lockstep_lines() {
        let got = decode_all(
            b"S8\rO\r\r\x07C\r>00000000000F4240\r!\r!00001234 00000002 -\r!0000FFFF 00000010 0000000001312D00\r",
        );
        assert!(matches!(got[0], Ok(Line::Command(c)) if c.bytes() == b"S8"));
        assert!(matches!(got[1], Ok(Line::Command(c)) if c.letter() == b'O'));
        assert_eq!(got[2], Ok(Line::Ack));
        assert_eq!(got[3], Ok(Line::Refused));
        assert!(matches!(got[4], Ok(Line::Command(c)) if c.letter() == b'C'));
        assert_eq!(got[5], Ok(Line::Time(1_000_000)));
        assert_eq!(got[6], Ok(Line::Poll));
        let polled = |counts, ticks, deadline_ns| {
            Ok(Line::Polled {
                counts,
                ticks,
                deadline_ns,
            })
        };
        assert_eq!(got[7], polled(0x1234, 2, None));
        assert_eq!(got[8], polled(0xFFFF, 16, Some(20_000_000)));
        let mut b = [0u8; MAX_LINE];
        let n = encode_time(1_000_000, &mut b).unwrap();
        assert_eq!(&b[..n], b">00000000000F4240\r");
        let n = encode_counters(&[1, 0xABCD_EF01], &mut b).unwrap();
        assert_eq!(&b[..n], b"= 00000001 ABCDEF01\r");
        let got = decode_all(&b[..n]);
        let mut values = [0; MAX_COUNTERS];
        values[..2].copy_from_slice(&[1, 0xABCD_EF01]);
        assert_eq!(got, [Ok(Line::Counters { values, len: 2 })]);
        assert_eq!(decode_all(b"?\r"), [Ok(Line::CountersPlease)]);
        assert_eq!(decode_all(b"= 1\r"), [Err(SlcanError::BadLength)]);
        let n = encode_polled(0xFFFF, 16, Some(20_000_000), &mut b).unwrap();
        assert_eq!(&b[..n], b"!0000FFFF 00000010 0000000001312D00\r");
    }

    #[test]
    fn malformed_lines_are_errors_and_do_not_desynchronise() {
        let got = decode_all(b"t12\rt1239\rt123200\rtXYZ0\rt8000\rT200000000\rt1231zz\r");
        assert_eq!(
            got,
            [
                Err(SlcanError::BadLength),
                Err(SlcanError::BadLength),
                Err(SlcanError::BadLength),
                Err(SlcanError::BadHex),
                Err(SlcanError::BadId),
                Err(SlcanError::BadId),
                Err(SlcanError::BadHex),
            ]
        );
        let mut long = std::vec![b't'; 300];
        long.extend_from_slice(b"\rt1230\r");
        let got = decode_all(&long);
        assert_eq!(got[0], Err(SlcanError::TooLong));
        assert!(matches!(got[1], Ok(Line::Frame { frame, .. }) if frame.is_empty()));
        let fd = Frame::new_fd(Id::standard(1).unwrap(), &[0; 12], false).unwrap();
        assert_eq!(encode(&fd, &mut [0; MAX_LINE]), Err(SlcanError::FdFrame));
        let f = Frame::new(Id::standard(1).unwrap(), &[0; 8]).unwrap();
        assert_eq!(encode(&f, &mut [0; 10]), Err(SlcanError::BufferTooSmall));
    }

    proptest! {
        #[test]
        fn every_classic_frame_round_trips(ext in any::<bool>(), raw in any::<u32>(), data in proptest::collection::vec(any::<u8>(), 0..=8)) {
            let id = if ext { Id::extended(raw & 0x1FFF_FFFF) } else { Id::standard((raw & 0x7FF) as u16) }.unwrap();
            let f = Frame::new(id, &data).unwrap();
            let mut b = [0u8; MAX_LINE];
            let n = encode(&f, &mut b).unwrap();
            let got = decode_all(&b[..n]);
            prop_assert_eq!(got, std::vec![Ok(Line::Frame { frame: f, timestamp_ms: None })]);
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            let mut d = Decoder::new();
            for b in bytes {
                let _ = d.push(b);
                prop_assert!(d.pending() <= MAX_LINE);
            }
        }
    }
}
