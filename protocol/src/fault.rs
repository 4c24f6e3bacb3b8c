//! A seeded fault injector for CAN traffic (in the spirit of smoltcp's `FaultInjector`):
//! drop, duplicate, delay, reorder within a window, bit flip, and bus-off for a period, each
//! with its own probability, deterministic for a given seed.
//!
//! [`FaultInjector`] is the sans-IO core (frames and `now` in, frames out); [`Faulty`] wraps
//! any [`CanBus`]; [`crate::mem::MemBus::set_rx_fault`] attaches one to an in-memory endpoint.

use crate::frame::{CanBus, Frame, TxError};
use std::collections::VecDeque;

pub use crate::rng::SplitMix64;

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
    };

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
}

/// Errors of a [`Faulty`] bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FaultError<E> {
    /// The injected bus-off period is running.
    BusOff,
    /// The wrapped bus failed.
    Inner(E),
}

/// Any [`CanBus`] with faults: the receive path gets every fault, the transmit path drop,
/// bit flip, duplicate and bus-off (delay and reorder on transmit would need a queue the
/// adapter does not have). Sans-IO: the caller sets the time with [`Faulty::set_now`].
pub struct Faulty<B> {
    inner: B,
    rx: FaultInjector,
    tx: FaultInjector,
    now: u64,
}

impl<B: CanBus> Faulty<B> {
    /// Wrap `inner`; `rx` and `tx` configure the two directions (seeds derived from `seed`).
    pub fn new(inner: B, rx: FaultConfig, tx: FaultConfig, seed: u64) -> Self {
        Faulty {
            inner,
            rx: FaultInjector::new(rx, seed),
            tx: FaultInjector::new(tx, seed ^ 0x5DEE_CE66_D1CE_B00C),
            now: 0,
        }
    }
    /// Set the current time (ns).
    pub fn set_now(&mut self, now: u64) {
        self.now = now;
    }
    /// The wrapped bus.
    pub fn inner(&mut self) -> &mut B {
        &mut self.inner
    }
    /// Receive-side counters.
    pub fn rx_stats(&self) -> FaultStats {
        self.rx.stats()
    }
    /// Transmit-side counters.
    pub fn tx_stats(&self) -> FaultStats {
        self.tx.stats()
    }
}

impl<B: CanBus> CanBus for Faulty<B> {
    type Error = FaultError<B::Error>;

    fn try_send(&mut self, frame: &Frame) -> Result<(), TxError<Self::Error>> {
        let now = self.now;
        if self.tx.is_bus_off(now) || self.rx.is_bus_off(now) {
            return Err(TxError::Bus(FaultError::BusOff));
        }
        self.tx.push(now, frame);
        if self.tx.is_bus_off(now) {
            return Err(TxError::Bus(FaultError::BusOff));
        }
        let mut first = true;
        while let Some(f) = self.tx.pop(u64::MAX) {
            let r = self.inner.try_send(&f);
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

    fn try_recv(&mut self) -> Result<Option<Frame>, Self::Error> {
        while let Some(f) = self.inner.try_recv().map_err(FaultError::Inner)? {
            self.rx.push(self.now, &f);
        }
        Ok(self.rx.pop(self.now))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Id;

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
}
