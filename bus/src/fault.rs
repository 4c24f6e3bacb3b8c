//! The one fault injector for CAN traffic, in the spirit of smoltcp's `FaultInjector`: a
//! bus wrapper, [`Faults`], whose faults are switched at run time through a shared
//! [`FaultControl`] handle, by a test while the parties run or by the CLI's `--faults`
//! ([`FaultSpec`]).
//!
//! - Per-frame probabilities ([`FaultConfig`], one per direction): loss, duplication, delay,
//!   reordering within a window, a flipped data bit, bus-off for a period. Deterministic for
//!   a seed.
//! - Scheduled bus-off windows: nothing in or out in `[from, from + len)`.
//! - Silent modules: the feedback frames this endpoint sends for the chosen modules vanish
//!   (a module that stopped answering; a *dead* module, also limp in the physics, is the
//!   robot's business: `ganglion_hil_sim`'s `dead_modules`).
//! - Added latency on everything received.
//!
//! Time passes through [`CanBus`]: every send and receive says what time it is, so the
//! windows and delays need no clock of their own. [`FaultInjector`] is the sans-IO core
//! (frames and `now` in, frames out) the wrapper runs for each direction.

use ganglion_protocol::frame::{CanBus, Frame, TxError};
use ganglion_protocol::ids;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};

pub use ganglion_protocol::rng::SplitMix64;

/// Probabilities (per frame) and sizes of each fault.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FaultConfig {
    /// The frame is lost.
    pub drop: f64,
    /// The frame arrives twice.
    pub duplicate: f64,
    /// The frame is held back by up to `max_delay_ns`.
    pub delay: f64,
    /// Largest delay, ns.
    pub max_delay_ns: u64,
    /// The frame is overtaken by up to `reorder_window` later frames.
    pub reorder: f64,
    /// Reorder window, frames.
    pub reorder_window: usize,
    /// One random data bit is inverted.
    pub bit_flip: f64,
    /// The node goes bus-off for `bus_off_ns`: nothing in or out.
    pub bus_off: f64,
    /// Bus-off period, ns.
    pub bus_off_ns: u64,
    /// Added to every frame's arrival, ns (a slow gateway, a busy driver).
    pub latency_ns: u64,
}

impl FaultConfig {
    /// No faults.
    pub const NONE: FaultConfig = FaultConfig {
        drop: 0.0,
        duplicate: 0.0,
        delay: 0.0,
        max_delay_ns: 1_000_000,
        reorder: 0.0,
        reorder_window: 3,
        bit_flip: 0.0,
        bus_off: 0.0,
        bus_off_ns: 10_000_000,
        latency_ns: 0,
    };

    /// True when some fault can happen (a probability above 0, or added latency).
    pub fn is_active(&self) -> bool {
        self.drop > 0.0
            || self.duplicate > 0.0
            || self.delay > 0.0
            || self.reorder > 0.0
            || self.bit_flip > 0.0
            || self.bus_off > 0.0
            || self.latency_ns > 0
    }

    /// Loss and bit flips only.
    pub const fn lossy(drop: f64, bit_flip: f64) -> FaultConfig {
        FaultConfig {
            drop,
            bit_flip,
            ..FaultConfig::NONE
        }
    }
}

impl Default for FaultConfig {
    fn default() -> Self {
        FaultConfig::NONE
    }
}

/// What the injector did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FaultStats {
    /// Frames pushed in.
    pub seen: u64,
    /// Dropped.
    pub dropped: u64,
    /// Duplicated.
    pub duplicated: u64,
    /// Delayed.
    pub delayed: u64,
    /// Reordered.
    pub reordered: u64,
    /// Bit-flipped.
    pub flipped: u64,
    /// Bus-off episodes.
    pub bus_offs: u64,
    /// Frames lost while bus-off.
    pub lost_bus_off: u64,
}

#[derive(Clone, Debug)]
struct Held {
    seq: u64,
    release_ns: u64,
    deadline_ns: u64,
    /// Frames with a larger `seq` that must be popped before this one (reordering).
    overtakers: usize,
    frame: Frame,
}

