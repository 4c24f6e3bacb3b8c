//! NumPy `.npz` files (a zip archive of `.npy` arrays, stored uncompressed), written and read
//! without dependencies, so `np.load("OUT.npz")` opens what `ganglion collect export` writes.
//!
//! Each member is `<name>.npy` in format 1.0: the magic `\x93NUMPY`, version 1.0, a u16
//! header length, then a Python dict literal `{'descr': '<f4', 'fortran_order': False,
//! 'shape': (N, 6, 7), }` padded with spaces and a newline so the data starts on a 64-byte
//! boundary, then the C-order little-endian data. The zip has no compression, no zip64
//! (members < 4 GiB) and a CRC-32 per member.

use crate::error::dims;

/// Why bytes are not a NumPy archive or array this reader takes, or why arrays cannot be
/// written as one. A member is named as it is in the archive (`obs.npy`); byte offsets are
/// from the start of the archive.
#[derive(Debug, thiserror::Error)]
pub enum NpzError {
    /// An array read as one element type holds another.
    #[error("array {name} is {descr}, not {wanted}")]
    WrongDtype {
        /// The array.
        name: String,
        /// Its dtype descriptor.
        descr: String,
        /// The descriptor asked for.
        wanted: &'static str,
    },
    /// An array too large for a zip without zip64 (4 GiB).
    #[error("array {name} too large for a zip without zip64")]
    TooLarge {
        /// The array.
        name: String,
    },
    /// Shorter than the end-of-directory record of an empty archive (22 bytes).
    #[error("zip too short ({len} bytes)")]
    TooShort {
        /// Bytes given.
        len: usize,
    },
    /// No end-of-central-directory record.
    #[error("no end of central directory")]
    NoEndOfDirectory,
    /// A record reaches past the end of the bytes.
    #[error("zip truncated at byte {at}")]
    Truncated {
        /// Where the record starts.
        at: usize,
    },
    /// A central directory entry has the wrong signature.
    #[error("bad central directory entry at byte {at}")]
    BadDirectoryEntry {
        /// Where it starts.
        at: usize,
    },
    /// A compressed member (only stored members are read).
    #[error("compressed member at byte {at} (only stored is read here)")]
    Compressed {
        /// Its directory entry.
        at: usize,
    },
    /// A member's name is not UTF-8.
    #[error("the name of the member at byte {at} is not UTF-8")]
    NameNotUtf8 {
        /// Its directory entry.
        at: usize,
        /// Where the UTF-8 check failed.
        #[source]
        source: std::str::Utf8Error,
    },
    /// A member's local header has the wrong signature.
    #[error("{member}: bad local header")]
    BadLocalHeader {
        /// The member.
        member: String,
    },
    /// A member's data reaches past the end of the bytes.
    #[error("{member}: member truncated")]
    MemberTruncated {
        /// The member.
        member: String,
    },
    /// A member's CRC-32 does not match its data.
    #[error("{member}: CRC mismatch")]
    Crc {
        /// The member.
        member: String,
    },
    /// A member does not start with the `.npy` magic.
    #[error("{member}: not a .npy")]
    NotNpy {
        /// The member.
        member: String,
    },
    /// A `.npy` shorter than its preamble or header.
    #[error("{member}: npy truncated")]
    NpyTruncated {
        /// The member.
        member: String,
    },
    /// A `.npy` format version this reader does not read.
    #[error("{member}: npy version {version}")]
    NpyVersion {
        /// The member.
        member: String,
        /// The major version found.
        version: u8,
    },
    /// The array data does not start on a 64-byte boundary.
    #[error("{member}: data not 64-byte aligned")]
    Unaligned {
        /// The member.
        member: String,
    },
    /// The `.npy` header is not UTF-8.
    #[error("{member}: npy header is not UTF-8")]
    HeaderNotUtf8 {
        /// The member.
        member: String,
        /// Where the UTF-8 check failed.
        #[source]
        source: std::str::Utf8Error,
    },
    /// A key of the `.npy` header is missing or unreadable.
    #[error("{member}: no readable `{key}` in the npy header")]
    HeaderKey {
        /// The member.
        member: String,
        /// `descr`, `fortran_order` or `shape`.
        key: &'static str,
    },
    /// The array is in Fortran order (only C order is read).
    #[error("{member}: Fortran order")]
    FortranOrder {
        /// The member.
        member: String,
    },
    /// A shape dimension is not a number.
    #[error("{member}: shape dimension `{text}`")]
    BadDimension {
        /// The member.
        member: String,
        /// The dimension's text.
        text: String,
        /// The parser's complaint.
        #[source]
        source: std::num::ParseIntError,
    },
    /// A dtype this reader does not read.
    #[error("{member}: dtype {descr}")]
    UnsupportedDtype {
        /// The member.
        member: String,
        /// Its descriptor.
        descr: String,
    },
    /// A shape whose byte size overflows.
    #[error("{member}: shape {shape} too large")]
    ShapeTooLarge {
        /// The member.
        member: String,
        /// The shape, e.g. `[2, 3]`.
        shape: String,
    },
    /// The data length does not match the shape.
    #[error("{member}: {got} data bytes for shape {shape}")]
    DataLength {
        /// The member.
        member: String,
        /// Data bytes found.
        got: usize,
        /// The shape, e.g. `[2, 3]`.
        shape: String,
    },
}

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
    fn expect_dtype(&self, wanted: &'static str) -> Result<(), NpzError> {
        if self.descr == wanted {
            Ok(())
        } else {
            Err(NpzError::WrongDtype {
                name: self.name.clone(),
                descr: self.descr.clone(),
                wanted,
            })
        }
    }
    /// The data as f32 (for `<f4` arrays).
    pub fn as_f32(&self) -> Result<Vec<f32>, NpzError> {
        self.expect_dtype("<f4")?;
        Ok(self
            .data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }
    /// The data as i32 (for `<i4` arrays).
    pub fn as_i32(&self) -> Result<Vec<i32>, NpzError> {
        self.expect_dtype("<i4")?;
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
pub fn npz_bytes(arrays: &[Array]) -> Result<Vec<u8>, NpzError> {
    let mut out = Vec::new();
    let mut central = Vec::new();
    for a in arrays {
        let data = npy_bytes(a);
        if data.len() >= u32::MAX as usize || out.len() >= u32::MAX as usize {
            return Err(NpzError::TooLarge {
                name: a.name.clone(),
            });
        }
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

fn rd16(b: &[u8], at: usize) -> Option<u16> {
    let s = b.get(at..at.checked_add(2)?)?;
    Some(u16::from_le_bytes([s[0], s[1]]))
}
fn rd32(b: &[u8], at: usize) -> Option<u32> {
    let s = b.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

/// Parses one `.npy` member (format 1.0 or 2.0, C order).
pub fn parse_npy(name: &str, b: &[u8]) -> Result<Array, NpzError> {
    let member = || name.to_string();
    let truncated = || NpzError::NpyTruncated { member: member() };
    if !b.starts_with(b"\x93NUMPY") {
        return Err(NpzError::NotNpy { member: member() });
    }
    let major = *b.get(6).ok_or_else(truncated)?;
    let (hlen, start) = match major {
        1 => (rd16(b, 8).ok_or_else(truncated)? as usize, 10),
        2 | 3 => (rd32(b, 8).ok_or_else(truncated)? as usize, 12),
        v => {
            return Err(NpzError::NpyVersion {
                member: member(),
                version: v,
            })
        }
    };
    if (start + hlen) % 64 != 0 {
        return Err(NpzError::Unaligned { member: member() });
    }
    let h = std::str::from_utf8(b.get(start..start + hlen).ok_or_else(truncated)?).map_err(
        |source| NpzError::HeaderNotUtf8 {
            member: member(),
            source,
        },
    )?;
    let missing = |key: &'static str| NpzError::HeaderKey {
        member: member(),
        key,
    };
    let field = |key: &'static str| -> Result<&str, NpzError> {
        let i = h.find(&format!("'{key}':")).ok_or_else(|| missing(key))?;
        Ok(h[i + key.len() + 3..].trim_start())
    };
    let descr = field("descr")?;
    let descr = descr
        .get(1..)
        .and_then(|d| d.split('\'').next())
        .ok_or_else(|| missing("descr"))?
        .to_string();
    if !field("fortran_order")?.starts_with("False") {
        return Err(NpzError::FortranOrder { member: member() });
    }
    let sh = field("shape")?;
    let sh = sh.strip_prefix('(').ok_or_else(|| missing("shape"))?;
    let sh = &sh[..sh.find(')').ok_or_else(|| missing("shape"))?];
    let shape: Vec<usize> = sh
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse().map_err(|source| NpzError::BadDimension {
                member: member(),
                text: s.to_string(),
                source,
            })
        })
        .collect::<Result<_, _>>()?;
    let size = match descr.as_str() {
        "<f4" | "<i4" => 4,
        "<u8" | "<f8" | "<i8" => 8,
        _ => {
            return Err(NpzError::UnsupportedDtype {
                member: member(),
                descr,
            })
        }
    };
    let data = b[start + hlen..].to_vec();
    let bytes = shape
        .iter()
        .try_fold(size, |n: usize, &d| n.checked_mul(d))
        .ok_or_else(|| NpzError::ShapeTooLarge {
            member: member(),
            shape: dims(&shape),
        })?;
    if data.len() != bytes {
        return Err(NpzError::DataLength {
            member: member(),
            got: data.len(),
            shape: dims(&shape),
        });
    }
    Ok(Array {
        name: name.trim_end_matches(".npy").to_string(),
        descr,
        shape,
        data,
    })
}

/// Parses a stored (uncompressed) `.npz`, checking every member's CRC.
pub fn parse_npz(b: &[u8]) -> Result<Vec<Array>, NpzError> {
    if b.len() < 22 {
        return Err(NpzError::TooShort { len: b.len() });
    }
    let eocd = (0..=b.len() - 22)
        .rev()
        .find(|&i| rd32(b, i) == Some(0x0605_4b50))
        .ok_or(NpzError::NoEndOfDirectory)?;
    let r16 = |at: usize| rd16(b, at).ok_or(NpzError::Truncated { at });
    let r32 = |at: usize| rd32(b, at).ok_or(NpzError::Truncated { at });
    let n = r16(eocd + 10)? as usize;
    let mut at = r32(eocd + 16)? as usize;
    let mut out = Vec::new();
    for _ in 0..n {
        if r32(at)? != 0x0201_4b50 {
            return Err(NpzError::BadDirectoryEntry { at });
        }
        if r16(at + 10)? != 0 {
            return Err(NpzError::Compressed { at });
        }
        let crc = r32(at + 16)?;
        let size = r32(at + 20)? as usize;
        let (nl, xl, cl) = (
            r16(at + 28)? as usize,
            r16(at + 30)? as usize,
            r16(at + 32)? as usize,
        );
        let off = r32(at + 42)? as usize;
        let name = b
            .get(at + 46..at + 46 + nl)
            .ok_or(NpzError::Truncated { at: at + 46 })?;
        let name = std::str::from_utf8(name)
            .map_err(|source| NpzError::NameNotUtf8 { at, source })?
            .to_string();
        at += 46 + nl + xl + cl;
        if r32(off)? != 0x0403_4b50 {
            return Err(NpzError::BadLocalHeader { member: name });
        }
        let (lnl, lxl) = (r16(off + 26)? as usize, r16(off + 28)? as usize);
        let d0 = off + 30 + lnl + lxl;
        let Some(data) = b.get(d0..d0 + size) else {
            return Err(NpzError::MemberTruncated { member: name });
        };
        if crc32(data) != crc {
            return Err(NpzError::Crc { member: name });
        }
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
            assert!(
                matches!(
                    e,
                    NpzError::HeaderKey { key: "shape", .. } | NpzError::ShapeTooLarge { .. }
                ),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn a_truncated_archive_is_a_format_error() {
        let z = npz_bytes(&[Array::f32("obs", vec![2], vec![1.0, 2.0])]).unwrap();
        // Cut anywhere: an error, never a panic; cut inside the member data, the member is
        // named (the directory is gone, so the end record is not found).
        for n in [0, 10, 21, z.len() / 2, z.len() - 1] {
            let e = parse_npz(&z[..n]).unwrap_err();
            assert!(
                matches!(e, NpzError::TooShort { .. } | NpzError::NoEndOfDirectory),
                "{n}: {e}"
            );
        }
        // The end record intact but a member's data cut short: named by the member.
        let mut cut = z.clone();
        let size_at = z.len() - 22 - 46 - "obs.npy".len() + 20;
        cut[size_at..size_at + 4].copy_from_slice(&(1u32 << 20).to_le_bytes());
        let e = parse_npz(&cut).unwrap_err();
        assert_eq!(e.to_string(), "obs.npy: member truncated");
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
