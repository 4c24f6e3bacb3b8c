//! The one scheduler: every party of a run on one clock.
//!
//! ```text
//!   Scheduler::step(parties, until)
//!     1. poll every party at `now`, in order (frames in, what is due, frames out)
//!     2. next = min(each party's next_wakeup, the in-memory bus's next event, until)
//!     3. virtual time: run the bus to `next` and jump there (nothing in between happens)
//!        real time:    sleep until `next` or the next look at the sockets, whichever first
//! ```
//!
//! On virtual time a run is an exact discrete-event simulation: a party is polled at the
//! instant a frame it may want completes on the bus and at the instant it asked for, never
//! on a grid, and it repeats bit for bit. On real time the same parties run against the wall
//! clock (a SocketCAN interface); frames are looked for every `poll_ns` (0.5 ms) because the
//! parties own their sockets, and the last `spin_ns` before a deadline are spun, not slept.
//! Lockstep over a real bus is the robot party's gated SYNC ([`ganglion_hil_sim::gate`]).

use std::time::{Duration, Instant};

use ganglion_bus::mem::MemBus;
use ganglion_bus::{BusSpec, OpenBus};

/// A participant on the bus: the soft controller, a simulated robot, scripted modules, the
/// uploader, the online trainer, the evaluator. It owns its endpoint (any
/// [`ganglion_protocol::CanBus`]: the in-memory bus, SocketCAN, wrapped in faults or a log).
pub trait Party {
    /// Take what the endpoint received, do what is due at `now_ns`, send what results.
    fn poll(&mut self, now_ns: u64) -> Result<(), RigError>;

    /// The earliest time the party has something to do by time alone, ns (absolute; `<=
    /// now_ns` when overdue, e.g. a frame a full queue refused; `None`: only when a frame
    /// arrives).
    fn next_wakeup(&self, now_ns: u64) -> Option<u64>;
}

/// A party failed.
#[derive(Debug)]
pub struct RigError {
    /// Which party.
    pub party: &'static str,
    /// What went wrong.
    pub message: String,
}

impl RigError {
    /// `party` failed with `e`.
    pub fn new(party: &'static str, e: impl std::fmt::Display) -> RigError {
        RigError {
            party,
            message: e.to_string(),
        }
    }
}

impl std::fmt::Display for RigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.party, self.message)
    }
}

impl std::error::Error for RigError {}

/// Where time comes from.
#[derive(Clone, Debug)]
pub enum TimeBase {
    /// The in-memory bus's virtual time: jump from event to event.
    Virtual(MemBus),
    /// The wall clock since `start`.
    RealTime {
        /// An in-memory bus that follows the wall clock (an in-process run in real time).
        mem: Option<MemBus>,
        /// Time 0.
        start: Instant,
        /// Longest sleep before looking at the sockets again, ns.
        poll_ns: u64,
        /// Spin instead of sleeping this long before a deadline, ns.
        spin_ns: u64,
    },
}

/// Passes at one instant before time is forced on by 1 µs: a party that keeps asking for an
/// overdue wake-up without making progress (a bus that refuses every frame) must not stall
/// virtual time.
const MAX_PASSES_AT_ONE_INSTANT: u32 = 64;

/// The scheduler (see the module doc).
#[derive(Debug)]
pub struct Scheduler {
    clock: TimeBase,
    now: u64,
    passes_here: u32,
    passes: u64,
    last_pass_ns: u64,
}

impl Scheduler {
    /// Virtual time on `bus`, from its current time.
    pub fn virtual_time(bus: MemBus) -> Scheduler {
        let now = bus.now_ns();
        Scheduler {
            clock: TimeBase::Virtual(bus),
            now,
            passes_here: 0,
            passes: 0,
            last_pass_ns: 0,
        }
    }

    /// The wall clock from now: looks at the bus every 0.5 ms, spins the last 0.2 ms before a
    /// deadline.
    pub fn real_time() -> Scheduler {
        Scheduler::real_time_on(None)
    }

