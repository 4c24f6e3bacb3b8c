//! The inference engine: a [`Plan`] made from a validated blob, a [`Policy`] (plan + the blob
//! bytes, weights used in place), static buffers ([`Workspace`], [`AgentState`]) and the
//! weight bank ([`PolicyBank`]) the controller keeps two of.

use super::dense::{dense, Clamp, MAX_ROWS};
use super::fixed::{quantize_input, rq_i32, sat16};
use super::lstm::{lstm_step, LstmParams, LstmScratch};
use super::tables::{exp_neg_q30, sigmoid_q15};
use super::NnError;
use ganglion_protocol::blob::{
    Activation, Blob, BlobHeader, OpInfo, OpKind, WeightType, MAX_ACTIONS, MAX_AUX, MAX_DIM,
    MAX_LSTM_HIDDEN, MAX_OPS, MAX_SECTIONS, MAX_VALUES,
};

/// Capacity of one weight bank in bytes (the hexapod network in int8 is about 235 KB).
pub const MAX_BLOB_LEN: usize = 256 * 1024;

/// One op of a plan: the blob's op record plus values derived once at load time.
#[derive(Clone, Copy, Debug)]
struct PlanOp {
    kind: OpKind,
    wtype: WeightType,
    input: u8,
    input2: u8,
    in_dim: u16,
    out_dim: u16,
    cell_frac: u8,
    clamp: Clamp,
    out_scale: f32,
    sections: [(u32, u32); MAX_SECTIONS],
}

/// The executable form of a blob: shapes, section offsets and derived constants. Holds no
/// borrow, so it can live next to the bytes it describes (see [`PolicyBank`]).
#[derive(Clone, Debug)]
pub struct Plan {
    ops: [Option<PlanOp>; MAX_OPS],
    n_ops: usize,
    header: BlobHeader,
    input_inv_scale: f32,
    blob_len: usize,
    crc: u32,
    n_actions: usize,
    n_values: usize,
    n_aux: usize,
    lstm_hidden: usize,
}

fn clamp_for(act: Activation, scale: f32) -> Clamp {
    match act {
        Activation::None => Clamp::NONE,
        Activation::Relu => Clamp {
            lo: 0,
            hi: i16::MAX,
        },
        Activation::Relu6 => {
            let six = libm::roundf(6.0 / scale);
            let hi = if six >= 32767.0 { i16::MAX } else { six as i16 };
            Clamp { lo: 0, hi }
        }
    }
}

impl Plan {
    /// Build the plan of a validated blob.
    pub fn new(blob: &Blob<'_>) -> Result<Plan, NnError> {
        let mut ops: [Option<PlanOp>; MAX_OPS] = [None; MAX_OPS];
        let (mut n_actions, mut n_values, mut n_aux, mut lstm_hidden) = (0, 0, 0, 0);
        for (slot, info) in ops.iter_mut().zip(blob.ops()) {
            let OpInfo {
                desc,
                in_dim,
                sections,
                ..
            } = *info;
            let clamp = match desc.kind {
                OpKind::Dense | OpKind::Add => clamp_for(desc.act, desc.out_scale),
                OpKind::Relu => clamp_for(Activation::Relu, desc.out_scale),
                OpKind::Relu6 => clamp_for(Activation::Relu6, desc.out_scale),
                _ => Clamp::NONE,
            };
            match desc.kind {
                OpKind::Softmax => n_actions = desc.out_dim as usize,
                OpKind::Linear => n_values = desc.out_dim as usize,
                OpKind::Sigmoid => n_aux += desc.out_dim as usize,
                OpKind::Lstm => lstm_hidden = desc.out_dim as usize,
                _ => {}
            }
            *slot = Some(PlanOp {
                kind: desc.kind,
                wtype: desc.wtype,
                input: desc.input,
                input2: desc.input2,
                in_dim,
                out_dim: desc.out_dim,
                cell_frac: desc.aux,
                clamp,
                out_scale: desc.out_scale,
                sections,
            });
        }
        let header = *blob.header();
        Ok(Plan {
            ops,
            n_ops: blob.n_ops(),
            header,
            input_inv_scale: 1.0 / header.input_scale,
            blob_len: blob.bytes().len(),
            crc: blob.crc(),
            n_actions,
            n_values,
            n_aux,
            lstm_hidden,
        })
    }

