//! The float description of a policy network and its float64 reference evaluation (host only).
//!
//! [`FloatNet`] is what the trainer exports: the same graph as the blob (tensor 0 = input,
//! op `i` produces tensor `i + 1`), with f32 weights. Conventions:
//! - dense weights are row-major `[out][in]` (`y[r] = act(sum_k W[r*in + k] x[k] + b[r])`);
//!   a TF/Keras kernel `[in][out]` must be transposed (see [`FloatNet::from_paper_snake_json`]);
//! - LSTM: gates stacked i, f, g, o (each `hidden` rows); `w_x` is `[4h][in]`, `w_h` `[4h][h]`,
//!   `bias` `[4h]` (fold any Keras forget-gate bias into it); c' = f c + i g, h' = o tanh(c');
//! - heads: `Softmax` (the policy), `Linear` (the value), `Sigmoid` (auxiliary outputs).

// Never on the MCU and never on bus data: host-only (std) code: shapes are checked by `FloatNet::dims` before any indexing.
#![allow(clippy::indexing_slicing)]
use super::{Activation, WeightType};
use std::string::{String, ToString};
use std::vec;
use std::vec::Vec;

/// One op of a float network.
#[derive(Clone, Debug, PartialEq)]
pub enum FloatOp {
    /// Fully connected layer.
    Dense {
        /// Input tensor.
        input: usize,
        /// Output width.
        out_dim: usize,
        /// Row-major `[out_dim][in_dim]`.
        weights: Vec<f32>,
        /// `[out_dim]`.
        bias: Vec<f32>,
        /// Fused activation.
        act: Activation,
        /// Storage once quantized (int8 or int16).
        weight_type: WeightType,
    },
    /// max(x, 0).
    Relu {
        /// Input tensor.
        input: usize,
    },
    /// min(max(x, 0), 6).
    Relu6 {
        /// Input tensor.
        input: usize,
    },
    /// act(a + b).
    Add {
        /// First input tensor.
        a: usize,
        /// Second input tensor (the residual).
        b: usize,
        /// Fused activation.
        act: Activation,
    },
    /// One LSTM step per call.
    Lstm {
        /// Input tensor.
        input: usize,
        /// Hidden size.
        hidden: usize,
        /// `[4 hidden][in_dim]`, gates i, f, g, o.
        w_x: Vec<f32>,
        /// `[4 hidden][hidden]`.
        w_h: Vec<f32>,
        /// `[4 hidden]`.
        bias: Vec<f32>,
    },
    /// Softmax head.
    Softmax {
        /// Input tensor (logits).
        input: usize,
    },
    /// Linear head (value).
    Linear {
        /// Input tensor.
        input: usize,
    },
    /// Sigmoid head (auxiliary outputs).
    Sigmoid {
        /// Input tensor (logits).
        input: usize,
    },
}

/// A float network (see the module docs for the conventions).
#[derive(Clone, Debug, PartialEq)]
pub struct FloatNet {
    /// Width of the observation.
    pub input_dim: usize,
    /// Ops in evaluation order.
    pub ops: Vec<FloatOp>,
}

/// Why a float network is malformed or could not be loaded.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FloatNetError(pub String);

impl core::fmt::Display for FloatNetError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "float network: {}", self.0)
    }
}

impl std::error::Error for FloatNetError {}

fn err<T>(m: impl Into<String>) -> Result<T, FloatNetError> {
    Err(FloatNetError(m.into()))
}

/// Recurrent state of one agent in the float path.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct FloatState {
    /// Hidden state.
    pub h: Vec<f64>,
    /// Cell state.
    pub c: Vec<f64>,
}

/// Outputs of the float path, plus every tensor (for calibration).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct FloatOutput {
    /// Softmax probabilities.
    pub probs: Vec<f64>,
    /// Index of the largest probability (lowest on ties).
    pub argmax: usize,
    /// Linear-head outputs.
    pub values: Vec<f64>,
    /// Sigmoid outputs.
    pub aux: Vec<f64>,
    /// Every tensor, input first.
    pub tensors: Vec<Vec<f64>>,
    /// LSTM cell state after the step (empty without an LSTM).
    pub cell: Vec<f64>,
}

