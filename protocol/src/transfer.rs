//! Multi-frame transfers in the Cyphal/CAN style, over classic (8-byte) and FD (64-byte)
//! frames.
//!
//! Every frame ends with a *tail byte*:
//!
//! | bit | 7     | 6   | 5      | 4..0        |
//! |-----|-------|-----|--------|-------------|
//! |     | start | end | toggle | transfer id |
//!
//! The toggle is 1 in the first frame of a transfer and alternates, so a lost or repeated
//! frame is seen. A payload that fits one frame is sent alone (start = end = 1) without CRC;
//! a longer payload has CRC-16/CCITT-FALSE appended big-endian and is cut into frames, each
//! carrying `MTU - 1` bytes of that stream.
//!
//! **FD frames and padding.** FD lengths above 8 step by 4, 8 or 16 bytes, so the last frame
//! of an FD transfer must usually be padded. Cyphal pads silently (its messages are
//! self-delimiting); Ganglion gives back *exactly* the payload that was sent, so the last FD
//! frame of every transfer carries one *pad count* byte `p` just before the tail:
//! `[stream bytes][p zero bytes][p][tail]`. Classic frames need no padding and carry no pad
//! byte. The padding bytes must be zero and are checked; in multi-frame FD transfers the
//! CRC is computed over the payload followed by one byte `0xF0 | p`, so a corrupted pad
//! count is caught by the CRC like any other corrupted byte.
//!
//! Everything here is sans-IO and allocation-free: [`Segmenter`] is an iterator of frames
//! over a borrowed payload, [`Reassembler`] keeps one bounded session per source id.

use crate::crc::Crc16;
use crate::frame::{fd_round_up, Frame, Id};

/// Tail-byte bit: first frame of a transfer.
pub const TAIL_START: u8 = 0x80;
/// Tail-byte bit: last frame of a transfer.
pub const TAIL_END: u8 = 0x40;
/// Tail-byte bit: toggle.
pub const TAIL_TOGGLE: u8 = 0x20;
/// Tail-byte mask of the 5-bit transfer id.
pub const TID_MASK: u8 = 0x1F;

/// Which frames a transfer is cut into.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum FrameKind {
    /// Classic CAN: 8 data bytes, 7 of them payload.
    Classic,
    /// CAN FD: 64 data bytes, 63 of them payload; `brs` selects the fast data phase.
    Fd {
        /// Bit-rate switch.
        brs: bool,
    },
}

impl FrameKind {
    /// Largest data field.
    pub const fn mtu(self) -> usize {
        match self {
            FrameKind::Classic => 8,
            FrameKind::Fd { .. } => 64,
        }
    }
    /// Stream bytes in a frame that is not the last one.
    pub const fn per_frame(self) -> usize {
        self.mtu() - 1
    }
    /// Stream bytes the last frame can hold (FD spends one on the pad count).
    pub const fn last_capacity(self) -> usize {
        match self {
            FrameKind::Classic => 7,
            FrameKind::Fd { .. } => 62,
        }
    }
    /// True for FD.
    pub const fn is_fd(self) -> bool {
        matches!(self, FrameKind::Fd { .. })
    }
}

/// Multi-frame FD transfers fold `PAD_CRC_TAG | pad count` into the CRC after the payload,
/// so a corrupted pad count cannot shift the end of the payload unnoticed (zero padding
/// would otherwise extend a payload whose CRC residue is zero).
pub const PAD_CRC_TAG: u8 = 0xF0;

/// The next 5-bit transfer id.
pub const fn next_transfer_id(tid: u8) -> u8 {
    (tid + 1) & TID_MASK
}

/// Number of frames a payload of `len` bytes takes.
pub const fn frame_count(kind: FrameKind, len: usize) -> usize {
    if len <= kind.last_capacity() {
        return 1;
    }
    let stream = len + 2;
    let last = kind.last_capacity();
    // Non-last frames carry `per_frame` bytes, the last at most `last_capacity`.
    if stream <= last {
        1
    } else {
        (stream - last).div_ceil(kind.per_frame()) + 1
    }
}

