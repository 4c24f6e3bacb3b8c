//! Two policy slots in flash, A and B, with trial and confirm (the manner of embassy-boot):
//! a policy that went live is written to the slot not holding the running one, booted on
//! trial after a reset, confirmed after enough good ticks, and reverted if a trial boot
//! never confirmed. Power-fail safe: a cut at any point of a write leaves either the old
//! policy, the new one, or (with nothing confirmed before) the baseline gait, never a mix.
//!
//! ```text
//!   slot k at layout.slots_offset + k * layout.stride() (in the flash region):
//!     +0x000  header: "GNGLSLOT", seq, len, CRC-32C of the blob, CRC-32 of the 20 bytes
//!     +0x100  trial marker      (erased = 0xFFFFFFFF; written = MARK)
//!     +0x200  confirmed marker
//!     +0x300  rejected marker
//!     +0x1000 the blob (up to MAX_BLOB_LEN)
//! ```
//!
//! The [`Layout`] comes from the flash: [`RAM_LAYOUT`] (4 KiB erase units: the emulated
//! board's PSRAM, after its 4 KiB config block) or [`H7_BANK_LAYOUT`] (an STM32H7 flash bank:
//! 128 KiB sectors, 32-byte flash words that ECC lets be programmed once per erase). The
//! header, the three markers and each programming step start on their own 32-byte word and
//! no word is programmed twice between erases, so both kinds of flash keep the rules.
//!
//! Why it is safe, on NOR flash (erase sets bytes to 0xFF, programming only clears bits):
//! a write erases the target slot's header sector first (the slot is then invalid), erases
//! and programs the blob, and programs the header last. A header that did not finish fails
//! its own CRC; a blob that did not finish fails the header's CRC-32C. Boot takes the valid
//! slot with the highest sequence number that is not rejected: the new one only once its
//! header is complete, and its header vouches for every byte. The markers are single words:
//! a cut while programming one leaves it either erased or not (any non-erased value counts),
//! and each is written once per slot life.
//!
//! Boot ([`choose`]): a confirmed newest slot boots; an unconfirmed one boots on trial (the
//! trial marker is written first); one whose trial marker is already set (its trial boot
//! never confirmed: a crash, a reset, a watchdog) is rejected and the next one boots.
//! [`confirm`] marks the running slot once it has run [`CONFIRM_TICKS`] good ticks.

use crate::nn::{PolicyBank, MAX_BLOB_LEN};
use ganglion_protocol::crc::{crc32, transfer_crc};
use ganglion_protocol::msg::ErrorCode;

/// Bytes from a slot's header to its blob (the header page: header and markers).
pub const SECTOR: usize = 4096;

/// Where the slots sit in a flash region and how the flash is erased and programmed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    /// Offset of slot A in the region.
    pub slots_offset: usize,
    /// Erase unit, bytes (a power of two, at least [`SECTOR`]); slots start on one.
    pub erase_size: usize,
    /// Bytes programmed per [`SlotWriter::step`] (a multiple of 32): bounds the time one
    /// step holds the control loop on flash that stalls while it programs.
    pub program_step: usize,
}

impl Layout {
    /// Bytes from one slot to the next: the header page and the largest blob, rounded up to
    /// whole erase units.
    pub const fn stride(&self) -> usize {
        (SECTOR + MAX_BLOB_LEN).div_ceil(self.erase_size) * self.erase_size
    }

    /// Bytes of the region the slots need (from its start: the offset, then A and B).
    pub const fn region_len(&self) -> usize {
        self.slots_offset + 2 * self.stride()
    }

    /// Offset of slot `slot` (0 = A, 1 = B).
    pub const fn base(&self, slot: usize) -> usize {
        self.slots_offset + slot * self.stride()
    }
}

/// The emulated board's boot block (PSRAM kept by NOR rules): a 4 KiB config block, then the
/// slots in 4 KiB erase units.
pub const RAM_LAYOUT: Layout = Layout {
    slots_offset: 0x1000,
    erase_size: SECTOR,
    program_step: SECTOR,
};

/// One 1 MiB bank of STM32H7 flash given to the slots (RM0433 4.3: 8 sectors of 128 KiB,
/// 256-bit flash words, read-while-write from the other bank): slot A in sectors 0-2, B in
/// 3-5. A sector erase takes about 2 s, so the board's driver starts it and reports busy
/// ([`Flash::busy`]) instead of holding the loop; 1 KiB steps program in about 0.5 ms.
pub const H7_BANK_LAYOUT: Layout = Layout {
    slots_offset: 0,
    erase_size: 128 * 1024,
    program_step: 1024,
};

