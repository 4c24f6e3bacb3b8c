//! Two policy slots in flash, A and B, with trial and confirm (the manner of embassy-boot):
//! a policy that went live is written to the slot not holding the running one, booted on
//! trial after a reset, confirmed after enough good ticks, and reverted if a trial boot
//! never confirmed. Power-fail safe: a cut at any point of a write leaves either the old
//! policy, the new one, or (with nothing confirmed before) the baseline gait, never a mix.
//!
//! ```text
//!   slot k at SLOTS_OFFSET + k * SLOT_STRIDE (in the boot block):
//!     +0x000  header: "GNGLSLOT", seq, len, CRC-32C of the blob, CRC-32 of the 20 bytes
//!     +0x100  trial marker      (erased = 0xFFFFFFFF; written = MARK)
//!     +0x200  confirmed marker
//!     +0x300  rejected marker
//!     +0x1000 the blob (up to MAX_BLOB_LEN)
//! ```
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

use crate::nn::MAX_BLOB_LEN;
use ganglion_protocol::crc::{crc32, transfer_crc};

/// Erase unit of the flash model, bytes (the STM32H743's sectors are 128 KiB; a slot's
/// layout only needs the header sector to be erasable on its own).
pub const SECTOR: usize = 4096;
/// Offset of slot A in the boot block.
pub const SLOTS_OFFSET: usize = 0x1000;
/// Bytes from one slot to the next: the header sector and the largest blob.
pub const SLOT_STRIDE: usize = SECTOR + MAX_BLOB_LEN;
/// Bytes of the boot block the slots need (the config block, then A and B).
pub const REGION_LEN: usize = SLOTS_OFFSET + 2 * SLOT_STRIDE;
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

/// Memory-mapped NOR flash holding the boot block: read as bytes, erased by sector (to 0xFF),
/// programmed by clearing bits.
pub trait Flash {
    /// The whole region.
    fn bytes(&self) -> &[u8];
    /// Erase `len` bytes at `off` (both multiples of [`SECTOR`]).
    fn erase(&mut self, off: usize, len: usize) -> Result<(), FlashError>;
    /// Program `data` at `off` (NOR: each byte becomes `old & new`).
    fn program(&mut self, off: usize, data: &[u8]) -> Result<(), FlashError>;
}

/// Flash in RAM with NOR semantics: the emulated board's PSRAM, and the tests'.
pub struct RamFlash<'a> {
    mem: &'a mut [u8],
}

impl<'a> RamFlash<'a> {
    /// `mem` as flash.
    pub fn new(mem: &'a mut [u8]) -> RamFlash<'a> {
        RamFlash { mem }
    }
}

impl Flash for RamFlash<'_> {
    fn bytes(&self) -> &[u8] {
        self.mem
    }
    fn erase(&mut self, off: usize, len: usize) -> Result<(), FlashError> {
        if !off.is_multiple_of(SECTOR) || !len.is_multiple_of(SECTOR) {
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

fn base(slot: usize) -> usize {
    SLOTS_OFFSET + slot * SLOT_STRIDE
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
    let at = base(index);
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
    let at = base(slot.index) + SECTOR;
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
            mark(flash, base(s.index) + REJECTED_AT)?;
            rejected = true;
            continue;
        }
        mark(flash, base(s.index) + TRIAL_AT)?;
        return Ok(BootChoice::Slot(SlotInfo { trial: true, ..s }));
    }
}

/// Confirm `slot` (it ran [`CONFIRM_TICKS`] good ticks).
pub fn confirm(flash: &mut impl Flash, slot: &SlotInfo) -> Result<(), FlashError> {
    mark(flash, base(slot.index) + CONFIRMED_AT)
}

/// Writes a policy into the slot that does not hold `keep` (the running one), in steps of at
/// most one sector, so a control loop can spread it over many passes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SlotWriter {
    slot: usize,
    seq: u32,
    len: usize,
    crc: u32,
    /// 0: erase the header sector, 1: erase blob sectors, 2: program the blob, 3: program
    /// the header, 4: done.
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

