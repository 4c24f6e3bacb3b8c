//! candump log files (can-utils `candump -L` format), so `canplayer`, `log2asc`,
//! `cansniffer` and Wireshark read Ganglion's captures, and real captures replay here.
//!
//! ```text
//! (1436509052.249713) vcan0 044#2A366C2BBA          classic, standard id (3 hex digits)
//! (1436509052.249713) vcan0 1F334455#11223344       classic, extended id (8 hex digits)
//! (1436509052.249713) can0 700##1112233             FD: flags nibble (1 = BRS, 2 = ESI), data
//! ```
//!
//! [`CandumpWriter`] formats lines; [`Tee`] wraps any [`CanBus`] and logs what it sends and
//! receives (one writer, or one shared by several endpoints); [`mem_tap`] turns a writer into a [`crate::mem::MemBus`] tap; [`parse_line`]
//! reads a line back.

use crate::mem::{Delivered, Tap};
use ganglion_protocol::frame::{CanBus, Frame, Id, TxError};
use std::io::Write;

/// Format one frame as a candump log line (without newline).
pub fn format_line(ts_ns: u64, iface: &str, frame: &Frame) -> String {
    let mut s = format!(
        "({}.{:06}) {} ",
        ts_ns / 1_000_000_000,
        (ts_ns % 1_000_000_000) / 1000,
        iface
    );
    match frame.id() {
        Id::Standard(r) => s += &format!("{r:03X}"),
        Id::Extended(r) => s += &format!("{r:08X}"),
    }
    if frame.is_fd() {
        s += &format!("##{:X}", if frame.is_brs() { 1 } else { 0 });
    } else {
        s.push('#');
    }
    for b in frame.data() {
        s += &format!("{b:02X}");
    }
    s
}

/// Writes candump log lines.
#[derive(Debug)]
pub struct CandumpWriter<W: Write> {
    out: W,
    iface: String,
    lines: u64,
}

impl<W: Write> CandumpWriter<W> {
    /// A writer naming the interface `iface` in every line.
    pub fn new(out: W, iface: &str) -> Self {
        CandumpWriter {
            out,
            iface: iface.to_string(),
            lines: 0,
        }
    }
    /// Log one frame seen at `ts_ns`.
    pub fn write(&mut self, ts_ns: u64, frame: &Frame) -> std::io::Result<()> {
        writeln!(self.out, "{}", format_line(ts_ns, &self.iface, frame))?;
        self.lines += 1;
        Ok(())
    }
    /// Lines written.
    pub fn lines(&self) -> u64 {
        self.lines
    }
    /// Flush the output.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
    /// The output.
    pub fn into_inner(self) -> W {
        self.out
    }
}

/// A [`crate::mem::MemBus`] tap that logs every frame at its completion time. Write errors
/// are ignored (a capture must never stop the bus).
pub fn mem_tap<W: Write + Send + 'static>(mut w: CandumpWriter<W>) -> Tap {
    Box::new(move |d: &Delivered| {
        let _ = w.write(d.done_ns, &d.frame);
    })
}

/// How a [`Tee`] stamps its lines.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stamp {
    /// `epoch_ns` plus the `now_ns` each call passes (virtual time, or a clock whose start
    /// is known).
    Now {
        /// Added to every `now_ns`, ns (0: the caller's clock as is).
        epoch_ns: u64,
    },
    /// The wall clock, ns since the UNIX epoch, as candump stamps a real interface.
    WallClock,
}

/// Wall-clock time, ns since the UNIX epoch (0 if the clock is before it).
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// Any [`CanBus`] whose traffic, both directions, is logged: what it sends once the adapter
/// took it, what it receives as it is taken. Write errors are ignored (a capture must never
/// stop the bus).
#[derive(Debug)]
pub struct Tee<B, W> {
    inner: B,
    writer: W,
    stamp: Stamp,
}

/// A log line sink: a [`CandumpWriter`], or one shared by several endpoints.
pub trait LineSink {
    /// Log `frame` at `ts_ns`.
    fn log(&mut self, ts_ns: u64, frame: &Frame);
}

impl<W: Write> LineSink for CandumpWriter<W> {
    fn log(&mut self, ts_ns: u64, frame: &Frame) {
        let _ = self.write(ts_ns, frame);
    }
}

impl<W: Write> LineSink for std::sync::Arc<std::sync::Mutex<CandumpWriter<W>>> {
    fn log(&mut self, ts_ns: u64, frame: &Frame) {
        if let Ok(mut w) = self.lock() {
            let _ = w.write(ts_ns, frame);
        }
    }
}