/// The sans-IO fault injector.
#[derive(Clone, Debug)]
pub struct FaultInjector {
    cfg: FaultConfig,
    rng: SplitMix64,
    held: VecDeque<Held>,
    seq: u64,
    bus_off_until: u64,
    stats: FaultStats,
}

impl FaultInjector {
    /// An injector with `cfg`, deterministic for `seed`.
    pub fn new(cfg: FaultConfig, seed: u64) -> Self {
        FaultInjector {
            cfg,
            rng: SplitMix64::new(seed),
            held: VecDeque::new(),
            seq: 0,
            bus_off_until: 0,
            stats: FaultStats::default(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> FaultConfig {
        self.cfg
    }

    /// Counters.
    pub fn stats(&self) -> FaultStats {
        self.stats
    }

    /// True while bus-off.
    pub fn is_bus_off(&self, now: u64) -> bool {
        now < self.bus_off_until
    }

    /// Frames held inside.
    pub fn pending(&self) -> usize {
        self.held.len()
    }

    /// Draw the bus-off fault for one frame event; true when the node is (now) bus-off.
    pub fn roll_bus_off(&mut self, now: u64) -> bool {
        if self.is_bus_off(now) {
            return true;
        }
        if self.rng.chance(self.cfg.bus_off) {
            self.bus_off_until = now.saturating_add(self.cfg.bus_off_ns);
            self.stats.bus_offs += 1;
            return true;
        }
        false
    }

    fn hold(&mut self, now: u64, frame: Frame, delayed: bool, reordered: bool) {
        let now = now.saturating_add(self.cfg.latency_ns);
        let release_ns = if delayed {
            now + self.rng.range(1, self.cfg.max_delay_ns.max(1))
        } else {
            now
        };
        let overtakers = if reordered {
            self.rng.range(1, self.cfg.reorder_window.max(1) as u64) as usize
        } else {
            0
        };
        self.seq += 1;
        self.held.push_back(Held {
            seq: self.seq,
            release_ns,
            // A reordered frame is let go after a while even if no later frame comes, so
            // the last frame of a burst is not held forever.
            deadline_ns: release_ns + self.cfg.max_delay_ns.max(1),
            overtakers,
            frame,
        });
    }

    /// A frame arrives at `now`; faults are applied and the survivors are held until
    /// [`Self::pop`] releases them.
    pub fn push(&mut self, now: u64, frame: &Frame) {
        self.stats.seen += 1;
        if self.roll_bus_off(now) {
            self.stats.lost_bus_off += 1;
            return;
        }
        if self.rng.chance(self.cfg.drop) {
            self.stats.dropped += 1;
            return;
        }
        let mut f = *frame;
        if self.rng.chance(self.cfg.bit_flip) && !f.is_empty() {
            let bits = f.len() as u64 * 8;
            let b = self.rng.range(0, bits - 1) as usize;
            if let Some(byte) = f.data_mut().get_mut(b / 8) {
                *byte ^= 1 << (b % 8);
            }
            self.stats.flipped += 1;
        }
        let dup = self.rng.chance(self.cfg.duplicate);
        let delayed = self.rng.chance(self.cfg.delay);
        let reordered = self.rng.chance(self.cfg.reorder);
        if delayed {
            self.stats.delayed += 1;
        }
        if reordered {
            self.stats.reordered += 1;
        }
        self.hold(now, f, delayed, reordered);
        if dup {
            self.stats.duplicated += 1;
            self.hold(now, f, false, false);
        }
    }

    /// Earliest time a held frame becomes due by time alone.
    pub fn next_release(&self) -> Option<u64> {
        self.held
            .iter()
            .map(|h| {
                if h.overtakers > 0 {
                    h.deadline_ns
                } else {
                    h.release_ns
                }
            })
            .min()
    }

    /// The next frame due at `now`, in arrival order except where delayed or reordered.
    pub fn pop(&mut self, now: u64) -> Option<Frame> {
        let pos = self.held.iter().position(|h| {
            (h.release_ns <= now && h.overtakers == 0) || (h.overtakers > 0 && h.deadline_ns <= now)
        })?;
        let h = self.held.remove(pos)?;
        for o in self.held.iter_mut() {
            if o.seq < h.seq && o.overtakers > 0 {
                o.overtakers -= 1;
            }
        }
        Some(h.frame)
    }

    /// Forget held frames (e.g. on reset).
    pub fn clear(&mut self) {
        self.held.clear();
    }

    /// Change the configuration, keeping the random stream, held frames and counters.
    pub fn set_config(&mut self, cfg: FaultConfig) {
        self.cfg = cfg;
    }
}

/// Errors of a [`Faults`] bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FaultError<E> {
    /// An injected bus-off period is running: nothing goes out.
    BusOff,
    /// The wrapped bus failed.
    Inner(E),
}

impl<E: core::fmt::Display> core::fmt::Display for FaultError<E> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FaultError::BusOff => f.write_str("bus-off (injected fault)"),
            FaultError::Inner(e) => write!(f, "{e}"),
        }
    }
}

