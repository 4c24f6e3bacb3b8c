//! Opening the bus a command talks on: `mem` (an in-memory bus inside this process, shared
//! by the parties the command starts), `mem-fd`, or a SocketCAN interface name; a candump log
//! of the traffic; and the faults every endpoint gets.
//!
//! ```text
//!   BusSpec --OpenBus::open(spec, candump, faults)--> OpenBus --endpoint("ctrl")--> Endpoint
//!   Endpoint = Faults<Tee<Device>>: the device (MemEndpoint | SocketCanBus), logged, faulted
//! ```
//!
//! On the in-memory bus the log is a tap on the whole bus, stamped with the bus's virtual
//! time (every frame once, at the end of its transmission). On SocketCAN each endpoint is its
//! own socket; the log records what the first endpoint opened here sends and receives (so a
//! command with several sockets on one interface does not log a frame twice), stamped with
//! the wall clock as candump would.
//!
//! Faults sit above the log: the log shows what was on the wire, the faults what the party
//! then got.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use ganglion_protocol::frame::{CanBus, Frame, TxError};

use crate::candump::{CandumpWriter, LineSink, Stamp, Tee};
use crate::fault::{FaultControl, FaultError, FaultSpec, Faults};
use crate::mem::{BusConfig, MemBus, MemEndpoint, MemError};
use crate::socketcan::{IdFilter, SocketCanBus, SocketCanError};

/// Which bus.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum BusSpec {
    /// In-memory bus, 1 Mbit/s classic unless `fd`.
    Mem {
        /// CAN FD (1 / 5 Mbit/s) instead of classic.
        fd: bool,
    },
    /// A SocketCAN interface.
    Iface(String),
}

impl BusSpec {
    /// `mem`, `mem-fd`, or an interface name.
    pub fn parse(s: &str) -> BusSpec {
        match s {
            "mem" => BusSpec::Mem { fd: false },
            "mem-fd" => BusSpec::Mem { fd: true },
            iface => BusSpec::Iface(iface.to_string()),
        }
    }

    /// True for the in-memory bus.
    pub fn is_mem(&self) -> bool {
        matches!(self, BusSpec::Mem { .. })
    }
}

/// Why a bus or an endpoint could not be opened.
#[derive(Debug)]
pub enum OpenError {
    /// The candump log could not be created.
    Log {
        /// Its path.
        path: PathBuf,
        /// What the OS said.
        error: std::io::Error,
    },
    /// The SocketCAN interface could not be opened.
    Can(SocketCanError),
}

impl std::fmt::Display for OpenError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            // The OS error is the source (a chain printer shows it next), not repeated here.
            OpenError::Log { path, .. } => {
                write!(f, "cannot create candump log {}", path.display())
            }
            OpenError::Can(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for OpenError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            OpenError::Log { error, .. } => Some(error),
            // Shown by Display already: transparent, as the SocketCAN error's own source.
            OpenError::Can(e) => std::error::Error::source(e),
        }
    }
}

type SharedLog = Arc<Mutex<CandumpWriter<BufWriter<File>>>>;

/// An opened bus: make endpoints on it.
pub struct OpenBus {
    spec: BusSpec,
    mem: Option<MemBus>,
    log: Option<SharedLog>,
    logging_endpoint_taken: bool,
    faults: FaultSpec,
    seed: u64,
    controls: Vec<(String, FaultControl)>,
}

impl std::fmt::Debug for OpenBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "OpenBus({:?}, log: {})", self.spec, self.log.is_some())
    }
}

impl OpenBus {
    /// Open `spec`, logging to `candump` if given, with no faults.
    pub fn open(spec: &BusSpec, candump: Option<&Path>) -> Result<OpenBus, OpenError> {
        OpenBus::open_with(spec, candump, FaultSpec::default(), 0)
    }

