//! The CMSDK APB UART of the MPS2 FPGA images (UART0 at 0x4000_4000), polled.
//!
//! Registers (ARM CMSDK technical reference, DDI 0479): DATA (+0x00), STATE (+0x04: bit 0
//! TX buffer full, bit 1 RX buffer full), CTRL (+0x08: bit 0 TX enable, bit 1 RX enable),
//! BAUDDIV (+0x10, at least 16). QEMU's model holds one received byte and holds back the
//! host's stream until the guest reads it, so nothing is lost when the image is busy; its
//! transmit side takes a byte whenever the host side of the character device has room.

use core::ptr::{read_volatile, write_volatile};

const UART0: usize = 0x4000_4000;
const DATA: usize = 0x00;
const STATE: usize = 0x04;
const CTRL: usize = 0x08;
const BAUDDIV: usize = 0x10;
const TX_FULL: u32 = 1 << 0;
const RX_FULL: u32 = 1 << 1;

/// UART0, enabled both ways.
pub struct Uart {
    base: usize,
}

impl Uart {
    /// Take UART0 and enable it (only `main` calls this, once).
    pub fn uart0() -> Uart {
        let u = Uart { base: UART0 };
        // The divisor sets the line rate on hardware; QEMU only checks it is at least 16.
        u.write(BAUDDIV, 16);
        u.write(CTRL, 0b11);
        u
    }

    fn read(&self, off: usize) -> u32 {
        // SAFETY: a CMSDK UART register of the MPS2 memory map, word-aligned, read by this
        // driver only (one `Uart` exists).
        unsafe { read_volatile((self.base + off) as *const u32) }
    }

    fn write(&self, off: usize, v: u32) {
        // SAFETY: as in `read`.
        unsafe { write_volatile((self.base + off) as *mut u32, v) }
    }

    /// A received byte, if one waits.
    pub fn try_read(&mut self) -> Option<u8> {
        (self.read(STATE) & RX_FULL != 0).then(|| self.read(DATA) as u8)
    }

    /// Is a received byte waiting?
    pub fn has_input(&self) -> bool {
        self.read(STATE) & RX_FULL != 0
    }

    /// Send `b` if the transmitter has room.
    pub fn try_write(&mut self, b: u8) -> bool {
        if self.read(STATE) & TX_FULL != 0 {
            return false;
        }
        self.write(DATA, u32::from(b));
        true
    }
}
