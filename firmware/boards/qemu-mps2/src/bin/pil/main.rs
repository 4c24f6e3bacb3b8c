//! The controller image for processor-in-the-loop runs: Ganglion's node on an emulated
//! Cortex-M7 (QEMU mps2-an500), talking SLCAN on UART0 (`ganglion pil` bridges it to a bus).
//!
//! ```text
//!   PSRAM 0x6000_0000: boot block (firmware::board::boot) ─> node settings, policy slot
//!   UART0 ── SLCAN lines ── port::SlcanPort (CanDriver)
//!   SysTick ── clock::SysTickClock (Clock)
//!   timer mode:    firmware::board::run (the STM32 image's main loop), real time
//!   lockstep mode: the host's `>T` / frames / `!` lines drive the same node calls as the
//!                  rig's soft controller, each poll's cost measured in SysTick counts
//! ```
//!
//! The boot block is what `ganglion pil` writes with QEMU's `-device loader` (the bytes a
//! flash sector would hold). Without one the image boots the hexapod in baseline mode on its
//! own timer. The policy slots (A/B, trial and confirm: `firmware::board::slots`) pick what
//! boots; a policy goes live only if it loads (parse, CRC) and fits the robot, otherwise the
//! node runs the baseline gait and reports it on the bus. Each policy that goes live is
//! written to the other slot, a sector per pass, and a trial slot is confirmed after
//! `slots::CONFIRM_TICKS` good ticks.
//! Semihosting prints the boot line and, when the host closes the line (`C`), the counters.
#![no_std]
#![no_main]

mod clock;
mod eth;
mod port;
mod uart;

use core::mem::MaybeUninit;

use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use ganglion_firmware::board::boot::BootConfig;
use ganglion_firmware::board::slots::{self, Keeper, RamFlash};
use ganglion_firmware::board::{self, Board, BoardStats, CanDriver, Clock, NodeState, RecvError};
use ganglion_firmware::nn::PolicyBank;
use ganglion_firmware::node::{Node, TickSource};
use ganglion_protocol::msg::Mode;
use ganglion_protocol::robot::RobotKind;
use ganglion_protocol::slcan::Line;

use clock::SysTickClock;
use port::{Link, SlcanPort, Which};

/// The boot block: the start of the AN500's 16 MiB PSRAM.
const BOOT_BLOCK: usize = 0x6000_0000;
/// Bytes of the boot block: the config sector and the two policy slots. The PSRAM is the
/// board's flash (NOR rules kept by `RamFlash`); `ganglion pil` can back it with a file, so
/// what the image writes survives a power cut and a reboot.
const BOOT_BLOCK_LEN: usize = slots::REGION_LEN;

static mut BANK_A: MaybeUninit<PolicyBank> = MaybeUninit::uninit();
static mut BANK_B: MaybeUninit<PolicyBank> = MaybeUninit::uninit();
static mut NODE: MaybeUninit<Node<'static>> = MaybeUninit::uninit();

