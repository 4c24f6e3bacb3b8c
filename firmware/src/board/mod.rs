//! What a board gives the control core, and the one main loop every board runs.
//!
//! ```text
//!   loop:  now = clock.now_ns()
//!          frames in  (CanDriver::try_recv, never waiting)  ─> node.on_frame(now, f)
//!          node.poll(now)
//!          frames out (CanDriver::try_send, never waiting; a full queue drops and counts)
//!          every second: Board::report
//!          Board::wait(next deadline or report)   ── returns early when a frame arrives
//! ```
//!
//! A board supplies only its drivers: a CAN controller ([`CanDriver`]: the STM32H743's FDCAN,
//! the emulated board's SLCAN line on a UART), a clock ([`Clock`]) and the wait
//! ([`Board::wait`]: embassy's select on a timer and the receive queue, or a poll of the
//! UART). [`service`] is one pass of the loop, so a board with its own outer loop (the
//! emulated board in lockstep, where the host says when to poll) runs the same code.
//!
//! [`boot`] is the boot block the emulated board reads its settings from, [`slots`] the two
//! power-fail-safe policy slots in it (trial and confirm).

pub mod boot;
pub mod slots;

use crate::node::{Node, NodeStats};
use ganglion_protocol::frame::Frame;
use ganglion_protocol::msg::PolicyInfo;

/// Why a frame was not queued for transmission.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SendError {
    /// The transmit queue is full (the frame is dropped: a tick never waits for the bus).
    Full,
    /// The driver cannot carry this frame (e.g. an FD frame on a classic-only bus).
    Unsendable,
}

/// A receive error the driver reports (bus error, a garbled line); counted, never fatal.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RecvError;

/// A CAN controller, driven without waiting.
pub trait CanDriver {
    /// Queue `frame` for transmission.
    fn try_send(&mut self, frame: &Frame) -> Result<(), SendError>;
    /// A frame already received, if any (`Some(Err)`: something arrived that was not one).
    fn try_recv(&mut self) -> Option<Result<Frame, RecvError>>;
}

/// The board's time since boot.
pub trait Clock {
    /// Nanoseconds since boot (monotonic).
    fn now_ns(&mut self) -> u64;
}

/// A board: its CAN driver, its clock, and how it waits.
// The boards run single-threaded executors (embassy's thread executor, a busy loop), so the
// futures need no `Send` bound.
#[allow(async_fn_in_trait)]
pub trait Board: CanDriver + Clock {
    /// Return once `deadline_ns` has passed or a frame may have arrived (returning early is
    /// allowed: the loop polls again).
    async fn wait(&mut self, deadline_ns: u64);
    /// The once-a-second status line (defmt, semihosting, nothing).
    fn report(&mut self, _node: &Node<'_>, _stats: &BoardStats) {}
    /// After every pass of the loop: board housekeeping that must not stall a tick (a step
    /// of a flash slot write, confirming a trial slot; see [`slots::Keeper`]).
    fn after_service(&mut self, _node: &Node<'_>) {}
}

/// Board-level counters (the node keeps its own in [`crate::node::NodeStats`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BoardStats {
    /// Frames received and handed to the node.
    pub rx_frames: u32,
    /// Receive errors (bus errors, lines that are not frames).
    pub rx_errors: u32,
    /// Frames queued for transmission.
    pub tx_frames: u32,
    /// Frames dropped because the transmit queue was full.
    pub tx_dropped: u32,
    /// Frames the driver cannot carry.
    pub tx_unsendable: u32,
}

/// Every frame the node has for the bus, into the driver without waiting.
pub fn flush<D: CanDriver + ?Sized>(node: &mut Node<'_>, can: &mut D, stats: &mut BoardStats) {
    while let Some(f) = node.pop_tx() {
        match can.try_send(&f) {
            Ok(()) => stats.tx_frames = stats.tx_frames.wrapping_add(1),
            Err(SendError::Full) => stats.tx_dropped = stats.tx_dropped.wrapping_add(1),
            Err(SendError::Unsendable) => stats.tx_unsendable = stats.tx_unsendable.wrapping_add(1),
        }
    }
}

/// Every frame already received, into the node at `now_ns`.
pub fn receive<D: CanDriver + ?Sized>(
    node: &mut Node<'_>,
    can: &mut D,
    now_ns: u64,
    stats: &mut BoardStats,
) {
    while let Some(r) = can.try_recv() {
        match r {
            Ok(f) => {
                stats.rx_frames = stats.rx_frames.wrapping_add(1);
                node.on_frame(now_ns, &f);
            }
            Err(RecvError) => stats.rx_errors = stats.rx_errors.wrapping_add(1),
        }
    }
}

/// One pass of the main loop at `now_ns`: frames in, poll, frames out. Returns the node's
/// next deadline.
pub fn service<D: CanDriver + ?Sized>(
    node: &mut Node<'_>,
    can: &mut D,
    now_ns: u64,
    stats: &mut BoardStats,
) -> Option<u64> {
    receive(node, can, now_ns, stats);
    node.poll(now_ns);
    flush(node, can, stats);
    node.next_deadline()
}

/// What a report or a test reads of a node: its counters, safe state, live policy, boot
/// refusal. The emulated board sends it over its line in [`NodeState::to_counters`]' order.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct NodeState {
    /// The node's counters.
    pub stats: NodeStats,
    /// Held in the safe state by the watchdog.
    pub safe: bool,
    /// The live policy.
    pub live: Option<PolicyInfo>,
    /// The bank found at boot was refused.
    pub boot_refused: bool,
}

