//! Processor in the loop: the compiled Cortex-M7 image (`firmware/boards/qemu-mps2`, bin
//! `pil`) under `qemu-system-arm`, as a [`Party`] of the rig in place of the soft controller.
//!
//! ```text
//!   bus endpoint ── PilController ── unix datagrams ── QEMU -netdev dgram ── LAN9118 of the image
//!                   (SLCAN lines)     (Ethernet frames: ganglion_protocol::ether) (SLCAN port, node)
//!                                  └─ or a unix stream ── QEMU chardev ── UART0 (`ImageLink::Uart`)
//!   boot block (node settings, policy slot) ── QEMU -device loader ── PSRAM 0x6000_0000
//! ```
//!
//! The link: QEMU's UART model takes one byte per trip through its I/O thread, about 76 µs
//! of host time per byte here, so a 230 kB policy (about 730 kB of SLCAN text) took a
//! minute to upload and a hexapod tick's feedback about 30 ms. Ethernet carries the same
//! SLCAN text a frame (up to 1400 bytes) per trip, and is the default; the UART is what
//! `slcand` attaches to (`Emulator::boot_pty`) and stays selectable.
//!
//! Lockstep (the only mode this party runs): each [`Party::poll`] at `now` sends `>now`,
//! the frames the endpoint received, and `!`; the image hands them to its node at `now`,
//! polls it, and answers with the node's frames and `!counts ticks deadline`. Those are the
//! soft controller's calls ([`crate::controller::SoftController::step`]) in the same order
//! at the same times, so a seeded run gives the simulator the same frames at the same
//! instants: the logs are byte-identical (`tests/tests/pil.rs`).
//!
//! Each exchange costs a few milliseconds of QEMU's serial path, so the party sends only the
//! exchanges that can change what the node sends: a poll with no tick due gives nothing, and
//! actuator feedback and IMU/mocap frames only update the node's tables (its `on_frame`
//! does not read the time, and its tick counter moves only in `poll`), so those frames wait
//! and go, in order, with the next exchange. SYNC, link, bulk and other frames, and a passed
//! deadline, exchange at once. The identity test checks that this changes nothing.
//!
//! `-icount shift=1`: the emulated clock advances 2 ns per instruction (500 MIPS, the M7's
//! 480 MHz at one instruction per cycle). It does not model caches, flash wait states, bus
//! contention or the M7's dual issue: the counts are instructions, not cycles. The image
//! reads SysTick (25 MHz, 40 ns per count = 20 instructions) around each poll.

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::{UnixDatagram, UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use crate::controller::{ControllerParty, LinkStats, Outbox};
use crate::sched::{Party, RigError};
use ganglion_firmware::board::boot::{encode_region, BootConfig};
use ganglion_firmware::board::NodeState;
use ganglion_firmware::node::{NodeConfig, TickSource};
use ganglion_protocol::ether::{self, SeqCheck, HOST_MAC, MAX_FRAME, MAX_PAYLOAD};
use ganglion_protocol::frame::{CanBus, Frame};
use ganglion_protocol::ids::Class;
use ganglion_protocol::slcan::{self, Decoder, Line, MAX_LINE};

/// Where the boot block goes (the AN500's PSRAM).
pub const BOOT_BLOCK_ADDR: u32 = 0x6000_0000;
/// The AN500's PSRAM, bytes (QEMU's machine RAM for mps2).
pub const PSRAM_LEN: usize = 16 << 20;
/// `-icount` shift: 2^1 ns per instruction.
pub const ICOUNT_SHIFT: u32 = 1;
/// Emulated instructions per SysTick count at [`ICOUNT_SHIFT`] (40 ns / 2 ns).
pub const INSNS_PER_COUNT: u64 = 40 >> ICOUNT_SHIFT;

/// The board crate of the image, in this repository.
pub fn board_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../firmware/boards/qemu-mps2")
}

/// Where `cargo build --release --bin pil` in [`board_dir`] puts the image.
pub fn default_image() -> PathBuf {
    board_dir().join("target/thumbv7em-none-eabihf/release/pil")
}

/// Build (or bring up to date: a no-op in about a second when nothing changed) the image
/// with cargo, in this repository's board crate; returns its path.
pub fn build_image() -> Result<PathBuf, RigError> {
    let dir = board_dir();
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let status = Command::new(cargo)
        .args([
            "build",
            "--release",
            "--quiet",
            "--bin",
            "pil",
            "--target-dir",
        ])
        .arg(dir.join("target"))
        .current_dir(&dir)
        // The board crate sets its own target and linker script in .cargo/config.toml.
        .env_remove("CARGO_BUILD_TARGET")
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_ENCODED_RUSTFLAGS")
        .status()
        .map_err(|e| rig_err(format!("running cargo in {}: {e}", dir.display())))?;
    if !status.success() {
        return Err(rig_err(format!(
            "building the pil image in {} failed ({status}); it needs the thumbv7em-none-eabihf target: rustup target add thumbv7em-none-eabihf",
            dir.display()
        )));
    }
    Ok(default_image())
}