    /// Open `spec`, logging to `candump` if given; every endpoint gets `faults` (their draws
    /// seeded from `seed` and the endpoint's number).
    pub fn open_with(
        spec: &BusSpec,
        candump: Option<&Path>,
        faults: FaultSpec,
        seed: u64,
    ) -> Result<OpenBus, OpenError> {
        let iface = match spec {
            BusSpec::Mem { .. } => "mem0".to_string(),
            BusSpec::Iface(i) => i.clone(),
        };
        let log = match candump {
            Some(p) => {
                let f = File::create(p).map_err(|error| OpenError::Log {
                    path: p.to_path_buf(),
                    error,
                })?;
                Some(Arc::new(Mutex::new(CandumpWriter::new(
                    BufWriter::new(f),
                    &iface,
                ))))
            }
            None => None,
        };
        let mem = match spec {
            BusSpec::Mem { fd } => {
                let bus = MemBus::new(if *fd {
                    BusConfig::FD_1M_5M
                } else {
                    BusConfig::CLASSIC_1M
                });
                if let Some(log) = &log {
                    let mut log = log.clone();
                    bus.add_tap(Box::new(move |d| log.log(d.done_ns, &d.frame)));
                }
                Some(bus)
            }
            BusSpec::Iface(_) => None,
        };
        Ok(OpenBus {
            spec: spec.clone(),
            mem,
            log,
            logging_endpoint_taken: false,
            faults,
            seed,
            controls: Vec::new(),
        })
    }

    /// What was opened.
    pub fn spec(&self) -> &BusSpec {
        &self.spec
    }

    /// The in-memory bus (its time, its load).
    pub fn mem(&self) -> Option<&MemBus> {
        self.mem.as_ref()
    }

    /// A new endpoint (a node on the in-memory bus, or a socket on the interface), with the
    /// bus's faults and the log.
    pub fn endpoint(&mut self, name: &str) -> Result<Endpoint, OpenError> {
        let device = match (&self.spec, &self.mem) {
            (BusSpec::Mem { .. }, Some(bus)) => Device::Mem(bus.endpoint(name)),
            (BusSpec::Mem { .. }, None) => {
                // `open_with` always creates the bus for a `Mem` spec.
                unreachable!("in-memory bus not created")
            }
            (BusSpec::Iface(iface), _) => {
                Device::Can(Box::new(SocketCanBus::open(iface).map_err(OpenError::Can)?))
            }
        };
        let log = match (&self.spec, self.logging_endpoint_taken) {
            (BusSpec::Iface(_), false) => {
                self.logging_endpoint_taken = true;
                self.log.clone()
            }
            _ => None,
        };
        let seed = self.seed ^ (self.controls.len() as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let control = FaultControl::new(seed);
        control.apply(&self.faults);
        self.controls.push((name.to_string(), control.clone()));
        Ok(Faults::with_control(
            Tee::new(device, OptionalLog(log), Stamp::WallClock),
            control,
        ))
    }

    /// The fault handles of every endpoint opened so far, by endpoint name.
    pub fn fault_controls(&self) -> &[(String, FaultControl)] {
        &self.controls
    }

    /// Flush the candump log (also done when the bus is dropped).
    pub fn flush(&self) -> std::io::Result<()> {
        if let Some(log) = &self.log {
            if let Ok(mut w) = log.lock() {
                w.flush()?;
            }
        }
        Ok(())
    }

    /// Lines written to the candump log so far.
    pub fn logged_lines(&self) -> u64 {
        self.log
            .as_ref()
            .and_then(|l| l.lock().ok().map(|w| w.lines()))
            .unwrap_or(0)
    }
}

impl Drop for OpenBus {
    fn drop(&mut self) {
        let _ = self.flush();
    }
}

/// The log of one endpoint, or none.
#[derive(Clone, Debug)]
pub struct OptionalLog(Option<SharedLog>);

impl LineSink for OptionalLog {
    fn log(&mut self, ts_ns: u64, frame: &Frame) {
        if let Some(l) = &mut self.0 {
            l.log(ts_ns, frame);
        }
    }
}

/// The device under an endpoint.
#[derive(Debug)]
pub enum Device {
    /// A node on the in-memory bus.
    Mem(MemEndpoint),
    /// A SocketCAN socket.
    Can(Box<SocketCanBus>),
}

/// An endpoint as [`OpenBus::endpoint`] makes it: the device, logged, with faults.
pub type Endpoint = Faults<Tee<Device, OptionalLog>>;

/// Errors of either device.
#[derive(Debug)]
pub enum DeviceError {
    /// In-memory bus.
    Mem(MemError),
    /// SocketCAN.
    Can(SocketCanError),
}

impl std::fmt::Display for DeviceError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DeviceError::Mem(e) => write!(f, "{e}"),
            DeviceError::Can(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for DeviceError {}

/// Errors of an [`Endpoint`].
pub type EndpointError = FaultError<DeviceError>;

impl Device {
    /// On SocketCAN, accept only frames matching one of `filters` from now on, in the
    /// kernel, as a CAN controller's hardware acceptance filters do: a party that needs only
    /// its commands then cannot lose them to a socket queue filled with other traffic (bulk
    /// uploads, telemetry) while it computes a physics step. On the in-memory bus nothing
    /// changes: its receive queues hold 65,536 frames and never overflow in a run, and the
    /// party ignores the other frames anyway. An empty list accepts nothing (the kernel's
    /// meaning).
    pub fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), DeviceError> {
        match self {
            Device::Mem(_) => Ok(()),
            Device::Can(s) => s.set_filters(filters).map_err(DeviceError::Can),
        }
    }

    /// The in-memory endpoint, if this is one.
    pub fn as_mem(&self) -> Option<&MemEndpoint> {
        match self {
            Device::Mem(e) => Some(e),
            Device::Can(_) => None,
        }
    }
}

impl CanBus for Device {
    type Error = DeviceError;

