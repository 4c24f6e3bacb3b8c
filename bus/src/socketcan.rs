//! Linux SocketCAN adapter: protocol's [`CanBus`] over a `CanFdSocket` (classic and FD
//! frames), nonblocking, with kernel-side id filters.
//!
//! `ENOBUFS` on send means the interface's transmit queue (qdisc) is full: it is not an
//! error, so the send is retried a few times with exponential back-off (50 us doubling, about
//! 3 ms in all) and then reported as [`TxError::Full`], the same "try again later" as
//! `EAGAIN`. Where the kernel has no CAN support or the interface does not exist, opening
//! fails with one line that names the interface and says how to create a virtual one.

use ganglion_protocol::frame::{CanBus, Frame, Id, TxError};
use std::io;
use std::time::Duration;

use ::socketcan::id::FdFlags;
use ::socketcan::{
    CanAnyFrame, CanDataFrame, CanFdFrame, CanFdSocket, CanFilter, EmbeddedFrame, ExtendedId,
    Socket, SocketOptions, StandardId,
};

/// How to create a virtual CAN interface named `iface`.
pub fn vcan_hint(iface: &str) -> String {
    format!(
        "sudo modprobe vcan && sudo ip link add dev {iface} type vcan && sudo ip link set up {iface}"
    )
}

/// Errors of the SocketCAN adapter.
#[derive(Debug)]
pub enum SocketCanError {
    /// The interface cannot be opened: no AF_CAN in this kernel, or no such interface.
    Unavailable {
        /// Interface name.
        iface: String,
        /// What the kernel said.
        reason: String,
    },
    /// Any other I/O error.
    Io {
        /// Interface name.
        iface: String,
        /// The error.
        error: io::Error,
    },
    /// A frame the protocol cannot represent (e.g. a bad length) or the socket rejected.
    BadFrame(String),
}

impl std::fmt::Display for SocketCanError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SocketCanError::Unavailable { iface, reason } => write!(
                f,
                "CAN interface '{iface}' is not available ({reason}); to create a virtual one: {}",
                vcan_hint(iface)
            ),
            SocketCanError::Io { iface, error } => write!(f, "CAN interface '{iface}': {error}"),
            SocketCanError::BadFrame(s) => write!(f, "bad CAN frame: {s}"),
        }
    }
}

impl std::error::Error for SocketCanError {}

/// Turn an error from opening `iface` into the one-line message users see.
pub fn open_error(iface: &str, e: io::Error) -> SocketCanError {
    let reason = match e.raw_os_error() {
        // EAFNOSUPPORT
        Some(97) => "this kernel has no SocketCAN support (AF_CAN)".to_string(),
        // ENODEV
        Some(19) => "no such interface".to_string(),
        _ if e.kind() == io::ErrorKind::NotFound => "no such interface".to_string(),
        _ => {
            return SocketCanError::Io {
                iface: iface.to_string(),
                error: e,
            }
        }
    };
    SocketCanError::Unavailable {
        iface: iface.to_string(),
        reason,
    }
}

/// An acceptance filter: a frame passes when `frame_id & mask == id & mask`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IdFilter {
    /// Id to match.
    pub id: Id,
    /// Mask of the bits that must match (11 or 29 bits).
    pub mask: u32,
}

impl IdFilter {
    /// Exactly one id.
    pub fn exact(id: Id) -> Self {
        let mask = if id.is_extended() {
            Id::MAX_EXTENDED
        } else {
            Id::MAX_STANDARD as u32
        };
        IdFilter { id, mask }
    }
}

const CAN_EFF_FLAG: u32 = 0x8000_0000;
const CAN_RTR_FLAG: u32 = 0x4000_0000;

/// A SocketCAN interface as a [`CanBus`].
pub struct SocketCanBus {
    iface: String,
    sock: CanFdSocket,
    /// Send attempts that hit ENOBUFS (for diagnostics).
    pub enobufs: u64,
}

impl std::fmt::Debug for SocketCanBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "SocketCanBus({})", self.iface)
    }
}

impl SocketCanBus {
    /// Open `iface` (e.g. "can0", "vcan0") for classic and FD frames, nonblocking.
    pub fn open(iface: &str) -> Result<SocketCanBus, SocketCanError> {
        let sock = CanFdSocket::open(iface).map_err(|e| open_error(iface, e))?;
        let io = |error| SocketCanError::Io {
            iface: iface.to_string(),
            error,
        };
        sock.set_nonblocking(true).map_err(io)?;
        // Error frames are not data: leave them out.
        sock.set_error_filter_drop_all().map_err(io)?;
        Ok(SocketCanBus {
            iface: iface.to_string(),
            sock,
            enobufs: 0,
        })
    }

    /// Open and accept only frames matching one of `filters`.
    pub fn open_filtered(
        iface: &str,
        filters: &[IdFilter],
    ) -> Result<SocketCanBus, SocketCanError> {
        let b = Self::open(iface)?;
        b.set_filters(filters)?;
        Ok(b)
    }

    /// Replace the kernel acceptance filters (an empty list accepts nothing).
    pub fn set_filters(&self, filters: &[IdFilter]) -> Result<(), SocketCanError> {
        let f: Vec<CanFilter> = filters
            .iter()
            .map(|f| {
                let (id, mask) = match f.id {
                    Id::Standard(r) => (r as u32, (f.mask & 0x7FF) | CAN_EFF_FLAG | CAN_RTR_FLAG),
                    Id::Extended(r) => (
                        r | CAN_EFF_FLAG,
                        (f.mask & Id::MAX_EXTENDED) | CAN_EFF_FLAG | CAN_RTR_FLAG,
                    ),
                };
                CanFilter::new(id, mask)
            })
            .collect();
        self.sock
            .set_filters(&f)
            .map_err(|error| SocketCanError::Io {
                iface: self.iface.clone(),
                error,
            })
    }

