//! Recording a run to MCAP, the log format of Foxglove and ROS 2 bags: the raw CAN frames,
//! the robot's poses, joints and contacts, the ground and pegs, and the run's messages, on
//! channels whose schemas Foxglove reads ([`foxglove`]), so a run opens in its 3D panel and
//! plots without configuration.
//!
//! Off the tick path: a run hands [`Record`]s (plain data, no encoding) to a bounded queue,
//! and one writer thread encodes them as JSON and writes the file (zstd chunks). A run on
//! virtual time waits when the queue is full ([`Backpressure::Block`]: nothing is lost); a
//! real-time run never waits ([`Backpressure::Drop`]: what does not fit is counted, and the
//! count is in the file's last log message and in [`RecordStats`]).
//!
//! ```text
//!   tick thread --Record--> [bounded queue] --> writer thread: JSON + mcap::Writer --> FILE
//! ```

pub mod foxglove;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use ganglion_hil_sim::view::{Shape, Snapshot};
use ganglion_protocol::frame::Frame;

/// One thing to record, with its time (ns of the run's clock: virtual time in lockstep, the
/// wall clock since the start in real time).
#[derive(Clone, Debug)]
pub enum Record {
    /// A frame on the bus, at the end of its transmission.
    Frame {
        /// Time, ns.
        t_ns: u64,
        /// The frame.
        frame: Frame,
    },
    /// What does not move (ground, pegs), drawn once.
    Scene {
        /// Time, ns.
        t_ns: u64,
        /// Its shapes.
        shapes: Vec<Shape>,
    },
    /// The robot after a control tick.
    Robot {
        /// Time, ns.
        t_ns: u64,
        /// Its state and shapes.
        snap: Box<Snapshot>,
    },
    /// A line of text (what the command printed, a warning).
    Log {
        /// Time, ns.
        t_ns: u64,
        /// Foxglove's level: 1 debug, 2 info, 3 warning, 4 error, 5 fatal.
        level: u8,
        /// The text.
        message: String,
    },
}

/// What the producer does when the queue is full.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backpressure {
    /// Wait for the writer (runs on virtual time: the recording is complete).
    Block,
    /// Drop the record and count it (real-time runs: the tick never waits).
    Drop,
}

/// Why a recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be created.
    #[error("cannot create the MCAP file {path}")]
    Create {
        /// Its path.
        path: PathBuf,
        /// What the OS said.
        #[source]
        error: std::io::Error,
    },
    /// Writing it failed (disk full, ...).
    #[error("writing the MCAP file {path}: {message}")]
    Write {
        /// Its path.
        path: PathBuf,
        /// The writer's error.
        message: String,
    },
    /// The writer thread panicked (a bug).
    #[error("the MCAP writer thread of {0} panicked")]
    Panicked(PathBuf),
}

/// What a finished recording holds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecordStats {
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
    /// Records dropped because the queue was full ([`Backpressure::Drop`]).
    pub dropped: u64,
    /// File size, bytes.
    pub bytes: u64,
    /// Time of the last message minus the first, s.
    pub span_s: f64,
}

impl std::fmt::Display for RecordStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let total: u64 = self.messages.values().sum();
        write!(
            f,
            "{total} messages on {} channels, {} bytes",
            self.messages.len(),
            self.bytes
        )?;
        if self.span_s > 0.0 {
            write!(
                f,
                " ({:.0} kB per minute of run)",
                self.bytes as f64 / 1e3 / (self.span_s / 60.0)
            )?;
        }
        write!(f, ", {} dropped", self.dropped)
    }
}

/// The producer side: cheap to clone, one per tap or party. All clones share one sender,
/// which [`Recorder::finish`] closes, so a handle left inside a bus tap cannot keep the file
/// open.
#[derive(Clone)]
pub struct RecordTx {
    slot: Arc<Mutex<Option<SyncSender<Record>>>>,
    dropped: Arc<AtomicU64>,
    policy: Backpressure,
}