/// How to start the emulated board.
#[derive(Clone, Debug)]
pub struct PilConfig {
    /// `qemu-system-arm`.
    pub qemu: PathBuf,
    /// The `pil` ELF.
    pub image: PathBuf,
    /// Longest wait for the image's answer to a poll (it stopped, or QEMU died).
    pub timeout: Duration,
    /// Back the board's PSRAM (its flash: the boot block and the policy slots) with this
    /// file, so what the image writes survives QEMU being killed (a power cut) and the next
    /// boot of the same file. `None`: a fresh boot block each boot, loaded by QEMU.
    pub flash: Option<PathBuf>,
    /// The image's link to this process.
    pub link: ImageLink,
}

/// Which of the board's peripherals carries the SLCAN text.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ImageLink {
    /// The Ethernet controller, a frame per trip (see the module doc): `eth`.
    #[default]
    Ethernet,
    /// UART0, a byte per trip (what `slcand` attaches to): `uart`.
    Uart,
}

impl std::str::FromStr for ImageLink {
    type Err = String;
    fn from_str(s: &str) -> Result<ImageLink, String> {
        match s {
            "eth" | "ethernet" => Ok(ImageLink::Ethernet),
            "uart" | "serial" => Ok(ImageLink::Uart),
            _ => Err(format!("`{s}`: expected eth or uart")),
        }
    }
}

impl std::fmt::Display for ImageLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ImageLink::Ethernet => "Ethernet",
            ImageLink::Uart => "UART",
        })
    }
}

impl PilConfig {
    /// `image` run by `qemu-system-arm` from the PATH (or `$GANGLION_QEMU`), 30 s timeout.
    pub fn new(image: impl Into<PathBuf>) -> PilConfig {
        PilConfig {
            qemu: std::env::var_os("GANGLION_QEMU")
                .map(PathBuf::from)
                .unwrap_or_else(|| "qemu-system-arm".into()),
            image: image.into(),
            timeout: Duration::from_secs(30),
            flash: None,
            link: ImageLink::default(),
        }
    }
}

/// This process's end of the image's link: a byte stream either way (a stream socket for
/// the UART; for Ethernet, datagrams each holding one `ganglion_protocol::ether` frame, the
/// payloads concatenated, with at most [`ether::WINDOW`] frames unacknowledged).
pub struct HostLine {
    kind: LineKind,
}

enum LineKind {
    Stream(UnixStream),
    Frames(FrameLine),
}

/// The Ethernet link's state. The socket is non-blocking; a blocking read or a write into a
/// full window waits here, up to `timeout`.
struct FrameLine {
    sock: UnixDatagram,
    /// QEMU's end.
    peer: PathBuf,
    tx_seq: u16,
    /// The image's last acknowledgement: the sequence number it expects next.
    peer_ack: u16,
    rx_seq: SeqCheck,
    /// Payload bytes received but not yet read.
    rest: std::collections::VecDeque<u8>,
    /// Frames that were not the link's.
    foreign: u64,
    /// Reads and writes wait (up to `timeout`) instead of returning `WouldBlock`.
    blocking: bool,
    timeout: Option<Duration>,
}

impl FrameLine {
    /// Take one datagram if one is there; `false` when none is.
    fn take(&mut self) -> std::io::Result<bool> {
        let mut frame = [0u8; 2048];
        let n = match self.sock.recv(&mut frame) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(false),
            Err(e) => return Err(e),
        };
        match ether::decode(frame.get(..n).unwrap_or(&[])) {
            Ok(d) => {
                self.rx_seq.saw(d.seq);
                // Acknowledgements only move forward (a late frame carries an older one).
                if d.ack.wrapping_sub(self.peer_ack) < 0x8000 {
                    self.peer_ack = d.ack;
                }
                self.rest.extend(d.payload);
            }
            Err(_) => self.foreign += 1,
        }
        Ok(true)
    }

    /// Wait for the next datagram (blocking mode), or `WouldBlock`.
    fn wait(&mut self, since: std::time::Instant) -> std::io::Result<()> {
        if self.take()? {
            return Ok(());
        }
        if !self.blocking || self.timeout.is_some_and(|t| since.elapsed() > t) {
            return Err(std::io::ErrorKind::WouldBlock.into());
        }
        std::thread::sleep(Duration::from_micros(20));
        Ok(())
    }

    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let t0 = std::time::Instant::now();
        while self.rest.is_empty() {
            self.wait(t0)?;
        }
        let n = buf.len().min(self.rest.len());
        for (d, s) in buf.iter_mut().zip(self.rest.drain(..n)) {
            *d = s;
        }
        Ok(n)
    }

    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let t0 = std::time::Instant::now();
        // Take what came in first: it may carry the acknowledgement that opens the window.
        while self.take()? {}
        while self.tx_seq.wrapping_sub(self.peer_ack) >= ether::WINDOW {
            self.wait(t0)?;
        }
        let n = buf.len().min(MAX_PAYLOAD);
        let mut frame = [0u8; MAX_FRAME];
        let ack = self.rx_seq.next();
        let len = ether::encode(
            HOST_MAC,
            self.tx_seq,
            ack,
            buf.get(..n).unwrap_or(&[]),
            &mut frame,
        )
        .map_err(std::io::Error::other)?;
        self.sock
            .send_to(frame.get(..len).unwrap_or(&[]), &self.peer)?;
        self.tx_seq = self.tx_seq.wrapping_add(1);
        Ok(n)
    }

    /// Wait for the image's first frame, which is empty (its receiver is on).
    fn wait_hello(&mut self) -> std::io::Result<()> {
        let t0 = std::time::Instant::now();
        let got = self.rx_seq.next();
        while self.rx_seq.next() == got {
            self.wait(t0)?;
        }
        Ok(())
    }
}