impl NodeState {
    /// Values in the order of [`NodeState::from_counters`] (the emulated board's `=`
    /// answer): the node's counters, then boot refused, safe, live present, its policy id,
    /// version, length and CRC-32C.
    pub fn to_counters(&self) -> [u32; NodeStats::COUNTERS + 7] {
        let mut v = [0u32; NodeStats::COUNTERS + 7];
        for (d, s) in v.iter_mut().zip(self.stats.to_counters()) {
            *d = s;
        }
        let live = self.live.unwrap_or(PolicyInfo {
            policy_id: 0,
            version: 0,
            length: 0,
            crc32: 0,
        });
        let tail = [
            u32::from(self.boot_refused),
            u32::from(self.safe),
            u32::from(self.live.is_some()),
            live.policy_id,
            live.version,
            live.length,
            live.crc32,
        ];
        for (d, s) in v.iter_mut().skip(NodeStats::COUNTERS).zip(tail) {
            *d = s;
        }
        v
    }

    /// Back from [`NodeState::to_counters`]' order (missing values read 0).
    pub fn from_counters(v: &[u32]) -> NodeState {
        let at = |k: usize| v.get(NodeStats::COUNTERS + k).copied().unwrap_or(0);
        NodeState {
            stats: NodeStats::from_counters(v),
            boot_refused: at(0) != 0,
            safe: at(1) != 0,
            live: (at(2) != 0).then(|| PolicyInfo {
                policy_id: at(3),
                version: at(4),
                length: at(5),
                crc32: at(6),
            }),
        }
    }

    /// The state of `node`.
    pub fn of(node: &Node<'_>) -> NodeState {
        NodeState {
            stats: node.stats(),
            safe: node.is_safe_state(),
            live: node.live_policy(),
            boot_refused: node.boot_refusal().is_some(),
        }
    }
}

/// How often [`run`] calls [`Board::report`], ns.
pub const REPORT_EVERY_NS: u64 = 1_000_000_000;

/// The main loop (never returns): [`service`], the report once a second, then
/// [`Board::wait`] until the next deadline or frame.
pub async fn run<B: Board>(node: &mut Node<'_>, board: &mut B) -> ! {
    let mut stats = BoardStats::default();
    let mut next_report = board.now_ns();
    loop {
        let now = board.now_ns();
        let deadline = service(node, board, now, &mut stats);
        board.after_service(node);
        if now >= next_report {
            next_report = next_report.saturating_add(REPORT_EVERY_NS);
            board.report(node, &stats);
        }
        // Sleep until the next tick (or the next report, in SYNC mode) or a frame.
        let wake = deadline.unwrap_or(next_report).min(next_report);
        board.wait(wake).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::PolicyBank;
    use crate::node::body::{BodyConfig, HexapodConfig};
    use crate::node::NodeConfig;
    use ganglion_protocol::ids;
    use std::boxed::Box;
    use std::collections::VecDeque;
    use std::vec::Vec;

    /// A driver with a transmit queue of `room` frames and scripted arrivals.
    struct Loop {
        rx: VecDeque<Frame>,
        tx: Vec<Frame>,
        room: usize,
    }

    impl CanDriver for Loop {
        fn try_send(&mut self, f: &Frame) -> Result<(), SendError> {
            if self.tx.len() >= self.room {
                return Err(SendError::Full);
            }
            self.tx.push(*f);
            Ok(())
        }
        fn try_recv(&mut self) -> Option<Result<Frame, RecvError>> {
            self.rx.pop_front().map(Ok)
        }
    }

    fn node() -> Node<'static> {
        let a: &'static mut PolicyBank = Box::leak(Box::default());
        let b: &'static mut PolicyBank = Box::leak(Box::default());
        Node::new(
            NodeConfig::new(BodyConfig::Hexapod(HexapodConfig::default())),
            a,
            b,
        )
    }

    #[test]
    fn a_pass_ticks_sends_and_never_waits_for_a_full_queue() {
        let mut n = node();
        let mut can = Loop {
            rx: VecDeque::new(),
            tx: Vec::new(),
            room: 5,
        };
        let mut stats = BoardStats::default();
        let next = service(&mut n, &mut can, 0, &mut stats);
        assert_eq!(next, Some(n.period_ns()));
        assert_eq!(n.stats().ticks, 1);
        // 18 commands and more were produced; 5 fitted, the rest were dropped and counted.
        assert_eq!(stats.tx_frames, 5);
        assert!(stats.tx_dropped >= 13, "{stats:?}");
        assert!(can.tx.iter().all(|f| ids::cmd_module(f.id()).is_some()));
        // Nothing due before the deadline: a pass sends nothing.
        can.tx.clear();
        can.room = 1000;
        let half = n.period_ns() / 2;
        service(&mut n, &mut can, half, &mut stats);
        assert!(can.tx.is_empty());
        assert_eq!(n.stats().ticks, 1);
    }
}