    /// The blob header (policy id, version, input width and scale).
    pub fn header(&self) -> &BlobHeader {
        &self.header
    }
    /// Width of the observation.
    pub fn input_dim(&self) -> usize {
        self.header.input_dim as usize
    }
    /// Classes of the softmax head (0 without one).
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }
    /// Outputs of the linear head (0 without one).
    pub fn n_values(&self) -> usize {
        self.n_values
    }
    /// Sigmoid outputs over all sigmoid heads.
    pub fn n_aux(&self) -> usize {
        self.n_aux
    }
    /// LSTM hidden size (0 for a feed-forward network).
    pub fn lstm_hidden(&self) -> usize {
        self.lstm_hidden
    }
    /// CRC-32 of the blob the plan was made from.
    pub fn crc(&self) -> u32 {
        self.crc
    }
    /// Length of that blob.
    pub fn blob_len(&self) -> usize {
        self.blob_len
    }
}

/// One int16 tensor buffer, word-aligned for the dual-MAC loads.
#[derive(Clone, Copy)]
#[repr(C, align(8))]
struct TensorBuf([i16; MAX_DIM]);

/// Activation buffers for one evaluation (about 26 KB). One per thread of execution; it holds
/// nothing between calls, so the controller can use one for all agents and both banks.
#[repr(C, align(8))]
pub struct Workspace {
    tensors: [TensorBuf; MAX_OPS + 1],
    acc: [i32; MAX_ROWS],
    acc64: [i64; MAX_ROWS],
    lstm: LstmScratch,
}

impl Workspace {
    /// Zeroed buffers (const: can initialise a `static`).
    pub const fn new() -> Workspace {
        Workspace {
            tensors: [TensorBuf([0; MAX_DIM]); MAX_OPS + 1],
            acc: [0; MAX_ROWS],
            acc64: [0; MAX_ROWS],
            lstm: LstmScratch::new(),
        }
    }
}

impl Default for Workspace {
    fn default() -> Self {
        Self::new()
    }
}

/// Recurrent state of one agent (one snake window, one hexapod leg): the LSTM hidden state
/// (Q15) and cell state (scale 2^-F of the blob). Agents share weights, never state.
#[derive(Clone, Debug, PartialEq, Eq)]
#[repr(C, align(8))]
pub struct AgentState {
    /// Hidden state h, Q15.
    pub h: [i16; MAX_LSTM_HIDDEN],
    /// Cell state c.
    pub c: [i16; MAX_LSTM_HIDDEN],
}

impl AgentState {
    /// Zero state (start of an episode).
    pub const fn new() -> AgentState {
        AgentState {
            h: [0; MAX_LSTM_HIDDEN],
            c: [0; MAX_LSTM_HIDDEN],
        }
    }
    /// Back to zero.
    pub fn reset(&mut self) {
        *self = AgentState::new();
    }
}

impl Default for AgentState {
    fn default() -> Self {
        Self::new()
    }
}

/// What one evaluation gives.
#[derive(Clone, Debug, PartialEq)]
pub struct Output {
    /// Action probabilities (first `n_actions`).
    pub probs: [f32; MAX_ACTIONS],
    /// The same in Q15 (what the sampler uses).
    pub probs_q15: [i16; MAX_ACTIONS],
    /// Number of actions (0 when the network has no softmax head).
    pub n_actions: usize,
    /// Most probable action (lowest index on ties).
    pub argmax: usize,
    /// Linear-head outputs (the value is `values[0]`).
    pub values: [f32; MAX_VALUES],
    /// Number of linear-head outputs.
    pub n_values: usize,
    /// Sigmoid-head outputs in op order.
    pub aux: [f32; MAX_AUX],
    /// Number of sigmoid outputs.
    pub n_aux: usize,
}