impl HostLine {
    fn frames(sock: UnixDatagram, peer: PathBuf, timeout: Duration) -> std::io::Result<HostLine> {
        sock.set_nonblocking(true)?;
        Ok(HostLine {
            kind: LineKind::Frames(FrameLine {
                sock,
                peer,
                tx_seq: 0,
                peer_ack: 0,
                rx_seq: SeqCheck::default(),
                rest: Default::default(),
                foreign: 0,
                blocking: true,
                timeout: Some(timeout),
            }),
        })
    }

    /// Reads wait at most this long (`None`: for ever).
    pub fn set_read_timeout(&mut self, t: Option<Duration>) -> std::io::Result<()> {
        match &mut self.kind {
            LineKind::Stream(s) => s.set_read_timeout(t),
            LineKind::Frames(f) => {
                f.timeout = t;
                Ok(())
            }
        }
    }

    /// Reads and writes return `WouldBlock` instead of waiting.
    pub fn set_nonblocking(&mut self, on: bool) -> std::io::Result<()> {
        match &mut self.kind {
            LineKind::Stream(s) => s.set_nonblocking(on),
            LineKind::Frames(f) => {
                f.blocking = !on;
                Ok(())
            }
        }
    }

    /// Ethernet frames from the image lost on the way (sequence gaps), and frames that were
    /// not the link's; `(0, 0)` on the UART.
    pub fn frame_losses(&self) -> (u64, u64) {
        match &self.kind {
            LineKind::Stream(_) => (0, 0),
            LineKind::Frames(f) => (u64::from(f.rx_seq.lost), f.foreign),
        }
    }
}

impl Read for HostLine {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        match &mut self.kind {
            LineKind::Stream(s) => s.read(buf),
            LineKind::Frames(f) => f.read(buf),
        }
    }
}