/// Where the STM32H743 image keeps its slots in [`H7_BANK_LAYOUT`]: flash bank 2 (RM0433
/// table 7), while the image itself runs from bank 1 (`firmware/boards/stm32h743/memory.x`).
/// `ganglion flash --policy` writes [`flashed_slots_in`] there.
pub const STM32H743_SLOTS_ADDR: u32 = 0x0810_0000;

/// Offset of slot A in the emulated board's boot block ([`RAM_LAYOUT`]).
pub const SLOTS_OFFSET: usize = RAM_LAYOUT.slots_offset;
/// Bytes from one slot to the next in [`RAM_LAYOUT`].
pub const SLOT_STRIDE: usize = RAM_LAYOUT.stride();
/// Bytes of the emulated board's boot block (the config block, then A and B).
pub const REGION_LEN: usize = RAM_LAYOUT.region_len();
/// Good ticks (no watchdog trip, no policy error) before a trial slot is confirmed.
pub const CONFIRM_TICKS: u32 = 250;

const MAGIC: &[u8; 8] = b"GNGLSLOT";
const HEADER_LEN: usize = 24;
const TRIAL_AT: usize = 0x100;
const CONFIRMED_AT: usize = 0x200;
const REJECTED_AT: usize = 0x300;
/// What a written marker holds (any value other than erased counts as written).
const MARK: u32 = 0x4B52_414D; // "MARK"
const ERASED: u32 = 0xFFFF_FFFF;

/// A flash failure (the driver's, or an operation outside the region).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FlashError {
    /// Outside the region or not sector-aligned.
    Bounds,
    /// The device refused or failed the operation.
    Device,
}

impl core::fmt::Display for FlashError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            FlashError::Bounds => "flash operation outside the region or unaligned",
            FlashError::Device => "flash device error",
        })
    }
}

impl core::error::Error for FlashError {}

/// Memory-mapped NOR flash holding the slots: read as bytes, erased by unit (to 0xFF),
/// programmed by clearing bits.
///
/// The slot code calls `program` only at offsets that are multiples of 32 and never twice on
/// one 32-byte word between erases; a driver whose flash words are 32 bytes pads a short
/// tail with 0xFF.
pub trait Flash {
    /// Where the slots are and how this flash is erased and programmed.
    fn layout(&self) -> Layout;
    /// The whole region.
    fn bytes(&self) -> &[u8];
    /// Erase `len` bytes at `off` (both multiples of the layout's erase size). A driver may
    /// only start the erase and report it through [`Flash::busy`].
    fn erase(&mut self, off: usize, len: usize) -> Result<(), FlashError>;
    /// Program `data` at `off` (NOR: each byte becomes `old & new`). Only called when
    /// [`Flash::busy`] is false.
    fn program(&mut self, off: usize, data: &[u8]) -> Result<(), FlashError>;
    /// Is an operation the driver started still running? An error is the failure of the
    /// operation that just ended. Flash whose operations finish before they return: never.
    fn busy(&mut self) -> Result<bool, FlashError> {
        Ok(false)
    }
}

/// Flash in RAM with NOR semantics: the emulated board's PSRAM, and the tests' (and the
/// host's image of what a flasher writes, in any layout).
pub struct RamFlash<'a> {
    mem: &'a mut [u8],
    layout: Layout,
}

impl<'a> RamFlash<'a> {
    /// `mem` as flash in [`RAM_LAYOUT`].
    pub fn new(mem: &'a mut [u8]) -> RamFlash<'a> {
        RamFlash::with_layout(mem, RAM_LAYOUT)
    }

    /// `mem` as flash in `layout` (its erase unit enforced).
    pub fn with_layout(mem: &'a mut [u8], layout: Layout) -> RamFlash<'a> {
        RamFlash { mem, layout }
    }
}

impl Flash for RamFlash<'_> {
    fn layout(&self) -> Layout {
        self.layout
    }
    fn bytes(&self) -> &[u8] {
        self.mem
    }
    fn erase(&mut self, off: usize, len: usize) -> Result<(), FlashError> {
        let e = self.layout.erase_size;
        if !off.is_multiple_of(e) || !len.is_multiple_of(e) {
            return Err(FlashError::Bounds);
        }
        let dst = self.mem.get_mut(off..off + len).ok_or(FlashError::Bounds)?;
        dst.fill(0xFF);
        Ok(())
    }
    fn program(&mut self, off: usize, data: &[u8]) -> Result<(), FlashError> {
        let dst = self
            .mem
            .get_mut(off..off + data.len())
            .ok_or(FlashError::Bounds)?;
        for (d, &s) in dst.iter_mut().zip(data) {
            *d &= s;
        }
        Ok(())
    }
}

fn word(b: &[u8], at: usize) -> u32 {
    match b.get(at..at + 4) {
        Some(&[a, b, c, d]) => u32::from_le_bytes([a, b, c, d]),
        _ => ERASED,
    }
}

fn base(flash: &impl Flash, slot: usize) -> usize {
    flash.layout().base(slot)
}

/// What a valid slot holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SlotInfo {
    /// Which slot (0 = A, 1 = B).
    pub index: usize,
    /// Sequence number (higher = newer).
    pub seq: u32,
    /// Blob length.
    pub len: usize,
    /// CRC-32C of the blob (the policy's identity on the link).
    pub crc: u32,
    /// Booted on trial at least once.
    pub trial: bool,
    /// Confirmed.
    pub confirmed: bool,
    /// Rejected (a trial that never confirmed).
    pub rejected: bool,
}