impl Output {
    /// Empty output.
    pub const fn new() -> Output {
        Output {
            probs: [0.0; MAX_ACTIONS],
            probs_q15: [0; MAX_ACTIONS],
            n_actions: 0,
            argmax: 0,
            values: [0.0; MAX_VALUES],
            n_values: 0,
            aux: [0.0; MAX_AUX],
            n_aux: 0,
        }
    }
    /// The value estimate (first linear-head output; 0 without one).
    pub fn value(&self) -> f32 {
        self.values.first().copied().unwrap_or(0.0)
    }
    /// The probabilities that exist.
    pub fn probabilities(&self) -> &[f32] {
        self.probs.get(..self.n_actions).unwrap_or(&[])
    }
    /// The auxiliary outputs that exist.
    pub fn auxiliary(&self) -> &[f32] {
        self.aux.get(..self.n_aux).unwrap_or(&[])
    }
}

impl Default for Output {
    fn default() -> Self {
        Self::new()
    }
}

/// A runnable policy: a plan and the bytes of the blob it was made from.
#[derive(Clone, Copy, Debug)]
pub struct Policy<'a> {
    bytes: &'a [u8],
    plan: &'a Plan,
}

fn sec<'a>(bytes: &'a [u8], op: &PlanOp, s: usize) -> &'a [u8] {
    op.sections
        .get(s)
        .and_then(|(off, len)| {
            bytes.get(*off as usize..(*off as usize).saturating_add(*len as usize))
        })
        .unwrap_or(&[])
}

fn pair(b: &[u8], k: usize) -> (i32, u8) {
    let w = |i: usize| -> u32 {
        b.get(4 * i..4 * i + 4).map_or(0, |c| match c {
            [a, b, c, d] => u32::from_le_bytes([*a, *b, *c, *d]),
            _ => 0,
        })
    };
    (w(2 * k) as i32, w(2 * k + 1).min(62) as u8)
}