    /// The wall clock, with an in-memory bus run along with it (`None`: the parties' buses
    /// keep their own time, as sockets do).
    pub fn real_time_on(mem: Option<MemBus>) -> Scheduler {
        Scheduler {
            clock: TimeBase::RealTime {
                mem,
                start: Instant::now(),
                poll_ns: 500_000,
                spin_ns: 200_000,
            },
            now: 0,
            passes_here: 0,
            passes: 0,
            last_pass_ns: 0,
        }
    }

    /// Virtual time on an in-memory bus, the wall clock on an interface.
    pub fn for_bus(open: &OpenBus) -> Scheduler {
        match (open.spec(), open.mem()) {
            (BusSpec::Mem { .. }, Some(bus)) => Scheduler::virtual_time(bus.clone()),
            _ => Scheduler::real_time(),
        }
    }

    /// Current time, ns.
    pub fn now(&self) -> u64 {
        match &self.clock {
            TimeBase::Virtual(_) => self.now,
            TimeBase::RealTime { start, .. } => start.elapsed().as_nanos() as u64,
        }
    }

    /// True on the wall clock.
    pub fn is_real_time(&self) -> bool {
        matches!(self.clock, TimeBase::RealTime { .. })
    }

    /// Wall-clock time the last pass spent in the parties, ns (the compute share of a tick).
    pub fn last_pass_ns(&self) -> u64 {
        self.last_pass_ns
    }

    /// Passes run so far.
    pub fn passes(&self) -> u64 {
        self.passes
    }

    /// One pass of every party at the current time, then time moves on to the next event
    /// (at most to `until_ns`). Returns the new time.
    pub fn step(&mut self, parties: &mut [&mut dyn Party], until_ns: u64) -> Result<u64, RigError> {
        let now = self.now();
        let t0 = Instant::now();
        for p in parties.iter_mut() {
            p.poll(now)?;
        }
        self.last_pass_ns = t0.elapsed().as_nanos() as u64;
        self.passes += 1;
        let wake = parties.iter().filter_map(|p| p.next_wakeup(now)).min();
        Ok(self.advance(now, wake, until_ns))
    }

    /// Run passes until the time reaches `until_ns`.
    pub fn run_until(
        &mut self,
        parties: &mut [&mut dyn Party],
        until_ns: u64,
    ) -> Result<u64, RigError> {
        while self.now() < until_ns {
            self.step(parties, until_ns)?;
        }
        Ok(self.now())
    }

    /// Run passes until `done()` says so after a pass, or the time reaches `until_ns`;
    /// returns whether `done` was reached.
    pub fn run_while(
        &mut self,
        parties: &mut [&mut dyn Party],
        until_ns: u64,
        mut done: impl FnMut() -> bool,
    ) -> Result<bool, RigError> {
        while self.now() < until_ns {
            self.step(parties, until_ns)?;
            if done() {
                return Ok(true);
            }
        }
        Ok(false)
    }

