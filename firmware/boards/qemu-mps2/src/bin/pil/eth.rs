//! The AN500's Ethernet controller at 0xA000_0000 (AN500 memory map; the AN385 has it at
//! 0x4020_0000), polled: an SMSC LAN9220 on the board,
//! which QEMU models as the register-compatible LAN9118. It carries the SLCAN byte stream in
//! raw Ethernet frames (`ganglion_protocol::ether`), a packet per trip through QEMU's I/O
//! thread where the UART takes a byte per trip.
//!
//! Registers (SMSC LAN9118/LAN9220 data sheets; only what QEMU's model implements is used):
//! RX_DATA_FIFO +0x00, TX_DATA_FIFO +0x20, RX_STATUS_FIFO +0x40, ID_REV +0x50 (0x0118 or
//! 0x9220 in the high half), TX_CFG +0x70 (bit 1 TX_ON), HW_CFG +0x74 (bit 0 soft reset),
//! RX_FIFO_INF +0x7C (bits 23..16: receive statuses waiting), TX_FIFO_INF +0x80 (bits 15..0:
//! free data bytes), MAC_CSR_CMD +0xA4 / MAC_CSR_DATA +0xA8 (indirect MAC registers; MAC_CR
//! is 1: bit 2 RXEN, bit 3 TXEN, bit 18 PRMS, bit 20 FDPX).
//!
//! Transmit: command A (first and last segment, byte count), command B (tag, packet length),
//! then the bytes as little-endian words. Receive: a status word (bits 29..16: frame length
//! with its 4-byte FCS), then that many bytes, rounded up to words.

use core::ptr::{read_volatile, write_volatile};

use ganglion_protocol::ether::{self, SeqCheck, IMAGE_MAC, MAX_FRAME};

const BASE: usize = 0xA000_0000;
const RX_DATA: usize = 0x00;
const TX_DATA: usize = 0x20;
const RX_STATUS: usize = 0x40;
const ID_REV: usize = 0x50;
const TX_CFG: usize = 0x70;
const HW_CFG: usize = 0x74;
const RX_FIFO_INF: usize = 0x7C;
const TX_FIFO_INF: usize = 0x80;
const MAC_CSR_CMD: usize = 0xA4;
const MAC_CSR_DATA: usize = 0xA8;

const CSR_BUSY: u32 = 1 << 31;
const MAC_CR: u32 = 1;
const MAC_CR_RXEN: u32 = 1 << 2;
const MAC_CR_TXEN: u32 = 1 << 3;
const MAC_CR_PRMS: u32 = 1 << 18;
const MAC_CR_FDPX: u32 = 1 << 20;
const TX_ON: u32 = 1 << 1;
const FIRST_SEG: u32 = 1 << 13;
const LAST_SEG: u32 = 1 << 12;

/// Received frames are read into this many bytes (a longer frame's tail is read and dropped).
const RX_BUF: usize = 1536;

/// The controller, with the payload of the frame being read.
pub struct Eth {
    rx: [u8; RX_BUF],
    /// Next payload byte to hand out, and the end of the payload, in `rx`.
    rx_at: usize,
    rx_end: usize,
    tx_seq: u16,
    /// The acknowledgement last sent (the host's frames taken from the FIFO).
    acked: u16,
    /// Frames the host sent that never arrived (sequence gaps).
    pub rx_seq: SeqCheck,
    /// Frames that were not the link's (another EtherType, too short, bad length).
    pub rx_foreign: u32,
    /// Frames sent.
    pub tx_frames: u32,
}

fn read(off: usize) -> u32 {
    // SAFETY: a LAN9118 register of the MPS2 memory map, word-aligned; only this driver (one
    // `Eth`, made once by `main`) touches the controller.
    unsafe { read_volatile((BASE + off) as *const u32) }
}

fn write(off: usize, v: u32) {
    // SAFETY: as in `read`.
    unsafe { write_volatile((BASE + off) as *mut u32, v) }
}

fn mac_write(reg: u32, v: u32) {
    write(MAC_CSR_DATA, v);
    write(MAC_CSR_CMD, CSR_BUSY | reg);
    while read(MAC_CSR_CMD) & CSR_BUSY != 0 {}
}