fn act(a: Activation, v: f64) -> f64 {
    match a {
        Activation::None => v,
        Activation::Relu => v.max(0.0),
        Activation::Relu6 => v.clamp(0.0, 6.0),
    }
}

fn sigmoid(v: f64) -> f64 {
    1.0 / (1.0 + libm::exp(-v))
}

impl FloatOp {
    /// The tensor this op reads first.
    pub fn input(&self) -> usize {
        match self {
            FloatOp::Dense { input, .. }
            | FloatOp::Relu { input }
            | FloatOp::Relu6 { input }
            | FloatOp::Lstm { input, .. }
            | FloatOp::Softmax { input }
            | FloatOp::Linear { input }
            | FloatOp::Sigmoid { input } => *input,
            FloatOp::Add { a, .. } => *a,
        }
    }
}

impl FloatNet {
    /// Weights (row-major `[out_dim][in_dim]`) and bias of the first dense layer with
    /// `out_dim` outputs, e.g. a policy's action head (3 for the hexapod), to edit it.
    pub fn dense_mut(&mut self, out_dim: usize) -> Option<(&mut Vec<f32>, &mut Vec<f32>)> {
        self.ops.iter_mut().find_map(|op| match op {
            FloatOp::Dense {
                out_dim: n,
                weights,
                bias,
                ..
            } if *n == out_dim => Some((weights, bias)),
            _ => None,
        })
    }

    /// Tensor widths (input first), checking every shape and reference.
    pub fn dims(&self) -> Result<Vec<usize>, FloatNetError> {
        let mut d = vec![self.input_dim];
        if self.input_dim == 0 {
            return err("input width 0");
        }
        for (i, op) in self.ops.iter().enumerate() {
            let inp = op.input();
            let Some(&n) = d.get(inp).filter(|_| inp <= i) else {
                return err(std::format!("op {i} reads tensor {inp} before it exists"));
            };
            let out = match op {
                FloatOp::Dense {
                    out_dim,
                    weights,
                    bias,
                    weight_type,
                    ..
                } => {
                    if weights.len() != out_dim * n || bias.len() != *out_dim {
                        return err(std::format!("op {i}: dense weights/bias sizes"));
                    }
                    if *weight_type == WeightType::None {
                        return err(std::format!("op {i}: dense needs a weight type"));
                    }
                    *out_dim
                }
                FloatOp::Lstm {
                    hidden,
                    w_x,
                    w_h,
                    bias,
                    ..
                } => {
                    let g = 4 * hidden;
                    if w_x.len() != g * n || w_h.len() != g * hidden || bias.len() != g {
                        return err(std::format!("op {i}: LSTM weight sizes"));
                    }
                    *hidden
                }
                FloatOp::Add { b, .. } => {
                    if d.get(*b).copied() != Some(n) || *b > i {
                        return err(std::format!("op {i}: add of unequal or missing tensors"));
                    }
                    n
                }
                _ => n,
            };
            d.push(out);
        }
        Ok(d)
    }

    /// A zero state for one agent.
    pub fn new_state(&self) -> FloatState {
        let h = self
            .ops
            .iter()
            .find_map(|o| match o {
                FloatOp::Lstm { hidden, .. } => Some(*hidden),
                _ => None,
            })
            .unwrap_or(0);
        FloatState {
            h: vec![0.0; h],
            c: vec![0.0; h],
        }
    }

