//! Time from SysTick, counting the processor clock (QEMU's mps2 SYSCLK, 25 MHz), extended to
//! 64 bits in software.
//!
//! Under `qemu-system-arm -icount shift=N` the emulated clock advances 2^N ns per executed
//! instruction, so a count difference measures instructions: at 25 MHz one count is 40 ns,
//! 20 instructions at shift 1. The 24-bit counter wraps every 0.67 s of emulated time; every
//! loop of the image reads it far more often than that.

use cortex_m::peripheral::syst::SystClkSource;
use cortex_m::peripheral::SYST;

/// SysTick's clock on QEMU's mps2 boards (SYSCLK_FRQ in hw/arm/mps2.c).
pub const COUNT_HZ: u64 = 25_000_000;
/// Nanoseconds per count.
pub const NS_PER_COUNT: u64 = 1_000_000_000 / COUNT_HZ;
const MASK: u32 = 0x00FF_FFFF;

/// The free-running clock.
pub struct SysTickClock {
    _syst: SYST,
    last: u32,
    counts: u64,
}

impl SysTickClock {
    /// Start SysTick free-running on the processor clock, from 0.
    pub fn start(mut syst: SYST) -> SysTickClock {
        syst.set_clock_source(SystClkSource::Core);
        syst.set_reload(MASK);
        syst.clear_current();
        syst.enable_counter();
        SysTickClock {
            _syst: syst,
            last: SYST::get_current(),
            counts: 0,
        }
    }

    /// Counts since start.
    pub fn counts(&mut self) -> u64 {
        let now = SYST::get_current();
        // A down-counter: elapsed = last - now, modulo the 24-bit range.
        self.counts += u64::from(self.last.wrapping_sub(now) & MASK);
        self.last = now;
        self.counts
    }

    /// Nanoseconds since start.
    pub fn now_ns(&mut self) -> u64 {
        self.counts() * NS_PER_COUNT
    }
}