/// Write an empty bank in place (`inline(never)`: no 256 KiB temporary on the stack).
#[inline(never)]
fn init_bank(slot: &'static mut MaybeUninit<PolicyBank>) -> &'static mut PolicyBank {
    slot.write(PolicyBank::new())
}

/// The board for [`board::run`]: the SLCAN port, SysTick, the flash slots.
struct Mps2 {
    port: SlcanPort,
    clock: SysTickClock,
    flash: RamFlash<'static>,
    keeper: Keeper,
    /// The tick of the last counters line sent.
    counted_tick: u32,
}

impl CanDriver for Mps2 {
    fn try_send(&mut self, f: &ganglion_protocol::frame::Frame) -> Result<(), board::SendError> {
        self.port.try_send(f)
    }
    fn try_recv(&mut self) -> Option<Result<ganglion_protocol::frame::Frame, RecvError>> {
        self.port.try_recv()
    }
}

impl Clock for Mps2 {
    fn now_ns(&mut self) -> u64 {
        self.clock.now_ns()
    }
}

impl Board for Mps2 {
    fn after_service(&mut self, node: &Node<'_>) {
        self.keeper.after_pass(&mut self.flash, node);
        // The counters, once the host asked (`?`): at once, then after every tick.
        let ticks = node.stats().ticks;
        if self.port.counters_due || (self.port.counters_wanted && ticks != self.counted_tick) {
            self.port.counters_due = false;
            self.counted_tick = ticks;
            self.port.send_counters(&NodeState::of(node).to_counters());
        }
    }

    async fn wait(&mut self, deadline_ns: u64) {
        // Polled: return at the deadline or as soon as a byte is in (the loop decodes it).
        // An idle WFI would need the UART's and a timer's interrupt vectors; polling keeps
        // the image free of them, at the cost of a host core while it runs.
        while self.clock.now_ns() < deadline_ns {
            self.port.pump();
            if self.port.has_input() {
                return;
            }
            // A yield of the emulated CPU under QEMU (see port::SlcanPort::next_line).
            cortex_m::asm::wfe();
        }
    }
}

fn robot_name(r: RobotKind) -> &'static str {
    match r {
        RobotKind::Hexapod => "hexapod",
        RobotKind::Snake => "snake",
    }
}

/// The host's lockstep: `>T` sets the time, frames go to the node at that time, `!` polls
/// and answers with the node's frames and `!counts ticks deadline`; `?` answers the node's
/// counters; `C` ends the run.
fn lockstep(
    node: &mut Node<'_>,
    port: &mut SlcanPort,
    clock: &mut SysTickClock,
    flash: &mut RamFlash<'_>,
    keeper: &mut Keeper,
) -> BoardStats {
    let mut stats = BoardStats::default();
    let mut now = 0u64;
    loop {
        match port.next_line() {
            Ok(Line::Time(t)) => now = t,
            Ok(Line::Frame { frame, .. }) => {
                stats.rx_frames = stats.rx_frames.wrapping_add(1);
                node.on_frame(now, &frame);
            }
            Ok(Line::Poll) => {
                let c0 = clock.counts();
                node.poll(now);
                let c1 = clock.counts();
                board::flush(node, port, &mut stats);
                let counts = u32::try_from(c1 - c0).unwrap_or(u32::MAX);
                // The flash housekeeping after the poll, as board::run does after a pass (one
                // sector of a slot write at most), outside the measured counts.
                keeper.after_pass(flash, node);
                port.send_polled(counts, node.stats().ticks, node.next_deadline());
                port.drain();
            }
            Ok(Line::CountersPlease) => {
                port.send_counters(&NodeState::of(node).to_counters());
                port.drain();
            }
            Ok(Line::Command(c)) if c.letter() == b'C' => {
                port.drain();
                return stats;
            }
            Ok(_) => {}
            Err(RecvError) => stats.rx_errors = stats.rx_errors.wrapping_add(1),
        }
    }
}

