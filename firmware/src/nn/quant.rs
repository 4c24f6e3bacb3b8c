//! The quantizer (host only): a [`FloatNet`] plus calibration inputs -> policy blob bytes.
//!
//! Activation scales come from the largest magnitude each tensor takes over the calibration
//! run, times a headroom factor; weights get one symmetric scale per output channel (per gate
//! row for the LSTM); biases are int32 at the accumulator scale; every multiplier is encoded as
//! (M, S) by [`encode_multiplier`].

// Never on the MCU and never on bus data: host-only (std) code: shapes are checked by `FloatNet::dims` before any indexing.
#![allow(clippy::indexing_slicing)]
use super::dense::pack;
use super::fixed::encode_multiplier;
use super::float_ref::{FloatNet, FloatNetError, FloatOp};
use super::{Activation, WeightType};
use ganglion_protocol::blob::{
    matrix_bytes, pad4, BlobBuilder, BlobHeader, OpDesc, OpKind, HEADER_LEN, MAX_OPS,
    OP_RECORD_LEN, Q15_SCALE,
};
use std::string::ToString;
use std::vec;
use std::vec::Vec;

/// Quantizer settings.
#[derive(Clone, Debug, PartialEq)]
pub struct QuantOptions {
    /// Policy id written into the blob.
    pub policy_id: u32,
    /// Policy version written into the blob.
    pub policy_version: u32,
    /// Activation range = calibration max |x| times this (values beyond saturate).
    pub headroom: f64,
}

impl Default for QuantOptions {
    fn default() -> Self {
        QuantOptions {
            policy_id: 0,
            policy_version: 1,
            headroom: 1.25,
        }
    }
}

/// What the quantizer chose.
#[derive(Clone, Debug, PartialEq)]
pub struct QuantReport {
    /// Scale of every tensor (input first).
    pub tensor_scales: Vec<f32>,
    /// Largest |value| of every tensor over the calibration run.
    pub tensor_ranges: Vec<f64>,
    /// Fractional bits of the LSTM cell state, if there is an LSTM.
    pub cell_frac: Option<u8>,
    /// Blob length in bytes.
    pub blob_len: usize,
}