    /// Evaluate in float64, advancing `state`.
    pub fn forward(
        &self,
        state: &mut FloatState,
        input: &[f64],
    ) -> Result<FloatOutput, FloatNetError> {
        if input.len() != self.input_dim {
            return err(std::format!(
                "input has {} values, expected {}",
                input.len(),
                self.input_dim
            ));
        }
        self.dims()?;
        let mut out = FloatOutput {
            tensors: vec![input.to_vec()],
            ..Default::default()
        };
        for op in &self.ops {
            let x = out.tensors.get(op.input()).cloned().unwrap_or_default();
            let y: Vec<f64> = match op {
                FloatOp::Dense {
                    out_dim,
                    weights,
                    bias,
                    act: a,
                    ..
                } => (0..*out_dim)
                    .map(|r| {
                        let row = weights.get(r * x.len()..(r + 1) * x.len()).unwrap_or(&[]);
                        let s: f64 = row.iter().zip(&x).map(|(w, v)| *w as f64 * v).sum();
                        act(*a, s + bias.get(r).copied().unwrap_or(0.0) as f64)
                    })
                    .collect(),
                FloatOp::Relu { .. } => x.iter().map(|v| v.max(0.0)).collect(),
                FloatOp::Relu6 { .. } => x.iter().map(|v| v.clamp(0.0, 6.0)).collect(),
                FloatOp::Add { b, act: a, .. } => {
                    let x2 = out.tensors.get(*b).cloned().unwrap_or_default();
                    x.iter().zip(&x2).map(|(p, q)| act(*a, p + q)).collect()
                }
                FloatOp::Lstm {
                    hidden,
                    w_x,
                    w_h,
                    bias,
                    ..
                } => {
                    let h = *hidden;
                    if state.h.len() != h || state.c.len() != h {
                        *state = FloatState {
                            h: vec![0.0; h],
                            c: vec![0.0; h],
                        };
                    }
                    let pre: Vec<f64> = (0..4 * h)
                        .map(|r| {
                            let rx = w_x.get(r * x.len()..(r + 1) * x.len()).unwrap_or(&[]);
                            let rh = w_h.get(r * h..(r + 1) * h).unwrap_or(&[]);
                            let sx: f64 = rx.iter().zip(&x).map(|(w, v)| *w as f64 * v).sum();
                            let sh: f64 = rh.iter().zip(&state.h).map(|(w, v)| *w as f64 * v).sum();
                            sx + sh + bias.get(r).copied().unwrap_or(0.0) as f64
                        })
                        .collect();
                    let g = |k: usize, j: usize| pre.get(k * h + j).copied().unwrap_or(0.0);
                    for j in 0..h {
                        let (i, f, gg, o) = (
                            sigmoid(g(0, j)),
                            sigmoid(g(1, j)),
                            libm::tanh(g(2, j)),
                            sigmoid(g(3, j)),
                        );
                        let c = f * state.c[j] + i * gg;
                        state.c[j] = c;
                        state.h[j] = o * libm::tanh(c);
                    }
                    out.cell = state.c.clone();
                    state.h.clone()
                }
                FloatOp::Softmax { .. } => {
                    let m = x.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                    let e: Vec<f64> = x.iter().map(|v| libm::exp(v - m)).collect();
                    let s: f64 = e.iter().sum();
                    let p: Vec<f64> = e.iter().map(|v| v / s).collect();
                    out.argmax = p
                        .iter()
                        .enumerate()
                        .fold((0, f64::NEG_INFINITY), |(bi, bv), (k, v)| {
                            if *v > bv {
                                (k, *v)
                            } else {
                                (bi, bv)
                            }
                        })
                        .0;
                    out.probs = p.clone();
                    p
                }
                FloatOp::Linear { .. } => {
                    out.values = x.clone();
                    x
                }
                FloatOp::Sigmoid { .. } => {
                    let s: Vec<f64> = x.iter().map(|v| sigmoid(*v)).collect();
                    out.aux.extend_from_slice(&s);
                    s
                }
            };
            out.tensors.push(y);
        }
        Ok(out)
    }