impl RecordTx {
    /// Hand `r` to the writer (waiting or dropping as the policy says). A recording whose
    /// writer stopped (an error) takes nothing more; the error is reported by
    /// [`Recorder::finish`].
    pub fn record(&self, r: Record) {
        let Ok(slot) = self.slot.lock() else {
            return;
        };
        let Some(tx) = slot.as_ref() else {
            return;
        };
        match self.policy {
            Backpressure::Block => {
                let _ = tx.send(r);
            }
            Backpressure::Drop => match tx.try_send(r) {
                Ok(()) | Err(TrySendError::Disconnected(_)) => {}
                Err(TrySendError::Full(_)) => {
                    self.dropped.fetch_add(1, Ordering::Relaxed);
                }
            },
        }
    }
}

/// An MCAP file being written by its own thread.
pub struct Recorder {
    tx: RecordTx,
    handle: Option<JoinHandle<Result<RecordStats, String>>>,
    path: PathBuf,
}

/// Records the queue holds before the producer waits or drops (about 2 s of a hexapod run's
/// frames and ticks).
pub const QUEUE: usize = 4096;

impl Recorder {
    /// Create `path` and start the writer.
    pub fn create(path: &Path, policy: Backpressure) -> Result<Recorder, RecordError> {
        let file = File::create(path).map_err(|error| RecordError::Create {
            path: path.to_path_buf(),
            error,
        })?;
        let (tx, rx) = sync_channel(QUEUE);
        let dropped = Arc::new(AtomicU64::new(0));
        let d = dropped.clone();
        let handle = std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || write_all(BufWriter::new(file), rx, &d))
            .map_err(|error| RecordError::Create {
                path: path.to_path_buf(),
                error,
            })?;
        Ok(Recorder {
            tx: RecordTx {
                slot: Arc::new(Mutex::new(Some(tx))),
                dropped,
                policy,
            },
            handle: Some(handle),
            path: path.to_path_buf(),
        })
    }

    /// A producer handle.
    pub fn tx(&self) -> RecordTx {
        self.tx.clone()
    }

    /// Close the queue (handles kept elsewhere record nothing more), let the writer finish
    /// the file, and say what it holds.
    pub fn finish(mut self) -> Result<RecordStats, RecordError> {
        self.close()
    }

    fn close(&mut self) -> Result<RecordStats, RecordError> {
        if let Ok(mut slot) = self.tx.slot.lock() {
            *slot = None;
        }
        let Some(h) = self.handle.take() else {
            return Ok(RecordStats::default());
        };
        match h.join() {
            Ok(Ok(mut st)) => {
                st.bytes = std::fs::metadata(&self.path).map_or(0, |m| m.len());
                Ok(st)
            }
            Ok(Err(message)) => Err(RecordError::Write {
                path: self.path.clone(),
                message,
            }),
            Err(_) => Err(RecordError::Panicked(self.path.clone())),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        // A recorder dropped without `finish` (an error elsewhere) still closes its file.
        let _ = self.close();
    }
}

/// The writer thread: every record into the file, then the summary.
fn write_all(
    out: BufWriter<File>,
    rx: Receiver<Record>,
    dropped: &AtomicU64,
) -> Result<RecordStats, String> {
    let mut w = foxglove::McapOut::new(out).map_err(|e| e.to_string())?;
    let (mut first, mut last) = (u64::MAX, 0u64);
    for r in rx {
        let t = foxglove::time_of(&r);
        first = first.min(t);
        last = last.max(t);
        w.write(&r).map_err(|e| e.to_string())?;
    }
    let n = dropped.load(Ordering::Relaxed);
    if n > 0 {
        w.write(&Record::Log {
            t_ns: last,
            level: 3,
            message: format!("{n} records dropped: the writer fell behind the run"),
        })
        .map_err(|e| e.to_string())?;
    }
    let (messages, mut out) = w.finish().map_err(|e| e.to_string())?;
    std::io::Write::flush(&mut out).map_err(|e| e.to_string())?;
    Ok(RecordStats {
        messages,
        dropped: n,
        bytes: 0,
        span_s: if last > first {
            (last - first) as f64 / 1e9
        } else {
            0.0
        },
    })
}
