//! TensorBoard event files: every metrics.csv column of a training run as a scalar, the
//! convention of SB3, RLlib and CleanRL (`RUN_DIR/tensorboard/events.out.tfevents.*`).
//!
//! The format is TFRecord framing around protobuf `Event` messages. Only what scalars need is
//! written, so it is encoded here (about a hundred lines, against a protobuf code generator
//! and TensorFlow's `.proto` files as build dependencies):
//!
//! ```text
//! record  = u64 LE length, u32 LE masked-crc32c(length bytes), data, u32 LE masked-crc32c(data)
//! Event   = 1: double wall_time, 2: int64 step, 3: string file_version | 5: Summary summary
//! Summary = 1: repeated Value;  Value = 1: string tag, 2: float simple_value
//! ```
//!
//! masked-crc32c(x) = ((c >> 15) | (c << 17)) + 0xa282ead8 with c the CRC-32C (Castagnoli)
//! of x, as TensorFlow's `tensorflow/core/lib/hash/crc32c.h` masks it.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// CRC-32C (Castagnoli) of `data`: the protocol's, which its upload transfers use.
fn crc32c(data: &[u8]) -> u32 {
    ganglion_protocol::crc::transfer_crc(data)
}

fn masked_crc(data: &[u8]) -> u32 {
    let c = crc32c(data);
    c.rotate_right(15).wrapping_add(0xA282_EAD8)
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// A length-delimited field (wire type 2).
fn bytes_field(out: &mut Vec<u8>, field: u64, b: &[u8]) {
    varint(out, field << 3 | 2);
    varint(out, b.len() as u64);
    out.extend_from_slice(b);
}

/// An `Event` with `wall_time`, `step` and either a file version or a summary of scalars.
fn event(wall_time: f64, step: i64, body: EventBody<'_>) -> Vec<u8> {
    let mut e = Vec::new();
    varint(&mut e, 1 << 3 | 1); // wall_time: double (fixed64)
    e.extend_from_slice(&wall_time.to_le_bytes());
    varint(&mut e, 2 << 3); // step: int64 (varint, two's complement)
    varint(&mut e, step as u64);
    match body {
        EventBody::Version(v) => bytes_field(&mut e, 3, v.as_bytes()),
        EventBody::Scalars(values) => {
            let mut summary = Vec::new();
            for (tag, v) in values {
                let mut value = Vec::new();
                bytes_field(&mut value, 1, tag.as_bytes());
                varint(&mut value, 2 << 3 | 5); // simple_value: float (fixed32)
                value.extend_from_slice(&v.to_le_bytes());
                bytes_field(&mut summary, 1, &value);
            }
            bytes_field(&mut e, 5, &summary);
        }
    }
    e
}

enum EventBody<'a> {
    Version(&'a str),
    Scalars(&'a [(&'a str, f32)]),
}

/// Appends scalar events to one event file.
#[derive(Debug)]
pub(crate) struct EventWriter {
    out: BufWriter<File>,
    path: PathBuf,
}

fn now_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl EventWriter {
    /// A new event file in `dir` (created if missing), named as TensorBoard's readers
    /// expect (`events.out.tfevents.<unix seconds>.<name>`), starting with its version event.
    pub(crate) fn create(dir: &Path) -> std::io::Result<EventWriter> {
        std::fs::create_dir_all(dir)?;
        let t = now_s();
        // Two runs in one second (a resume) get distinct files: TensorBoard reads them all.
        let mut path;
        let mut k = 0u32;
        loop {
            path = dir.join(format!(
                "events.out.tfevents.{}.ganglion{}",
                t as u64,
                if k == 0 {
                    String::new()
                } else {
                    format!(".{k}")
                }
            ));
            if !path.exists() {
                break;
            }
            k += 1;
        }
        let mut w = EventWriter {
            out: BufWriter::new(File::create(&path)?),
            path,
        };
        w.record(&event(t, 0, EventBody::Version("brain.Event:2")))?;
        w.out.flush()?;
        Ok(w)
    }

    /// The file's path.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    fn record(&mut self, data: &[u8]) -> std::io::Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        self.out.write_all(&len)?;
        self.out.write_all(&masked_crc(&len).to_le_bytes())?;
        self.out.write_all(data)?;
        self.out.write_all(&masked_crc(data).to_le_bytes())
    }

    /// One event of scalars at `step` (written through at once, so a reader following the
    /// run sees it).
    pub(crate) fn scalars(&mut self, step: i64, values: &[(&str, f32)]) -> std::io::Result<()> {
        if values.is_empty() {
            return Ok(());
        }
        self.record(&event(now_s(), step, EventBody::Scalars(values)))?;
        self.out.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_is_castagnolis() {
        // The check value of CRC-32C (RFC 3720 appendix B.4 and every CRC catalogue).
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(b""), 0);
    }

    #[test]
    fn records_frame_their_events() {
        let dir = std::env::temp_dir().join(format!("ganglion-tb-{}", std::process::id()));
        let mut w = EventWriter::create(&dir).unwrap();
        w.scalars(3, &[("reward_mean", 1.5), ("success", 1.0)])
            .unwrap();
        let path = w.path().to_path_buf();
        drop(w);
        let bytes = std::fs::read(&path).unwrap();
        // Walk the records: lengths and both CRCs hold, two events.
        let (mut at, mut n) = (0, 0);
        while at < bytes.len() {
            let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
            let lc = u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap());
            assert_eq!(lc, masked_crc(&bytes[at..at + 8]));
            let data = &bytes[at + 12..at + 12 + len];
            let dc = u32::from_le_bytes(bytes[at + 12 + len..at + 16 + len].try_into().unwrap());
            assert_eq!(dc, masked_crc(data));
            at += 16 + len;
            n += 1;
        }
        assert_eq!(n, 2);
        // The second event carries the tags and the float bits.
        let text = String::from_utf8_lossy(&bytes);
        assert!(text.contains("reward_mean") && text.contains("brain.Event:2"));
        assert!(bytes
            .windows(4)
            .any(|w| w == 1.5f32.to_le_bytes().as_slice()));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