impl Write for HostLine {
    /// On Ethernet one frame per call: the first [`MAX_PAYLOAD`] bytes of `buf`, once the
    /// window has room.
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match &mut self.kind {
            LineKind::Stream(s) => s.write(buf),
            LineKind::Frames(f) => f.write(buf),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// The image's cost per control tick: instructions of the poll that ran each tick.
#[derive(Clone, Debug, Default)]
pub struct TickCost {
    /// Instructions per tick, in tick order.
    pub insns: Vec<u64>,
}

impl TickCost {
    /// (p50, p99, max) instructions (nearest rank).
    pub fn percentiles(&self) -> (u64, u64, u64) {
        let mut s = self.insns.clone();
        s.sort_unstable();
        let pick = |q: f64| crate::controller::nearest_rank(&s, q);
        (pick(0.5), pick(0.99), s.last().copied().unwrap_or(0))
    }
}

/// What the SLCAN link carried.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SerialStats {
    /// Bytes to the image.
    pub to_image: u64,
    /// Bytes from the image.
    pub from_image: u64,
    /// Polls sent (round trips).
    pub polls: u64,
    /// Polls skipped (nothing received, no deadline passed: a no-op for the node).
    pub skipped: u64,
}

/// The emulated board in lockstep on a bus endpoint.
pub struct PilController<B: CanBus> {
    emu: Emulator,
    /// The link (written through `get_mut`).
    reader: BufReader<HostLine>,
    decoder: Decoder,
    bus: B,
    outbox: Outbox,
    link: LinkStats,
    serial: SerialStats,
    cost: TickCost,
    sync: bool,
    deadline: Option<u64>,
    ticks: u32,
    started: bool,
    /// Passive frames waiting for the next exchange.
    pending: Vec<Frame>,
    failed: Option<String>,
}

fn rig_err(e: impl std::fmt::Display) -> RigError {
    RigError::new("pil", e)
}

/// A fresh private directory for the socket and the boot block.
fn temp_dir() -> std::io::Result<PathBuf> {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    let d = std::env::temp_dir().join(format!(
        "ganglion-pil-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&d)?;
    Ok(d)
}

impl<B: CanBus> PilController<B> {
    /// Boot `cfg.image` under QEMU with `node` (its body is the robot's defaults) and, if
    /// given, `policy` in the flash slot, on `bus`.
    pub fn start(
        cfg: &PilConfig,
        node: &NodeConfig,
        policy: Option<&[u8]>,
        bus: B,
    ) -> Result<Self, RigError> {
        let region = encode_region(&BootConfig::from_node_config(node, true), policy);
        PilController::start_with_boot_block(cfg, node.tick == TickSource::Sync, &region, bus)
    }

    /// Boot with `region` as the boot block, as it is (a test can damage it); `sync`: its
    /// node ticks on SYNC.
    pub fn start_with_boot_block(
        cfg: &PilConfig,
        sync: bool,
        region: &[u8],
        bus: B,
    ) -> Result<Self, RigError> {
        PilController::boot(cfg, sync, Some(region), bus)
    }

    /// Boot again from `cfg.flash` as the last run left it (after [`Self::power_cut`]).
    pub fn reboot(cfg: &PilConfig, sync: bool, bus: B) -> Result<Self, RigError> {
        PilController::boot(cfg, sync, None, bus)
    }

    /// Cut the power: QEMU is killed at once, wherever the image was.
    pub fn power_cut(mut self) {
        let _ = self.emu.child.kill();
        let _ = self.emu.child.wait();
    }

    fn boot(cfg: &PilConfig, sync: bool, region: Option<&[u8]>, bus: B) -> Result<Self, RigError> {
        let (emu, mut line) = Emulator::boot_link(cfg, region)?;
        line.set_read_timeout(Some(cfg.timeout)).map_err(rig_err)?;
        Ok(PilController {
            emu,
            // Larger than a frame's payload: one read takes a whole datagram.
            reader: BufReader::with_capacity(8192, line),
            decoder: Decoder::new(),
            bus,
            outbox: Outbox::default(),
            link: LinkStats::default(),
            serial: SerialStats::default(),
            cost: TickCost::default(),
            sync,
            deadline: None,
            ticks: 0,
            started: false,
            pending: Vec::new(),
            failed: None,
        })
    }

    /// Bus counters (as the soft controller's).
    pub fn link(&self) -> LinkStats {
        self.link
    }
    /// What the link carried.
    pub fn serial(&self) -> SerialStats {
        self.serial
    }
    /// Ethernet frames from the image lost, and foreign frames (see [`HostLine::frame_losses`]).
    pub fn frame_losses(&self) -> (u64, u64) {
        self.reader.get_ref().frame_losses()
    }
    /// Instructions per tick.
    pub fn cost(&self) -> &TickCost {
        &self.cost
    }
    /// Ticks the image's node has run.
    pub fn ticks(&self) -> u32 {
        self.ticks
    }

    fn send(&mut self, bytes: &[u8]) -> Result<(), RigError> {
        self.serial.to_image += bytes.len() as u64;
        self.reader
            .get_mut()
            .write_all(bytes)
            .map_err(|e| rig_err(format!("writing to the emulated board: {e}")))
    }

    /// The next line from the image.
    fn line(&mut self) -> Result<Line, RigError> {
        loop {
            let buf = match self.reader.fill_buf() {
                Ok([]) => {
                    return Err(rig_err(
                        self.exit_note("the emulated board closed its line"),
                    ))
                }
                Ok(b) => b,
                Err(e) => {
                    return Err(rig_err(
                        self.exit_note(&format!("reading from the emulated board: {e}")),
                    ))
                }
            };
            let mut used = 0;
            let mut got = None;
            for &b in buf {
                used += 1;
                if let Some(l) = self.decoder.push(b) {
                    got = Some(l);
                    break;
                }
            }
            self.reader.consume(used);
            self.serial.from_image += used as u64;
            match got {
                Some(Ok(l)) => return Ok(l),
                Some(Err(e)) => {
                    return Err(rig_err(format!("the emulated board sent a bad line: {e}")))
                }
                None => {}
            }
        }
    }

    fn exit_note(&mut self, what: &str) -> String {
        self.emu.exit_note(what)
    }

    /// One lockstep exchange at `now_ns` with the frames received.
    fn exchange(&mut self, now_ns: u64, frames: &[Frame]) -> Result<(), RigError> {
        let mut out = Vec::with_capacity(24 * (frames.len() + 2));
        let mut b = [0u8; MAX_LINE];
        let n = slcan::encode_time(now_ns, &mut b).map_err(rig_err)?;
        out.extend_from_slice(b.get(..n).unwrap_or(&[]));
        for f in frames {
            let n = slcan::encode(f, &mut b).map_err(rig_err)?;
            out.extend_from_slice(b.get(..n).unwrap_or(&[]));
        }
        out.extend_from_slice(b"!\r");
        self.send(&out)?;
        self.serial.polls += 1;
        loop {
            match self.line()? {
                Line::Frame { frame, .. } => self.outbox.push(frame),
                Line::Polled {
                    counts,
                    ticks,
                    deadline_ns,
                } => {
                    if ticks != self.ticks {
                        self.cost.insns.push(u64::from(counts) * INSNS_PER_COUNT);
                    }
                    self.ticks = ticks;
                    self.deadline = deadline_ns;
                    return Ok(());
                }
                other => {
                    return Err(rig_err(format!(
                        "unexpected line from the emulated board: {other:?}"
                    )))
                }
            }
        }
    }

    /// The same pass as the soft controller's step.
    fn step(&mut self, now_ns: u64) -> Result<(), RigError> {
        let mut active = false;
        loop {
            match self.bus.try_recv(now_ns) {
                Ok(Some(f)) => {
                    self.link.rx_frames += 1;
                    active |= !matches!(Class::of(f.id()), Class::ActuatorFeedback | Class::Sensor);
                    self.pending.push(f);
                }
                Ok(None) => break,
                Err(_) => {
                    self.link.rx_errors += 1;
                    break;
                }
            }
        }
        // Nothing that makes the node send, and no tick due (see the module doc).
        let idle =
            !active && self.started && (self.sync || self.deadline.is_some_and(|d| now_ns < d));
        if idle {
            self.serial.skipped += 1;
        } else {
            self.started = true;
            let frames = std::mem::take(&mut self.pending);
            self.exchange(now_ns, &frames)?;
        }
        self.link.outbox_max = self.link.outbox_max.max(self.outbox.len());
        let (sent, lost) = self.outbox.flush(now_ns, &mut self.bus);
        self.link.tx_frames += sent;
        self.link.tx_lost += lost;
        Ok(())
    }

    /// The node's state, asked over the line.
    pub fn counters(&mut self) -> Result<NodeState, RigError> {
        self.send(b"?\r")?;
        match self.line()? {
            Line::Counters { values, len } => {
                let v = values.get(..usize::from(len)).unwrap_or(&[]);
                Ok(NodeState::from_counters(v))
            }
            other => Err(rig_err(format!(
                "unexpected line from the emulated board: {other:?}"
            ))),
        }
    }

    /// Close the line (the image prints its counters and exits) and wait for QEMU; returns
    /// what it printed (the boot line and the counters).
    pub fn finish(mut self) -> Result<String, RigError> {
        let _ = self.send(b"C\r");
        Ok(self.emu.finish(Duration::from_secs(10)))
    }
}

/// The emulated board's process: QEMU running the image with its boot block, and the
/// private directory of its files. Dropping it stops QEMU and removes the directory.
pub struct Emulator {
    child: Child,
    dir: PathBuf,
    /// What the image prints, collected by a thread (pseudo-terminal mode, where QEMU's own
    /// stdout line naming the terminal had to be read first).
    printed: Option<std::sync::Arc<std::sync::Mutex<String>>>,
}

/// Where the image's link goes.
enum SerialTo<'a> {
    /// The UART on a unix socket this process listens on.
    Socket(&'a Path),
    /// The UART on a pseudo-terminal QEMU opens (`slcand` attaches to it).
    Pty,
    /// The Ethernet controller on unix datagram sockets: QEMU's end, then ours.
    Frames(&'a Path, &'a Path),
}

impl Emulator {
    fn spawn(
        cfg: &PilConfig,
        region: Option<&[u8]>,
        serial: SerialTo<'_>,
        dir: PathBuf,
    ) -> Result<Emulator, RigError> {
        if !cfg.image.is_file() {
            let _ = std::fs::remove_dir_all(&dir);
            return Err(rig_err(format!(
                "no firmware image at {} (build it: cd firmware/boards/qemu-mps2 && cargo build --release --bin pil)",
                cfg.image.display()
            )));
        }
        let mut cmd = Command::new(&cfg.qemu);
        cmd.args(["-machine", "mps2-an500", "-nographic", "-monitor", "none"])
            .args(["-semihosting-config", "enable=on,target=native"])
            .arg("-icount")
            .arg(format!("shift={ICOUNT_SHIFT},align=off,sleep=off"));
        match serial {
            SerialTo::Socket(sock) => {
                cmd.arg("-chardev")
                    .arg(format!("socket,id=slcan,path={}", sock.display()))
                    .args(["-serial", "chardev:slcan"]);
            }
            // (No `-nic none`: with it, QEMU inside the vcan VM never passed the pty's bytes
            // to the image in `slcand`'s test; the default NIC's frames are not the link's,
            // and the image skips them.)
            SerialTo::Pty => {
                cmd.args(["-serial", "pty"]);
            }
            SerialTo::Frames(qemu_end, ours) => {
                cmd.args(["-serial", "null", "-netdev"])
                    .arg(format!(
                        "dgram,id=slcan,local.type=unix,local.path={},remote.type=unix,remote.path={}",
                        qemu_end.display(),
                        ours.display()
                    ))
                    .args(["-net", "nic,model=lan9118,netdev=slcan"]);
            }
        }
        match (&cfg.flash, region) {
            (Some(file), region) => {
                // The PSRAM is the machine's RAM (16 MiB): back it with the file, shared, so
                // the image's writes land in it.
                if let Some(region) = region {
                    let mut mem = vec![0xFFu8; PSRAM_LEN];
                    if let Some(d) = mem.get_mut(..region.len()) {
                        d.copy_from_slice(region);
                    }
                    std::fs::write(file, mem)
                        .map_err(|e| rig_err(format!("{}: {e}", file.display())))?;
                } else if !file.is_file() {
                    return Err(rig_err(format!(
                        "no flash file {} to reboot from",
                        file.display()
                    )));
                }
                cmd.arg("-object")
                    .arg(format!(
                        "memory-backend-file,id=psram,size={PSRAM_LEN},mem-path={},share=on",
                        file.display()
                    ))
                    .args(["-machine", "memory-backend=psram"]);
            }
            (None, Some(region)) => {
                let boot = dir.join("boot.bin");
                std::fs::write(&boot, region)
                    .map_err(|e| rig_err(format!("{}: {e}", boot.display())))?;
                cmd.arg("-device").arg(format!(
                    "loader,file={},addr={BOOT_BLOCK_ADDR:#x},force-raw=on",
                    boot.display()
                ));
            }
            (None, None) => {}
        }
        let child = cmd
            .arg("-kernel")
            .arg(&cfg.image)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| {
                rig_err(format!(
                    "starting {}: {e} (install QEMU: apt-get install qemu-system-arm)",
                    cfg.qemu.display()
                ))
            })?;
        Ok(Emulator {
            child,
            dir,
            printed: None,
        })
    }

    /// Boot with the link `cfg.link` names; returns this process's end of it. `region`: the
    /// boot block to write first (`None`: reboot from `cfg.flash` as it is).
    pub fn boot_link(
        cfg: &PilConfig,
        region: Option<&[u8]>,
    ) -> Result<(Emulator, HostLine), RigError> {
        let dir = temp_dir().map_err(|e| rig_err(format!("temporary directory: {e}")))?;
        match cfg.link {
            ImageLink::Uart => {
                let sock = dir.join("slcan.sock");
                let listener = UnixListener::bind(&sock)
                    .map_err(|e| rig_err(format!("{}: {e}", sock.display())))?;
                let emu = Emulator::spawn(cfg, region, SerialTo::Socket(&sock), dir)?;
                let line = accept(&listener, cfg.timeout)?;
                Ok((
                    emu,
                    HostLine {
                        kind: LineKind::Stream(line),
                    },
                ))
            }
            ImageLink::Ethernet => {
                let (qemu_end, ours) = (dir.join("qemu.eth"), dir.join("host.eth"));
                let sock = UnixDatagram::bind(&ours)
                    .map_err(|e| rig_err(format!("{}: {e}", ours.display())))?;
                let mut emu =
                    Emulator::spawn(cfg, region, SerialTo::Frames(&qemu_end, &ours), dir)?;
                // QEMU binds its end as it starts; frames sent before that would be lost.
                let until = std::time::Instant::now() + cfg.timeout;
                while !qemu_end.exists() {
                    if std::time::Instant::now() > until {
                        return Err(rig_err(
                            emu.exit_note("the emulated board did not open its Ethernet link"),
                        ));
                    }
                    if let Ok(Some(_)) = emu.child.try_wait() {
                        return Err(rig_err(emu.exit_note("qemu stopped at boot")));
                    }
                    std::thread::sleep(Duration::from_millis(2));
                }
                // Then the image's empty hello frame: its receiver is on (ganglion_protocol::ether).
                let mut line = HostLine::frames(sock, qemu_end, cfg.timeout).map_err(rig_err)?;
                if let LineKind::Frames(f) = &mut line.kind {
                    f.wait_hello().map_err(|e| {
                        rig_err(emu.exit_note(&format!(
                            "no hello from the emulated board's Ethernet link: {e}"
                        )))
                    })?;
                }
                Ok((emu, line))
            }
        }
    }

    /// Boot with the UART on a pseudo-terminal; returns its path (`/dev/pts/N`), what Linux's
    /// `slcand` attaches to.
    pub fn boot_pty(cfg: &PilConfig, region: &[u8]) -> Result<(Emulator, PathBuf), RigError> {
        let dir = temp_dir().map_err(|e| rig_err(format!("temporary directory: {e}")))?;
        let mut emu = Emulator::spawn(cfg, Some(region), SerialTo::Pty, dir)?;
        // QEMU says on its stdout: "char device redirected to /dev/pts/N (label serial0)".
        let Some(out) = emu.child.stdout.take() else {
            return Err(rig_err("no stdout from qemu"));
        };
        let mut lines = BufReader::new(out).lines();
        let pty = loop {
            match lines.next() {
                Some(Ok(l)) => {
                    if let Some(p) = l.split_whitespace().find(|w| w.starts_with("/dev/pts/")) {
                        break PathBuf::from(p);
                    }
                }
                _ => {
                    return Err(rig_err(
                        emu.exit_note("qemu did not report its pseudo-terminal"),
                    ))
                }
            }
        };
        // The rest is the image's semihosting output: collect it (and never let the pipe fill).
        let printed = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
        let sink = printed.clone();
        std::thread::spawn(move || {
            for l in lines.map_while(Result::ok) {
                if let Ok(mut p) = sink.lock() {
                    p.push_str(&l);
                    p.push('\n');
                }
            }
        });
        emu.printed = Some(printed);
        Ok((emu, pty))
    }

    fn exit_note(&mut self, what: &str) -> String {
        match self.child.try_wait() {
            Ok(Some(st)) => format!("{what} (qemu exited: {st})"),
            _ => what.to_string(),
        }
    }

    /// Wait up to `grace` for QEMU to exit (the image exits when told to), else stop it;
    /// returns what the image printed (semihosting).
    pub fn finish(&mut self, grace: Duration) -> String {
        let deadline = std::time::Instant::now() + grace;
        loop {
            match self.child.try_wait() {
                Ok(Some(_)) => break,
                Ok(None) if std::time::Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(5))
                }
                _ => {
                    let _ = self.child.kill();
                    let _ = self.child.wait();
                    break;
                }
            }
        }
        let mut text = String::new();
        if let Some(mut out) = self.child.stdout.take() {
            let _ = out.read_to_string(&mut text);
        }
        if let Some(p) = &self.printed {
            if let Ok(p) = p.lock() {
                text.push_str(&p);
            }
        }
        text
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Accept QEMU's connection, or fail after `timeout`.
fn accept(listener: &UnixListener, timeout: Duration) -> Result<UnixStream, RigError> {
    listener.set_nonblocking(true).map_err(rig_err)?;
    let until = std::time::Instant::now() + timeout;
    loop {
        match listener.accept() {
            Ok((s, _)) => {
                s.set_nonblocking(false).map_err(rig_err)?;
                return Ok(s);
            }
            Err(e)
                if e.kind() == std::io::ErrorKind::WouldBlock
                    && std::time::Instant::now() < until =>
            {
                std::thread::sleep(Duration::from_millis(2));
            }
            Err(e) => return Err(rig_err(format!("the emulated board did not connect: {e}"))),
        }
    }
}

/// The emulated board on its own loop in real time (`board::run`: its frames as they come,
/// no lockstep lines), bridged to a bus endpoint: what `ganglion pil --bus IFACE` runs,
/// and the in-memory counterpart of Linux's `slcand`. Frames from the bus go to the image
/// as SLCAN lines at once; the line is read without waiting on every poll (every 0.5 ms).
pub struct PilBridge<B: CanBus> {
    emu: Emulator,
    line: HostLine,
    /// SLCAN bytes for the image that the link has not taken yet (Ethernet's window full).
    to_image: std::collections::VecDeque<u8>,
    /// Frames from the bus waiting for room in the Ethernet window.
    waiting: Vec<Frame>,
    decoder: Decoder,
    bus: B,
    outbox: Outbox,
    link: LinkStats,
    serial: SerialStats,
    /// Lines from the image that were not frames (acks) or did not decode.
    pub other_lines: u64,
    /// The node's last counters (the image sends them after every tick once asked).
    state: Option<NodeState>,
    /// Counters lines received.
    counter_lines: u64,
    /// Longest wait for an answer to `?`.
    timeout: Duration,
}

impl<B: CanBus> PilBridge<B> {
    /// Boot the image with `node` (not in lockstep: it runs `board::run`) and `policy` in
    /// its slot, bridged to `bus`.
    pub fn start(
        cfg: &PilConfig,
        node: &NodeConfig,
        policy: Option<&[u8]>,
        bus: B,
    ) -> Result<Self, RigError> {
        let region = encode_region(&BootConfig::from_node_config(node, false), policy);
        let (emu, mut line) = Emulator::boot_link(cfg, Some(&region))?;
        // Open the channel, as a host does with a USB-CAN adapter: the image answers on the
        // link the host speaks on first.
        line.write_all(b"O\r").map_err(rig_err)?;
        line.set_read_timeout(None).map_err(rig_err)?;
        line.set_nonblocking(true).map_err(rig_err)?;
        let mut bridge = PilBridge {
            emu,
            line,
            to_image: Default::default(),
            waiting: Vec::new(),
            decoder: Decoder::new(),
            bus,
            outbox: Outbox::default(),
            link: LinkStats::default(),
            serial: SerialStats::default(),
            other_lines: 0,
            state: None,
            counter_lines: 0,
            timeout: cfg.timeout,
        };
        // Then `?`: the answer comes once the image is through its boot (banks, slot checks,
        // policy load) and in its loop, so a run that starts after it does not see its first
        // ticks late (seconds, in CI's VM); and from then on the image sends its counters
        // after every tick, which `ControllerParty::state` reads without a round trip.
        bridge.counters()?;
        Ok(bridge)
    }

    /// Give the link what it takes of the bytes queued for the image, without waiting (on
    /// Ethernet, what the window allows; the UART socket takes what its buffer holds).
    fn write_out(&mut self) -> Result<(), RigError> {
        self.fill()?;
        while !self.to_image.is_empty() {
            let pending = self.to_image.make_contiguous();
            match self.line.write(pending) {
                Ok(n) => {
                    self.to_image.drain(..n);
                    self.serial.to_image += n as u64;
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) => {
                    return Err(rig_err(
                        self.emu
                            .exit_note(&format!("writing to the emulated board: {e}")),
                    ))
                }
            }
            self.fill()?;
        }
        Ok(())
    }

    /// Move waiting bus frames into the byte queue. On Ethernet only a frame's worth at a
    /// time, once the queue is empty, highest CAN priority first (stable: a sender's frames
    /// keep their order): while the image computes a tick, an upload's backlog must not
    /// hold the next SYNC and the actuator feedback behind it, as the bus's arbitration and
    /// the STM32's filtered receive FIFOs would not. The UART is a byte pipe: all at once.
    fn fill(&mut self) -> Result<(), RigError> {
        let eth = matches!(self.line.kind, LineKind::Frames(_));
        if self.waiting.is_empty() || (eth && !self.to_image.is_empty()) {
            return Ok(());
        }
        if eth {
            self.waiting.sort_by_key(|f| f.id().arbitration_key());
        }
        let mut b = [0u8; MAX_LINE];
        let mut taken = 0;
        for f in &self.waiting {
            let n = slcan::encode(f, &mut b).map_err(rig_err)?;
            if eth && self.to_image.len() + n > MAX_PAYLOAD {
                break;
            }
            self.to_image.extend(b.get(..n).unwrap_or(&[]));
            taken += 1;
        }
        self.waiting.drain(..taken);
        Ok(())
    }

    /// Take what the image sent: frames into the outbox, counters into the state.
    fn read_line(&mut self) -> Result<(), RigError> {
        let mut buf = [0u8; 4096];
        loop {
            match self.line.read(&mut buf) {
                Ok(0) => {
                    return Err(rig_err(
                        self.emu.exit_note("the emulated board closed its line"),
                    ))
                }
                Ok(n) => {
                    self.serial.from_image += n as u64;
                    for &c in buf.get(..n).unwrap_or(&[]) {
                        match self.decoder.push(c) {
                            Some(Ok(Line::Frame { frame, .. })) => self.outbox.push(frame),
                            Some(Ok(Line::Counters { values, len })) => {
                                let v = values.get(..usize::from(len)).unwrap_or(&[]);
                                self.state = Some(NodeState::from_counters(v));
                                self.counter_lines += 1;
                            }
                            Some(_) => self.other_lines += 1,
                            None => {}
                        }
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(()),
                Err(e) => return Err(rig_err(format!("reading from the emulated board: {e}"))),
            }
        }
    }

    /// The node's counters as of now: asks with `?` and waits for the answer (frames that
    /// come meanwhile go to the bus at the next poll). From the first call on, the image
    /// also sends them after every tick, which [`ControllerParty::ticks`] reads.
    pub fn counters(&mut self) -> Result<NodeState, RigError> {
        let seen = self.counter_lines;
        self.to_image.extend(b"?\r");
        let until = std::time::Instant::now() + self.timeout;
        while self.counter_lines == seen {
            self.write_out()?;
            self.read_line()?;
            if self.counter_lines != seen {
                break;
            }
            if std::time::Instant::now() > until {
                return Err(rig_err(
                    self.emu.exit_note("the emulated board did not answer `?`"),
                ));
            }
            std::thread::sleep(Duration::from_micros(100));
        }
        self.state
            .ok_or_else(|| rig_err("no counters from the emulated board"))
    }

    /// Bus counters.
    pub fn link(&self) -> LinkStats {
        self.link
    }
    /// What the link carried.
    pub fn serial(&self) -> SerialStats {
        self.serial
    }
    /// Ethernet frames from the image lost, and foreign frames (see [`HostLine::frame_losses`]).
    pub fn frame_losses(&self) -> (u64, u64) {
        self.line.frame_losses()
    }

    /// Stop the image; what it printed.
    pub fn finish(mut self) -> String {
        self.emu.finish(Duration::ZERO)
    }

    fn step(&mut self, now_ns: u64) -> Result<(), RigError> {
        loop {
            match self.bus.try_recv(now_ns) {
                Ok(Some(f)) => {
                    self.link.rx_frames += 1;
                    self.waiting.push(f);
                }
                Ok(None) => break,
                Err(_) => {
                    self.link.rx_errors += 1;
                    break;
                }
            }
        }
        self.write_out()?;
        self.read_line()?;
        let (sent, lost) = self.outbox.flush(now_ns, &mut self.bus);
        self.link.tx_frames += sent;
        self.link.tx_lost += lost;
        Ok(())
    }
}

impl<B: CanBus> Party for PilBridge<B> {
    fn poll(&mut self, now_ns: u64) -> Result<(), RigError> {
        self.step(now_ns)
    }
    fn next_wakeup(&self, now_ns: u64) -> Option<u64> {
        // The line is not on the bus: look at it every 0.5 ms.
        Some(now_ns + 500_000)
    }
}

/// The emulated board as the controller party of a run: on the in-memory bus in lockstep
/// ([`PilController`], on the bus's virtual time); on an interface on its own loop in real
/// time, ticking on the bus's SYNC, bridged to it ([`PilBridge`]): the board as a lab runs it.
pub fn controller_party<'a, B: CanBus + 'a>(
    cfg: &PilConfig,
    node: &NodeConfig,
    policy: Option<&[u8]>,
    bus: B,
    in_memory: bool,
) -> Result<Box<dyn ControllerParty + 'a>, RigError> {
    Ok(if in_memory {
        Box::new(PilController::start(cfg, node, policy, bus)?)
    } else {
        Box::new(PilBridge::start(cfg, node, policy, bus)?)
    })
}

impl<B: CanBus> ControllerParty for PilBridge<B> {
    /// The ticks in the image's last counters line.
    fn ticks(&self) -> u32 {
        self.state.as_ref().map_or(0, |s| s.stats.ticks)
    }
    /// The image's last counters line (sent after every tick; the bridge reads it at every
    /// poll). Waiting here for a fresh answer would stall every other party of the run for
    /// as long as the image takes over a tick.
    fn state(&mut self) -> Result<NodeState, RigError> {
        self.state
            .ok_or_else(|| rig_err("no counters from the emulated board"))
    }
    fn link_stats(&self) -> LinkStats {
        self.link
    }
}

impl<B: CanBus> ControllerParty for PilController<B> {
    fn ticks(&self) -> u32 {
        self.ticks
    }
    fn state(&mut self) -> Result<NodeState, RigError> {
        self.counters()
    }
    fn link_stats(&self) -> LinkStats {
        self.link
    }
}

impl<B: CanBus> Party for PilController<B> {
    fn poll(&mut self, now_ns: u64) -> Result<(), RigError> {
        if let Some(m) = &self.failed {
            return Err(rig_err(m.clone()));
        }
        self.step(now_ns)
            .inspect_err(|e| self.failed = Some(e.message.clone()))
    }

    fn next_wakeup(&self, now_ns: u64) -> Option<u64> {
        if !self.outbox.is_empty() {
            return Some(now_ns + 50_000);
        }
        [self.deadline, self.bus.next_release_ns()]
            .into_iter()
            .flatten()
            .min()
    }
}
