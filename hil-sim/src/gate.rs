//! The gated SYNC master: lockstep over any bus, implemented once.
//!
//! The robot party sends the next SYNC when every live module it expects has received a
//! command since the last SYNC and the replies to them are out, or after `timeout_ns`, but
//! never sooner than `min_period_ns` after the last SYNC. A slow controller (or an emulated
//! machine, or the emulated vcan VM) then slows simulated time instead of missing ticks, and
//! as long as the gate never times out a run is the same whatever the wall clock does. The
//! first SYNC goes out at `now >= min_period_ns`.
//!
//! Used by hil-sim's [`crate::node::SimNode`] (the simulated robots) and by the rig's
//! scripted modules; nothing else decides when a lockstep tick happens.

/// The gate's state: which modules it waits for, which have been commanded, when the last
/// SYNC went out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SyncGate {
    /// Longest wait for a tick's commands, ns (a missing controller still lets time run,
    /// slowly).
    pub timeout_ns: u64,
    /// Shortest time between two SYNCs, ns (the robot's period: never faster than real
    /// time; 0: as fast as the controller answers).
    pub min_period_ns: u64,
    /// Modules (bit m: module id m) whose commands each tick waits for.
    expect: u64,
    /// Modules commanded since the last SYNC.
    commanded: u64,
    /// Time of the last SYNC, ns.
    last_sync_ns: Option<u64>,
    /// Ticks that went out on the timeout rather than on the commands.
    timeouts: u64,
    /// The first SYNC waits for commands too (a driver that commands tick 0 first).
    first_waits: bool,
}

impl SyncGate {
    /// Wait for the modules in `expect` (bit m: module id m), at most `timeout_ns`, at
    /// least `min_period_ns` between SYNCs.
    pub fn new(expect: u64, timeout_ns: u64, min_period_ns: u64) -> SyncGate {
        SyncGate {
            timeout_ns,
            min_period_ns,
            expect,
            commanded: 0,
            last_sync_ns: None,
            timeouts: 0,
            first_waits: false,
        }
    }

    /// Make the first SYNC wait for every command as well (as if a SYNC went out at time 0):
    /// strict lockstep from the first tick, for a driver that sends tick 0's commands
    /// unprompted.
    pub fn set_first_waits(&mut self, on: bool) {
        self.first_waits = on;
    }

    fn last(&self) -> Option<u64> {
        self.last_sync_ns.or(self.first_waits.then_some(0))
    }

    /// The modules waited for.
    pub fn expect(&self) -> u64 {
        self.expect
    }

    /// Wait for `expect` from now on (a module found dead is no longer waited for).
    pub fn set_expect(&mut self, expect: u64) {
        self.expect = expect;
    }

    /// Module `m` received a command.
    pub fn on_command(&mut self, m: u8) {
        self.commanded |= 1u64.checked_shl(u32::from(m)).unwrap_or(0);
    }

    /// True once every expected module was commanded since the last SYNC.
    pub fn all_commanded(&self) -> bool {
        self.commanded & self.expect == self.expect
    }

    /// Ticks released by the timeout.
    pub fn timeouts(&self) -> u64 {
        self.timeouts
    }

    /// Time of the last SYNC, ns.
    pub fn last_sync_ns(&self) -> Option<u64> {
        self.last_sync_ns
    }

    /// `Some(timed_out)` when the next SYNC is due at `now_ns`; `replies_out` says the
    /// replies to this tick's commands have left (replies still waiting for their latency,
    /// or for room on the bus, hold the gate so they precede the SYNC).
    pub fn due(&self, now_ns: u64, replies_out: bool) -> Option<bool> {
        let Some(t) = self.last() else {
            return (now_ns >= self.min_period_ns).then_some(false);
        };
        let waited = now_ns.saturating_sub(t);
        if waited < self.min_period_ns {
            return None;
        }
        if self.all_commanded() && replies_out {
            Some(false)
        } else if waited >= self.timeout_ns {
            Some(true)
        } else {
            None
        }
    }

    /// The SYNC went out at `now_ns` (`timed_out`: released by the timeout).
    pub fn sent(&mut self, now_ns: u64, timed_out: bool) {
        self.commanded = 0;
        self.last_sync_ns = Some(now_ns);
        if timed_out {
            self.timeouts += 1;
        }
    }

    /// The earliest time the next SYNC can go out, ns: the minimum period once every command
    /// is in, else the timeout.
    pub fn next_wakeup(&self) -> u64 {
        match self.last() {
            None => self.min_period_ns,
            Some(t) if self.all_commanded() => t.saturating_add(self.min_period_ns),
            Some(t) => t.saturating_add(self.min_period_ns.max(self.timeout_ns)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waits_for_every_command_the_period_and_the_replies() {
        let mut g = SyncGate::new(0b110, 40, 20);
        assert_eq!(g.due(19, true), None);
        assert_eq!(g.due(20, true), Some(false));
        g.sent(20, false);
        g.on_command(1);
        assert_eq!(g.due(45, true), None, "module 2 missing");
        assert_eq!(g.next_wakeup(), 60);
        g.on_command(2);
        assert_eq!(g.due(30, true), None, "sooner than the period");
        assert_eq!(g.due(40, false), None, "replies still queued");
        assert_eq!(g.due(40, true), Some(false));
        assert_eq!(g.next_wakeup(), 40);
        g.sent(40, false);
        assert_eq!(g.due(80, true), Some(true), "timed out");
        g.sent(80, true);
        assert_eq!(g.timeouts(), 1);
    }
}
