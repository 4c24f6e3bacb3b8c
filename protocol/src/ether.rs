//! SLCAN over raw Ethernet: the emulated board's fast link.
//!
//! QEMU's model of the MPS2 UART hands the image one byte per trip through its I/O thread
//! (about 76 µs of host time per byte here), so a 230 kB policy upload, about 730 kB of SLCAN
//! text, took about a minute, and a hexapod tick's 400 bytes of feedback about 30 ms. The
//! AN500's Ethernet controller (an SMSC LAN9220; QEMU models the register-compatible LAN9118)
//! takes a whole packet per trip. This module puts the same SLCAN byte stream
//! ([`crate::slcan`]) into Ethernet frames, so every line, command and lockstep extension is
//! unchanged; only the carrier differs.
//!
//! ```text
//!   0..6   destination   ff:ff:ff:ff:ff:ff (the link is point to point)
//!   6..12  source        02:47:4e:00:00:01 the image, 02:47:4e:00:00:02 the host
//!   12..14 EtherType     0x88B5 (IEEE 802 local experimental 1), big-endian
//!   14..16 sequence      u16, big-endian, +1 per frame from each side (a gap is a lost frame)
//!   16..18 acknowledge   u16, big-endian: the sequence number the sender expects next
//!   18..20 length        u16, big-endian: payload bytes (Ethernet pads short frames to 60)
//!   20..   payload       SLCAN bytes, at most MAX_PAYLOAD
//! ```
//!
//! The controller drops what does not fit its receive FIFO (about 10 kB) and what arrives
//! before its receiver is on, and the image reads the FIFO only between ticks (a learned
//! hexapod tick is 2 M instructions: tens of milliseconds of host time in the CI's VM). So:
//! - the image sends an empty frame (sequence 0) once it listens, and the host sends nothing
//!   before that frame;
//! - the host keeps at most [`WINDOW`] frames unacknowledged, and queues the rest;
//! - the image acknowledges what it took from its FIFO in every frame it sends, with an
//!   empty frame when it has nothing else to say.
//!
//! On the host the frames travel through QEMU's `-netdev dgram` (one datagram per frame on a
//! unix socket); on the board they are the controller's FIFOs. Nothing here allocates, and a
//! frame that is short, foreign or inconsistent is an error, never a panic.

/// The EtherType of the link (IEEE 802 local experimental EtherType 1).
pub const ETHERTYPE: u16 = 0x88B5;
/// Bytes before the payload: the Ethernet header, sequence, acknowledgement and length.
pub const HEADER: usize = 20;
/// Frames a host may have sent that the image has not acknowledged: 4 full frames are
/// 5.7 kB, inside the controller's receive FIFO.
pub const WINDOW: u16 = 4;
/// Most payload bytes per frame (an Ethernet frame's 1500 with room to spare).
pub const MAX_PAYLOAD: usize = 1400;
/// Longest frame this module writes: [`HEADER`] + [`MAX_PAYLOAD`].
pub const MAX_FRAME: usize = HEADER + MAX_PAYLOAD;
/// The image's source address (locally administered, "GN").
pub const IMAGE_MAC: [u8; 6] = [0x02, 0x47, 0x4e, 0x00, 0x00, 0x01];
/// The host's source address.
pub const HOST_MAC: [u8; 6] = [0x02, 0x47, 0x4e, 0x00, 0x00, 0x02];

/// What is wrong with a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EtherError {
    /// Shorter than [`HEADER`].
    Short,
    /// Another EtherType (another protocol on the same wire: skipped).
    Foreign(u16),
    /// The length field says more than the frame holds, or more than [`MAX_PAYLOAD`].
    BadLength,
    /// The output buffer cannot hold the frame.
    NoRoom,
}

impl core::fmt::Display for EtherError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            EtherError::Short => write!(f, "frame shorter than the {HEADER}-byte header"),
            EtherError::Foreign(t) => write!(f, "EtherType {t:#06x} is not the SLCAN link's"),
            EtherError::BadLength => write!(f, "length field larger than the frame"),
            EtherError::NoRoom => write!(f, "output buffer too small for the frame"),
        }
    }
}

impl core::error::Error for EtherError {}

/// A received frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Decoded<'a> {
    /// Its sequence number.
    pub seq: u16,
    /// The sequence number its sender expects next from us.
    pub ack: u16,
    /// The SLCAN bytes.
    pub payload: &'a [u8],
}