impl<'a> Policy<'a> {
    /// A policy over `bytes` (the blob `plan` was made from; checked by length and CRC).
    pub fn new(bytes: &'a [u8], plan: &'a Plan) -> Result<Policy<'a>, NnError> {
        if bytes.len() != plan.blob_len || Blob::parse(bytes).map(|b| b.crc()) != Ok(plan.crc) {
            return Err(NnError::PlanMismatch);
        }
        Ok(Policy { bytes, plan })
    }

    /// Without re-checking: `bytes` must be the blob `plan` was made from (else results are
    /// meaningless, but nothing panics: every access is bounds-checked).
    pub fn new_unchecked(bytes: &'a [u8], plan: &'a Plan) -> Policy<'a> {
        Policy { bytes, plan }
    }

    /// The plan (shapes, heads).
    pub fn plan(&self) -> &'a Plan {
        self.plan
    }

    /// Evaluate the network for one agent: quantize `input` (f32 observation, width
    /// `plan().input_dim()`), run every op, advance `state` (LSTM), fill `out`.
    pub fn run(
        &self,
        ws: &mut Workspace,
        state: &mut AgentState,
        input: &[f32],
        out: &mut Output,
    ) -> Result<(), NnError> {
        let plan = self.plan;
        let n_in = plan.input_dim();
        if input.len() != n_in {
            return Err(NnError::InputLength {
                expected: n_in,
                got: input.len(),
            });
        }
        if let Some(t0) = ws.tensors.first_mut() {
            for (q, x) in t0.0.iter_mut().zip(input) {
                *q = quantize_input(*x, plan.input_inv_scale);
            }
        }
        *out = Output::new();
        let Workspace {
            tensors,
            acc,
            acc64,
            lstm,
        } = ws;
        for (i, op) in plan.ops.iter().take(plan.n_ops).enumerate() {
            let Some(op) = op else { continue };
            let (lo, hi) = tensors.split_at_mut(i + 1);
            let (Some(x), Some(y)) = (lo.get(op.input as usize), hi.first_mut()) else {
                return Err(NnError::Internal);
            };
            let x = &x.0;
            let od = op.out_dim as usize;
            let y = y.0.get_mut(..od).ok_or(NnError::Internal)?;
            let b = self.bytes;
            match op.kind {
                OpKind::Dense => {
                    let (bias, mult, shift, w) =
                        (sec(b, op, 0), sec(b, op, 1), sec(b, op, 2), sec(b, op, 3));
                    let (n, c) = (op.in_dim as usize, op.clamp);
                    match op.wtype {
                        WeightType::I16 => dense::<i16>(w, bias, mult, shift, x, n, c, acc64, y),
                        _ => dense::<i8>(w, bias, mult, shift, x, n, c, acc, y),
                    }
                }
                OpKind::Relu | OpKind::Relu6 => {
                    for (yv, xv) in y.iter_mut().zip(x.iter()) {
                        *yv = (*xv).clamp(op.clamp.lo, op.clamp.hi);
                    }
                }
                OpKind::Linear => {
                    for (k, (yv, xv)) in y.iter_mut().zip(x.iter()).enumerate() {
                        *yv = *xv;
                        if let Some(v) = out.values.get_mut(k) {
                            *v = *xv as f32 * op.out_scale;
                        }
                    }
                    out.n_values = od.min(MAX_VALUES);
                }
                OpKind::Add => {
                    let x2 = &lo.get(op.input2 as usize).ok_or(NnError::Internal)?.0;
                    let p = sec(b, op, 0);
                    let ((ma, sa), (mb, sb)) = (pair(p, 0), pair(p, 1));
                    for ((yv, a), c) in y.iter_mut().zip(x.iter()).zip(x2.iter()) {
                        let v = sat16(rq_i32(*a as i32, ma, sa) + rq_i32(*c as i32, mb, sb));
                        *yv = v.clamp(op.clamp.lo, op.clamp.hi);
                    }
                }
                OpKind::Lstm => {
                    let p = LstmParams {
                        bias: sec(b, op, 0),
                        mult_x: sec(b, op, 1),
                        shift_x: sec(b, op, 2),
                        mult_h: sec(b, op, 3),
                        shift_h: sec(b, op, 4),
                        wx: sec(b, op, 5),
                        wh: sec(b, op, 6),
                    };
                    lstm_step(
                        &p,
                        x,
                        op.in_dim as usize,
                        od,
                        op.cell_frac,
                        &mut state.h,
                        &mut state.c,
                        lstm,
                    );
                    for (yv, hv) in y.iter_mut().zip(state.h.iter()) {
                        *yv = *hv;
                    }
                }
                OpKind::Softmax => {
                    let (m, s) = pair(sec(b, op, 0), 0);
                    softmax(x.get(..od).unwrap_or(&[]), m, s, y, out);
                }
                OpKind::Sigmoid => {
                    let (m, s) = pair(sec(b, op, 0), 0);
                    for (yv, xv) in y.iter_mut().zip(x.iter()) {
                        let z =
                            rq_i32(*xv as i32, m, s).clamp(i32::MIN as i64, i32::MAX as i64) as i32;
                        *yv = sigmoid_q15(z);
                        if let Some(a) = out.aux.get_mut(out.n_aux) {
                            *a = *yv as f32 / 32768.0;
                            out.n_aux += 1;
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

/// Softmax of int16 logits: exp of (x - max) from the Q30 table, normalised in u64.
fn softmax(logits: &[i16], m: i32, s: u8, y: &mut [i16], out: &mut Output) {
    let mut max = i16::MIN;
    let mut arg = 0usize;
    for (k, v) in logits.iter().enumerate() {
        if *v > max {
            max = *v;
            arg = k;
        }
    }
    let mut e = [0u32; MAX_ACTIONS];
    let mut sum = 0u64;
    for (ek, v) in e.iter_mut().zip(logits) {
        let d = max as i32 - *v as i32; // 0..=65535
        let z = rq_i32(d, m, s).clamp(0, i32::MAX as i64) as i32;
        *ek = exp_neg_q30(z) as u32;
        sum += *ek as u64;
    }
    // The max contributes exp(0) = 2^30, so sum > 0.
    let sum = sum.max(1);
    for ((ek, yv), (pf, pq)) in e
        .iter()
        .zip(y.iter_mut())
        .zip(out.probs.iter_mut().zip(out.probs_q15.iter_mut()))
    {
        let p30 = ((*ek as u64) << 30) / sum;
        let q15 = ((p30 + (1 << 14)) >> 15).min(32767) as i16;
        *yv = q15;
        *pq = q15;
        *pf = p30 as f32 / 1073741824.0;
    }
    out.n_actions = logits.len().min(MAX_ACTIONS);
    out.argmax = arg;
}

/// The bank's bytes, aligned for word loads.
#[repr(C, align(8))]
struct BankBytes([u8; MAX_BLOB_LEN]);

/// A weight bank: a buffer the weight transfer writes into, and the plan once the bytes
/// validate. The controller keeps two (live and inactive) and swaps at a tick boundary.
pub struct PolicyBank {
    bytes: BankBytes,
    len: usize,
    plan: Option<Plan>,
}

impl PolicyBank {
    /// An empty bank (const: can initialise a `static`).
    pub const fn new() -> PolicyBank {
        PolicyBank {
            bytes: BankBytes([0; MAX_BLOB_LEN]),
            len: 0,
            plan: None,
        }
    }

    /// The whole buffer, for a transfer to write into. Unloads the bank: the plan no longer
    /// matches the bytes once they change.
    pub fn buffer_mut(&mut self) -> &mut [u8; MAX_BLOB_LEN] {
        self.plan = None;
        self.len = 0;
        &mut self.bytes.0
    }

    /// Validate the first `len` bytes of the buffer as a blob and make them live in this bank.
    pub fn load(&mut self, len: usize) -> Result<&Plan, NnError> {
        self.plan = None;
        self.len = 0;
        let bytes = self.bytes.0.get(..len).ok_or(NnError::BlobTooLarge {
            len,
            capacity: MAX_BLOB_LEN,
        })?;
        let blob = Blob::parse(bytes).map_err(NnError::Blob)?;
        let plan = Plan::new(&blob)?;
        self.len = len;
        Ok(self.plan.insert(plan))
    }

    /// Copy `blob` into the buffer and [`load`](Self::load) it.
    pub fn load_from(&mut self, blob: &[u8]) -> Result<&Plan, NnError> {
        let len = blob.len();
        let dst = self
            .buffer_mut()
            .get_mut(..len)
            .ok_or(NnError::BlobTooLarge {
                len,
                capacity: MAX_BLOB_LEN,
            })?;
        dst.copy_from_slice(blob);
        self.load(len)
    }

    /// The loaded policy, if any.
    pub fn policy(&self) -> Option<Policy<'_>> {
        let plan = self.plan.as_ref()?;
        let bytes = self.bytes.0.get(..self.len)?;
        Some(Policy::new_unchecked(bytes, plan))
    }

    /// The loaded plan, if any.
    pub fn plan(&self) -> Option<&Plan> {
        self.plan.as_ref()
    }

    /// The loaded blob's bytes (empty when unloaded).
    pub fn blob_bytes(&self) -> &[u8] {
        if self.plan.is_some() {
            self.bytes.0.get(..self.len).unwrap_or(&[])
        } else {
            &[]
        }
    }

    /// Drop the loaded policy.
    pub fn clear(&mut self) {
        self.plan = None;
        self.len = 0;
    }
}

impl Default for PolicyBank {
    fn default() -> Self {
        Self::new()
    }
}