    fn advance(&mut self, now: u64, wake: Option<u64>, until_ns: u64) -> u64 {
        match &mut self.clock {
            TimeBase::Virtual(bus) => {
                // Every party had its turn at `now`: what they queued enters arbitration.
                bus.run_through(now);
                let next = [wake, bus.next_event_ns(), Some(until_ns)]
                    .into_iter()
                    .flatten()
                    .min()
                    .unwrap_or(until_ns);
                let next = if next <= now {
                    self.passes_here += 1;
                    if self.passes_here > MAX_PASSES_AT_ONE_INSTANT {
                        self.passes_here = 0;
                        now + 1_000
                    } else {
                        now
                    }
                } else {
                    self.passes_here = 0;
                    next
                };
                bus.run_until(next);
                self.now = next;
                next
            }
            TimeBase::RealTime {
                mem,
                start,
                poll_ns,
                spin_ns,
            } => {
                if let Some(bus) = mem {
                    bus.run_through(now);
                }
                let t0 = start.elapsed().as_nanos() as u64;
                let poll_at = t0 + *poll_ns;
                let wake = wake.map_or(until_ns, |w| w.min(until_ns));
                let target = wake.min(poll_at).max(t0);
                // Spin only for deadlines, not for the periodic look at the bus.
                let spin = if wake <= poll_at { *spin_ns } else { 0 };
                if target > t0 + spin {
                    std::thread::sleep(Duration::from_nanos(target - t0 - spin));
                }
                let t = loop {
                    let t = start.elapsed().as_nanos() as u64;
                    if t >= target {
                        break t;
                    }
                    std::thread::yield_now();
                };
                if let Some(bus) = mem {
                    bus.run_until(t);
                }
                t
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ganglion_bus::mem::{BusConfig, MemEndpoint};
    use ganglion_protocol::frame::{CanBus, Frame, Id};

    /// Sends a frame every `period` ns and records when it hears the other's frames.
    struct Pinger {
        bus: MemEndpoint,
        period: u64,
        next: u64,
        id: u16,
        heard: Vec<u64>,
        polls: u64,
    }

    impl Party for Pinger {
        fn poll(&mut self, now: u64) -> Result<(), RigError> {
            self.polls += 1;
            while let Some(_f) = self
                .bus
                .try_recv(now)
                .map_err(|e| RigError::new("pinger", e))?
            {
                self.heard.push(now);
            }
            if now >= self.next {
                let f = Frame::new(Id::Standard(self.id), &[0; 8])
                    .map_err(|e| RigError::new("pinger", e))?;
                self.bus
                    .try_send(now, &f)
                    .map_err(|e| RigError::new("pinger", format!("{e:?}")))?;
                self.next += self.period;
            }
            Ok(())
        }
        fn next_wakeup(&self, _now: u64) -> Option<u64> {
            Some(self.next)
        }
    }

    #[test]
    fn virtual_time_jumps_from_event_to_event() {
        let bus = MemBus::new(BusConfig::CLASSIC_1M);
        let mk = |name, id, period| Pinger {
            bus: bus.endpoint(name),
            period,
            next: 0,
            id,
            heard: Vec::new(),
            polls: 0,
        };
        let mut a = mk("a", 0x100, 1_000_000);
        let mut b = mk("b", 0x200, 3_000_000);
        let mut s = Scheduler::virtual_time(bus.clone());
        s.run_until(&mut [&mut a, &mut b], 10_000_000).unwrap();
        // Each frame is heard at the exact instant its transmission ends (111 bit times
        // plus stuffing at 1 Mbit/s after it was queued), not on a polling grid.
        assert_eq!(b.heard.len(), 10);
        assert_eq!(a.heard.len(), 4);
        let first = b.heard[0];
        assert!(first > 100_000 && first < 140_000, "{first}");
        // About two passes per event (a send, a delivery), not 100,000 passes of 100 ns.
        assert!(s.passes() < 60, "{}", s.passes());
        // Deterministic.
        let bus2 = MemBus::new(BusConfig::CLASSIC_1M);
        let mut a2 = Pinger {
            bus: bus2.endpoint("a"),
            period: 1_000_000,
            next: 0,
            id: 0x100,
            heard: Vec::new(),
            polls: 0,
        };
        let mut b2 = Pinger {
            bus: bus2.endpoint("b"),
            period: 3_000_000,
            next: 0,
            id: 0x200,
            heard: Vec::new(),
            polls: 0,
        };
        let mut s2 = Scheduler::virtual_time(bus2);
        s2.run_until(&mut [&mut a2, &mut b2], 10_000_000).unwrap();
        assert_eq!((a.heard, b.heard), (a2.heard, b2.heard));
    }

    struct Stuck;
    impl Party for Stuck {
        fn poll(&mut self, _now: u64) -> Result<(), RigError> {
            Ok(())
        }
        fn next_wakeup(&self, now: u64) -> Option<u64> {
            Some(now)
        }
    }

    #[test]
    fn an_overdue_party_does_not_stall_virtual_time() {
        let bus = MemBus::new(BusConfig::CLASSIC_1M);
        let mut s = Scheduler::virtual_time(bus);
        s.run_until(&mut [&mut Stuck], 100_000).unwrap();
        assert_eq!(s.now(), 100_000);
    }
}
