//! Opening the bus every bus-using command talks on: `--bus mem` (an in-memory bus inside
//! this process, shared by the parties the command starts) or `--bus IFACE` (SocketCAN),
//! and `--candump FILE` (a can-utils log of the traffic).
//!
//! ```text
//!   BusArgs { bus, candump } --open()--> OpenBus --endpoint("ctrl")--> AnyBus (impl CanBus)
//! ```
//!
//! On the in-memory bus the log is a tap on the whole bus, stamped with the bus's virtual
//! time (every frame once, at the end of its transmission). On SocketCAN each endpoint is
//! its own socket; the log records what the endpoints opened here send and receive (the
//! first endpoint only, so a command with several sockets on one interface does not log a
//! frame twice), stamped with the wall clock.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::Context;
use ganglion_protocol::candump::CandumpWriter;
use ganglion_protocol::frame::{CanBus, Frame, TxError};
use ganglion_protocol::mem::{BusConfig, MemBus, MemEndpoint, MemError};

use crate::socketcan::{SocketCanBus, SocketCanError};

/// The `--bus` and `--candump` options, flattened into each command's arguments.
#[derive(clap::Args, Clone, Debug)]
pub struct BusArgs {
    /// `mem` for an in-memory bus inside this process, or a SocketCAN interface (`can0`,
    /// `vcan0`).
    #[arg(long, default_value = "mem")]
    pub bus: String,
    /// Write a can-utils (`candump -L`) log of the bus traffic to this file.
    #[arg(long)]
    pub candump: Option<PathBuf>,
}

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
}

type SharedLog = Arc<Mutex<CandumpWriter<BufWriter<File>>>>;

/// An opened bus: make endpoints on it.
pub struct OpenBus {
    spec: BusSpec,
    mem: Option<MemBus>,
    log: Option<SharedLog>,
    logging_endpoint_taken: bool,
}

impl std::fmt::Debug for OpenBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "OpenBus({:?}, log: {})", self.spec, self.log.is_some())
    }
}

impl BusArgs {
    /// Open what the options name.
    pub fn open(&self) -> anyhow::Result<OpenBus> {
        OpenBus::open(&BusSpec::parse(&self.bus), self.candump.as_deref())
    }
}

/// Wall-clock time, ns since the UNIX epoch (candump stamps on SocketCAN).
pub fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

impl OpenBus {
    /// Open `spec`, logging to `candump` if given.
    pub fn open(spec: &BusSpec, candump: Option<&Path>) -> anyhow::Result<OpenBus> {
        let iface = match spec {
            BusSpec::Mem { .. } => "mem0".to_string(),
            BusSpec::Iface(i) => i.clone(),
        };
        let log = match candump {
            Some(p) => {
                let f = File::create(p).with_context(|| format!("create {}", p.display()))?;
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
                    // The tap owns a writer; forward into the shared one so `flush` reaches it.
                    let log = log.clone();
                    bus.add_tap(Box::new(move |d| {
                        if let Ok(mut w) = log.lock() {
                            let _ = w.write(d.done_ns, &d.frame);
                        }
                    }));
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
        })
    }

    /// What was opened.
    pub fn spec(&self) -> &BusSpec {
        &self.spec
    }

    /// The in-memory bus (to advance its time, read its load, attach faults).
    pub fn mem(&self) -> Option<&MemBus> {
        self.mem.as_ref()
    }

    /// A new endpoint (a node on the in-memory bus, or a socket on the interface).
    pub fn endpoint(&mut self, name: &str) -> anyhow::Result<AnyBus> {
        match (&self.spec, &self.mem) {
            (BusSpec::Mem { .. }, Some(bus)) => Ok(AnyBus {
                inner: Inner::Mem(bus.endpoint(name)),
                log: None,
            }),
            (BusSpec::Iface(iface), _) => {
                let sock = SocketCanBus::open(iface)?;
                let log = if self.logging_endpoint_taken {
                    None
                } else {
                    self.logging_endpoint_taken = true;
                    self.log.clone()
                };
                Ok(AnyBus {
                    inner: Inner::Can(Box::new(sock)),
                    log,
                })
            }
            (BusSpec::Mem { .. }, None) => anyhow::bail!("in-memory bus not created"),
        }
    }

    /// Flush the candump log (also done on drop of the last handle's writer buffer).
    pub fn flush(&self) -> anyhow::Result<()> {
        if let Some(log) = &self.log {
            if let Ok(mut w) = log.lock() {
                w.flush().context("flush candump log")?;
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

enum Inner {
    Mem(MemEndpoint),
    Can(Box<SocketCanBus>),
}

/// A bus endpoint of either kind.
pub struct AnyBus {
    inner: Inner,
    log: Option<SharedLog>,
}

impl std::fmt::Debug for AnyBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.inner {
            Inner::Mem(e) => write!(f, "AnyBus({e:?})"),
            Inner::Can(s) => write!(f, "AnyBus({s:?})"),
        }
    }
}

impl AnyBus {
    /// The in-memory endpoint, if this is one.
    pub fn as_mem(&self) -> Option<&MemEndpoint> {
        match &self.inner {
            Inner::Mem(e) => Some(e),
            Inner::Can(_) => None,
        }
    }

    fn log(&self, f: &Frame) {
        if let Some(log) = &self.log {
            if let Ok(mut w) = log.lock() {
                let _ = w.write(unix_ns(), f);
            }
        }
    }
}

/// Errors of either bus.
#[derive(Debug)]
pub enum BusError {
    /// In-memory bus.
    Mem(MemError),
    /// SocketCAN.
    Can(SocketCanError),
}

impl std::fmt::Display for BusError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BusError::Mem(e) => write!(f, "{e}"),
            BusError::Can(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for BusError {}

impl CanBus for AnyBus {
    type Error = BusError;

    fn try_send(&mut self, frame: &Frame) -> Result<(), TxError<BusError>> {
        let r = match &mut self.inner {
            Inner::Mem(e) => e.try_send(frame).map_err(|e| match e {
                TxError::Full => TxError::Full,
                TxError::Bus(b) => TxError::Bus(BusError::Mem(b)),
            }),
            Inner::Can(s) => s.try_send(frame).map_err(|e| match e {
                TxError::Full => TxError::Full,
                TxError::Bus(b) => TxError::Bus(BusError::Can(b)),
            }),
        };
        if r.is_ok() {
            self.log(frame);
        }
        r
    }

    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        let r = match &mut self.inner {
            Inner::Mem(e) => e.try_recv().map_err(BusError::Mem),
            Inner::Can(s) => s.try_recv().map_err(BusError::Can),
        };
        if let Ok(Some(f)) = &r {
            self.log(f);
        }
        r
    }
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
        a.try_send(&f).unwrap();
        open.mem().unwrap().run_until_idle();
        assert_eq!(b.try_recv().unwrap(), Some(f));
        open.flush().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<_> = text.lines().collect();
        assert_eq!(lines.len(), 1, "{text}");
        let parsed = ganglion_protocol::candump::parse_line(lines[0]).unwrap();
        assert_eq!(parsed.frame, f);
    }

    #[test]
    fn missing_interface_fails_with_the_name() {
        let mut open = OpenBus::open(&BusSpec::parse("gnglnnope0"), None).unwrap();
        let e = open.endpoint("x").unwrap_err().to_string();
        assert!(e.contains("gnglnnope0"), "{e}");
    }
}