    /// The authors' trained snake actor (Global_Net actor of `model-50000.weights.json`):
    /// 7 -> 9 -> 9 -> 9 (ReLU6 on the hidden layers) -> 9 softmax, TF layer order
    /// layer4 -> layer3 -> layer2 -> ap, kernels `[in, out]` (transposed here).
    #[cfg(feature = "std")]
    pub fn from_paper_snake_json(json: &str) -> Result<FloatNet, FloatNetError> {
        let v: serde_json::Value =
            serde_json::from_str(json).map_err(|e| FloatNetError(e.to_string()))?;
        let t = v
            .get("tensors")
            .ok_or_else(|| FloatNetError("no `tensors`".to_string()))?;
        let tensor = |name: &str| -> Result<(Vec<usize>, Vec<f32>), FloatNetError> {
            let e = t
                .get(name)
                .ok_or_else(|| FloatNetError(std::format!("missing {name}")))?;
            let shape: Vec<usize> = e
                .get("shape")
                .and_then(|s| s.as_array())
                .ok_or_else(|| FloatNetError(std::format!("{name}: no shape")))?
                .iter()
                .filter_map(|d| d.as_u64().map(|d| d as usize))
                .collect();
            let mut vals = Vec::new();
            fn flat(v: &serde_json::Value, out: &mut Vec<f32>) {
                match v {
                    serde_json::Value::Array(a) => a.iter().for_each(|x| flat(x, out)),
                    serde_json::Value::Number(n) => out.push(n.as_f64().unwrap_or(f64::NAN) as f32),
                    _ => out.push(f32::NAN),
                }
            }
            flat(
                e.get("values")
                    .ok_or_else(|| FloatNetError(std::format!("{name}: no values")))?,
                &mut vals,
            );
            if vals.len() != shape.iter().product::<usize>() || vals.iter().any(|x| !x.is_finite())
            {
                return err(std::format!("{name}: values do not match the shape"));
            }
            Ok((shape, vals))
        };
        let mut ops = Vec::new();
        let mut input_dim = 0;
        for (k, layer) in ["layer4", "layer3", "layer2", "ap"].iter().enumerate() {
            let (ks, kv) = tensor(&std::format!("Global_Net/actor/{layer}/kernel"))?;
            let (bs, bv) = tensor(&std::format!("Global_Net/actor/{layer}/bias"))?;
            let (Some(&n_in), Some(&n_out)) = (ks.first(), ks.get(1)) else {
                return err(std::format!("{layer}: kernel is not 2-D"));
            };
            if ks.len() != 2 || bs != [n_out] {
                return err(std::format!("{layer}: shapes {ks:?} {bs:?}"));
            }
            if k == 0 {
                input_dim = n_in;
            }
            let mut w = vec![0f32; n_in * n_out];
            for i in 0..n_in {
                for o in 0..n_out {
                    w[o * n_in + i] = kv[i * n_out + o];
                }
            }
            let last = k == 3;
            ops.push(FloatOp::Dense {
                input: k,
                out_dim: n_out,
                weights: w,
                bias: bv,
                act: if last {
                    Activation::None
                } else {
                    Activation::Relu6
                },
                weight_type: WeightType::I8,
            });
        }
        ops.push(FloatOp::Softmax { input: 4 });
        let net = FloatNet { input_dim, ops };
        net.dims()?;
        Ok(net)
    }

    /// A seeded multilayer perceptron: `inputs` -> each of `hidden` (dense, ReLU) -> dense
    /// `outputs` -> softmax, int8 weights drawn uniformly from ±`scale`, zero biases. The
    /// tests' stand-in policies of any shape (a snake's 9 actions, a hexapod's 3, one too
    /// large for a bank).
    pub fn seeded_mlp(
        seed: u64,
        inputs: usize,
        hidden: &[usize],
        outputs: usize,
        scale: f32,
    ) -> FloatNet {
        let mut rng = super::Rng::new(seed);
        let mut ops = Vec::new();
        let mut n_in = inputs;
        for (k, &n_out) in hidden.iter().chain([outputs].iter()).enumerate() {
            let weights = (0..n_in * n_out)
                .map(|_| (rng.uniform() * 2.0 - 1.0) as f32 * scale)
                .collect();
            ops.push(FloatOp::Dense {
                input: k,
                out_dim: n_out,
                weights,
                bias: vec![0.0; n_out],
                act: if k < hidden.len() {
                    Activation::Relu
                } else {
                    Activation::None
                },
                weight_type: WeightType::I8,
            });
            n_in = n_out;
        }
        ops.push(FloatOp::Softmax {
            input: hidden.len() + 1,
        });
        FloatNet {
            input_dim: inputs,
            ops,
        }
    }

