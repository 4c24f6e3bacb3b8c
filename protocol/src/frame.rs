//! CAN frames (classic and FD) and the bus trait every adapter implements.

/// A CAN identifier: 11-bit standard or 29-bit extended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Id {
    /// 11-bit identifier (0..=0x7FF).
    Standard(u16),
    /// 29-bit identifier (0..=0x1FFF_FFFF).
    Extended(u32),
}

impl Id {
    /// Largest standard id.
    pub const MAX_STANDARD: u16 = 0x7FF;
    /// Largest extended id.
    pub const MAX_EXTENDED: u32 = 0x1FFF_FFFF;

    /// A standard id, or `None` when it does not fit in 11 bits.
    pub const fn standard(raw: u16) -> Option<Id> {
        if raw <= Self::MAX_STANDARD {
            Some(Id::Standard(raw))
        } else {
            None
        }
    }

    /// An extended id, or `None` when it does not fit in 29 bits.
    pub const fn extended(raw: u32) -> Option<Id> {
        if raw <= Self::MAX_EXTENDED {
            Some(Id::Extended(raw))
        } else {
            None
        }
    }

    /// The raw identifier bits.
    pub const fn raw(self) -> u32 {
        match self {
            Id::Standard(r) => r as u32,
            Id::Extended(r) => r,
        }
    }

    /// True for a 29-bit identifier.
    pub const fn is_extended(self) -> bool {
        matches!(self, Id::Extended(_))
    }

    /// Arbitration key: the frame with the smaller key wins the bus.
    ///
    /// A standard id competes with the 11 most significant bits of an extended id; on a
    /// tie the standard frame wins (its RTR/SRR bit is dominant earlier).
    pub const fn arbitration_key(self) -> u64 {
        match self {
            Id::Standard(r) => ((r as u64) << 19) << 1,
            Id::Extended(r) => ((((r >> 18) as u64) << 19 | (r as u64 & 0x3FFFF)) << 1) | 1,
        }
    }
}

/// Why a frame could not be built.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameError {
    /// More than 8 data bytes on a classic frame.
    TooLongForClassic(usize),
    /// More than 64 data bytes on an FD frame.
    TooLongForFd(usize),
    /// An FD frame whose length is not one of 0-8, 12, 16, 20, 24, 32, 48, 64.
    InvalidFdLength(usize),
    /// The identifier does not fit its format.
    InvalidId(u32),
}

impl core::fmt::Display for FrameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FrameError::TooLongForClassic(n) => {
                write!(f, "{n} data bytes on a classic CAN frame (max 8)")
            }
            FrameError::TooLongForFd(n) => write!(f, "{n} data bytes on a CAN FD frame (max 64)"),
            FrameError::InvalidFdLength(n) => write!(f, "{n} is not a valid CAN FD data length"),
            FrameError::InvalidId(r) => write!(f, "identifier {r:#x} does not fit its format"),
        }
    }
}

// core::error::Error (Rust 1.81): the firmware gets `?` and `dyn Error` without std.
impl core::error::Error for FrameError {}

/// The data lengths a CAN FD frame can carry, indexed by DLC.
pub const FD_LENGTHS: [usize; 16] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64];

/// The smallest valid FD length that holds `n` bytes (`None` above 64).
pub fn fd_round_up(n: usize) -> Option<usize> {
    FD_LENGTHS.iter().copied().find(|&l| l >= n)
}

/// DLC code for a valid length (classic: 0-8; FD: see [`FD_LENGTHS`]).
pub fn len_to_dlc(n: usize) -> Option<u8> {
    FD_LENGTHS.iter().position(|&l| l == n).map(|p| p as u8)
}

/// One CAN or CAN FD frame. Data frames only (remote frames are not used by Ganglion).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    id: Id,
    len: u8,
    fd: bool,
    brs: bool,
    data: [u8; 64],
}

impl Frame {
    /// A classic CAN frame with 0-8 data bytes.
    pub fn new(id: Id, data: &[u8]) -> Result<Frame, FrameError> {
        if data.len() > 8 {
            return Err(FrameError::TooLongForClassic(data.len()));
        }
        Self::build(id, data, false, false)
    }

    /// A CAN FD frame; `data.len()` must be a valid FD length. `brs` switches the data
    /// phase to the fast bitrate.
    pub fn new_fd(id: Id, data: &[u8], brs: bool) -> Result<Frame, FrameError> {
        if data.len() > 64 {
            return Err(FrameError::TooLongForFd(data.len()));
        }
        if len_to_dlc(data.len()).is_none() {
            return Err(FrameError::InvalidFdLength(data.len()));
        }
        Self::build(id, data, true, brs)
    }

