//! The policy slots in flash bank 2: the core's [`slots::Flash`] over the STM32H743's flash
//! registers (RM0433 section 4), with [`slots::H7_BANK_LAYOUT`] (slot A in sectors 0-2 of
//! bank 2, slot B in 3-5; the image runs from bank 1).
//!
//! Why not embassy-stm32's flash driver: its erase waits for the end of the operation, and a
//! 128 KiB sector erase takes about 2 s (RM0433: tERASE128K, typ. 2 s at x64), a hundred
//! control ticks. Here an erase is only started, and [`Flash::busy`] polls it, so the
//! control loop keeps its deadlines while the bank erases: the code runs from bank 1, which
//! reads while bank 2 erases. Programming is by 256-bit flash words, each waited for
//! (about 16 us); the writer asks for 1 KiB (32 words) per pass.
//!
//! The D-cache is on and caches flash reads, so every erase and program ends by
//! invalidating the lines it touched: the slot code reads back through the same addresses.
//!
//! Not handled: a power cut in the middle of programming one flash word can leave bits
//! that fail its ECC, and reading such a word raises a bus fault (RM0433 4.3.9, double ECC
//! error) at the next boot, before the slot code can check the header's CRC. The slots' own
//! power-cut safety (test `a_power_cut_anywhere_in_a_write_leaves_a_whole_policy_or_the_baseline`
//! in `firmware::board::slots`, run with this layout and its write-once words) assumes a cut
//! word reads back as some bytes. See README.md, "Policy slots".

use core::ptr::write_volatile;
use core::sync::atomic::{fence, Ordering};

use cortex_m::peripheral::SCB;
use embassy_stm32::pac;
use ganglion_firmware::board::slots::{self, Flash, FlashError, Layout};

/// Bank 2 of the STM32H743's 2 MiB flash (RM0433 table 7).
const BANK2_BASE: usize = slots::STM32H743_SLOTS_ADDR as usize;
/// Bytes of bank 2 the slots use.
const REGION_LEN: usize = slots::H7_BANK_LAYOUT.region_len();
/// A flash word: the unit of programming (with its ECC).
const WORD: usize = 32;
/// Erase unit.
const SECTOR: usize = slots::H7_BANK_LAYOUT.erase_size;

const _: () = assert!(REGION_LEN <= 1024 * 1024);

fn regs() -> pac::flash::Bank {
    pac::FLASH.bank(1)
}

/// Bank 2 as the slots' flash. Owns the SCB for the D-cache maintenance.
pub struct Bank2 {
    scb: SCB,
    /// The erase in progress (offset, length).
    erasing: Option<(usize, usize)>,
}

impl Bank2 {
    /// Take bank 2 (clears stale error flags).
    pub fn new(scb: SCB) -> Bank2 {
        clear_errors();
        Bank2 { scb, erasing: None }
    }

    fn invalidate(&mut self, off: usize, len: usize) {
        let start = (BANK2_BASE + off) & !(WORD - 1);
        let end = (BANK2_BASE + off + len).div_ceil(WORD) * WORD;
        // SAFETY: flash is read-only to the CPU between programs, so no dirty line of it can
        // exist; dropping its lines only forces fresh reads.
        unsafe { self.scb.invalidate_dcache_by_address(start, end - start) };
    }
}

fn unlock() {
    if regs().cr().read().lock() {
        regs().keyr().write_value(0x4567_0123);
        regs().keyr().write_value(0xCDEF_89AB);
    }
}

fn lock() {
    regs().cr().modify(|w| w.set_lock(true));
}

fn clear_errors() {
    regs().ccr().write(|w| {
        w.set_clr_eop(true);
        w.set_clr_wrperr(true);
        w.set_clr_pgserr(true);
        w.set_clr_strberr(true);
        w.set_clr_incerr(true);
        w.set_clr_operr(true);
        w.set_clr_rdperr(true);
        w.set_clr_rdserr(true);
        w.set_clr_sneccerr(true);
        w.set_clr_dbeccerr(true);
        w.set_clr_crcrderr(true);
    });
}