impl<B: CanBus, W: LineSink> Tee<B, W> {
    /// Wrap `inner`, logging to `writer`, stamped as `stamp` says.
    pub fn new(inner: B, writer: W, stamp: Stamp) -> Self {
        Tee {
            inner,
            writer,
            stamp,
        }
    }
    /// The wrapped bus.
    pub fn inner(&self) -> &B {
        &self.inner
    }
    /// The wrapped bus, mutably.
    pub fn inner_mut(&mut self) -> &mut B {
        &mut self.inner
    }
    /// The writer.
    pub fn writer(&mut self) -> &mut W {
        &mut self.writer
    }
    /// Unwrap.
    pub fn into_parts(self) -> (B, W) {
        (self.inner, self.writer)
    }
    fn ts(&self, now_ns: u64) -> u64 {
        match self.stamp {
            Stamp::Now { epoch_ns } => epoch_ns.saturating_add(now_ns),
            Stamp::WallClock => unix_ns(),
        }
    }
}

impl<B: CanBus, W: LineSink> CanBus for Tee<B, W> {
    type Error = B::Error;
    fn try_send(&mut self, now_ns: u64, frame: &Frame) -> Result<(), TxError<B::Error>> {
        self.inner.try_send(now_ns, frame)?;
        let ts = self.ts(now_ns);
        self.writer.log(ts, frame);
        Ok(())
    }
    fn try_recv(&mut self, now_ns: u64) -> Result<Option<Frame>, B::Error> {
        let f = self.inner.try_recv(now_ns)?;
        if let Some(f) = &f {
            let ts = self.ts(now_ns);
            self.writer.log(ts, f);
        }
        Ok(f)
    }
    fn next_release_ns(&self) -> Option<u64> {
        self.inner.next_release_ns()
    }
}

/// One parsed log line.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LogLine {
    /// Timestamp, ns (microsecond resolution).
    pub ts_ns: u64,
    /// Interface name.
    pub iface: String,
    /// The frame.
    pub frame: Frame,
}

/// Why a line could not be parsed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ParseError {
    /// No `(sec.usec)` timestamp.
    Timestamp,
    /// No interface name.
    Interface,
    /// No `#` between id and data.
    Separator,
    /// The id is not hex or does not fit.
    Id,
    /// The data is not an even number of hex digits, or too long.
    Data,
    /// The FD flags nibble is missing or not hex.
    Flags,
    /// Remote frames (`R`) are not used by Ganglion.
    Remote,
}

impl std::fmt::Display for ParseError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ParseError::Timestamp => "bad or missing (sec.usec) timestamp",
            ParseError::Interface => "missing interface name",
            ParseError::Separator => "missing '#' between id and data",
            ParseError::Id => "bad CAN id",
            ParseError::Data => "bad data bytes",
            ParseError::Flags => "bad FD flags",
            ParseError::Remote => "remote frames are not supported",
        })
    }
}

impl std::error::Error for ParseError {}

fn hex_bytes(s: &str) -> Result<Vec<u8>, ParseError> {
    let s = s.replace('.', "");
    if !s.len().is_multiple_of(2) {
        return Err(ParseError::Data);
    }
    (0..s.len())
        .step_by(2)
        .map(|i| {
            s.get(i..i + 2)
                .and_then(|h| u8::from_str_radix(h, 16).ok())
                .ok_or(ParseError::Data)
        })
        .collect()
}