    /// The interface name.
    pub fn iface(&self) -> &str {
        &self.iface
    }
}

fn to_embedded_id(id: Id) -> Option<::socketcan::Id> {
    match id {
        Id::Standard(r) => StandardId::new(r).map(::socketcan::Id::Standard),
        Id::Extended(r) => ExtendedId::new(r).map(::socketcan::Id::Extended),
    }
}

fn from_embedded_id(id: ::socketcan::Id) -> Id {
    match id {
        ::socketcan::Id::Standard(s) => Id::Standard(s.as_raw()),
        ::socketcan::Id::Extended(e) => Id::Extended(e.as_raw()),
    }
}

/// Convert a protocol frame to a socketcan frame.
pub fn to_socketcan(frame: &Frame) -> Result<CanAnyFrame, SocketCanError> {
    let id = to_embedded_id(frame.id())
        .ok_or_else(|| SocketCanError::BadFrame(format!("{:?}", frame.id())))?;
    if frame.is_fd() {
        let flags = if frame.is_brs() {
            FdFlags::BRS
        } else {
            FdFlags::empty()
        };
        CanFdFrame::with_flags(id, frame.data(), flags)
            .map(CanAnyFrame::Fd)
            .ok_or_else(|| SocketCanError::BadFrame(format!("{frame:?}")))
    } else {
        CanDataFrame::new(id, frame.data())
            .map(CanAnyFrame::Normal)
            .ok_or_else(|| SocketCanError::BadFrame(format!("{frame:?}")))
    }
}

/// Convert a received socketcan frame; remote and error frames give `None`.
pub fn from_socketcan(frame: &CanAnyFrame) -> Option<Frame> {
    match frame {
        CanAnyFrame::Normal(f) => Frame::new(from_embedded_id(f.id()), f.data()).ok(),
        CanAnyFrame::Fd(f) => Frame::new_fd(from_embedded_id(f.id()), f.data(), f.is_brs()).ok(),
        CanAnyFrame::Remote(_) | CanAnyFrame::Error(_) => None,
    }
}

const ENOBUFS: i32 = 105;
const ENOBUFS_RETRIES: u32 = 6;

impl CanBus for SocketCanBus {
    type Error = SocketCanError;

    // The socket keeps its own (wall-clock) time: `now_ns` is not needed.
    fn try_send(&mut self, _now_ns: u64, frame: &Frame) -> Result<(), TxError<SocketCanError>> {
        let f = to_socketcan(frame).map_err(TxError::Bus)?;
        let mut wait = Duration::from_micros(50);
        for attempt in 0..=ENOBUFS_RETRIES {
            match self.sock.write_frame(&f) {
                Ok(()) => return Ok(()),
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Err(TxError::Full),
                Err(e) if e.raw_os_error() == Some(ENOBUFS) => {
                    self.enobufs += 1;
                    if attempt == ENOBUFS_RETRIES {
                        return Err(TxError::Full);
                    }
                    std::thread::sleep(wait);
                    wait *= 2;
                }
                Err(error) => {
                    return Err(TxError::Bus(SocketCanError::Io {
                        iface: self.iface.clone(),
                        error,
                    }))
                }
            }
        }
        Err(TxError::Full)
    }

    fn try_recv(&mut self, _now_ns: u64) -> Result<Option<Frame>, SocketCanError> {
        loop {
            match self.sock.read_frame() {
                Ok(f) => {
                    if let Some(f) = from_socketcan(&f) {
                        return Ok(Some(f));
                    }
                    // Remote / error frame: skip it and look at the next one.
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(None),
                Err(error) => {
                    return Err(SocketCanError::Io {
                        iface: self.iface.clone(),
                        error,
                    })
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_interface_is_one_clear_line() {
        let iface = "gnglnmissing0";
        let err = SocketCanBus::open(iface).unwrap_err();
        let msg = err.to_string();
        println!("{msg}");
        assert!(!msg.contains('\n'));
        assert!(msg.contains(iface), "{msg}");
        assert!(msg.contains(&vcan_hint(iface)), "{msg}");
        assert!(matches!(err, SocketCanError::Unavailable { .. }), "{err:?}");
    }

    #[test]
    fn no_af_can_is_named() {
        let e = open_error("vcan0", io::Error::from_raw_os_error(97));
        let msg = e.to_string();
        assert!(
            msg.contains("AF_CAN") && msg.contains("vcan0") && msg.contains("modprobe vcan"),
            "{msg}"
        );
        let e = open_error("can1", io::Error::from_raw_os_error(19));
        assert!(e
            .to_string()
            .starts_with("CAN interface 'can1' is not available (no such interface)"));
        // Other errors are passed through, still naming the interface.
        let e = open_error("can1", io::Error::from_raw_os_error(1));
        assert!(matches!(e, SocketCanError::Io { .. }) && e.to_string().contains("can1"));
    }

    #[test]
    fn frame_conversion_roundtrip() {
        let frames = [
            Frame::new(Id::Standard(0x123), &[1, 2, 3]).unwrap(),
            Frame::new(Id::Extended(0x1ABC_DEF0), &[0xFF; 8]).unwrap(),
            Frame::new_fd(Id::Standard(0x700), &[7; 64], true).unwrap(),
            Frame::new_fd(Id::Extended(5), &[9; 12], false).unwrap(),
        ];
        for f in frames {
            let s = to_socketcan(&f).unwrap();
            assert_eq!(from_socketcan(&s), Some(f));
        }
    }
}
