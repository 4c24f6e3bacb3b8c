//! The latest actuator feedback per joint, and the watchdog that watches it.
//!
//! Feedback frames arrive asynchronously between ticks; the tick reads the newest value of
//! every joint. A joint whose newest feedback is more than `limit` ticks old is *stale*; one
//! stale joint, or a tick overrun, puts the node in the safe state (hold position with
//! damping), and it comes back once every joint is fresh again.

use ganglion_protocol::actuator::{Feedback, Limits};
use ganglion_protocol::frame::Frame;
use ganglion_protocol::ids;

/// Largest number of joints a node drives (hexapod: 18; snake: 16 modules).
pub const MAX_JOINTS: usize = 18;

/// Feedback of one joint.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointState {
    /// Position, rad.
    pub p: f32,
    /// Velocity, rad/s.
    pub v: f32,
    /// Torque, N m.
    pub t: f32,
    /// Tick at which it was last heard from (`None`: never).
    pub seen: Option<u32>,
}

/// Joint feedback table for up to [`MAX_JOINTS`] modules with consecutive ids.
#[derive(Clone, Debug)]
pub struct Joints {
    first_id: u8,
    count: usize,
    limits: Limits,
    state: [JointState; MAX_JOINTS],
    /// Tick that feedback arriving now is attributed to.
    current_tick: u32,
    bad_frames: u32,
}

impl Joints {
    /// `count` joints with module ids `first_id..first_id + count`.
    pub fn new(first_id: u8, count: usize, limits: Limits) -> Joints {
        Joints {
            first_id,
            count: count.min(MAX_JOINTS),
            limits,
            state: [JointState::default(); MAX_JOINTS],
            current_tick: 0,
            bad_frames: 0,
        }
    }

    /// Number of joints.
    pub fn count(&self) -> usize {
        self.count
    }

    /// Module id of joint `i`.
    pub fn module_id(&self, i: usize) -> u8 {
        self.first_id.wrapping_add(i as u8)
    }

    /// Actuator ranges.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Frames that looked like feedback but could not be decoded.
    pub fn bad_frames(&self) -> u32 {
        self.bad_frames
    }

    /// Offer a frame; returns true when it was feedback for one of our joints.
    pub fn on_frame(&mut self, frame: &Frame) -> bool {
        let Some(module) = ids::fb_module(frame.id()) else {
            return false;
        };
        let idx = module.wrapping_sub(self.first_id) as usize;
        if idx >= self.count {
            return false;
        }
        match Feedback::decode(frame.data(), &self.limits) {
            Ok(fb) if fb.module == module && fb.p.is_finite() => {
                if let Some(s) = self.state.get_mut(idx) {
                    *s = JointState {
                        p: fb.p,
                        v: fb.v,
                        t: fb.t,
                        seen: Some(self.current_tick),
                    };
                }
                true
            }
            _ => {
                self.bad_frames = self.bad_frames.saturating_add(1);
                false
            }
        }
    }

    /// Start tick `tick`: feedback from now on counts as heard during it.
    pub fn begin_tick(&mut self, tick: u32) {
        self.current_tick = tick;
    }

    /// The joint states.
    pub fn states(&self) -> &[JointState] {
        self.state.get(..self.count).unwrap_or(&[])
    }

    /// Positions into `out` (missing joints keep the caller's value).
    pub fn positions(&self, out: &mut [f32]) {
        for (o, s) in out.iter_mut().zip(self.states()) {
            if s.seen.is_some() {
                *o = s.p;
            }
        }
    }

    /// Torques into `out`.
    pub fn torques(&self, out: &mut [f32]) {
        for (o, s) in out.iter_mut().zip(self.states()) {
            if s.seen.is_some() {
                *o = s.t;
            }
        }
    }

    /// Joints whose newest feedback is more than `limit` ticks older than `tick`, as a bit mask.
    pub fn stale_mask(&self, tick: u32, limit: u32) -> u32 {
        let mut mask = 0u32;
        for (i, s) in self.states().iter().enumerate() {
            let stale = match s.seen {
                None => true,
                Some(seen) => tick.wrapping_sub(seen) > limit,
            };
            if stale {
                mask |= 1 << i;
            }
        }
        mask
    }
}

