//! The NumPy readers (`parse_npz`, and `parse_npy` for one member), which read back the
//! `.npz` files `ganglion collect export` writes: arbitrary bytes never panic; an archive
//! that parses is written back by `npz_bytes` and parses to the same arrays; arrays built
//! from the input survive write -> read unchanged.
#![no_main]

use ganglion_host::snake::npz::{npz_bytes, parse_npy, parse_npz, Array};
use libfuzzer_sys::fuzz_target;

/// Arrays of the three dtypes the writer produces, with small shapes and the input's
/// bytes as elements. Names are `[a-z0-9_]` as the exporter uses (the reader strips every
/// trailing `.npy`, so a name ending in `.npy` is not expected to come back).
fn arrays(data: &[u8]) -> Vec<Array> {
    let mut out = Vec::new();
    let mut rest = data;
    while let [h, dims @ ..] = rest {
        let rank = (*h as usize >> 2) % 4;
        if dims.len() < rank {
            break;
        }
        let shape: Vec<usize> = dims[..rank].iter().map(|d| (*d % 5) as usize).collect();
        let (descr, size) = [("<f4", 4), ("<i4", 4), ("<u8", 8)][(*h & 3) as usize % 3];
        let len = size * shape.iter().product::<usize>();
        let body = &dims[rank..];
        let mut bytes = body[..len.min(body.len())].to_vec();
        bytes.resize(len, 0);
        out.push(Array {
            name: format!("a{}_{}", out.len(), h),
            descr: descr.into(),
            shape,
            data: bytes,
        });
        rest = &body[len.min(body.len())..];
        if out.len() == 4 {
            break;
        }
    }
    out
}

fuzz_target!(|data: &[u8]| {
    // The member CRC stops most mutated archives before the .npy parser, so feed that
    // parser the raw bytes as well.
    let _ = parse_npy("fuzz.npy", data);
    if let Ok(a) = parse_npz(data) {
        let z = npz_bytes(&a).expect("small arrays fit a zip");
        assert_eq!(parse_npz(&z).expect("our own archive parses"), a);
    }
    let a = arrays(data);
    let z = npz_bytes(&a).expect("small arrays fit a zip");
    assert_eq!(parse_npz(&z).expect("our own archive parses"), a);
});
