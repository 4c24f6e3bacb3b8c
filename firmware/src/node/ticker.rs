//! When to tick: from `now` at a fixed period with absolute deadlines, or on SYNC frames.
//!
//! Absolute deadlines (next = previous deadline + period, never `now + period`) keep the
//! average rate exact however late one tick runs; a tick that starts a whole period late is
//! an *overrun*: it is counted, the missed ticks are skipped rather than run back to back
//! (running them late would only send stale commands), and the watchdog is told.

/// What drives the control tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TickSource {
    /// A local timer: the node ticks when `now` passes the next deadline.
    Timer,
    /// The bus time master's SYNC frames (lockstep simulation, or a robot-wide clock).
    Sync,
}

/// A tick that is due.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Due {
    /// Tick index (counts from 0).
    pub tick: u32,
    /// Deadlines missed since the previous tick (0 when on time).
    pub missed: u32,
}

/// Tick scheduler (sans-IO: it is told the time).
#[derive(Clone, Debug)]
pub struct Ticker {
    source: TickSource,
    period_ns: u64,
    next_ns: Option<u64>,
    tick: u32,
    sync_pending: Option<u32>,
    last_master: Option<u32>,
    overruns: u32,
}

impl Ticker {
    /// A scheduler with the given period.
    pub const fn new(source: TickSource, period_ns: u64) -> Ticker {
        Ticker {
            source,
            period_ns,
            next_ns: None,
            tick: 0,
            sync_pending: None,
            last_master: None,
            overruns: 0,
        }
    }

    /// The tick period.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The tick source.
    pub fn source(&self) -> TickSource {
        self.source
    }

    /// Total overruns so far.
    pub fn overruns(&self) -> u32 {
        self.overruns
    }

    /// The next deadline (timer mode, once started).
    pub fn next_deadline(&self) -> Option<u64> {
        match self.source {
            TickSource::Timer => self.next_ns,
            TickSource::Sync => None,
        }
    }

    /// A SYNC frame arrived carrying the master's tick counter.
    pub fn on_sync(&mut self, master_tick: u32) {
        if self.source == TickSource::Sync {
            if self.sync_pending.is_some() {
                // The previous SYNC was never serviced: that tick overran.
                self.overruns = self.overruns.saturating_add(1);
            }
            self.sync_pending = Some(master_tick);
        }
    }

    /// Is a tick due at `now`? Returns it at most once.
    pub fn poll(&mut self, now_ns: u64) -> Option<Due> {
        match self.source {
            TickSource::Sync => {
                let master = self.sync_pending.take()?;
                // Lost SYNC frames show up as gaps in the master's counter.
                let missed = match self.last_master {
                    Some(last) => master
                        .wrapping_sub(last)
                        .saturating_sub(1)
                        .min(u32::MAX / 2),
                    None => 0,
                };
                self.last_master = Some(master);
                self.tick = master.wrapping_add(1);
                Some(Due {
                    tick: master,
                    missed,
                })
            }
            TickSource::Timer => {
                let next = *self.next_ns.get_or_insert(now_ns);
                if now_ns < next {
                    return None;
                }
                let period = self.period_ns.max(1);
                let late = (now_ns - next) / period;
                let missed = late.min(u32::MAX as u64) as u32;
                if missed > 0 {
                    self.overruns = self.overruns.saturating_add(missed);
                }
                self.next_ns = Some(next + (late + 1) * period);
                let due = Due {
                    tick: self.tick.wrapping_add(missed),
                    missed,
                };
                self.tick = due.tick.wrapping_add(1);
                Some(due)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absolute_deadlines_and_overruns() {
        let mut t = Ticker::new(TickSource::Timer, 20_000_000);
        assert_eq!(t.poll(5), Some(Due { tick: 0, missed: 0 }));
        assert_eq!(t.poll(19_000_000), None);
        // 1 ms late: still on time (absolute deadline 20 ms), next deadline 40 ms.
        assert_eq!(t.poll(21_000_000), Some(Due { tick: 1, missed: 0 }));
        assert_eq!(t.next_deadline(), Some(40_000_005));
        // 2.5 periods late: two deadlines missed and skipped.
        assert_eq!(t.poll(90_000_000), Some(Due { tick: 4, missed: 2 }));
        assert_eq!(t.overruns(), 2);
        assert_eq!(t.next_deadline(), Some(100_000_005));
    }

    #[test]
    fn sync_driven() {
        let mut t = Ticker::new(TickSource::Sync, 20_000_000);
        assert_eq!(t.poll(0), None);
        t.on_sync(0);
        assert_eq!(t.poll(0), Some(Due { tick: 0, missed: 0 }));
        t.on_sync(1);
        t.on_sync(2); // tick 1 never serviced
        assert_eq!(t.poll(0), Some(Due { tick: 2, missed: 1 }));
        assert_eq!(t.overruns(), 1);
        t.on_sync(5);
        assert_eq!(t.poll(0), Some(Due { tick: 5, missed: 2 }));
    }
}
