//! NumPy `.npz` files (a zip archive of `.npy` arrays, stored uncompressed), written and read
//! without dependencies, so `np.load("OUT.npz")` opens what `ganglion collect export` writes.
//!
//! Each member is `<name>.npy` in format 1.0: the magic `\x93NUMPY`, version 1.0, a u16
//! header length, then a Python dict literal `{'descr': '<f4', 'fortran_order': False,
//! 'shape': (N, 6, 7), }` padded with spaces and a newline so the data starts on a 64-byte
//! boundary, then the C-order little-endian data. The zip has no compression, no zip64
//! (members < 4 GiB) and a CRC-32 per member.

use anyhow::{bail, ensure, Context, Result};

/// One array: name, dtype descriptor (`<f4`, `<i4`, `<u8`), shape and raw little-endian data.
#[derive(Clone, Debug, PartialEq)]
pub struct Array {
    /// Name (member `<name>.npy`).
    pub name: String,
    /// NumPy dtype descriptor.
    pub descr: String,
    /// Shape (C order).
    pub shape: Vec<usize>,
    /// Little-endian element bytes.
    pub data: Vec<u8>,
}

impl Array {
    /// A float32 array.
    pub fn f32(name: &str, shape: Vec<usize>, v: Vec<f32>) -> Array {
        Array {
            name: name.into(),
            descr: "<f4".into(),
            shape,
            data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }
    /// An int32 array.
    pub fn i32(name: &str, shape: Vec<usize>, v: Vec<i32>) -> Array {
        Array {
            name: name.into(),
            descr: "<i4".into(),
            shape,
            data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }
    /// A uint64 array.
    pub fn u64(name: &str, shape: Vec<usize>, v: Vec<u64>) -> Array {
        Array {
            name: name.into(),
            descr: "<u8".into(),
            shape,
            data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }
    /// The data as f32 (for `<f4` arrays).
    pub fn as_f32(&self) -> Result<Vec<f32>> {
        ensure!(
            self.descr == "<f4",
            "{} is {}, not <f4",
            self.name,
            self.descr
        );
        Ok(self
            .data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }
    /// The data as i32 (for `<i4` arrays).
    pub fn as_i32(&self) -> Result<Vec<i32>> {
        ensure!(
            self.descr == "<i4",
            "{} is {}, not <i4",
            self.name,
            self.descr
        );
        Ok(self
            .data
            .chunks_exact(4)
            .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }
}

/// CRC-32 (IEEE 802.3, reflected, as zip uses).
pub fn crc32(data: &[u8]) -> u32 {
    let mut table = [0u32; 256];
    for (i, t) in table.iter_mut().enumerate() {
        let mut c = i as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
        *t = c;
    }
    let mut c = 0xFFFF_FFFFu32;
    for &b in data {
        c = table[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8);
    }
    c ^ 0xFFFF_FFFF
}

/// The `.npy` bytes of one array.
pub(crate) fn npy_bytes(a: &Array) -> Vec<u8> {
    let shape = match a.shape.len() {
        1 => format!("({},)", a.shape[0]),
        _ => format!(
            "({})",
            a.shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut h = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {}, }}",
        a.descr, shape
    );
    // 10 bytes of preamble; header + newline padded to a multiple of 64.
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(' ');
    }
    h.push('\n');
    let mut out = Vec::with_capacity(10 + h.len() + a.data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    out.extend_from_slice(h.as_bytes());
    out.extend_from_slice(&a.data);
    out
}

fn le16(v: &mut Vec<u8>, x: u16) {
    v.extend_from_slice(&x.to_le_bytes());
}
fn le32(v: &mut Vec<u8>, x: u32) {
    v.extend_from_slice(&x.to_le_bytes());
}

/// The `.npz` archive of `arrays`.
pub fn npz_bytes(arrays: &[Array]) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    let mut central = Vec::new();
    for a in arrays {
        let data = npy_bytes(a);
        ensure!(
            data.len() < u32::MAX as usize && out.len() < u32::MAX as usize,
            "array {} too large for a zip without zip64",
            a.name
        );
        let name = format!("{}.npy", a.name);
        let crc = crc32(&data);
        let offset = out.len() as u32;
        // Local file header: stored, no data descriptor, date 1980-01-01.
        le32(&mut out, 0x0403_4b50);
        for x in [20u16, 0, 0, 0, 0x21] {
            le16(&mut out, x);
        }
        le32(&mut out, crc);
        le32(&mut out, data.len() as u32);
        le32(&mut out, data.len() as u32);
        le16(&mut out, name.len() as u16);
        le16(&mut out, 0);
        out.extend_from_slice(name.as_bytes());
        out.extend_from_slice(&data);
        le32(&mut central, 0x0201_4b50);
        for x in [20u16, 20, 0, 0, 0, 0x21] {
            le16(&mut central, x);
        }
        le32(&mut central, crc);
        le32(&mut central, data.len() as u32);
        le32(&mut central, data.len() as u32);
        for x in [name.len() as u16, 0, 0, 0, 0] {
            le16(&mut central, x);
        }
        le32(&mut central, 0);
        le32(&mut central, offset);
        central.extend_from_slice(name.as_bytes());
    }
    let cd_off = out.len() as u32;
    out.extend_from_slice(&central);
    le32(&mut out, 0x0605_4b50);
    for x in [0u16, 0, arrays.len() as u16, arrays.len() as u16] {
        le16(&mut out, x);
    }
    le32(&mut out, central.len() as u32);
    le32(&mut out, cd_off);
    le16(&mut out, 0);
    Ok(out)
}

fn rd16(b: &[u8], at: usize) -> Result<u16> {
    let s = b.get(at..at + 2).context("zip truncated")?;
    Ok(u16::from_le_bytes([s[0], s[1]]))
}
fn rd32(b: &[u8], at: usize) -> Result<u32> {
    let s = b.get(at..at + 4).context("zip truncated")?;
    Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

/// Parses one `.npy` member (format 1.0 or 2.0, C order).
pub fn parse_npy(name: &str, b: &[u8]) -> Result<Array> {
    ensure!(b.starts_with(b"\x93NUMPY"), "{name}: not a .npy");
    let major = *b.get(6).context("npy truncated")?;
    let (hlen, start) = match major {
        1 => (rd16(b, 8)? as usize, 10),
        2 | 3 => (rd32(b, 8)? as usize, 12),
        v => bail!("{name}: npy version {v}"),
    };
    ensure!((start + hlen) % 64 == 0, "{name}: data not 64-byte aligned");
    let h = std::str::from_utf8(b.get(start..start + hlen).context("npy header truncated")?)?;
    let field = |k: &str| -> Result<&str> {
        let i = h
            .find(&format!("'{k}':"))
            .with_context(|| format!("{name}: no {k}"))?;
        Ok(h[i + k.len() + 3..].trim_start())
    };
    let descr = field("descr")?;
    let descr = descr
        .get(1..)
        .and_then(|d| d.split('\'').next())
        .context("descr")?
        .to_string();
    ensure!(
        field("fortran_order")?.starts_with("False"),
        "{name}: Fortran order"
    );
    let sh = field("shape")?;
    let sh = sh.strip_prefix('(').context("shape")?;
    let sh = &sh[..sh.find(')').context("shape")?];
    let shape: Vec<usize> = sh
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse())
        .collect::<Result<_, _>>()?;
    let size = match descr.as_str() {
        "<f4" | "<i4" => 4,
        "<u8" | "<f8" | "<i8" => 8,
        d => bail!("{name}: dtype {d}"),
    };
    let data = b[start + hlen..].to_vec();
    let bytes = shape
        .iter()
        .try_fold(size, |n: usize, &d| n.checked_mul(d))
        .with_context(|| format!("{name}: shape {shape:?} too large"))?;
    ensure!(
        data.len() == bytes,
        "{name}: {} data bytes for shape {shape:?}",
        data.len()
    );
    Ok(Array {
        name: name.trim_end_matches(".npy").to_string(),
        descr,
        shape,
        data,
    })
}

/// Parses a stored (uncompressed) `.npz`, checking every member's CRC.
pub fn parse_npz(b: &[u8]) -> Result<Vec<Array>> {
    ensure!(b.len() >= 22, "zip too short");
    let eocd = (0..=b.len() - 22)
        .rev()
        .find(|&i| rd32(b, i).ok() == Some(0x0605_4b50))
        .context("no end of central directory")?;
    let n = rd16(b, eocd + 10)? as usize;
    let mut at = rd32(b, eocd + 16)? as usize;
    let mut out = Vec::new();
    for _ in 0..n {
        ensure!(rd32(b, at)? == 0x0201_4b50, "bad central directory entry");
        ensure!(
            rd16(b, at + 10)? == 0,
            "compressed member (only stored is read here)"
        );
        let crc = rd32(b, at + 16)?;
        let size = rd32(b, at + 20)? as usize;
        let (nl, xl, cl) = (
            rd16(b, at + 28)? as usize,
            rd16(b, at + 30)? as usize,
            rd16(b, at + 32)? as usize,
        );
        let off = rd32(b, at + 42)? as usize;
        let name = std::str::from_utf8(b.get(at + 46..at + 46 + nl).context("name")?)?.to_string();
        at += 46 + nl + xl + cl;
        ensure!(rd32(b, off)? == 0x0403_4b50, "{name}: bad local header");
        let (lnl, lxl) = (rd16(b, off + 26)? as usize, rd16(b, off + 28)? as usize);
        let d0 = off + 30 + lnl + lxl;
        let data = b.get(d0..d0 + size).context("member truncated")?;
        ensure!(crc32(data) == crc, "{name}: CRC mismatch");
        out.push(parse_npy(&name, data)?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Found by the `npz` fuzz target: a shape without `(` panicked, a huge one overflowed.
    /// The header is edited to the same length, so only the shape is wrong.
    #[test]
    fn a_bad_or_huge_shape_is_an_error() {
        let good = npy_bytes(&Array::f32("obs", vec![2], vec![1.0, 2.0]));
        assert!(parse_npy("obs", &good).is_ok());
        let hlen = u16::from_le_bytes([good[8], good[9]]) as usize;
        let header = std::str::from_utf8(&good[10..10 + hlen]).unwrap();
        assert!(header.contains("'shape': (2,)"), "{header}");
        for bad in ["'shape': x2,)", "'shape': (9999999999999999999,)"] {
            let body = header.replace("'shape': (2,)", bad);
            let padded = format!("{:<w$}\n", body.trim_end(), w = hlen - 1);
            assert_eq!(padded.len(), hlen);
            let mut b = good[..10].to_vec();
            b.extend(padded.bytes());
            b.extend(&good[10 + hlen..]);
            let e = parse_npy("obs", &b).unwrap_err();
            println!("{bad}: {e:#}");
        }
    }

    #[test]
    fn crc_of_check_string() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn round_trip_and_header_layout() {
        let arrays = vec![
            Array::f32("obs", vec![2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.5]),
            Array::i32("trial", vec![3], vec![0, 1, -7]),
            Array::u64("seed", vec![1], vec![u64::MAX]),
        ];
        let z = npz_bytes(&arrays).unwrap();
        let back = parse_npz(&z).unwrap();
        assert_eq!(back, arrays);
        let npy = npy_bytes(&arrays[1]);
        assert_eq!(&npy[..8], b"\x93NUMPY\x01\x00");
        let hl = u16::from_le_bytes([npy[8], npy[9]]) as usize;
        assert_eq!((10 + hl) % 64, 0);
        let h = std::str::from_utf8(&npy[10..10 + hl]).unwrap();
        assert!(
            h.starts_with("{'descr': '<i4', 'fortran_order': False, 'shape': (3,), }"),
            "{h}"
        );
        assert!(h.ends_with('\n'));
    }
}