impl Eth {
    /// Reset the controller and enable both directions, promiscuous (the link is point to
    /// point); `None` when no LAN9118/LAN9220 answers at its address.
    pub fn init() -> Option<Eth> {
        let id = read(ID_REV) >> 16;
        if id != 0x0118 && id != 0x9220 {
            return None;
        }
        write(HW_CFG, 1);
        while read(HW_CFG) & 1 != 0 {}
        mac_write(
            MAC_CR,
            MAC_CR_RXEN | MAC_CR_TXEN | MAC_CR_PRMS | MAC_CR_FDPX,
        );
        write(TX_CFG, TX_ON);
        let mut eth = Eth {
            rx: [0; RX_BUF],
            rx_at: 0,
            rx_end: 0,
            tx_seq: 0,
            acked: 0,
            rx_seq: SeqCheck::default(),
            rx_foreign: 0,
            tx_frames: 0,
        };
        // "Receiving from now on": the controller drops what arrives before RXEN, so the
        // host waits for this empty frame (sequence 0) before it sends anything.
        eth.try_send(&[]);
        Some(eth)
    }

    /// Receive statuses waiting in the controller.
    fn frames_waiting(&self) -> u32 {
        (read(RX_FIFO_INF) >> 16) & 0xFF
    }

    /// Is a payload byte ready, or a frame waiting?
    pub fn has_input(&self) -> bool {
        self.rx_at < self.rx_end || self.frames_waiting() > 0
    }

    /// Read the next frame of the link into `rx`; `false` when none waits.
    fn next_frame(&mut self) -> bool {
        while self.frames_waiting() > 0 {
            let status = read(RX_STATUS);
            let len = ((status >> 16) & 0x3FFF) as usize;
            let words = len.div_ceil(4);
            for w in 0..words {
                let v = read(RX_DATA).to_le_bytes();
                if let Some(d) = self.rx.get_mut(w * 4..w * 4 + 4) {
                    d.copy_from_slice(&v);
                }
            }
            // The length counts the 4-byte FCS the controller appends.
            let frame = self
                .rx
                .get(..len.saturating_sub(4).min(RX_BUF))
                .unwrap_or(&[]);
            match ether::decode(frame) {
                Ok(d) => {
                    self.rx_seq.saw(d.seq);
                    if !d.payload.is_empty() {
                        self.rx_at = ether::HEADER;
                        self.rx_end = ether::HEADER + d.payload.len();
                        return true;
                    }
                }
                Err(_) => self.rx_foreign = self.rx_foreign.wrapping_add(1),
            }
        }
        false
    }

    /// The next byte of the host's stream, if one is in.
    pub fn try_read(&mut self) -> Option<u8> {
        if self.rx_at >= self.rx_end && !self.next_frame() {
            return None;
        }
        let b = self.rx.get(self.rx_at).copied();
        self.rx_at += 1;
        b
    }

    /// Send `payload` (at most [`ether::MAX_PAYLOAD`] bytes) as one frame; `false` when the transmit
    /// FIFO has no room for it (nothing sent).
    pub fn try_send(&mut self, payload: &[u8]) -> bool {
        let mut frame = [0u8; MAX_FRAME];
        let ack = self.rx_seq.next();
        let Ok(n) = ether::encode(IMAGE_MAC, self.tx_seq, ack, payload, &mut frame) else {
            return false;
        };
        // Room for the two command words and the data, in bytes.
        if ((read(TX_FIFO_INF) & 0xFFFF) as usize) < n + 8 {
            return false;
        }
        // n <= MAX_FRAME < 2048: fits the 11-bit fields.
        write(TX_DATA, FIRST_SEG | LAST_SEG | n as u32);
        write(TX_DATA, (u32::from(self.tx_seq) << 16) | n as u32);
        for chunk in frame.get(..n).unwrap_or(&[]).chunks(4) {
            let mut w = [0u8; 4];
            for (d, s) in w.iter_mut().zip(chunk) {
                *d = *s;
            }
            write(TX_DATA, u32::from_le_bytes(w));
        }
        self.tx_seq = self.tx_seq.wrapping_add(1);
        self.tx_frames = self.tx_frames.wrapping_add(1);
        self.acked = ack;
        true
    }

    /// Acknowledge, in an empty frame, what was taken from the FIFO since the last frame
    /// sent (the host holds back what does not fit its window until then).
    pub fn ack_if_due(&mut self) {
        if self.rx_seq.next() != self.acked {
            self.try_send(&[]);
        }
    }
}