/// What a slot's header says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SlotRead {
    /// Erased (or a write that had not reached its header yet).
    Empty,
    /// Something is there but it does not check out: a damaged or half-programmed header, or
    /// a blob that does not match its header's CRC-32C.
    Damaged,
    /// A whole policy.
    Valid(SlotInfo),
}

/// Slot `index`, checked.
pub fn check_slot(flash: &impl Flash, index: usize) -> SlotRead {
    let b = flash.bytes();
    let at = base(flash, index);
    let Some(h) = b.get(at..at + HEADER_LEN) else {
        return SlotRead::Empty;
    };
    if h.iter().all(|&x| x == 0xFF) {
        return SlotRead::Empty;
    }
    if h.get(..8) != Some(MAGIC.as_slice()) || crc32(h.get(..20).unwrap_or(&[])) != word(h, 20) {
        return SlotRead::Damaged;
    }
    let (seq, len, crc) = (word(h, 8), word(h, 12) as usize, word(h, 16));
    let blob = match b.get(at + SECTOR..at + SECTOR + len) {
        Some(blob) if len <= MAX_BLOB_LEN => blob,
        _ => return SlotRead::Damaged,
    };
    if transfer_crc(blob) != crc {
        return SlotRead::Damaged;
    }
    SlotRead::Valid(SlotInfo {
        index,
        seq,
        len,
        crc,
        trial: word(b, at + TRIAL_AT) != ERASED,
        confirmed: word(b, at + CONFIRMED_AT) != ERASED,
        rejected: word(b, at + REJECTED_AT) != ERASED,
    })
}

impl SlotInfo {
    /// Booted on trial and not confirmed yet.
    pub fn on_trial(&self) -> bool {
        self.trial && !self.confirmed
    }
}

/// Slot `index` if it holds a whole policy.
pub fn read_slot(flash: &impl Flash, index: usize) -> Option<SlotInfo> {
    match check_slot(flash, index) {
        SlotRead::Valid(s) => Some(s),
        _ => None,
    }
}

/// The blob of a valid slot.
pub fn blob<'f>(flash: &'f impl Flash, slot: &SlotInfo) -> &'f [u8] {
    let at = base(flash, slot.index) + SECTOR;
    flash.bytes().get(at..at + slot.len).unwrap_or(&[])
}

/// What [`choose`] decided.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BootChoice {
    /// Boot this slot (on trial if it is not confirmed yet).
    Slot(SlotInfo),
    /// No slot to boot: the baseline gait.
    Baseline {
        /// A trial slot was rejected on this boot.
        rejected: bool,
        /// A slot holds something that does not check out (the board reports it).
        damaged: bool,
    },
}

fn mark(flash: &mut impl Flash, at: usize) -> Result<(), FlashError> {
    flash.program(at, &MARK.to_le_bytes())
}

/// Pick the slot to boot (see the module docs), writing the trial or rejected marker it
/// decides on.
pub fn choose(flash: &mut impl Flash) -> Result<BootChoice, FlashError> {
    let mut rejected = false;
    loop {
        let best = (0..2)
            .filter_map(|k| read_slot(flash, k))
            .filter(|s| !s.rejected)
            .max_by_key(|s| s.seq);
        let Some(s) = best else {
            let damaged = (0..2).any(|k| check_slot(flash, k) == SlotRead::Damaged);
            return Ok(BootChoice::Baseline { rejected, damaged });
        };
        if s.confirmed {
            return Ok(BootChoice::Slot(s));
        }
        if s.trial {
            // Its trial boot never confirmed: give it up and fall back.
            let at = base(flash, s.index) + REJECTED_AT;
            mark(flash, at)?;
            rejected = true;
            continue;
        }
        let at = base(flash, s.index) + TRIAL_AT;
        mark(flash, at)?;
        return Ok(BootChoice::Slot(SlotInfo { trial: true, ..s }));
    }
}