/// The resumable state of a segmentation: lets a caller that owns the payload buffer keep
/// its place without a self-referential iterator (see [`SegState::next_frame`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SegState {
    id: Id,
    kind: FrameKind,
    tid: u8,
    /// Stream bytes already emitted.
    pos: usize,
    frame: usize,
    frames: usize,
    toggle: bool,
    crc: [u8; 2],
}

impl SegState {
    /// Start segmenting a payload of `payload` bytes (the CRC is computed here, once).
    pub fn new(id: Id, kind: FrameKind, transfer_id: u8, payload: &[u8]) -> SegState {
        let mut c = Crc16::new();
        c.update(payload);
        let frames = frame_count(kind, payload.len());
        if kind.is_fd() && frames > 1 {
            // The CRC also covers the last frame's pad count (see the module docs).
            let last = payload.len() + 2 - kind.per_frame() * (frames - 1);
            let need = last + 2;
            let pad = fd_round_up(need).map_or(0, |l| l - need);
            c.update(&[PAD_CRC_TAG | pad as u8]);
        }
        SegState {
            id,
            kind,
            tid: transfer_id & TID_MASK,
            pos: 0,
            frame: 0,
            frames,
            toggle: true,
            crc: c.finish().to_be_bytes(),
        }
    }

    /// Frames still to come.
    pub fn remaining(&self) -> usize {
        self.frames.saturating_sub(self.frame)
    }

    /// True when every frame has been produced.
    pub fn is_done(&self) -> bool {
        self.frame >= self.frames
    }

    /// The next frame of the transfer of `payload` (the same slice given to [`SegState::new`]).
    pub fn next_frame(&mut self, payload: &[u8]) -> Option<Frame> {
        if self.is_done() {
            return None;
        }
        let single = self.frames == 1;
        let last = self.frame + 1 == self.frames;
        let first = self.frame == 0;
        let mut buf = [0u8; 64];
        let mut n = 0usize;
        // Stream = payload (+ CRC when multi-frame).
        let stream_len = if single {
            payload.len()
        } else {
            payload.len() + 2
        };
        let take = if last {
            stream_len.saturating_sub(self.pos)
        } else {
            self.kind.per_frame()
        };
        for k in 0..take {
            let i = self.pos + k;
            let b = if i < payload.len() {
                payload.get(i).copied().unwrap_or(0)
            } else {
                self.crc.get(i - payload.len()).copied().unwrap_or(0)
            };
            if let Some(slot) = buf.get_mut(n) {
                *slot = b;
            }
            n += 1;
        }
        self.pos += take;
        let mut tail = self.tid;
        if first {
            tail |= TAIL_START;
        }
        if last {
            tail |= TAIL_END;
        }
        if self.toggle {
            tail |= TAIL_TOGGLE;
        }
        self.toggle = !self.toggle;
        self.frame += 1;
        let frame = match self.kind {
            FrameKind::Classic => {
                if let Some(slot) = buf.get_mut(n) {
                    *slot = tail;
                }
                Frame::new(self.id, buf.get(..n + 1)?)
            }
            FrameKind::Fd { brs } => {
                let total = if last {
                    let need = n + 2;
                    let len = fd_round_up(need)?;
                    let pad = len - need;
                    // Padding bytes are already zero in `buf`.
                    if let Some(slot) = buf.get_mut(len - 2) {
                        *slot = pad as u8;
                    }
                    len
                } else {
                    n + 1
                };
                if let Some(slot) = buf.get_mut(total - 1) {
                    *slot = tail;
                }
                Frame::new_fd(self.id, buf.get(..total)?, brs)
            }
        };
        frame.ok()
    }
}

/// An iterator over the frames of one transfer. Sans-IO and allocation-free.
#[derive(Clone, Debug)]
pub struct Segmenter<'a> {
    payload: &'a [u8],
    state: SegState,
}

impl<'a> Segmenter<'a> {
    /// Segment `payload` sent with CAN id `id` and transfer id `transfer_id` (5 bits).
    pub fn new(id: Id, kind: FrameKind, transfer_id: u8, payload: &'a [u8]) -> Segmenter<'a> {
        Segmenter {
            payload,
            state: SegState::new(id, kind, transfer_id, payload),
        }
    }
}

impl Iterator for Segmenter<'_> {
    type Item = Frame;
    fn next(&mut self) -> Option<Frame> {
        self.state.next_frame(self.payload)
    }
    fn size_hint(&self) -> (usize, Option<usize>) {
        let r = self.state.remaining();
        (r, Some(r))
    }
}