    fn try_send(&mut self, now_ns: u64, frame: &Frame) -> Result<(), TxError<DeviceError>> {
        match self {
            Device::Mem(e) => e.try_send(now_ns, frame).map_err(|e| match e {
                TxError::Full => TxError::Full,
                TxError::Bus(b) => TxError::Bus(DeviceError::Mem(b)),
            }),
            Device::Can(s) => s.try_send(now_ns, frame).map_err(|e| match e {
                TxError::Full => TxError::Full,
                TxError::Bus(b) => TxError::Bus(DeviceError::Can(b)),
            }),
        }
    }

    fn try_recv(&mut self, now_ns: u64) -> Result<Option<Frame>, DeviceError> {
        match self {
            Device::Mem(e) => e.try_recv(now_ns).map_err(DeviceError::Mem),
            Device::Can(s) => s.try_recv(now_ns).map_err(DeviceError::Can),
        }
    }
}

/// Set `ep`'s acceptance filters (see [`Device::set_filters`]).
pub fn set_filters(ep: &mut Endpoint, filters: &[IdFilter]) -> Result<(), DeviceError> {
    ep.inner_mut().inner_mut().set_filters(filters)
}

/// The in-memory endpoint under an [`Endpoint`], if it is one.
pub fn mem_endpoint(ep: &Endpoint) -> Option<&MemEndpoint> {
    ep.inner().inner().as_mem()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mem_bus_logs_every_frame_once() {
        let dir = std::env::temp_dir().join(format!("ganglion-bus-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("log.candump");
        let mut open = OpenBus::open(&BusSpec::parse("mem"), Some(&path)).unwrap();
        let mut a = open.endpoint("a").unwrap();
        let mut b = open.endpoint("b").unwrap();
        let f = Frame::new(ganglion_protocol::frame::Id::Standard(0x123), &[1, 2, 3]).unwrap();
        a.try_send(0, &f).unwrap();
        open.mem().unwrap().run_until_idle();
        assert_eq!(b.try_recv(0).unwrap(), Some(f));
        open.flush().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<_> = text.lines().collect();
        assert_eq!(lines.len(), 1, "{text}");
        let parsed = crate::candump::parse_line(lines[0]).unwrap();
        assert_eq!(parsed.frame, f);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn every_endpoint_gets_the_faults() {
        let spec: FaultSpec = "busoff=1ms+1ms".parse().unwrap();
        let mut open = OpenBus::open_with(&BusSpec::parse("mem"), None, spec, 1).unwrap();
        let mut a = open.endpoint("a").unwrap();
        let f = Frame::new(ganglion_protocol::frame::Id::Standard(0x123), &[1]).unwrap();
        assert!(a.try_send(0, &f).is_ok());
        assert!(matches!(
            a.try_send(1_500_000, &f),
            Err(TxError::Bus(FaultError::BusOff))
        ));
        assert_eq!(open.fault_controls().len(), 1);
    }

    #[test]
    fn missing_interface_fails_with_the_name() {
        let mut open = OpenBus::open(&BusSpec::parse("gnglnnope0"), None).unwrap();
        let Err(e) = open.endpoint("x") else {
            panic!("opened a missing interface")
        };
        let e = e.to_string();
        assert!(e.contains("gnglnnope0"), "{e}");
    }

    #[test]
    fn unwritable_log_is_named() {
        let e = OpenBus::open(
            &BusSpec::parse("mem"),
            Some(Path::new("/nonexistent/x.log")),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("/nonexistent/x.log"), "{e}");
    }
}