impl<E: core::fmt::Debug + core::fmt::Display> std::error::Error for FaultError<E> {}

/// What one endpoint's faults did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FaultReport {
    /// The receive direction.
    pub rx: FaultStats,
    /// The transmit direction.
    pub tx: FaultStats,
    /// Frames received during a scheduled bus-off window, lost.
    pub window_lost_rx: u64,
    /// Sends refused during a scheduled bus-off window.
    pub window_lost_tx: u64,
    /// Feedback frames of silent modules swallowed.
    pub silenced: u64,
}

#[derive(Debug)]
struct State {
    rx: FaultInjector,
    tx: FaultInjector,
    windows: Vec<(u64, u64)>,
    silent: u64,
    report: FaultReport,
}

impl State {
    fn in_window(&self, now: u64) -> bool {
        self.windows.iter().any(|&(a, b)| now >= a && now < b)
    }
    fn bus_off(&self, now: u64) -> bool {
        self.in_window(now) || self.rx.is_bus_off(now) || self.tx.is_bus_off(now)
    }
    /// Nothing to do on receive: no fault can happen and nothing is held (the wrapper is then
    /// a plain pass-through, as cheap as the adapter under it).
    fn rx_idle(&self) -> bool {
        self.windows.is_empty() && !self.rx.config().is_active() && self.rx.pending() == 0
    }
    /// Nothing to do on transmit.
    fn tx_idle(&self) -> bool {
        self.windows.is_empty() && self.silent == 0 && !self.tx.config().is_active()
    }
}

/// The handle that switches an endpoint's faults at run time (cheap to clone; every clone
/// and the [`Faults`] wrapper share one state). A new handle injects nothing.
#[derive(Clone, Debug)]
pub struct FaultControl {
    state: Arc<Mutex<State>>,
}