/// What a board booted from its slots ([`boot_into`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Boot {
    /// The slot whose policy is in the bank (on trial if not confirmed yet).
    pub booted: Option<SlotInfo>,
    /// Why nothing booted although something was there, as the node reports it
    /// ([`crate::node::Node::refuse_boot_bank`]): a damaged slot or one that did not load
    /// (`CrcMismatch`), a trial given up with nothing older left (`Other(2)`), the flash
    /// failing (`Other(3)`).
    pub refusal: Option<ErrorCode>,
}

/// Boot from the slots: [`choose`], then load the chosen blob into `bank` (parse, CRC).
/// Both boards run this before building the node; the node then checks that the policy fits
/// the robot.
pub fn boot_into(flash: &mut impl Flash, bank: &mut PolicyBank) -> Boot {
    let (booted, refusal) = match choose(flash) {
        Ok(BootChoice::Slot(s)) => match bank.load_from(blob(flash, &s)) {
            Ok(_) => (Some(s), None),
            Err(_) => (None, Some(ErrorCode::CrcMismatch)),
        },
        Ok(BootChoice::Baseline { damaged: true, .. }) => (None, Some(ErrorCode::CrcMismatch)),
        Ok(BootChoice::Baseline { rejected: true, .. }) => (None, Some(ErrorCode::Other(2))),
        Ok(BootChoice::Baseline { .. }) => (None, None),
        Err(_) => (None, Some(ErrorCode::Other(3))),
    };
    Boot { booted, refusal }
}

/// Confirm `slot` (it ran [`CONFIRM_TICKS`] good ticks).
pub fn confirm(flash: &mut impl Flash, slot: &SlotInfo) -> Result<(), FlashError> {
    let at = base(flash, slot.index) + CONFIRMED_AT;
    mark(flash, at)
}

/// Writes a policy into the slot that does not hold `keep` (the running one), in steps of at
/// most one erase unit or one program step, so a control loop can spread it over many
/// passes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SlotWriter {
    slot: usize,
    seq: u32,
    len: usize,
    crc: u32,
    /// 0: erase the header's erase unit, 1: erase the blob's other units, 2: program the
    /// blob, 3: program the header, 4: done.
    stage: u8,
    at: usize,
    /// Written with the confirmed marker (a flasher's image, not a trial).
    confirmed: bool,
}

impl SlotWriter {
    /// A write of `blob` (at most [`MAX_BLOB_LEN`]) into the slot other than the newest valid
    /// non-rejected one, with the next sequence number.
    pub fn new(flash: &impl Flash, blob: &[u8]) -> Option<SlotWriter> {
        let newest = (0..2)
            .filter_map(|k| read_slot(flash, k))
            .filter(|s| !s.rejected)
            .max_by_key(|s| s.seq);
        SlotWriter::keeping(flash, blob, newest.map(|s| s.index))
    }

    /// A write of `blob` that leaves slot `keep` (the one the board booted from) alone.
    pub fn keeping(flash: &impl Flash, blob: &[u8], keep: Option<usize>) -> Option<SlotWriter> {
        if blob.len() > MAX_BLOB_LEN {
            return None;
        }
        let slots = [read_slot(flash, 0), read_slot(flash, 1)];
        let target = keep.map_or(0, |k| 1 - k.min(1));
        let seq = slots
            .iter()
            .flatten()
            .map(|s| s.seq)
            .max()
            .unwrap_or(0)
            .wrapping_add(1);
        Some(SlotWriter {
            slot: target,
            seq,
            len: blob.len(),
            crc: transfer_crc(blob),
            stage: 0,
            at: 0,
            confirmed: false,
        })
    }

    /// The target slot.
    pub fn slot(&self) -> usize {
        self.slot
    }

    /// Is the write complete?
    pub fn is_done(&self) -> bool {
        self.stage >= 4
    }