impl ExactSizeIterator for Segmenter<'_> {}

/// Why a frame was rejected. After any error but [`TransferError::Duplicate`] the affected
/// session (if any) is dropped, so the next transfer starts clean.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TransferError {
    /// A frame without even a tail byte.
    Empty,
    /// The toggle bit did not alternate (a frame was lost or reordered).
    BadToggle,
    /// A start frame arrived while another transfer from the same source was unfinished;
    /// the old transfer is dropped and the new one is being received.
    UnexpectedStart,
    /// A continuation frame arrived with no transfer in progress (its start was lost).
    MissingStart,
    /// A continuation frame carried another transfer id than its start frame.
    TransferIdMismatch,
    /// The transfer would not fit the reassembly buffer.
    Overlong,
    /// A multi-frame transfer too short to hold its CRC.
    TooShort,
    /// The CRC-16 of a multi-frame transfer did not match.
    CrcMismatch,
    /// The pad count of an FD end frame is impossible or the padding is not zero.
    BadPadding,
    /// Every session slot is busy with an unfinished transfer from another source.
    NoSession,
    /// The frame repeats the previous one (or a completed single-frame transfer): ignored.
    Duplicate,
}

impl core::fmt::Display for TransferError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let s = match self {
            TransferError::Empty => "empty frame",
            TransferError::BadToggle => "toggle bit did not alternate",
            TransferError::UnexpectedStart => "start frame in the middle of a transfer",
            TransferError::MissingStart => "continuation frame without a start",
            TransferError::TransferIdMismatch => "transfer id changed mid-transfer",
            TransferError::Overlong => "transfer longer than the reassembly buffer",
            TransferError::TooShort => "multi-frame transfer shorter than its CRC",
            TransferError::CrcMismatch => "transfer CRC mismatch",
            TransferError::BadPadding => "bad FD padding",
            TransferError::NoSession => "no free reassembly session",
            TransferError::Duplicate => "duplicate frame",
        };
        f.write_str(s)
    }
}

// core::error::Error (Rust 1.81): the firmware gets `?` and `dyn Error` without std.
impl core::error::Error for TransferError {}

/// A completed transfer, borrowed from the reassembler's buffer until the next `push`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Transfer<'a> {
    /// The CAN id it arrived on (the source).
    pub source: Id,
    /// Its 5-bit transfer id.
    pub transfer_id: u8,
    /// The payload, exactly as given to the segmenter.
    pub payload: &'a [u8],
}

#[derive(Clone, Debug)]
struct Session<const N: usize> {
    source: Option<Id>,
    active: bool,
    tid: u8,
    toggle: bool,
    crc: Crc16,
    buf: heapless::Vec<u8, N>,
    /// The last two stream bytes, held back because they may be the CRC.
    held: [u8; 2],
    held_len: usize,
    /// Tail byte and CRC-16 of the previous frame, to recognise an exact repeat.
    last_frame: Option<(u8, u16, u8)>,
    /// Transfer id of the last transfer completed from this source.
    last_done: Option<u8>,
    age: u32,
}

impl<const N: usize> Session<N> {
    const EMPTY: Self = Session {
        source: None,
        active: false,
        tid: 0,
        toggle: true,
        crc: Crc16::new(),
        buf: heapless::Vec::new(),
        held: [0; 2],
        held_len: 0,
        last_frame: None,
        last_done: None,
        age: 0,
    };

    fn reset(&mut self) {
        self.active = false;
        self.buf.clear();
        self.held_len = 0;
        self.crc = Crc16::new();
    }

