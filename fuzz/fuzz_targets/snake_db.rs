//! The snake replay database reader (`GSNKDB` files, `Db::from_bytes`): arbitrary bytes
//! never panic (nor abort on a huge allocation), whatever parses serialises back to the
//! same bytes (a version-1 file: to a version-2 file that parses to the same), and every
//! well-formed file built from the input parses.
#![no_main]

use ganglion_host::snake::db::{Db, MAGIC, OBS, RECORD, VERSION};
use libfuzzer_sys::fuzz_target;

/// Windows W: the record is 1 + 3 + W * OBS + 2 * 2W floats (format in db.rs).
const W: usize = (RECORD - 4) / (OBS + 4);

/// A well-formed file: header, then trials of a few ticks whose numbers are the input's
/// bytes (repeated), so the reader sees arbitrary floats, seeds and indices.
fn well_formed(data: &[u8]) -> Vec<u8> {
    let pick = |i: usize| data.get(i % data.len().max(1)).copied().unwrap_or(0);
    let trials = (pick(0) % 4) as u32;
    let mut out = MAGIC.to_vec();
    for v in [VERSION, trials, W as u32, OBS as u32, RECORD as u32] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    let mut k = 1;
    let mut bytes = |n: usize, out: &mut Vec<u8>| {
        for _ in 0..n {
            out.push(pick(k));
            k += 1;
        }
    };
    bytes(4, &mut out); // dt
    for t in 0..trials {
        let ticks = (pick(t as usize + 1) % 3) as u32;
        bytes(4, &mut out); // trial index
        out.extend_from_slice(&ticks.to_le_bytes());
        // seed, start (3 f32), M, B, K diagonals (3 x 2W f32), then the records.
        bytes(8 + 4 * (3 + 6 * W) + 4 * RECORD * ticks as usize, &mut out);
    }
    // The version-2 trailer: the CRC-32 of everything before it.
    let crc = ganglion_protocol::crc::crc32(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

fuzz_target!(|data: &[u8]| {
    if let Ok(db) = Db::from_bytes(data) {
        // The format has no slack (the reader checks the length and the CRC), so bytes must
        // match; a version-1 file comes back as version 2, which reads back the same.
        let again = db.to_bytes();
        if data.get(8..12) == Some(&VERSION.to_le_bytes()[..]) {
            assert_eq!(again, data);
        } else {
            let back = Db::from_bytes(&again).expect("version 2 of a version-1 file parses");
            assert_eq!(back.to_bytes(), again);
        }
    }
    let file = well_formed(data);
    let db = Db::from_bytes(&file).expect("a well-formed database parses");
    assert_eq!(db.to_bytes(), file);
    // One byte short or one byte over is an error, not a panic or a shorter database.
    assert!(Db::from_bytes(&file[..file.len() - 1]).is_err());
    let mut longer = file;
    longer.push(0);
    assert!(Db::from_bytes(&longer).is_err());
});