impl FaultControl {
    /// No faults yet; the draws are deterministic for `seed`.
    pub fn new(seed: u64) -> FaultControl {
        FaultControl {
            state: Arc::new(Mutex::new(State {
                rx: FaultInjector::new(FaultConfig::NONE, seed),
                tx: FaultInjector::new(FaultConfig::NONE, seed ^ 0x5DEE_CE66_D1CE_B00C),
                windows: Vec::new(),
                silent: 0,
                report: FaultReport::default(),
            })),
        }
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // No invariant spans an unwind point: a poisoned lock is still consistent.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The per-frame faults on what the endpoint receives.
    pub fn set_rx(&self, cfg: FaultConfig) {
        self.lock().rx.set_config(cfg);
    }

    /// The per-frame faults on what the endpoint sends (loss, bit flips, duplicates,
    /// bus-off; delay and reordering need a queue an adapter does not have and are ignored).
    pub fn set_tx(&self, cfg: FaultConfig) {
        self.lock().tx.set_config(cfg);
    }

    /// Loss and bit flips on what the endpoint receives (the rest of its receive faults kept).
    pub fn set_lossy(&self, loss: f64, bit_flip: f64) {
        let mut g = self.lock();
        let cfg = FaultConfig {
            drop: loss,
            bit_flip,
            ..g.rx.config()
        };
        g.rx.set_config(cfg);
    }

    /// Added latency on everything received, ns.
    pub fn set_latency(&self, ns: u64) {
        let mut g = self.lock();
        let cfg = FaultConfig {
            latency_ns: ns,
            ..g.rx.config()
        };
        g.rx.set_config(cfg);
    }

    /// The endpoint is off the bus in `[from_ns, from_ns + len_ns)`: what it sends is
    /// refused and what arrives is lost.
    pub fn add_bus_off(&self, from_ns: u64, len_ns: u64) {
        self.lock()
            .windows
            .push((from_ns, from_ns.saturating_add(len_ns)));
    }

    /// Modules (bit m: module id m) whose feedback frames this endpoint sends vanish.
    pub fn set_silent(&self, modules: u64) {
        self.lock().silent = modules;
    }

    /// Everything back to no faults (counters kept).
    pub fn clear(&self) {
        let mut g = self.lock();
        g.rx.set_config(FaultConfig::NONE);
        g.tx.set_config(FaultConfig::NONE);
        g.rx.clear();
        g.windows.clear();
        g.silent = 0;
    }

    /// Set what `spec` names (on top of what is set).
    pub fn apply(&self, spec: &FaultSpec) {
        self.set_rx(spec.rx);
        self.set_tx(spec.tx);
        for &(from, len) in &spec.bus_off {
            self.add_bus_off(from, len);
        }
        let silent = self.lock().silent;
        self.set_silent(silent | spec.silent);
    }

    /// True while the endpoint is bus-off at `now_ns` (a window or a drawn bus-off).
    pub fn is_bus_off(&self, now_ns: u64) -> bool {
        self.lock().bus_off(now_ns)
    }

    /// What the faults did so far.
    pub fn report(&self) -> FaultReport {
        let g = self.lock();
        FaultReport {
            rx: g.rx.stats(),
            tx: g.tx.stats(),
            ..g.report
        }
    }
}

/// Any [`CanBus`] with the faults its [`FaultControl`] sets. With no faults set it passes
/// every frame through unchanged and in order.
#[derive(Debug)]
pub struct Faults<B> {
    inner: B,
    control: FaultControl,
}

impl<B: CanBus> Faults<B> {
    /// Wrap `inner` with a new handle (no faults yet, draws seeded by `seed`).
    pub fn new(inner: B, seed: u64) -> Faults<B> {
        Faults::with_control(inner, FaultControl::new(seed))
    }

    /// Wrap `inner`, obeying `control` (shared with whoever holds a clone of it).
    pub fn with_control(inner: B, control: FaultControl) -> Faults<B> {
        Faults { inner, control }
    }

    /// The handle that switches this endpoint's faults.
    pub fn control(&self) -> &FaultControl {
        &self.control
    }

    /// The wrapped bus.
    pub fn inner(&self) -> &B {
        &self.inner
    }

    /// The wrapped bus, mutably.
    pub fn inner_mut(&mut self) -> &mut B {
        &mut self.inner
    }
}

impl<B: CanBus> CanBus for Faults<B> {
    type Error = FaultError<B::Error>;

    fn try_send(&mut self, now_ns: u64, frame: &Frame) -> Result<(), TxError<Self::Error>> {
        let mut g = self.control.lock();
        if g.tx_idle() {
            drop(g);
            return self.inner.try_send(now_ns, frame).map_err(|e| match e {
                TxError::Full => TxError::Full,
                TxError::Bus(e) => TxError::Bus(FaultError::Inner(e)),
            });
        }
        if g.in_window(now_ns) {
            g.report.window_lost_tx += 1;
            return Err(TxError::Bus(FaultError::BusOff));
        }
        if g.rx.is_bus_off(now_ns) || g.tx.is_bus_off(now_ns) {
            return Err(TxError::Bus(FaultError::BusOff));
        }
        if let Some(m) = ids::fb_module(frame.id()) {
            if g.silent & 1u64.checked_shl(u32::from(m)).unwrap_or(0) != 0 {
                // Swallowed as if sent: a module that does not answer, not a full queue.
                g.report.silenced += 1;
                return Ok(());
            }
        }
        g.tx.push(now_ns, frame);
        if g.tx.is_bus_off(now_ns) {
            return Err(TxError::Bus(FaultError::BusOff));
        }
        let mut first = true;
        // Transmit faults hold nothing back (no delay on this side): everything is due.
        while let Some(f) = g.tx.pop(u64::MAX) {
            let r = self.inner.try_send(now_ns, &f);
            if first {
                first = false;
                r.map_err(|e| match e {
                    TxError::Full => TxError::Full,
                    TxError::Bus(e) => TxError::Bus(FaultError::Inner(e)),
                })?;
            }
        }
        Ok(())
    }