    /// Append stream bytes of a multi-frame transfer, holding back the last two.
    fn feed(&mut self, d: &[u8]) -> Result<(), TransferError> {
        let total = self.held_len + d.len();
        if total <= 2 {
            for &b in d {
                if let Some(s) = self.held.get_mut(self.held_len) {
                    *s = b;
                }
                self.held_len += 1;
            }
            return Ok(());
        }
        let emit = total - 2;
        let from_held = self.held_len.min(emit);
        let from_d = emit - from_held;
        let held = self.held;
        let a = held.get(..from_held).unwrap_or(&[]);
        let b = d.get(..from_d).unwrap_or(&[]);
        // The CRC runs over payload bytes only; the held-back pair is compared at the end.
        self.crc.update(a);
        self.crc.update(b);
        self.buf
            .extend_from_slice(a)
            .map_err(|_| TransferError::Overlong)?;
        self.buf
            .extend_from_slice(b)
            .map_err(|_| TransferError::Overlong)?;
        let mut new_held = [0u8; 2];
        let mut k = 0;
        for &b in held.get(from_held..self.held_len).unwrap_or(&[]) {
            if let Some(s) = new_held.get_mut(k) {
                *s = b;
            }
            k += 1;
        }
        for &b in d.get(from_d..).unwrap_or(&[]) {
            if let Some(s) = new_held.get_mut(k) {
                *s = b;
            }
            k += 1;
        }
        self.held = new_held;
        self.held_len = k;
        Ok(())
    }
}

/// Reassembles transfers from frames, one session per source CAN id, never allocating.
///
/// `N` is the largest payload (bytes) a transfer may carry; `SESSIONS` the number of sources
/// that can be in the middle of a transfer at once. Sessions remember the last completed
/// transfer id, so a duplicated single-frame transfer is not delivered twice. When all slots
/// hold a source, the least recently used idle one is recycled.
#[derive(Clone, Debug)]
pub struct Reassembler<const N: usize, const SESSIONS: usize> {
    sessions: [Session<N>; SESSIONS],
    clock: u32,
}

impl<const N: usize, const SESSIONS: usize> Default for Reassembler<N, SESSIONS> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize, const SESSIONS: usize> Reassembler<N, SESSIONS> {
    /// An empty reassembler.
    pub const fn new() -> Self {
        Reassembler {
            sessions: [Session::EMPTY; SESSIONS],
            clock: 0,
        }
    }

    /// Forget every session (e.g. after a bus-off).
    pub fn clear(&mut self) {
        for s in &mut self.sessions {
            *s = Session::EMPTY;
        }
    }

    /// Number of sources with a transfer in progress.
    pub fn in_progress(&self) -> usize {
        self.sessions.iter().filter(|s| s.active).count()
    }

    fn slot(&mut self, id: Id) -> Result<&mut Session<N>, TransferError> {
        self.clock = self.clock.wrapping_add(1);
        let clock = self.clock;
        let idx = match self.sessions.iter().position(|s| s.source == Some(id)) {
            Some(i) => i,
            None => {
                // A free slot, else the least recently used idle one.
                let free = self.sessions.iter().position(|s| s.source.is_none());
                let idx = match free {
                    Some(i) => i,
                    None => self
                        .sessions
                        .iter()
                        .enumerate()
                        .filter(|(_, s)| !s.active)
                        .max_by_key(|(_, s)| clock.wrapping_sub(s.age))
                        .map(|(i, _)| i)
                        .ok_or(TransferError::NoSession)?,
                };
                let s = self.sessions.get_mut(idx).ok_or(TransferError::NoSession)?;
                *s = Session::EMPTY;
                s.source = Some(id);
                idx
            }
        };
        let s = self.sessions.get_mut(idx).ok_or(TransferError::NoSession)?;
        s.age = clock;
        Ok(s)
    }

    /// Feed one frame. Returns the payload when the frame completes a transfer.
    pub fn push(&mut self, frame: &Frame) -> Result<Option<Transfer<'_>>, TransferError> {
        let data = frame.data();
        let (&tail, body) = data.split_last().ok_or(TransferError::Empty)?;
        let start = tail & TAIL_START != 0;
        let end = tail & TAIL_END != 0;
        let toggle = tail & TAIL_TOGGLE != 0;
        let tid = tail & TID_MASK;
        // Strip FD padding from an end frame.
        let mut pad_byte = None;
        let body = if end && frame.is_fd() {
            let (&p, rest) = body.split_last().ok_or(TransferError::BadPadding)?;
            let p = p as usize;
            let keep = rest.len().checked_sub(p).ok_or(TransferError::BadPadding)?;
            let (stream, pad) = rest
                .split_at_checked(keep)
                .ok_or(TransferError::BadPadding)?;
            if pad.iter().any(|&b| b != 0) {
                return Err(TransferError::BadPadding);
            }
            pad_byte = Some(p as u8);
            stream
        } else {
            body
        };
        let sig = (tail, crate::crc::crc16(data), data.len() as u8);
        let source = frame.id();
        let s = self.slot(source)?;