    /// One step (at most one erase unit erased or one program step programmed); `blob` must
    /// be the bytes given to [`SlotWriter::new`]. Returns true when done. While the flash
    /// reports itself busy (an erase it started) a step does nothing.
    pub fn step(&mut self, flash: &mut impl Flash, blob: &[u8]) -> Result<bool, FlashError> {
        if flash.busy()? {
            return Ok(false);
        }
        let layout = flash.layout();
        let b = layout.base(self.slot);
        let e = layout.erase_size;
        match self.stage {
            0 => {
                // The unit holding the header first: from here on the slot is invalid.
                flash.erase(b, e)?;
                self.stage = 1;
                self.at = 1;
            }
            1 => {
                // The other units the header page and the blob reach into.
                if self.at * e < SECTOR + self.len {
                    flash.erase(b + self.at * e, e)?;
                    self.at += 1;
                } else {
                    self.stage = 2;
                    self.at = 0;
                }
            }
            2 => {
                if self.at < self.len {
                    let n = layout.program_step.min(self.len - self.at);
                    let chunk = blob.get(self.at..self.at + n).ok_or(FlashError::Bounds)?;
                    flash.program(b + SECTOR + self.at, chunk)?;
                    self.at += n;
                } else {
                    self.stage = 3;
                }
            }
            3 => {
                let mut h = [0u8; HEADER_LEN];
                let fields: [&[u8]; 4] = [
                    MAGIC,
                    &self.seq.to_le_bytes(),
                    &(self.len as u32).to_le_bytes(),
                    &self.crc.to_le_bytes(),
                ];
                let mut at = 0;
                for f in fields {
                    if let Some(d) = h.get_mut(at..at + f.len()) {
                        d.copy_from_slice(f);
                    }
                    at += f.len();
                }
                let c = crc32(h.get(..20).unwrap_or(&[]));
                if let Some(d) = h.get_mut(20..24) {
                    d.copy_from_slice(&c.to_le_bytes());
                }
                flash.program(b, &h)?;
                if self.confirmed {
                    mark(flash, b + CONFIRMED_AT)?;
                }
                self.stage = 4;
            }
            _ => {}
        }
        Ok(self.is_done())
    }

    /// Run every step (waiting out a busy flash).
    pub fn finish(&mut self, flash: &mut impl Flash, blob: &[u8]) -> Result<(), FlashError> {
        while !self.step(flash, blob)? {}
        Ok(())
    }

    /// Mark the write confirmed when its header is written (what a flasher's image is: it
    /// boots without a trial).
    pub fn confirmed(mut self) -> SlotWriter {
        self.confirmed = true;
        self
    }
}

/// What a board runs after every pass of its loop ([`crate::board::Board::after_service`]):
/// each policy that goes live is written to the slot the board did not boot from, one
/// sector per pass, and a slot booted on trial is confirmed once the node has run
/// [`CONFIRM_TICKS`] ticks on it with no watchdog trip and no policy error.
#[derive(Clone, Debug)]
pub struct Keeper {
    booted: Option<SlotInfo>,
    swaps: u32,
    writer: Option<(SlotWriter, u32)>,
    /// Slot writes finished.
    pub writes: u32,
    /// Trial slots confirmed.
    pub confirms: u32,
    /// Flash operations that failed (the write is dropped; the slots stay consistent).
    pub errors: u32,
}

impl Keeper {
    /// After booting `booted` (`None`: the baseline gait).
    pub fn new(booted: Option<SlotInfo>) -> Keeper {
        Keeper {
            booted,
            swaps: 0,
            writer: None,
            writes: 0,
            confirms: 0,
            errors: 0,
        }
    }

    /// Is a slot write under way?
    pub fn writing(&self) -> bool {
        self.writer.is_some()
    }

    /// One pass (see the type's docs).
    pub fn after_pass(&mut self, flash: &mut impl Flash, node: &crate::node::Node<'_>) {
        let st = node.stats();
        // Poll the flash once per pass. A driver reports the end of an operation it started,
        // and its failure, once, to whoever asks first: a failed erase drops the write here
        // (the target slot stays invalid, the others untouched) instead of being lost.
        let idle = match flash.busy() {
            Ok(busy) => !busy,
            Err(_) => {
                self.errors += 1;
                self.writer = None;
                true
            }
        };
        // Confirm the trial slot while it is the one running (once the flash is idle: a bank
        // that is erasing cannot program).
        if let Some(b) = self.booted.filter(|b| b.on_trial() && idle) {
            let running = node.live_policy().is_some_and(|p| p.crc32 == b.crc);
            if running && st.ticks >= CONFIRM_TICKS && st.trips == 0 && st.policy_errors == 0 {
                match confirm(flash, &b) {
                    Ok(()) => {
                        self.confirms += 1;
                        self.booted = Some(SlotInfo {
                            trial: false,
                            confirmed: true,
                            ..b
                        });
                    }
                    Err(_) => self.errors += 1,
                }
            }
        }
        // A new live policy: write it (again from the start if it changed mid-write).
        if st.swaps != self.swaps {
            self.swaps = st.swaps;
            self.writer = node.live_policy().and_then(|p| {
                let blob = node.live_blob()?;
                let keep = self.booted.map(|b| b.index);
                SlotWriter::keeping(flash, blob, keep).map(|w| (w, p.crc32))
            });
        }
        if let Some((w, crc)) = self.writer.as_mut() {
            let still = node.live_policy().is_some_and(|p| p.crc32 == *crc);
            let done = match node.live_blob() {
                Some(blob) if still => w.step(flash, blob),
                _ => Err(FlashError::Device),
            };
            match done {
                Ok(false) => {}
                Ok(true) => {
                    self.writes += 1;
                    self.writer = None;
                }
                Err(_) => {
                    self.errors += 1;
                    self.writer = None;
                }
            }
        }
    }
}