    fn try_recv(&mut self, now_ns: u64) -> Result<Option<Frame>, Self::Error> {
        let mut g = self.control.lock();
        if g.rx_idle() {
            drop(g);
            return self.inner.try_recv(now_ns).map_err(FaultError::Inner);
        }
        while let Some(f) = self.inner.try_recv(now_ns).map_err(FaultError::Inner)? {
            if g.in_window(now_ns) {
                g.report.window_lost_rx += 1;
            } else {
                g.rx.push(now_ns, &f);
            }
        }
        Ok(g.rx.pop(now_ns))
    }

    fn next_release_ns(&self) -> Option<u64> {
        let g = self.control.lock();
        [g.rx.next_release(), self.inner.next_release_ns()]
            .into_iter()
            .flatten()
            .min()
    }
}

/// Faults as the CLI's `--faults` names them: comma-separated `key=value`s.
///
/// | key | value | meaning |
/// |---|---|---|
/// | `loss` | probability | a received frame is lost |
/// | `flip` | probability | a received frame has one data bit inverted |
/// | `dup` | probability | a received frame arrives twice |
/// | `delay` | probability`@`time | a received frame is held back up to the time |
/// | `reorder` | probability | a received frame is overtaken by up to 3 later ones |
/// | `latency` | time | added to every received frame |
/// | `tx-loss` | probability | a sent frame is lost |
/// | `busoff` | start`+`length | off the bus in that window (repeat the key for more) |
/// | `silent` | module ids joined by `+` | those modules' feedback is never sent |
///
/// Times take a unit: `ns`, `us`, `ms` or `s` (`2s+100ms`, `1.5ms`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FaultSpec {
    /// Receive-side per-frame faults.
    pub rx: FaultConfig,
    /// Transmit-side per-frame faults.
    pub tx: FaultConfig,
    /// Bus-off windows, (start, length) ns.
    pub bus_off: Vec<(u64, u64)>,
    /// Silent modules (bit m: module id m).
    pub silent: u64,
}

/// Why a `--faults` string does not parse.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FaultSpecError(String);

impl core::fmt::Display for FaultSpecError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "{} (expected e.g. `loss=0.05,flip=0.01,busoff=2s+100ms,latency=1ms,silent=3+5`; \
             keys: loss, flip, dup, delay, reorder, latency, tx-loss, busoff, silent)",
            self.0
        )
    }
}

impl std::error::Error for FaultSpecError {}

/// A time with its unit: `250us`, `2s`, `1.5ms`, `100ns`.
pub fn parse_time_ns(s: &str) -> Result<u64, FaultSpecError> {
    let s = s.trim();
    let (num, scale) = if let Some(n) = s.strip_suffix("ns") {
        (n, 1.0)
    } else if let Some(n) = s.strip_suffix("us") {
        (n, 1e3)
    } else if let Some(n) = s.strip_suffix("ms") {
        (n, 1e6)
    } else if let Some(n) = s.strip_suffix('s') {
        (n, 1e9)
    } else {
        return Err(FaultSpecError(format!(
            "time `{s}` needs a unit (ns, us, ms, s)"
        )));
    };
    match num.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 && v * scale < u64::MAX as f64 => {
            Ok((v * scale).round() as u64)
        }
        _ => Err(FaultSpecError(format!("`{s}` is not a time"))),
    }
}

fn probability(key: &str, v: &str) -> Result<f64, FaultSpecError> {
    match v.trim().parse::<f64>() {
        Ok(p) if (0.0..=1.0).contains(&p) => Ok(p),
        _ => Err(FaultSpecError(format!(
            "{key}={v}: a probability is a number from 0 to 1"
        ))),
    }
}

impl core::str::FromStr for FaultSpec {
    type Err = FaultSpecError;