        if s.last_frame == Some(sig) {
            return Err(TransferError::Duplicate);
        }
        s.last_frame = Some(sig);

        if start {
            if s.active {
                // The old transfer lost its end. A multi-frame newcomer is kept (its start
                // frame is fed); a single-frame newcomer is reported with the break and
                // dropped, because one call can only return one outcome.
                Self::begin(s, tid);
                if end || s.feed(body).is_err() {
                    s.reset();
                }
                return Err(TransferError::UnexpectedStart);
            }
            if !toggle {
                return Err(TransferError::BadToggle);
            }
            if end {
                // Single-frame transfer: no CRC.
                if s.last_done == Some(tid) {
                    return Err(TransferError::Duplicate);
                }
                s.buf.clear();
                s.buf
                    .extend_from_slice(body)
                    .map_err(|_| TransferError::Overlong)?;
                s.last_done = Some(tid);
                return Ok(Some(Transfer {
                    source,
                    transfer_id: tid,
                    payload: &s.buf,
                }));
            }
            if s.last_done == Some(tid) {
                // The start of a transfer we already delivered, repeated.
                return Err(TransferError::Duplicate);
            }
            Self::begin(s, tid);
            if let Err(e) = s.feed(body) {
                s.reset();
                return Err(e);
            }
            return Ok(None);
        }