fn i32s(v: &[i32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Per-row symmetric quantization of a row-major matrix: (values, scale per row).
fn quant_rows(w: &[f32], rows: usize, cols: usize, qmax: f64) -> (Vec<i32>, Vec<f64>) {
    let mut q = vec![0i32; rows * cols];
    let mut scales = vec![1.0; rows];
    for r in 0..rows {
        let row = &w[r * cols..(r + 1) * cols];
        let m = row.iter().fold(0f64, |a, v| a.max((*v as f64).abs()));
        let s = if m > 0.0 { m / qmax } else { 1.0 };
        scales[r] = s;
        for (c, v) in row.iter().enumerate() {
            q[r * cols + c] = libm::round(*v as f64 / s).clamp(-qmax, qmax) as i32;
        }
    }
    (q, scales)
}

fn scale_for(range: f64, headroom: f64) -> f32 {
    let r = range * headroom;
    if r > 0.0 && r.is_finite() {
        (r / 32767.0) as f32
    } else {
        (1.0 / 32767.0) as f32
    }
}

/// Quantize `net` with calibration `episodes` (each a sequence of observations, run in order
/// from a zero recurrent state). Returns the blob bytes and what was chosen.
pub fn quantize(
    net: &FloatNet,
    episodes: &[Vec<Vec<f32>>],
    opts: &QuantOptions,
) -> Result<(Vec<u8>, QuantReport), FloatNetError> {
    let dims = net.dims()?;
    if net.ops.len() > MAX_OPS {
        return Err(FloatNetError("too many ops for a blob".to_string()));
    }
    // Calibration: max |x| per tensor and of the LSTM cell.
    let mut ranges = vec![0f64; dims.len()];
    let mut cell_max = 0f64;
    let mut any = false;
    for ep in episodes {
        let mut st = net.new_state();
        for obs in ep {
            let x: Vec<f64> = obs.iter().map(|v| *v as f64).collect();
            let out = net.forward(&mut st, &x)?;
            for (r, t) in ranges.iter_mut().zip(&out.tensors) {
                *r = t.iter().fold(*r, |a, v| a.max(v.abs()));
            }
            cell_max = out.cell.iter().fold(cell_max, |a, v| a.max(v.abs()));
            any = true;
        }
    }
    if !any {
        return Err(FloatNetError("no calibration inputs".to_string()));
    }
    let h = opts.headroom.max(1.0);
    // Scales: same-scale ops inherit, Q15 outputs are fixed, the rest from calibration.
    let mut scales = vec![0f32; dims.len()];
    scales[0] = scale_for(ranges[0], h);
    for (i, op) in net.ops.iter().enumerate() {
        scales[i + 1] = match op {
            FloatOp::Relu { input } | FloatOp::Relu6 { input } | FloatOp::Linear { input } => {
                scales[*input]
            }
            FloatOp::Lstm { .. } | FloatOp::Softmax { .. } | FloatOp::Sigmoid { .. } => Q15_SCALE,
            FloatOp::Dense {
                act: Activation::Relu6,
                ..
            }
            | FloatOp::Add {
                act: Activation::Relu6,
                ..
            } => scale_for(ranges[i + 1].min(6.0 / h), h),
            _ => scale_for(ranges[i + 1], h),
        };
    }
    let cell_frac = {
        let r = (cell_max * h).max(1e-6);
        let f = libm::floor(libm::log2(32767.0 / r)).clamp(0.0, 15.0);
        f as u8
    };
    let mut cap = HEADER_LEN + MAX_OPS * OP_RECORD_LEN + 4;
    for (i, op) in net.ops.iter().enumerate() {
        let n = dims[op.input()];
        cap += match op {
            FloatOp::Dense {
                out_dim,
                weight_type,
                ..
            } => 12 * out_dim + 4 + matrix_bytes(*out_dim, n, *weight_type),
            FloatOp::Lstm { hidden, .. } => {
                20 * 4 * hidden
                    + 8
                    + matrix_bytes(4 * hidden, n, WeightType::I8)
                    + matrix_bytes(4 * hidden, *hidden, WeightType::I8)
            }
            _ => 16,
        };
        let _ = i;
    }
    let mut buf = vec![0u8; cap];
    let header = BlobHeader {
        policy_id: opts.policy_id,
        policy_version: opts.policy_version,
        input_dim: net.input_dim as u16,
        input_scale: scales[0],
    };
    let mut b = BlobBuilder::new(&mut buf, header);
    let perr = |e: ganglion_protocol::blob::BlobError| FloatNetError(e.to_string());
    for (i, op) in net.ops.iter().enumerate() {
        let inp = op.input();
        let n = dims[inp];
        let s_in = scales[inp] as f64;
        let s_out = scales[i + 1];
        let mut desc = OpDesc {
            kind: OpKind::Dense,
            act: Activation::None,
            wtype: WeightType::None,
            input: inp as u8,
            input2: 0,
            aux: 0,
            out_dim: dims[i + 1] as u16,
            out_scale: s_out,
        };
        match op {
            FloatOp::Dense {
                out_dim,
                weights,
                bias,
                act,
                weight_type,
                ..
            } => {
                let m = *out_dim;
                let qmax = if *weight_type == WeightType::I16 {
                    32767.0
                } else {
                    127.0
                };
                let (q, sw) = quant_rows(weights, m, n, qmax);
                let bq: Vec<i32> = (0..m)
                    .map(|r| {
                        libm::round(bias[r] as f64 / (s_in * sw[r]))
                            .clamp(i32::MIN as f64, i32::MAX as f64) as i32
                    })
                    .collect();
                let (mut mult, mut shift) = (Vec::new(), Vec::new());
                for s in &sw {
                    let (mm, ss) = encode_multiplier(s_in * s / s_out as f64);
                    mult.push(mm);
                    shift.push(ss);
                }
                let mut packed = vec![0u8; matrix_bytes(m, n, *weight_type)];
                let ok = if *weight_type == WeightType::I16 {
                    let q16: Vec<i16> = q.iter().map(|v| *v as i16).collect();
                    pack(&q16, m, n, &mut packed)
                } else {
                    let q8: Vec<i8> = q.iter().map(|v| *v as i8).collect();
                    pack(&q8, m, n, &mut packed)
                };
                if !ok {
                    return Err(FloatNetError(std::format!("op {i}: packing failed")));
                }
                desc.act = *act;
                desc.wtype = *weight_type;
                b.push_op(desc, &[&i32s(&bq), &i32s(&mult), &shift, &packed])
                    .map_err(perr)?;
            }
            FloatOp::Relu { .. } | FloatOp::Relu6 { .. } | FloatOp::Linear { .. } => {
                desc.kind = match op {
                    FloatOp::Relu { .. } => OpKind::Relu,
                    FloatOp::Relu6 { .. } => OpKind::Relu6,
                    _ => OpKind::Linear,
                };
                b.push_op(desc, &[]).map_err(perr)?;
            }
            FloatOp::Add { b: b2, act, .. } => {
                let (ma, sa) = encode_multiplier(s_in / s_out as f64);
                let (mb, sb) = encode_multiplier(scales[*b2] as f64 / s_out as f64);
                desc.kind = OpKind::Add;
                desc.act = *act;
                desc.input2 = *b2 as u8;
                b.push_op(desc, &[&i32s(&[ma, sa as i32, mb, sb as i32])])
                    .map_err(perr)?;
            }
            FloatOp::Softmax { .. } | FloatOp::Sigmoid { .. } => {
                let (m, s) = encode_multiplier(s_in * 4096.0);
                desc.kind = if matches!(op, FloatOp::Softmax { .. }) {
                    OpKind::Softmax
                } else {
                    OpKind::Sigmoid
                };
                b.push_op(desc, &[&i32s(&[m, s as i32])]).map_err(perr)?;
            }
            FloatOp::Lstm {
                hidden,
                w_x,
                w_h,
                bias,
                ..
            } => {
                let hd = *hidden;
                let g = 4 * hd;
                let (qx, swx) = quant_rows(w_x, g, n, 127.0);
                let (qh, swh) = quant_rows(w_h, g, hd, 127.0);
                let bq: Vec<i32> = (0..g)
                    .map(|r| {
                        libm::round(bias[r] as f64 / (s_in * swx[r]))
                            .clamp(i32::MIN as f64, i32::MAX as f64) as i32
                    })
                    .collect();
                let (mut mx, mut sx, mut mh, mut sh) =
                    (Vec::new(), Vec::new(), Vec::new(), Vec::new());
                for r in 0..g {
                    let (m, s) = encode_multiplier(s_in * swx[r] * 4096.0);
                    mx.push(m);
                    sx.push(s);
                    let (m, s) = encode_multiplier(Q15_SCALE as f64 * swh[r] * 4096.0);
                    mh.push(m);
                    sh.push(s);
                }
                let q8x: Vec<i8> = qx.iter().map(|v| *v as i8).collect();
                let q8h: Vec<i8> = qh.iter().map(|v| *v as i8).collect();
                let mut px = vec![0u8; matrix_bytes(g, n, WeightType::I8)];
                let mut ph = vec![0u8; matrix_bytes(g, hd, WeightType::I8)];
                if !(pack(&q8x, g, n, &mut px) && pack(&q8h, g, hd, &mut ph)) {
                    return Err(FloatNetError(std::format!("op {i}: packing failed")));
                }
                desc.kind = OpKind::Lstm;
                desc.wtype = WeightType::I8;
                desc.aux = cell_frac;
                b.push_op(
                    desc,
                    &[&i32s(&bq), &i32s(&mx), &sx, &i32s(&mh), &sh, &px, &ph],
                )
                .map_err(perr)?;
            }
        }
    }
    let len = b.finish().map_err(perr)?;
    buf.truncate(len);
    let has_lstm = net.ops.iter().any(|o| matches!(o, FloatOp::Lstm { .. }));
    let _ = pad4(0);
    Ok((
        buf,
        QuantReport {
            tensor_scales: scales,
            tensor_ranges: ranges,
            cell_frac: has_lstm.then_some(cell_frac),
            blob_len: len,
        },
    ))
}

/// A seeded calibration set: `sequences` roll-outs of `len` inputs of `dim` values, each
/// uniform in [-1, 1) from [`super::Rng`] with `seed`. The tests' and fixtures' stand-in for
/// recorded observations: the same seed gives the same set (and so the same scales) for a
/// network and any edit of it.
pub fn seeded_calibration(
    seed: u64,
    sequences: usize,
    len: usize,
    dim: usize,
) -> Vec<Vec<Vec<f32>>> {
    let mut rng = super::Rng::new(seed);
    (0..sequences)
        .map(|_| {
            (0..len)
                .map(|_| {
                    (0..dim)
                        .map(|_| (rng.uniform() as f32 - 0.5) * 2.0)
                        .collect()
                })
                .collect()
        })
        .collect()
}

/// The reference blobs every build measures and checksums (the `qemu-mps2` image, the host's
/// `tick_checksum` example, the benches): the hexapod network with seed 2019 calibrated on
/// gait-like inputs (policy id 2), and the authors' snake actor from `snake_json` (policy
/// id 1). Deterministic: the same bytes on every machine.
pub fn reference_blobs(snake_json: &str) -> Result<(Vec<u8>, Vec<u8>), FloatNetError> {
    let mut rng = super::Rng::new(3);
    let calib: Vec<Vec<Vec<f32>>> = vec![(0..60)
        .map(|t| {
            let w = t as f64 * 0.114;
            (0..7)
                .map(|k| (libm::sin(w + k as f64) * 0.5 + (rng.uniform() - 0.5) * 0.1) as f32)
                .collect()
        })
        .collect()];
    let (hex, _) = quantize(
        &FloatNet::hexapod(2019),
        &calib,
        &QuantOptions {
            policy_id: 2,
            ..Default::default()
        },
    )?;
    let snake = FloatNet::from_paper_snake_json(snake_json)?;
    let states: Vec<Vec<f32>> = (0..60)
        .map(|t| {
            let tau = (t % 20) as f32 / 20.0;
            vec![
                tau,
                core::f32::consts::FRAC_PI_2,
                3.0 * core::f32::consts::PI,
                3.5 - 0.05 * t as f32,
                0.02 * t as f32 - 0.6,
                core::f32::consts::FRAC_PI_4,
                3.0 * core::f32::consts::PI,
            ]
        })
        .collect();
    let (sb, _) = quantize(
        &snake,
        &[states],
        &QuantOptions {
            policy_id: 1,
            ..Default::default()
        },
    )?;
    Ok((hex, sb))
}