    fn from_str(s: &str) -> Result<FaultSpec, FaultSpecError> {
        let mut spec = FaultSpec::default();
        for item in s.split(',').map(str::trim).filter(|i| !i.is_empty()) {
            let Some((key, v)) = item.split_once('=') else {
                return Err(FaultSpecError(format!("`{item}` is not key=value")));
            };
            match key.trim() {
                "loss" => spec.rx.drop = probability(key, v)?,
                "flip" => spec.rx.bit_flip = probability(key, v)?,
                "dup" => spec.rx.duplicate = probability(key, v)?,
                "reorder" => spec.rx.reorder = probability(key, v)?,
                "delay" => {
                    let Some((p, t)) = v.split_once('@') else {
                        return Err(FaultSpecError(format!(
                            "delay={v}: write probability@longest-delay, e.g. delay=0.1@2ms"
                        )));
                    };
                    spec.rx.delay = probability(key, p)?;
                    spec.rx.max_delay_ns = parse_time_ns(t)?.max(1);
                }
                "latency" => spec.rx.latency_ns = parse_time_ns(v)?,
                "tx-loss" => spec.tx.drop = probability(key, v)?,
                "busoff" => {
                    let Some((a, l)) = v.split_once('+') else {
                        return Err(FaultSpecError(format!(
                            "busoff={v}: write start+length, e.g. busoff=2s+100ms"
                        )));
                    };
                    spec.bus_off.push((parse_time_ns(a)?, parse_time_ns(l)?));
                }
                "silent" => {
                    for m in v.split('+') {
                        match m.trim().parse::<u8>() {
                            Ok(id) if id < 64 => spec.silent |= 1u64 << id,
                            _ => {
                                return Err(FaultSpecError(format!(
                                    "silent={v}: module ids are 0 to 63, joined by +"
                                )))
                            }
                        }
                    }
                }
                other => return Err(FaultSpecError(format!("unknown fault `{other}`"))),
            }
        }
        Ok(spec)
    }
}
#[cfg(test)]
mod tests {
    use super::*;
    use ganglion_protocol::frame::Id;

    fn f(i: u8) -> Frame {
        Frame::new(Id::Standard(0x100), &[i, 0, 0, 0]).unwrap()
    }

    fn run(cfg: FaultConfig, seed: u64) -> (Vec<Frame>, FaultStats) {
        let mut inj = FaultInjector::new(cfg, seed);
        let mut out = Vec::new();
        for i in 0..=255u8 {
            inj.push(i as u64 * 1000, &f(i));
            while let Some(x) = inj.pop(i as u64 * 1000) {
                out.push(x);
            }
        }
        while let Some(x) = inj.pop(u64::MAX) {
            out.push(x);
        }
        (out, inj.stats())
    }

    #[test]
    fn none_is_transparent() {
        let (out, _) = run(FaultConfig::NONE, 1);
        assert_eq!(out, (0..=255).map(f).collect::<Vec<_>>());
    }

    #[test]
    fn deterministic_and_counted() {
        let cfg = FaultConfig {
            drop: 0.1,
            duplicate: 0.1,
            delay: 0.1,
            max_delay_ns: 5000,
            reorder: 0.1,
            reorder_window: 3,
            bit_flip: 0.1,
            bus_off: 0.01,
            bus_off_ns: 3000,
            latency_ns: 0,
        };
        let (a, sa) = run(cfg, 7);
        let (b, sb) = run(cfg, 7);
        assert_eq!(a, b);
        assert_eq!(sa, sb);
        assert!(sa.dropped > 5 && sa.duplicated > 5 && sa.flipped > 5 && sa.reordered > 5);
        assert_eq!(
            a.len() as u64,
            256 - sa.dropped - sa.lost_bus_off + sa.duplicated
        );
        // Some frame came out before one that went in earlier.
        let firsts: Vec<u8> = a.iter().map(|x| x.data()[0]).collect();
        assert!(firsts.windows(2).any(|w| w[1] < w[0]));
        let (c, _) = run(cfg, 8);
        assert_ne!(a, c);
    }