        if !s.active {
            return Err(TransferError::MissingStart);
        }
        if tid != s.tid {
            s.reset();
            return Err(TransferError::TransferIdMismatch);
        }
        if toggle != s.toggle {
            s.reset();
            return Err(TransferError::BadToggle);
        }
        s.toggle = !s.toggle;
        if let Err(e) = s.feed(body) {
            s.reset();
            return Err(e);
        }
        if !end {
            return Ok(None);
        }
        let ok_len = s.held_len == 2;
        if let Some(p) = pad_byte {
            s.crc.update(&[PAD_CRC_TAG | p]);
        }
        let ok_crc = s.crc.finish().to_be_bytes() == s.held;
        s.active = false;
        if !ok_len {
            s.reset();
            return Err(TransferError::TooShort);
        }
        if !ok_crc {
            s.reset();
            return Err(TransferError::CrcMismatch);
        }
        s.last_done = Some(tid);
        Ok(Some(Transfer {
            source,
            transfer_id: tid,
            payload: &s.buf,
        }))
    }

    fn begin(s: &mut Session<N>, tid: u8) {
        s.reset();
        s.active = true;
        s.tid = tid;
        // The start frame had toggle = 1; the next must have 0.
        s.toggle = false;
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec;

    fn roundtrip(kind: FrameKind, len: usize) {
        let payload: Vec<u8> = (0..len).map(|i| (i * 31 + 7) as u8).collect();
        let id = Id::Standard(0x700);
        let frames: Vec<Frame> = Segmenter::new(id, kind, 3, &payload).collect();
        assert_eq!(frames.len(), frame_count(kind, len));
        let mut r: Reassembler<5000, 2> = Reassembler::new();
        let mut got = None;
        for (i, f) in frames.iter().enumerate() {
            assert!(f.len() <= kind.mtu());
            assert_eq!(f.is_fd(), kind.is_fd());
            match r.push(f).unwrap() {
                Some(t) => {
                    assert_eq!(i, frames.len() - 1);
                    got = Some(t.payload.to_vec());
                }
                None => assert!(i < frames.len() - 1),
            }
        }
        assert_eq!(got.as_deref(), Some(&payload[..]), "len {len}");
    }

    #[test]
    fn boundaries_roundtrip() {
        for len in (0..200).chain([4094, 4095, 4096]) {
            roundtrip(FrameKind::Classic, len);
            roundtrip(FrameKind::Fd { brs: true }, len);
        }
    }

    #[test]
    fn fd_pad_layout() {
        // 20 payload bytes, single FD frame: 20 + pad count + tail = 22 -> 24 (2 pad bytes).
        let p = [0xAAu8; 20];
        let f: Vec<Frame> =
            Segmenter::new(Id::Standard(1), FrameKind::Fd { brs: false }, 0, &p).collect();
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].len(), 24);
        assert_eq!(
            &f[0].data()[20..],
            &[0, 0, 2, TAIL_START | TAIL_END | TAIL_TOGGLE]
        );
    }

    #[test]
    fn errors_are_typed() {
        let id = Id::Standard(0x700);
        let p = [5u8; 30];
        let frames: Vec<Frame> = Segmenter::new(id, FrameKind::Classic, 9, &p).collect();
        let mut r: Reassembler<64, 1> = Reassembler::new();
        // Missing start.
        assert_eq!(r.push(&frames[1]), Err(TransferError::MissingStart));
        // Lost middle frame: bad toggle.
        assert_eq!(r.push(&frames[0]), Ok(None));
        assert_eq!(r.push(&frames[2]), Err(TransferError::BadToggle));
        // Duplicate frame ignored, then transfer completes.
        assert_eq!(r.push(&frames[0]), Ok(None));
        assert_eq!(r.push(&frames[0]), Err(TransferError::Duplicate));
        for f in &frames[1..frames.len() - 1] {
            assert_eq!(r.push(f), Ok(None));
        }
        assert_eq!(
            r.push(&frames[frames.len() - 1]).unwrap().unwrap().payload,
            &p
        );
        // Restart in the middle.
        let frames2: Vec<Frame> = Segmenter::new(id, FrameKind::Classic, 10, &p).collect();
        assert_eq!(r.push(&frames2[0]), Ok(None));
        let frames3: Vec<Frame> = Segmenter::new(id, FrameKind::Classic, 11, &p).collect();
        assert_eq!(r.push(&frames3[0]), Err(TransferError::UnexpectedStart));
        for f in &frames3[1..frames3.len() - 1] {
            assert_eq!(r.push(f), Ok(None));
        }
        assert!(r.push(&frames3[frames3.len() - 1]).unwrap().is_some());
        // Overlong.
        let big = [1u8; 100];
        let mut r2: Reassembler<64, 1> = Reassembler::new();
        let res: Vec<_> = Segmenter::new(id, FrameKind::Classic, 0, &big)
            .map(|f| r2.push(&f).map(|o| o.is_some()))
            .collect();
        assert!(res.contains(&Err(TransferError::Overlong)));
        // CRC mismatch.
        let mut bad = frames3.clone();
        bad[2].data_mut()[0] ^= 1;
        let mut r3: Reassembler<64, 1> = Reassembler::new();
        let mut last = Ok(None);
        for f in &bad {
            last = r3.push(f).map(|o| o.map(|t| t.payload.len()));
        }
        assert_eq!(last, Err(TransferError::CrcMismatch));
    }

    #[test]
    fn sources_kept_apart() {
        let a = [1u8; 40];
        let b = [2u8; 40];
        let fa: Vec<Frame> =
            Segmenter::new(Id::Standard(0x101), FrameKind::Classic, 0, &a).collect();
        let fb: Vec<Frame> =
            Segmenter::new(Id::Standard(0x102), FrameKind::Classic, 0, &b).collect();
        let mut r: Reassembler<64, 2> = Reassembler::new();
        let mut out = Vec::new();
        for (x, y) in fa.iter().zip(&fb) {
            if let Some(t) = r.push(x).unwrap() {
                out.push((t.source, t.payload.to_vec()));
            }
            if let Some(t) = r.push(y).unwrap() {
                out.push((t.source, t.payload.to_vec()));
            }
        }
        assert_eq!(
            out,
            vec![
                (Id::Standard(0x101), a.to_vec()),
                (Id::Standard(0x102), b.to_vec())
            ]
        );
    }
}