/// Write a frame from `src` with sequence number `seq`, acknowledging up to `ack`, carrying
/// `payload` into `out`; returns its length.
pub fn encode(
    src: [u8; 6],
    seq: u16,
    ack: u16,
    payload: &[u8],
    out: &mut [u8],
) -> Result<usize, EtherError> {
    if payload.len() > MAX_PAYLOAD {
        return Err(EtherError::BadLength);
    }
    let n = HEADER + payload.len();
    // Broadcast destination, then source, type, sequence, acknowledgement and length
    // (MAX_PAYLOAD < 65536).
    let mut head = [0xFFu8; HEADER];
    let fields = src
        .into_iter()
        .chain(ETHERTYPE.to_be_bytes())
        .chain(seq.to_be_bytes())
        .chain(ack.to_be_bytes())
        .chain((payload.len() as u16).to_be_bytes());
    for (d, s) in head.iter_mut().skip(6).zip(fields) {
        *d = s;
    }
    let frame = out.get_mut(..n).ok_or(EtherError::NoRoom)?;
    let (h, body) = frame.split_at_mut(HEADER);
    h.copy_from_slice(&head);
    body.copy_from_slice(payload);
    Ok(n)
}

/// A frame's sequence numbers and payload.
pub fn decode(frame: &[u8]) -> Result<Decoded<'_>, EtherError> {
    let be = |at: usize| -> Result<u16, EtherError> {
        match frame.get(at..at + 2) {
            Some(&[a, b]) => Ok(u16::from_be_bytes([a, b])),
            _ => Err(EtherError::Short),
        }
    };
    if frame.len() < HEADER {
        return Err(EtherError::Short);
    }
    let ty = be(12)?;
    if ty != ETHERTYPE {
        return Err(EtherError::Foreign(ty));
    }
    let (seq, ack) = (be(14)?, be(16)?);
    let len = usize::from(be(18)?);
    if len > MAX_PAYLOAD {
        return Err(EtherError::BadLength);
    }
    let payload = frame
        .get(HEADER..HEADER + len)
        .ok_or(EtherError::BadLength)?;
    Ok(Decoded { seq, ack, payload })
}

/// Counts the frames a receiver lost from the sequence numbers (both sides count from 0).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SeqCheck {
    next: u16,
    /// Frames missing between the ones received.
    pub lost: u32,
}

impl SeqCheck {
    /// The sequence number expected next (what an acknowledgement carries).
    pub fn next(&self) -> u16 {
        self.next
    }

    /// Account for a received `seq`.
    pub fn saw(&mut self, seq: u16) {
        let gap = seq.wrapping_sub(self.next);
        // A gap of more than half the space is a repeat or a reordering, not 30,000 losses.
        if gap < 0x8000 {
            self.lost = self.lost.saturating_add(u32::from(gap));
        }
        self.next = seq.wrapping_add(1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_round_trips_and_short_payloads_survive_padding() {
        let mut out = [0u8; MAX_FRAME];
        let n = encode(HOST_MAC, 7, 3, b"t1238DEADBEEF00112233\r", &mut out).unwrap();
        assert_eq!(n, HEADER + 22);
        // Ethernet pads a short frame to 60 bytes: the length field still gives the payload.
        let mut padded = [0u8; 60];
        padded[..n].copy_from_slice(&out[..n]);
        let d = decode(&padded).unwrap();
        assert_eq!(
            (d.seq, d.ack, d.payload),
            (7, 3, &b"t1238DEADBEEF00112233\r"[..])
        );
        assert_eq!(&padded[6..12], &HOST_MAC);
    }

    #[test]
    fn bad_frames_are_errors() {
        let mut out = [0u8; MAX_FRAME];
        let n = encode(IMAGE_MAC, 1, 0, b"abc", &mut out).unwrap();
        assert_eq!(decode(&out[..HEADER - 1]), Err(EtherError::Short));
        assert_eq!(decode(&out[..n - 1]), Err(EtherError::BadLength));
        let mut ipv6 = out;
        ipv6[12..14].copy_from_slice(&0x86DDu16.to_be_bytes());
        assert_eq!(decode(&ipv6[..n]), Err(EtherError::Foreign(0x86DD)));
        let mut huge = out;
        huge[18..20].copy_from_slice(&u16::MAX.to_be_bytes());
        assert_eq!(decode(&huge), Err(EtherError::BadLength));
        assert_eq!(
            encode(IMAGE_MAC, 0, 0, &[0; MAX_PAYLOAD + 1], &mut [0; 2048]),
            Err(EtherError::BadLength)
        );
        assert_eq!(
            encode(IMAGE_MAC, 0, 0, b"abc", &mut [0; 22]),
            Err(EtherError::NoRoom)
        );
    }

    #[test]
    fn gaps_in_the_sequence_are_counted() {
        let mut c = SeqCheck::default();
        for s in [0u16, 1, 2, 5, 6, 6, 7] {
            c.saw(s);
        }
        // 3 and 4 missing; the repeated 6 is not a loss of 65,535.
        assert_eq!((c.lost, c.next()), (2, 8));
        let mut w = SeqCheck::default();
        for s in (0..70_000u32).map(|s| s as u16) {
            w.saw(s);
        }
        assert_eq!(w.lost, 0);
    }
}