    struct Loop(VecDeque<Frame>);
    impl CanBus for Loop {
        type Error = ();
        fn try_send(&mut self, _now: u64, f: &Frame) -> Result<(), TxError<()>> {
            self.0.push_back(*f);
            Ok(())
        }
        fn try_recv(&mut self, _now: u64) -> Result<Option<Frame>, ()> {
            Ok(self.0.pop_front())
        }
    }

    #[test]
    fn wrapper_is_transparent_until_switched_then_obeys_the_handle() {
        let mut b = Faults::new(Loop(VecDeque::new()), 3);
        let ctl = b.control().clone();
        for i in 0..10u8 {
            b.try_send(u64::from(i), &f(i)).unwrap();
        }
        let got: Vec<_> = std::iter::from_fn(|| b.try_recv(10).unwrap()).collect();
        assert_eq!(got, (0..10).map(f).collect::<Vec<_>>());
        // A bus-off window: sends refused, arrivals lost, counted; afterwards all is normal.
        ctl.add_bus_off(100, 50);
        assert_eq!(
            b.try_send(120, &f(1)),
            Err(TxError::Bus(FaultError::BusOff))
        );
        b.inner_mut().0.push_back(f(2));
        assert_eq!(b.try_recv(149).unwrap(), None);
        b.try_send(150, &f(3)).unwrap();
        assert_eq!(b.try_recv(150).unwrap(), Some(f(3)));
        let r = ctl.report();
        assert_eq!((r.window_lost_tx, r.window_lost_rx), (1, 1));
        // Latency: held until due, and the wrapper says when.
        ctl.set_latency(1_000);
        b.inner_mut().0.push_back(f(4));
        assert_eq!(b.try_recv(200).unwrap(), None);
        assert_eq!(b.next_release_ns(), Some(1_200));
        assert_eq!(b.try_recv(1_200).unwrap(), Some(f(4)));
        // Loss switched on and off while running.
        ctl.set_latency(0);
        ctl.set_lossy(1.0, 0.0);
        b.inner_mut().0.push_back(f(5));
        assert_eq!(b.try_recv(2_000).unwrap(), None);
        ctl.clear();
        b.inner_mut().0.push_back(f(6));
        assert_eq!(b.try_recv(2_001).unwrap(), Some(f(6)));
    }

    #[test]
    fn silent_modules_feedback_vanishes() {
        let mut b = Faults::new(Loop(VecDeque::new()), 1);
        b.control().set_silent(1 << 5);
        let fb = |m| Frame::new(ids::actuator_fb(m).unwrap(), &[0; 8]).unwrap();
        b.try_send(0, &fb(5)).unwrap();
        b.try_send(0, &fb(6)).unwrap();
        assert_eq!(b.inner().0.len(), 1);
        assert_eq!(b.control().report().silenced, 1);
    }

    #[test]
    fn spec_parses_every_key_and_names_bad_input() {
        let s: FaultSpec = "loss=0.05, flip=0.01,dup=0.1,delay=0.2@2ms,reorder=0.3,latency=250us,\
                            tx-loss=0.5,busoff=2s+100ms,busoff=5s+1.5s,silent=3+5"
            .parse()
            .unwrap();
        assert_eq!(
            (s.rx.drop, s.rx.bit_flip, s.rx.duplicate),
            (0.05, 0.01, 0.1)
        );
        assert_eq!((s.rx.delay, s.rx.max_delay_ns), (0.2, 2_000_000));
        assert_eq!(
            (s.rx.reorder, s.rx.latency_ns, s.tx.drop),
            (0.3, 250_000, 0.5)
        );
        assert_eq!(
            s.bus_off,
            vec![(2_000_000_000, 100_000_000), (5_000_000_000, 1_500_000_000)]
        );
        assert_eq!(s.silent, (1 << 3) | (1 << 5));
        assert_eq!("".parse::<FaultSpec>().unwrap(), FaultSpec::default());
        for (bad, says) in [
            ("loss=2", "probability"),
            ("loss", "key=value"),
            ("busoff=2s", "start+length"),
            ("latency=5", "unit"),
            ("silent=70", "0 to 63"),
            ("warp=1", "unknown fault `warp`"),
        ] {
            let e = bad.parse::<FaultSpec>().unwrap_err().to_string();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }
}