    /// The hexapod network of docs/ARCHITECTURE.md §3 with seeded Glorot-uniform weights and zero biases
    /// (LSTM forget-gate bias 1): 7 -> dense 128 -> 3 x (dense 128, ReLU) -> dense 128 -> add
    /// the first layer's output, ReLU -> dense 128 ReLU -> LSTM 128 -> heads policy (3,
    /// softmax), value (1, linear, int16 weights), auxiliary (2, sigmoid).
    pub fn hexapod(seed: u64) -> FloatNet {
        let mut rng = super::Rng::new(seed);
        let mut glorot = |fan_in: usize, fan_out: usize, n: usize| -> Vec<f32> {
            let lim = libm::sqrt(6.0 / (fan_in + fan_out) as f64);
            (0..n)
                .map(|_| ((rng.uniform() * 2.0 - 1.0) * lim) as f32)
                .collect()
        };
        let d = 128;
        let mut ops = Vec::new();
        let dense = |ops: &mut Vec<FloatOp>,
                     input: usize,
                     n_in: usize,
                     n_out: usize,
                     a: Activation,
                     w: Vec<f32>| {
            ops.push(FloatOp::Dense {
                input,
                out_dim: n_out,
                weights: w,
                bias: vec![0.0; n_out],
                act: a,
                weight_type: WeightType::I8,
            });
            let _ = n_in;
        };
        let w = glorot(7, d, 7 * d);
        dense(&mut ops, 0, 7, d, Activation::None, w); // t1
        for k in 0..3 {
            let w = glorot(d, d, d * d);
            dense(&mut ops, 1 + k, d, d, Activation::Relu, w); // t2..t4
        }
        let w = glorot(d, d, d * d);
        dense(&mut ops, 4, d, d, Activation::None, w); // t5
        ops.push(FloatOp::Add {
            a: 5,
            b: 1,
            act: Activation::Relu,
        }); // t6
        let w = glorot(d, d, d * d);
        dense(&mut ops, 6, d, d, Activation::Relu, w); // t7
        let w_x = glorot(d, 4 * d, 4 * d * d);
        let w_h = glorot(d, 4 * d, 4 * d * d);
        let mut bias = vec![0.0f32; 4 * d];
        for b in bias.iter_mut().skip(d).take(d) {
            *b = 1.0;
        }
        ops.push(FloatOp::Lstm {
            input: 7,
            hidden: d,
            w_x,
            w_h,
            bias,
        }); // t8
        let w = glorot(d, 3, 3 * d);
        dense(&mut ops, 8, d, 3, Activation::None, w); // t9
        ops.push(FloatOp::Softmax { input: 9 }); // t10
                                                 // The value head keeps int16 weights: 128 of them cost 256 bytes and halve its error.
        let w = glorot(d, 1, d);
        ops.push(FloatOp::Dense {
            input: 8,
            out_dim: 1,
            weights: w,
            bias: vec![0.0],
            act: Activation::None,
            weight_type: WeightType::I16,
        }); // t11
        ops.push(FloatOp::Linear { input: 11 }); // t12
        let w = glorot(d, 2, 2 * d);
        dense(&mut ops, 8, d, 2, Activation::None, w); // t13
        ops.push(FloatOp::Sigmoid { input: 13 }); // t14
        FloatNet { input_dim: 7, ops }
    }
}
