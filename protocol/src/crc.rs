//! Checksums: CRC-16/CCITT-FALSE over multi-frame transfer payloads (the Cyphal/CAN choice)
//! and CRC-32 (IEEE 802.3, as zlib/PNG) over policy blobs.
//!
//! Both are table-driven with the tables built at compile time, so the MCU pays one table
//! lookup per byte and no start-up cost.

/// Initial value of CRC-16/CCITT-FALSE.
pub const CRC16_INIT: u16 = 0xFFFF;

// Indexing in a const fn: `i < 256` by the loop bound, and the table is evaluated at
// compile time, so an out-of-bounds index would be a build error, not a run-time panic.
#[allow(clippy::indexing_slicing)]
const fn crc16_table() -> [u16; 256] {
    let mut t = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = (i as u16) << 8;
        let mut k = 0;
        while k < 8 {
            c = if c & 0x8000 != 0 {
                (c << 1) ^ 0x1021
            } else {
                c << 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
}

// Indexing in a const fn: `i < 256` by the loop bound, and the table is evaluated at
// compile time, so an out-of-bounds index would be a build error, not a run-time panic.
#[allow(clippy::indexing_slicing)]
const fn crc32_table(poly: u32) -> [u32; 256] {
    let mut t = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 { (c >> 1) ^ poly } else { c >> 1 };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
}

static CRC16_TABLE: [u16; 256] = crc16_table();
static CRC32_TABLE: [u32; 256] = crc32_table(0xEDB8_8320);
static CRC32C_TABLE: [u32; 256] = crc32_table(0x82F6_3B78);

/// Incremental CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor).
///
/// Appending the CRC big-endian to the data makes the CRC of the whole zero, which is how
/// the reassembler checks a transfer without knowing where the payload ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Crc16(u16);

impl Default for Crc16 {
    fn default() -> Self {
        Self::new()
    }
}

impl Crc16 {
    /// A fresh hasher.
    pub const fn new() -> Self {
        Crc16(CRC16_INIT)
    }
    /// Feed bytes.
    pub fn update(&mut self, data: &[u8]) {
        let mut c = self.0;
        for &b in data {
            let idx = ((c >> 8) as u8 ^ b) as usize;
            // `idx` is a u8, so the table lookup cannot fail; `get` keeps clippy's
            // no-indexing rule without a branch the optimiser cannot remove.
            c = (c << 8) ^ CRC16_TABLE.get(idx).copied().unwrap_or(0);
        }
        self.0 = c;
    }
    /// The CRC of everything fed so far.
    pub const fn finish(&self) -> u16 {
        self.0
    }
}

/// CRC-16/CCITT-FALSE of `data` (check value of `b"123456789"` is 0x29B1).
pub fn crc16(data: &[u8]) -> u16 {
    let mut c = Crc16::new();
    c.update(data);
    c.finish()
}

/// Incremental CRC-32 (IEEE 802.3: reflected poly 0xEDB88320, init and final xor 0xFFFFFFFF).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Crc32(u32);

impl Default for Crc32 {
    fn default() -> Self {
        Self::new()
    }
}

impl Crc32 {
    /// A fresh hasher.
    pub const fn new() -> Self {
        Crc32(0xFFFF_FFFF)
    }
    /// Feed bytes.
    pub fn update(&mut self, data: &[u8]) {
        let mut c = self.0;
        for &b in data {
            let idx = ((c as u8) ^ b) as usize;
            c = (c >> 8) ^ CRC32_TABLE.get(idx).copied().unwrap_or(0);
        }
        self.0 = c;
    }
    /// The CRC of everything fed so far (the hasher can keep being fed afterwards).
    pub const fn finish(&self) -> u32 {
        self.0 ^ 0xFFFF_FFFF
    }
}

/// CRC-32 of `data` (check value of `b"123456789"` is 0xCBF43926).
pub fn crc32(data: &[u8]) -> u32 {
    let mut c = Crc32::new();
    c.update(data);
    c.finish()
}

/// CRC-32C (Castagnoli: reflected poly 0x82F63B78, init and final xor 0xFFFFFFFF; check
/// value of `b"123456789"` is 0xE3069283).
///
/// The upload transfer's checksum and a policy's identity on the link. Not the blob's own
/// CRC-32: a blob ends with the CRC-32 of everything before it, so the CRC-32 of a whole
/// blob is the same constant (the CRC residue 0x2144DF1C) for every blob, useless as an
/// identity; the CRC-32C of the same bytes differs from blob to blob.
pub fn transfer_crc(data: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in data {
        let idx = ((c as u8) ^ b) as usize;
        c = (c >> 8) ^ CRC32C_TABLE.get(idx).copied().unwrap_or(0);
    }
    c ^ 0xFFFF_FFFF
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_values() {
        assert_eq!(crc16(b"123456789"), 0x29B1);
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
        assert_eq!(crc16(b""), 0xFFFF);
        assert_eq!(transfer_crc(b"123456789"), 0xE306_9283);
    }

    #[test]
    fn transfer_crc_tells_blobs_apart_where_crc32_cannot() {
        // Two "blobs" that end with the CRC-32 of their body, as policy blobs do.
        let mk = |seed: u8| {
            let mut v = [0u8; 68];
            for (i, b) in v.iter_mut().take(64).enumerate() {
                *b = (i as u8).wrapping_mul(seed);
            }
            let c = crc32(&v[..64]);
            v[64..].copy_from_slice(&c.to_le_bytes());
            v
        };
        let (a, b) = (mk(3), mk(5));
        assert_eq!(crc32(&a), crc32(&b)); // the residue
        assert_eq!(crc32(&a), 0x2144_DF1C);
        assert_ne!(transfer_crc(&a), transfer_crc(&b));
    }

    #[test]
    fn incremental_equals_one_shot() {
        let data: [u8; 300] = core::array::from_fn(|i| (i * 7 + 3) as u8);
        let mut h = Crc32::new();
        let mut g = Crc16::new();
        for part in data.chunks(17) {
            h.update(part);
            g.update(part);
        }
        assert_eq!(h.finish(), crc32(&data));
        assert_eq!(g.finish(), crc16(&data));
    }

    #[test]
    fn crc16_residue_is_zero() {
        let mut v = b"hello, snake".to_vec();
        let c = crc16(&v);
        v.extend_from_slice(&c.to_be_bytes());
        assert_eq!(crc16(&v), 0);
    }
}