/// Parse one candump log line.
pub fn parse_line(line: &str) -> Result<LogLine, ParseError> {
    let mut parts = line.split_whitespace();
    let ts = parts.next().ok_or(ParseError::Timestamp)?;
    let ts = ts
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or(ParseError::Timestamp)?;
    let (sec, usec) = ts.split_once('.').ok_or(ParseError::Timestamp)?;
    let sec: u64 = sec.parse().map_err(|_| ParseError::Timestamp)?;
    if usec.len() != 6 {
        return Err(ParseError::Timestamp);
    }
    let usec: u64 = usec.parse().map_err(|_| ParseError::Timestamp)?;
    let iface = parts.next().ok_or(ParseError::Interface)?.to_string();
    let body = parts.next().ok_or(ParseError::Separator)?;
    let (id_s, rest) = body.split_once('#').ok_or(ParseError::Separator)?;
    let raw = u32::from_str_radix(id_s, 16).map_err(|_| ParseError::Id)?;
    let id = if id_s.len() == 3 {
        Id::standard(raw as u16).filter(|_| raw <= 0x7FF)
    } else if id_s.len() == 8 {
        Id::extended(raw)
    } else {
        None
    }
    .ok_or(ParseError::Id)?;
    let frame = if let Some(fd) = rest.strip_prefix('#') {
        let mut ch = fd.chars();
        let flags = ch
            .next()
            .and_then(|c| c.to_digit(16))
            .ok_or(ParseError::Flags)?;
        let data = hex_bytes(ch.as_str())?;
        Frame::new_fd(id, &data, flags & 1 != 0).map_err(|_| ParseError::Data)?
    } else {
        if rest.starts_with('R') {
            return Err(ParseError::Remote);
        }
        let data = hex_bytes(rest)?;
        Frame::new(id, &data).map_err(|_| ParseError::Data)?
    };
    // A seconds field beyond u64 nanoseconds (year 2554) is a bad timestamp, not an overflow.
    let ts_ns = sec
        .checked_mul(1_000_000_000)
        .and_then(|s| s.checked_add(usec * 1000))
        .ok_or(ParseError::Timestamp)?;
    Ok(LogLine {
        ts_ns,
        iface,
        frame,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mem::{BusConfig, MemBus};
    use std::sync::{Arc, Mutex};

    /// Found by the `candump` fuzz target: seconds past u64 nanoseconds overflowed.
    #[test]
    fn a_timestamp_past_u64_nanoseconds_is_an_error() {
        assert_eq!(
            parse_line("(99999999999.000000) can0 123#00").unwrap_err(),
            ParseError::Timestamp
        );
        assert!(parse_line("(1700000000.000001) can0 123#00").is_ok());
    }

    #[test]
    fn formats_like_can_utils() {
        let f = Frame::new(Id::Standard(0x44), &[0x2A, 0x36, 0x6C, 0x2B, 0xBA]).unwrap();
        assert_eq!(
            format_line(1_436_509_052_249_713_000, "vcan0", &f),
            "(1436509052.249713) vcan0 044#2A366C2BBA"
        );
        let e = Frame::new(Id::Extended(0x1F33_4455), &[0x11, 0x22]).unwrap();
        assert_eq!(format_line(0, "can1", &e), "(0.000000) can1 1F334455#1122");
        let fd = Frame::new_fd(Id::Standard(0x700), &[1, 2, 3], true).unwrap();
        assert_eq!(
            format_line(1_500, "can0", &fd),
            "(0.000001) can0 700##1010203"
        );
    }

    #[test]
    fn roundtrip_and_errors() {
        let frames = [
            Frame::new(Id::Standard(0x7FF), &[]).unwrap(),
            Frame::new(Id::Extended(0x1FFF_FFFF), &[0xFF; 8]).unwrap(),
            Frame::new_fd(Id::Standard(0x123), &[0xAB; 64], true).unwrap(),
            Frame::new_fd(Id::Extended(5), &[0x01; 12], false).unwrap(),
        ];
        for (i, f) in frames.iter().enumerate() {
            let ts = 1_000_000_000 * i as u64 + 123_456_000;
            let l = parse_line(&format_line(ts, "vcan0", f)).unwrap();
            assert_eq!(l.frame, *f);
            assert_eq!(l.ts_ns, ts);
            assert_eq!(l.iface, "vcan0");
        }
        assert_eq!(parse_line("1.0 can0 123#00"), Err(ParseError::Timestamp));
        assert_eq!(
            parse_line("(1.000000) can0 123"),
            Err(ParseError::Separator)
        );
        assert_eq!(parse_line("(1.000000) can0 12#00"), Err(ParseError::Id));
        assert_eq!(parse_line("(1.000000) can0 123#0"), Err(ParseError::Data));
        assert_eq!(parse_line("(1.000000) can0 123#R"), Err(ParseError::Remote));
        assert_eq!(parse_line("(1.000000) can0 123##"), Err(ParseError::Flags));
        assert_eq!(
            parse_line("(1.000000) can0 123##1000000000000000000"),
            Err(ParseError::Data)
        );
    }

    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);
    impl Write for Shared {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn tap_and_tee() {
        let bus = MemBus::new(BusConfig::CLASSIC_1M);
        let buf = Shared::default();
        bus.add_tap(mem_tap(CandumpWriter::new(buf.clone(), "mem0")));
        let a = bus.endpoint("a");
        let mut b = bus.endpoint("b");
        let log2 = Shared::default();
        let mut tee = Tee::new(
            a,
            CandumpWriter::new(log2.clone(), "a"),
            Stamp::Now { epoch_ns: 0 },
        );
        for i in 0..5u8 {
            tee.try_send(
                0,
                &Frame::new(Id::Standard(0x100 + i as u16), &[i]).unwrap(),
            )
            .unwrap();
        }
        bus.run_until_idle();
        let text = String::from_utf8(buf.0.lock().unwrap().clone()).unwrap();
        let lines: Vec<LogLine> = text.lines().map(|l| parse_line(l).unwrap()).collect();
        assert_eq!(lines.len(), 5);
        for (l, i) in lines.iter().zip(0u8..) {
            assert_eq!(l.frame.data(), &[i]);
            assert_eq!(Some(l.frame), b.try_recv(0).unwrap());
        }
        assert!(lines.windows(2).all(|w| w[0].ts_ns < w[1].ts_ns));
        assert_eq!(
            String::from_utf8(log2.0.lock().unwrap().clone())
                .unwrap()
                .lines()
                .count(),
            5
        );
    }
}