#[entry]
fn main() -> ! {
    let Some(cp) = cortex_m::Peripherals::take() else {
        exit(debug::EXIT_FAILURE)
    };
    let mut clock = SysTickClock::start(cp.SYST);
    // First, so the host (waiting for the controller's hello) is not held up by the boot.
    let eth = eth::Eth::init();
    // SAFETY: the boot block is plain RAM of the board's memory map (PSRAM), written by the
    // loader before reset; this is the only reference ever made to it.
    let region: &'static mut [u8] =
        unsafe { core::slice::from_raw_parts_mut(BOOT_BLOCK as *mut u8, BOOT_BLOCK_LEN) };
    let (cfg, cfg_note) = match BootConfig::decode(region) {
        Ok(c) => (c, None),
        Err(e) => {
            let mut c = BootConfig::from_node_config(
                &ganglion_firmware::node::NodeConfig::new(
                    ganglion_firmware::node::body::BodyConfig::Hexapod(Default::default()),
                ),
                false,
            );
            c.mode = Mode::Baseline;
            (c, Some(e))
        }
    };
    // SAFETY: `main` runs once; these are the only references ever made to the statics.
    let (a, b, node_slot) = unsafe {
        let (a, b, n) = (&raw mut BANK_A, &raw mut BANK_B, &raw mut NODE);
        (&mut *a, &mut *b, &mut *n)
    };
    let (bank_a, bank_b) = (init_bank(a), init_bank(b));
    let cfg_ok = cfg_note.is_none();
    let mut flash = RamFlash::new(region);
    // No boot block: nothing in the slots is this board's; boot the defaults.
    let slots::Boot { booted, refusal } = if cfg_ok {
        slots::boot_into(&mut flash, bank_a)
    } else {
        slots::Boot {
            booted: None,
            refusal: None,
        }
    };
    let node = node_slot.write(Node::new(cfg.node_config(), bank_a, bank_b));
    if let Some(code) = refusal {
        node.refuse_boot_bank(code);
    }
    let mut keeper = Keeper::new(booted.filter(|_| node.live_policy().is_some()));
    hprintln!(
        "ganglion pil: {} node {} {} {}; policy {}{}",
        robot_name(cfg.robot),
        cfg.node,
        match cfg.tick {
            TickSource::Timer => "timer ticks",
            TickSource::Sync => "SYNC ticks",
        },
        if cfg.lockstep {
            "lockstep"
        } else {
            "real time"
        },
        match (node.live_policy(), node.boot_refusal(), booted) {
            (Some(_), _, Some(s)) if s.on_trial() =>
                if s.index == 0 {
                    "live (slot A, on trial)"
                } else {
                    "live (slot B, on trial)"
                },
            (Some(_), _, Some(s)) =>
                if s.index == 0 {
                    "live (slot A)"
                } else {
                    "live (slot B)"
                },
            (Some(_), _, None) => "live",
            (None, Some(_), _) => "refused (baseline gait)",
            (None, None, _) => "none (baseline gait)",
        },
        if cfg_note.is_some() {
            "; no boot block: defaults"
        } else {
            ""
        }
    );
    let link = Link::new(uart::Uart::uart0(), eth);
    if cfg.lockstep {
        let mut port = SlcanPort::new(link, true);
        let stats = lockstep(node, &mut port, &mut clock, &mut flash, &mut keeper);
        let s = node.stats();
        hprintln!(
            "ganglion pil: done: ticks {} overruns {} trips {} swaps {} | slot writes {} confirms {} flash errors {} | rx {} err {} bad lines {} tx {} dropped {} | link {}",
            s.ticks,
            s.overruns,
            s.trips,
            s.swaps,
            keeper.writes,
            keeper.confirms,
            keeper.errors,
            stats.rx_frames,
            stats.rx_errors,
            port.bad_lines,
            stats.tx_frames,
            stats.tx_dropped,
            LinkNote(port.link())
        );
        exit(debug::EXIT_SUCCESS)
    }
    let mut board = Mps2 {
        port: SlcanPort::new(link, false),
        clock,
        flash,
        keeper,
        counted_tick: 0,
    };
    embassy_futures::block_on(board::run(node, &mut board))
}

/// The link the host used, for the closing line (with Ethernet's losses).
struct LinkNote<'a>(&'a Link);

impl core::fmt::Display for LinkNote<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match (self.0.on(), self.0.eth()) {
            (Some(Which::Eth), Some(e)) => write!(
                f,
                "ethernet: frames in lost {} foreign {}, frames out {}",
                e.rx_seq.lost, e.rx_foreign, e.tx_frames
            ),
            (Some(Which::Eth), None) => write!(f, "ethernet"),
            (Some(Which::Uart), _) => write!(f, "uart"),
            (None, _) => write!(f, "none"),
        }
    }
}

/// End the run with `status` (QEMU exits through semihosting).
fn exit(status: debug::ExitStatus) -> ! {
    debug::exit(status);
    loop {
        cortex_m::asm::nop();
    }
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    exit(debug::EXIT_FAILURE)
}