    fn build(id: Id, data: &[u8], fd: bool, brs: bool) -> Result<Frame, FrameError> {
        let ok = match id {
            Id::Standard(r) => r <= Id::MAX_STANDARD,
            Id::Extended(r) => r <= Id::MAX_EXTENDED,
        };
        if !ok {
            return Err(FrameError::InvalidId(id.raw()));
        }
        let mut buf = [0u8; 64];
        buf.get_mut(..data.len())
            .ok_or(FrameError::TooLongForFd(data.len()))?
            .copy_from_slice(data);
        Ok(Frame {
            id,
            len: data.len() as u8,
            fd,
            brs,
            data: buf,
        })
    }

    /// The identifier.
    pub fn id(&self) -> Id {
        self.id
    }
    /// The data bytes.
    pub fn data(&self) -> &[u8] {
        self.data.get(..self.len as usize).unwrap_or(&[])
    }
    /// Mutable access to the data bytes (used by fault injection to flip bits).
    pub fn data_mut(&mut self) -> &mut [u8] {
        self.data.get_mut(..self.len as usize).unwrap_or(&mut [])
    }
    /// Number of data bytes.
    pub fn len(&self) -> usize {
        self.len as usize
    }
    /// True when the frame carries no data.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// True for a CAN FD frame.
    pub fn is_fd(&self) -> bool {
        self.fd
    }
    /// True when the FD data phase uses the fast bitrate.
    pub fn is_brs(&self) -> bool {
        self.brs
    }
}

impl core::fmt::Debug for Frame {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "Frame({:?}, fd={}, brs={}, [",
            self.id, self.fd, self.brs
        )?;
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        write!(f, "])")
    }
}

/// Why a frame could not be queued for transmission.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TxError<E> {
    /// The transmit queue is full right now: try again later (not a fault).
    Full,
    /// The adapter failed.
    Bus(E),
}

/// A non-blocking CAN interface: the one seam between Ganglion's sans-IO components and a
/// real or virtual bus.
///
/// Time passes through the trait, as smoltcp's `Device` takes a timestamp: every call says
/// what time it is (ns on the caller's clock), so a wrapper that needs time (a fault
/// injector's bus-off window and delays, a log's stamps) reads it here instead of from a
/// field someone must remember to set. Adapters that keep their own time ignore it.
pub trait CanBus {
    /// Adapter-specific error.
    type Error: core::fmt::Debug;

    /// Queue a frame for transmission at `now_ns` without blocking.
    fn try_send(&mut self, now_ns: u64, frame: &Frame) -> Result<(), TxError<Self::Error>>;

    /// Take the next frame received by `now_ns`, if any, without blocking.
    fn try_recv(&mut self, now_ns: u64) -> Result<Option<Frame>, Self::Error>;

    /// When a frame held inside the adapter (a fault injector's delay) becomes receivable
    /// without any new traffic, ns: an event-driven caller wakes up then. `None`: nothing
    /// held (the default; an adapter that only hands out what arrived holds nothing).
    fn next_release_ns(&self) -> Option<u64> {
        None
    }
}

impl<B: CanBus + ?Sized> CanBus for &mut B {
    type Error = B::Error;
    fn try_send(&mut self, now_ns: u64, frame: &Frame) -> Result<(), TxError<Self::Error>> {
        (**self).try_send(now_ns, frame)
    }
    fn try_recv(&mut self, now_ns: u64) -> Result<Option<Frame>, Self::Error> {
        (**self).try_recv(now_ns)
    }
    fn next_release_ns(&self) -> Option<u64> {
        (**self).next_release_ns()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classic_and_fd_lengths() {
        let id = Id::Standard(0x123);
        assert!(Frame::new(id, &[0; 8]).is_ok());
        assert_eq!(
            Frame::new(id, &[0; 9]),
            Err(FrameError::TooLongForClassic(9))
        );
        assert!(Frame::new_fd(id, &[0; 12], true).is_ok());
        assert_eq!(
            Frame::new_fd(id, &[0; 13], true),
            Err(FrameError::InvalidFdLength(13))
        );
        assert_eq!(fd_round_up(13), Some(16));
        assert_eq!(fd_round_up(65), None);
        assert_eq!(
            Frame::new(Id::Standard(0x800), &[]),
            Err(FrameError::InvalidId(0x800))
        );
    }

    #[test]
    fn arbitration_order() {
        assert!(Id::Standard(1).arbitration_key() < Id::Standard(2).arbitration_key());
        // Standard 0x100 beats an extended id whose base is 0x100.
        assert!(
            Id::Standard(0x100).arbitration_key() < Id::Extended(0x100 << 18).arbitration_key()
        );
        assert!(
            Id::Extended(0x0FF << 18 | 0x3FFFF).arbitration_key()
                < Id::Standard(0x100).arbitration_key()
        );
    }
}