    /// One step (at most a sector erased or programmed); `blob` must be the bytes given to
    /// [`SlotWriter::new`]. Returns true when done.
    pub fn step(&mut self, flash: &mut impl Flash, blob: &[u8]) -> Result<bool, FlashError> {
        let b = base(self.slot);
        match self.stage {
            0 => {
                flash.erase(b, SECTOR)?;
                self.stage = 1;
            }
            1 => {
                let sectors = self.len.div_ceil(SECTOR);
                if self.at < sectors {
                    flash.erase(b + SECTOR + self.at * SECTOR, SECTOR)?;
                    self.at += 1;
                } else {
                    self.stage = 2;
                    self.at = 0;
                }
            }
            2 => {
                if self.at < self.len {
                    let n = SECTOR.min(self.len - self.at);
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

    /// Run every step.
    pub fn finish(&mut self, flash: &mut impl Flash, blob: &[u8]) -> Result<(), FlashError> {
        while !self.step(flash, blob)? {}
        Ok(())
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
        // Confirm the trial slot while it is the one running.
        if let Some(b) = self.booted.filter(|b| b.on_trial()) {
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
    let mut mem = vec![0xFFu8; REGION_LEN];
    if let Some(blob) = blob {
        let mut flash = RamFlash::new(&mut mem);
        if let Some(mut w) = SlotWriter::new(&flash, blob) {
            w.confirmed = true;
            let _ = w.finish(&mut flash, blob);
        }
    }
    mem
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec::Vec;

    /// Flash that loses power after `budget` bytes of erase or program: the operation in
    /// progress is cut where the budget ran out, later ones do nothing.
    struct CutFlash<'a> {
        inner: RamFlash<'a>,
        budget: usize,
    }

    impl Flash for CutFlash<'_> {
        fn bytes(&self) -> &[u8] {
            self.inner.bytes()
        }
        fn erase(&mut self, off: usize, len: usize) -> Result<(), FlashError> {
            if self.budget >= len {
                self.budget -= len;
                return self.inner.erase(off, len);
            }
            // A cut mid-erase: part of the sector erased (the rest keeps old bytes).
            let n = core::mem::take(&mut self.budget);
            if let Some(d) = self.inner.mem.get_mut(off..off + n) {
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

    fn make_blob(seed: u8, len: usize) -> Vec<u8> {
        (0..len)
            .map(|k| (k as u8).wrapping_mul(31).wrapping_add(seed))
            .collect()
    }

    /// Boot as the board does; returns the blob it would run (None: baseline).
    fn boot(mem: &mut [u8]) -> Option<Vec<u8>> {
        let mut f = RamFlash::new(mem);
        match choose(&mut f).unwrap() {
            BootChoice::Slot(s) => Some(blob_of(&f, &s)),
            BootChoice::Baseline { .. } => None,
        }
    }

    fn blob_of(f: &impl Flash, s: &SlotInfo) -> Vec<u8> {
        blob(f, s).to_vec()
    }

    #[test]
    fn flash_boot_trial_confirm_and_revert() {
        let (old, new) = (make_blob(1, 10_000), make_blob(2, 9_000));
        let mut mem = flashed_slots(Some(&old));
        assert_eq!(
            boot(&mut mem),
            Some(old.clone()),
            "the flashed slot boots confirmed"
        );
        // A new policy went live: written to B, booted on trial after a reset.
        {
            let mut f = RamFlash::new(&mut mem);
            let mut w = SlotWriter::new(&f, &new).unwrap();
            assert_eq!(w.slot(), 1);
            w.finish(&mut f, &new).unwrap();
        }
        let mut f = RamFlash::new(&mut mem);
        let BootChoice::Slot(s) = choose(&mut f).unwrap() else {
            panic!()
        };
        assert!(s.trial && !s.confirmed && s.index == 1);
        assert_eq!(blob_of(&f, &s), new);
        // It never confirmed (the trial boot crashed): the next boot reverts to A.
        assert_eq!(boot(&mut mem), Some(old.clone()));
        assert!(read_slot(&RamFlash::new(&mut mem), 1).unwrap().rejected);
        // The next write goes to B again (A holds the running policy), and confirms.
        let newer = make_blob(3, 8_000);
        let mut f = RamFlash::new(&mut mem);
        let mut w = SlotWriter::new(&f, &newer).unwrap();
        assert_eq!(w.slot(), 1);
        w.finish(&mut f, &newer).unwrap();
        let BootChoice::Slot(s) = choose(&mut f).unwrap() else {
            panic!()
        };
        assert_eq!(blob_of(&f, &s), newer);
        confirm(&mut f, &s).unwrap();
        assert_eq!(
            boot(&mut mem),
            Some(newer.clone()),
            "confirmed: boots without trial"
        );
        assert_eq!(boot(&mut mem), Some(newer));
        // Nothing flashed: the baseline gait.
        assert_eq!(boot(&mut flashed_slots(None)), None);
    }

    /// Cut the power at every point of a slot write (every 97 bytes of erase or program,
    /// and one byte either side of every operation's edges), reboot, and check the board
    /// runs the old policy, the new one, or the baseline, byte for byte, never anything else.
    #[test]
    fn a_power_cut_anywhere_in_a_write_leaves_a_whole_policy_or_the_baseline() {
        let (old, new) = (make_blob(7, 20_000), make_blob(9, 17_003));
        // The operations of a write, in bytes: header erase, blob erases, blob chunks, header.
        let mut edges = std::vec![0, SECTOR];
        let sectors = new.len().div_ceil(SECTOR);
        for k in 1..=sectors {
            edges.push(SECTOR + k * SECTOR);
        }
        let programmed = SECTOR + sectors * SECTOR;
        for k in (0..new.len()).step_by(SECTOR).skip(1).chain([new.len()]) {
            edges.push(programmed + k);
        }
        let total = programmed + new.len() + HEADER_LEN;
        edges.push(total);
        let mut budgets: Vec<usize> = (0..=total).step_by(97).collect();
        for e in &edges {
            budgets.extend([e.saturating_sub(1), *e, e + 1]);
        }
        budgets.sort_unstable();
        budgets.dedup();
        for with_old in [true, false] {
            let start = flashed_slots(with_old.then_some(old.as_slice()));
            let (mut got_old, mut got_new, mut got_base) = (0, 0, 0);
            for &budget in &budgets {
                let mut mem = start.clone();
                {
                    let mut f = CutFlash {
                        inner: RamFlash::new(&mut mem),
                        budget,
                    };
                    let mut w = SlotWriter::new(&f, &new).unwrap();
                    let _ = w.finish(&mut f, &new);
                }
                match boot(&mut mem) {
                    Some(b) if b == new => got_new += 1,
                    Some(b) if b == old && with_old => got_old += 1,
                    None if !with_old => got_base += 1,
                    other => panic!(
                        "cut at byte {budget}: booted {:?} bytes",
                        other.map(|b| b.len())
                    ),
                }
            }
            println!(
                "{} a policy before: {} cuts over a {total}-byte write: old {got_old}, new {got_new}, baseline {got_base}",
                if with_old { "with" } else { "without" },
                budgets.len()
            );
            // Only a finished header makes the new policy boot.
            assert_eq!(got_new, budgets.iter().filter(|&&b| b >= total).count());
            assert_eq!(got_old + got_base + got_new, budgets.len());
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
            assert_eq!(boot(&mut m), None, "byte {at}");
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
        assert_eq!(boot(&mut mem), Some(good));
        // A length over the bank.
        let mut f = RamFlash::new(&mut mem);
        assert_eq!(f.erase(1, SECTOR), Err(FlashError::Bounds));
        assert!(SlotWriter::new(&f, &vec![0; MAX_BLOB_LEN + 1]).is_none());
    }
}