/// An erased boot block with `blob` written into slot A and confirmed: what a flasher writes
/// (`ganglion pil --policy`, later `ganglion flash`).
#[cfg(feature = "std")]
pub fn flashed_slots(blob: Option<&[u8]>) -> Vec<u8> {
    flashed_slots_in(RAM_LAYOUT, blob)
}

/// [`flashed_slots`] in `layout` (`ganglion flash` for the STM32H743: [`H7_BANK_LAYOUT`]).
#[cfg(feature = "std")]
pub fn flashed_slots_in(layout: Layout, blob: Option<&[u8]>) -> Vec<u8> {
    let mut mem = vec![0xFFu8; layout.region_len()];
    if let Some(blob) = blob {
        let mut flash = RamFlash::with_layout(&mut mem, layout);
        if let Some(mut w) = SlotWriter::new(&flash, blob).map(SlotWriter::confirmed) {
            let _ = w.finish(&mut flash, blob);
        }
    }
    mem
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec::Vec;

    /// The rules of STM32H7 flash on top of [`RamFlash`]: programs start on a 32-byte word
    /// and no word is programmed twice between erases (its ECC would be wrong).
    struct Strict<'a> {
        inner: RamFlash<'a>,
        programmed: Vec<bool>,
    }

    impl<'a> Strict<'a> {
        fn new(mem: &'a mut [u8], layout: Layout) -> Strict<'a> {
            let words = mem.len().div_ceil(32);
            Strict {
                inner: RamFlash::with_layout(mem, layout),
                programmed: std::vec![false; words],
            }
        }
    }

    impl Flash for Strict<'_> {
        fn layout(&self) -> Layout {
            self.inner.layout()
        }
        fn bytes(&self) -> &[u8] {
            self.inner.bytes()
        }
        fn erase(&mut self, off: usize, len: usize) -> Result<(), FlashError> {
            self.inner.erase(off, len)?;
            self.programmed[off / 32..(off + len) / 32].fill(false);
            Ok(())
        }
        fn program(&mut self, off: usize, data: &[u8]) -> Result<(), FlashError> {
            assert!(
                off.is_multiple_of(32),
                "program at {off:#x}: not on a flash word"
            );
            for w in off / 32..(off + data.len()).div_ceil(32) {
                assert!(!self.programmed[w], "flash word {w} programmed twice");
                self.programmed[w] = true;
            }
            self.inner.program(off, data)
        }
    }

    /// Flash that loses power after `budget` bytes of erase or program: the operation in
    /// progress is cut where the budget ran out, later ones do nothing.
    struct CutFlash<'a> {
        inner: Strict<'a>,
        budget: usize,
    }

    impl Flash for CutFlash<'_> {
        fn layout(&self) -> Layout {
            self.inner.layout()
        }
        fn bytes(&self) -> &[u8] {
            self.inner.bytes()
        }
        fn erase(&mut self, off: usize, len: usize) -> Result<(), FlashError> {
            if self.budget >= len {
                self.budget -= len;
                return self.inner.erase(off, len);
            }
            // A cut mid-erase: part of the unit erased (the rest keeps old bytes).
            let n = core::mem::take(&mut self.budget);
            if let Some(d) = self.inner.inner.mem.get_mut(off..off + n) {
                d.fill(0xFF);
            }
            Err(FlashError::Device)
        }
        fn program(&mut self, off: usize, data: &[u8]) -> Result<(), FlashError> {
            let n = data.len().min(self.budget);
            self.budget -= n;
            self.inner.program(off, &data[..n])?;
            if n < data.len() {
                return Err(FlashError::Device);
            }
            Ok(())
        }
    }

    /// Flash whose erases take `polls` calls of `busy` to finish (the STM32H743 driver's).
    struct SlowErase<'a> {
        inner: Strict<'a>,
        polls: u32,
        left: u32,
        busy_seen: u32,
    }

    impl Flash for SlowErase<'_> {
        fn layout(&self) -> Layout {
            self.inner.layout()
        }
        fn bytes(&self) -> &[u8] {
            self.inner.bytes()
        }
        fn erase(&mut self, off: usize, len: usize) -> Result<(), FlashError> {
            assert_eq!(self.left, 0, "erase started while busy");
            self.left = self.polls;
            self.inner.erase(off, len)
        }
        fn program(&mut self, off: usize, data: &[u8]) -> Result<(), FlashError> {
            assert_eq!(self.left, 0, "program while busy");
            self.inner.program(off, data)
        }
        fn busy(&mut self) -> Result<bool, FlashError> {
            if self.left > 0 {
                self.left -= 1;
                self.busy_seen += 1;
                return Ok(true);
            }
            Ok(false)
        }
    }

    const LAYOUTS: [Layout; 2] = [RAM_LAYOUT, H7_BANK_LAYOUT];

    fn make_blob(seed: u8, len: usize) -> Vec<u8> {
        (0..len)
            .map(|k| (k as u8).wrapping_mul(31).wrapping_add(seed))
            .collect()
    }

    /// Boot as the board does; returns the blob it would run (None: baseline).
    fn boot(mem: &mut [u8], layout: Layout) -> Option<Vec<u8>> {
        let mut f = RamFlash::with_layout(mem, layout);
        match choose(&mut f).unwrap() {
            BootChoice::Slot(s) => Some(blob_of(&f, &s)),
            BootChoice::Baseline { .. } => None,
        }
    }

    fn blob_of(f: &impl Flash, s: &SlotInfo) -> Vec<u8> {
        blob(f, s).to_vec()
    }

    #[test]
    fn layouts_fit_their_flash() {
        assert_eq!(REGION_LEN, 0x1000 + 2 * (0x1000 + MAX_BLOB_LEN));
        // STM32H7: three 128 KiB sectors per slot, both slots in one 1 MiB bank.
        assert_eq!(H7_BANK_LAYOUT.stride(), 3 * 128 * 1024);
        assert!(H7_BANK_LAYOUT.region_len() <= 1024 * 1024);
        for l in LAYOUTS {
            assert!(l.base(0).is_multiple_of(l.erase_size));
            assert!(l.stride().is_multiple_of(l.erase_size));
            assert!(l.program_step.is_multiple_of(32) && SECTOR.is_multiple_of(32));
            assert!(SECTOR + MAX_BLOB_LEN <= l.stride());
        }
    }

    #[test]
    fn flash_boot_trial_confirm_and_revert() {
        for layout in LAYOUTS {
            let (old, new) = (make_blob(1, 10_000), make_blob(2, 9_000));
            let mut mem = flashed_slots_in(layout, Some(&old));
            assert_eq!(
                boot(&mut mem, layout),
                Some(old.clone()),
                "the flashed slot boots confirmed"
            );
            // A new policy went live: written to B, booted on trial after a reset.
            {
                let mut f = Strict::new(&mut mem, layout);
                let mut w = SlotWriter::new(&f, &new).unwrap();
                assert_eq!(w.slot(), 1);
                w.finish(&mut f, &new).unwrap();
            }
            let mut f = RamFlash::with_layout(&mut mem, layout);
            let BootChoice::Slot(s) = choose(&mut f).unwrap() else {
                panic!()
            };
            assert!(s.trial && !s.confirmed && s.index == 1);
            assert_eq!(blob_of(&f, &s), new);
            // It never confirmed (the trial boot crashed): the next boot reverts to A.
            assert_eq!(boot(&mut mem, layout), Some(old.clone()));
            assert!(
                read_slot(&RamFlash::with_layout(&mut mem, layout), 1)
                    .unwrap()
                    .rejected
            );
            // The next write goes to B again (A holds the running policy), and confirms.
            let newer = make_blob(3, 8_000);
            let mut f = Strict::new(&mut mem, layout);
            let mut w = SlotWriter::new(&f, &newer).unwrap();
            assert_eq!(w.slot(), 1);
            w.finish(&mut f, &newer).unwrap();
            let BootChoice::Slot(s) = choose(&mut f).unwrap() else {
                panic!()
            };
            assert_eq!(blob_of(&f, &s), newer);
            confirm(&mut f, &s).unwrap();
            assert_eq!(
                boot(&mut mem, layout),
                Some(newer.clone()),
                "confirmed: boots without trial"
            );
            assert_eq!(boot(&mut mem, layout), Some(newer));
            // Nothing flashed: the baseline gait.
            assert_eq!(boot(&mut flashed_slots_in(layout, None), layout), None);
        }
    }

    #[test]
    fn a_slow_erase_holds_the_writer_without_blocking_it() {
        let layout = H7_BANK_LAYOUT;
        let blob = make_blob(5, 200_000);
        let mut mem = flashed_slots_in(layout, None);
        let mut f = SlowErase {
            inner: Strict::new(&mut mem, layout),
            polls: 100,
            left: 0,
            busy_seen: 0,
        };
        let mut w = SlotWriter::new(&f, &blob).unwrap();
        let mut steps = 0;
        while !w.step(&mut f, &blob).unwrap() {
            steps += 1;
        }
        // Two units (header + blob's start, then the rest of 204,800 bytes), each held busy
        // for 100 polls; 196 program steps of 1 KiB.
        assert_eq!(f.busy_seen, 200);
        assert!(steps >= 200 + 196, "{steps} steps");
        assert_eq!(boot(&mut mem, layout), Some(blob));
    }

    /// Cut the power at every point of a slot write (every 97 bytes of erase or program,
    /// and one byte either side of every operation's edges), reboot, and check the board
    /// runs the old policy, the new one, or the baseline, byte for byte, never anything else.
    #[test]
    fn a_power_cut_anywhere_in_a_write_leaves_a_whole_policy_or_the_baseline() {
        for layout in LAYOUTS {
            let (old, new) = (make_blob(7, 20_000), make_blob(9, 17_003));
            let e = layout.erase_size;
            // The operations of a write, in bytes: the erases, the blob's program steps, the
            // header.
            let units = (SECTOR + new.len()).div_ceil(e);
            let mut edges: Vec<usize> = (0..=units).map(|k| k * e).collect();
            let erased = units * e;
            for k in (0..new.len())
                .step_by(layout.program_step)
                .skip(1)
                .chain([new.len()])
            {
                edges.push(erased + k);
            }
            let total = erased + new.len() + HEADER_LEN;
            edges.push(total);
            // Every 97 bytes (the 128 KiB erases: every 997).
            let erase_step = if e > SECTOR { 997 } else { 97 };
            let mut budgets: Vec<usize> = (0..erased).step_by(erase_step).collect();
            budgets.extend((erased..=total).step_by(97));
            for e in &edges {
                budgets.extend([e.saturating_sub(1), *e, e + 1]);
            }
            budgets.sort_unstable();
            budgets.dedup();
            for with_old in [true, false] {
                let start = flashed_slots_in(layout, with_old.then_some(old.as_slice()));
                let (mut got_old, mut got_new, mut got_base) = (0, 0, 0);
                for &budget in &budgets {
                    let mut mem = start.clone();
                    {
                        let mut f = CutFlash {
                            inner: Strict::new(&mut mem, layout),
                            budget,
                        };
                        let mut w = SlotWriter::new(&f, &new).unwrap();
                        let _ = w.finish(&mut f, &new);
                    }
                    match boot(&mut mem, layout) {
                        Some(b) if b == new => got_new += 1,
                        Some(b) if b == old && with_old => got_old += 1,
                        None if !with_old => got_base += 1,
                        other => panic!(
                            "{layout:?}: cut at byte {budget}: booted {:?} bytes",
                            other.map(|b| b.len())
                        ),
                    }
                }
                println!(
                    "erase unit {e}: {} a policy before: {} cuts over a {total}-byte write: old {got_old}, new {got_new}, baseline {got_base}",
                    if with_old { "with" } else { "without" },
                    budgets.len()
                );
                // Only a finished header makes the new policy boot.
                assert_eq!(got_new, budgets.iter().filter(|&&b| b >= total).count());
                assert_eq!(got_old + got_base + got_new, budgets.len());
            }
        }
    }

    #[test]
    fn damaged_slots_are_not_booted_and_are_reported() {
        let good = make_blob(4, 5000);
        let mut mem = flashed_slots(Some(&good));
        // A flipped blob byte: the header's CRC-32C fails; a flipped header byte: its CRC-32.
        for at in [SLOTS_OFFSET + SECTOR + 100, SLOTS_OFFSET + 9] {
            let mut m = mem.clone();
            m[at] ^= 0x01;
            assert_eq!(boot(&mut m, RAM_LAYOUT), None, "byte {at}");
            let choice = choose(&mut RamFlash::new(&mut m)).unwrap();
            assert_eq!(
                choice,
                BootChoice::Baseline {
                    rejected: false,
                    damaged: true
                }
            );
        }
        let choice = choose(&mut RamFlash::new(&mut flashed_slots(None))).unwrap();
        assert_eq!(
            choice,
            BootChoice::Baseline {
                rejected: false,
                damaged: false
            }
        );
        assert_eq!(boot(&mut mem, RAM_LAYOUT), Some(good));
        // A length over the bank.
        let mut f = RamFlash::new(&mut mem);
        assert_eq!(f.erase(1, SECTOR), Err(FlashError::Bounds));
        assert!(SlotWriter::new(&f, &vec![0; MAX_BLOB_LEN + 1]).is_none());
    }
}