fn sr_result(sr: pac::flash::regs::Sr) -> Result<(), FlashError> {
    let failed = sr.wrperr()
        || sr.pgserr()
        || sr.strberr()
        || sr.incerr()
        || sr.operr()
        || sr.rdperr()
        || sr.rdserr()
        || sr.dbeccerr();
    if failed {
        Err(FlashError::Device)
    } else {
        Ok(())
    }
}

fn barrier() {
    cortex_m::asm::isb();
    cortex_m::asm::dsb();
    fence(Ordering::SeqCst);
}

/// Wait for the bank to finish the current word (bounded: a word takes microseconds; a
/// bank that never finishes is a device error, not a hung control loop).
fn wait_word() -> Result<(), FlashError> {
    for _ in 0..1_000_000u32 {
        let sr = regs().sr().read();
        if !sr.bsy() && !sr.qw() && !sr.wbne() {
            return sr_result(sr);
        }
    }
    Err(FlashError::Device)
}

impl Flash for Bank2 {
    fn layout(&self) -> Layout {
        slots::H7_BANK_LAYOUT
    }

    fn bytes(&self) -> &[u8] {
        // SAFETY: bank 2 is memory-mapped flash, always readable; the CPU never writes it
        // through this slice (programming goes through `program`, which takes `&mut self`).
        unsafe { core::slice::from_raw_parts(BANK2_BASE as *const u8, REGION_LEN) }
    }

    fn erase(&mut self, off: usize, len: usize) -> Result<(), FlashError> {
        if !off.is_multiple_of(SECTOR) || len != SECTOR || off + len > REGION_LEN {
            return Err(FlashError::Bounds);
        }
        if self.busy()? {
            return Err(FlashError::Device);
        }
        let snb = u8::try_from(off / SECTOR).map_err(|_| FlashError::Bounds)?;
        unlock();
        clear_errors();
        regs().cr().modify(|w| {
            w.set_ser(true);
            w.set_snb(snb);
        });
        regs().cr().modify(|w| w.set_start(true));
        barrier();
        self.erasing = Some((off, len));
        Ok(())
    }

    fn busy(&mut self) -> Result<bool, FlashError> {
        let Some((off, len)) = self.erasing else {
            return Ok(false);
        };
        let sr = regs().sr().read();
        if sr.bsy() || sr.qw() {
            return Ok(true);
        }
        self.erasing = None;
        regs().cr().modify(|w| w.set_ser(false));
        let r = sr_result(sr);
        clear_errors();
        lock();
        self.invalidate(off, len);
        r.map(|()| false)
    }

    fn program(&mut self, off: usize, data: &[u8]) -> Result<(), FlashError> {
        if !off.is_multiple_of(WORD) || off + data.len() > REGION_LEN {
            return Err(FlashError::Bounds);
        }
        if self.busy()? {
            return Err(FlashError::Device);
        }
        unlock();
        clear_errors();
        regs().cr().write(|w| {
            w.set_pg(true);
            w.set_psize(2); // 32-bit writes into the word buffer
        });
        barrier();
        let mut r = Ok(());
        for (k, chunk) in data.chunks(WORD).enumerate() {
            // A short tail is padded with the erased value: those bits stay 1.
            let mut word = [0xFFu8; WORD];
            if let Some(d) = word.get_mut(..chunk.len()) {
                d.copy_from_slice(chunk);
            }
            let addr = BANK2_BASE + off + k * WORD;
            for (i, b) in word.chunks_exact(4).enumerate() {
                let v = match b {
                    &[a, b, c, d] => u32::from_le_bytes([a, b, c, d]),
                    _ => u32::MAX,
                };
                // SAFETY: `addr` is inside bank 2's slot region (checked above) and aligned to
                // a flash word; with PG set the write goes to the word buffer.
                unsafe { write_volatile((addr + 4 * i) as *mut u32, v) };
            }
            barrier();
            r = wait_word();
            if r.is_err() {
                break;
            }
        }
        regs().cr().write(|w| w.set_pg(false));
        clear_errors();
        lock();
        self.invalidate(off, data.len());
        r
    }
}