/// Why the node is in its safe state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Trip {
    /// Bit mask of joints without fresh feedback.
    pub stale_joints: u32,
    /// The tick overran.
    pub overrun: bool,
}

/// Feedback and overrun watchdog.
#[derive(Clone, Debug)]
pub struct Watchdog {
    limit: u32,
    tripped: Option<Trip>,
    trips: u32,
    /// Ticks after start-up during which missing feedback is expected (modules booting).
    grace: u32,
}

/// What changed at this tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WatchdogEvent {
    /// Nothing changed.
    None,
    /// Just entered the safe state.
    Tripped(Trip),
    /// Just left it.
    Recovered,
}

impl Watchdog {
    /// Trip when feedback is more than `limit` ticks old (the issue asks 3).
    pub const fn new(limit: u32) -> Watchdog {
        Watchdog {
            limit,
            tripped: None,
            trips: 0,
            grace: 0,
        }
    }

    /// Allow `ticks` ticks without feedback after (re)starting.
    pub fn set_grace(&mut self, ticks: u32) {
        self.grace = ticks;
    }

    /// Is the robot held in the safe state?
    pub fn is_tripped(&self) -> Option<Trip> {
        self.tripped
    }

    /// How many times it tripped.
    pub fn trips(&self) -> u32 {
        self.trips
    }

    /// Check at the start of tick `tick`.
    pub fn check(&mut self, joints: &Joints, tick: u32, overrun: bool) -> WatchdogEvent {
        let stale = if tick < self.grace {
            0
        } else {
            joints.stale_mask(tick, self.limit)
        };
        let bad = stale != 0 || overrun;
        match (self.tripped, bad) {
            (None, true) => {
                let trip = Trip {
                    stale_joints: stale,
                    overrun,
                };
                self.tripped = Some(trip);
                self.trips = self.trips.saturating_add(1);
                WatchdogEvent::Tripped(trip)
            }
            (Some(_), false) => {
                self.tripped = None;
                WatchdogEvent::Recovered
            }
            (Some(mut t), true) => {
                t.stale_joints = stale;
                self.tripped = Some(t);
                WatchdogEvent::None
            }
            (None, false) => WatchdogEvent::None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ganglion_protocol::frame::Id;

    fn fb(module: u8, p: f32) -> Frame {
        let l = Limits::default();
        let bytes = Feedback {
            module,
            p,
            v: 0.0,
            t: 0.5,
        }
        .encode(&l);
        Frame::new(ids::actuator_fb(module).unwrap(), &bytes).unwrap()
    }

    #[test]
    fn watchdog_trips_after_three_silent_ticks_and_recovers() {
        let mut j = Joints::new(1, 2, Limits::default());
        let mut w = Watchdog::new(3);
        j.begin_tick(0);
        assert!(j.on_frame(&fb(1, 0.1)));
        assert!(j.on_frame(&fb(2, 0.2)));
        assert!(!j.on_frame(&fb(3, 0.2)), "not our joint");
        assert!(!j.on_frame(&Frame::new(Id::Standard(0x42), &[1, 2]).unwrap()));
        assert_eq!(j.bad_frames(), 1);
        for tick in 1..=3 {
            j.begin_tick(tick);
            assert!(j.on_frame(&fb(1, 0.1)));
            assert_eq!(w.check(&j, tick, false), WatchdogEvent::None);
        }
        j.begin_tick(4);
        match w.check(&j, 4, false) {
            WatchdogEvent::Tripped(t) => assert_eq!(t.stale_joints, 0b10),
            e => panic!("{e:?}"),
        }
        assert!(j.on_frame(&fb(2, 0.2)));
        j.begin_tick(5);
        j.on_frame(&fb(1, 0.1));
        assert_eq!(w.check(&j, 5, false), WatchdogEvent::Recovered);
        assert!(matches!(
            w.check(&j, 5, true),
            WatchdogEvent::Tripped(Trip { overrun: true, .. })
        ));
        assert_eq!(w.trips(), 2);
    }
}
