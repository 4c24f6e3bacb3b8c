//! Conversion of trained networks into the firmware's float description
//! ([`ganglion_firmware::nn::FloatNet`]), which the quantizer turns into a policy blob.
//!
//! Differences of convention handled here: our dense kernels are `[in, out]`, the firmware's
//! `[out][in]`; our LSTM gate blocks are ordered i, g, f, o (TensorFlow's), the firmware's
//! i, f, g, o; our LSTM kernel stacks the input and recurrent halves `[in + h, 4h]`, the
//! firmware keeps `w_x` `[4h][in]` and `w_h` `[4h][h]`. Both fold the forget bias into the
//! bias vector.

use super::{Activation, Float, Mlp, RecurrentNet};
use anyhow::{bail, Result};
use ganglion_firmware::nn::{Activation as FwAct, FloatNet, FloatOp, WeightType};

fn fw_act(a: Activation) -> Result<FwAct> {
    Ok(match a {
        Activation::Identity => FwAct::None,
        Activation::Relu => FwAct::Relu,
        Activation::Relu6 => FwAct::Relu6,
        other => bail!("the firmware has no fused {} activation", other.name()),
    })
}

/// `[in, out]` row-major -> `[out][in]` row-major, as f32.
fn transpose<T: Float>(k: &[T], n_in: usize, n_out: usize) -> Vec<f32> {
    let mut w = vec![0f32; n_in * n_out];
    for i in 0..n_in {
        for o in 0..n_out {
            w[o * n_in + i] = k[i * n_out + o].to_f64() as f32;
        }
    }
    w
}

fn f32s<T: Float>(v: &[T]) -> Vec<f32> {
    v.iter().map(|x| x.to_f64() as f32).collect()
}

impl<T: Float> Mlp<T> {
    /// The firmware float description of this chain: one `Dense` op per layer (activation
    /// fused), then a `Softmax` head if there are several outputs (a policy, e.g. the snake
    /// actor) or a `Linear` head for a single output (a critic). Kernels int8, except a
    /// single-output last layer (value), which keeps int16 weights.
    pub fn to_firmware_floatnet(&self) -> Result<FloatNet> {
        let sizes = self.sizes();
        let nl = sizes.len() - 1;
        let mut ops = Vec::with_capacity(nl + 1);
        for (i, &act) in self.activations().iter().enumerate() {
            let (k, b) = self.layer(i);
            let (n_in, n_out) = (sizes[i], sizes[i + 1]);
            let value_layer = i + 1 == nl && n_out == 1;
            ops.push(FloatOp::Dense {
                input: i,
                out_dim: n_out,
                weights: transpose(k, n_in, n_out),
                bias: f32s(b),
                act: fw_act(act)?,
                weight_type: if value_layer {
                    WeightType::I16
                } else {
                    WeightType::I8
                },
            });
        }
        if self.outputs() > 1 {
            ops.push(FloatOp::Softmax { input: nl });
        } else {
            ops.push(FloatOp::Linear { input: nl });
        }
        let net = FloatNet {
            input_dim: self.inputs(),
            ops,
        };
        net.dims().map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(net)
    }
}

impl<T: Float> RecurrentNet<T> {
    /// The firmware float description (same op list as `FloatNet::hexapod`): tensors
    /// t1 = dense0, t2..t4 = dense1..3 (ReLU), t5 = dense4, t6 = relu(t5 + t1),
    /// t7 = dense5 (ReLU), t8 = LSTM, t9/t10 = policy logits/softmax, t11/t12 = value
    /// (int16 weights)/linear, t13/t14 = aux logits/sigmoid (if aux > 0).
    ///
    /// Only single-head policies can be exported (the blob has one softmax); the factored
    /// centralized baseline is a training-only comparison.
    pub fn to_firmware_floatnet(&self) -> Result<FloatNet> {
        let cfg = self.config();
        if cfg.policy_heads.len() != 1 {
            bail!(
                "only single-head policies can be exported ({} heads)",
                cfg.policy_heads.len()
            );
        }
        let (hd, n) = (cfg.hidden, cfg.lstm);
        let acts = [
            FwAct::None,
            FwAct::Relu,
            FwAct::Relu,
            FwAct::Relu,
            FwAct::None,
            FwAct::Relu,
        ];
        let mut ops = Vec::new();
        let inputs = [0usize, 1, 2, 3, 4, 6];
        for (i, (&act, &input)) in acts.iter().zip(&inputs).enumerate() {
            let (k, b) = self.dense_layer(i);
            let n_in = if i == 0 { cfg.inputs } else { hd };
            ops.push(FloatOp::Dense {
                input,
                out_dim: hd,
                weights: transpose(k, n_in, hd),
                bias: f32s(b),
                act,
                weight_type: WeightType::I8,
            });
            if i == 4 {
                ops.push(FloatOp::Add {
                    a: 5,
                    b: 1,
                    act: FwAct::Relu,
                });
            }
        }
        let p = &self.params;
        let l = self.layout_ref();
        let k = l.tensor(p, "lstm.kernel").unwrap_or(&[]);
        let b = l.tensor(p, "lstm.bias").unwrap_or(&[]);
        // Gate block permutation: firmware block q (i, f, g, o) = our block PERM[q] (i, g, f, o).
        const PERM: [usize; 4] = [0, 2, 1, 3];
        let n4 = 4 * n;
        let mut w_x = vec![0f32; n4 * hd];
        let mut w_h = vec![0f32; n4 * n];
        let mut bias = vec![0f32; n4];
        for (q, &src) in PERM.iter().enumerate() {
            for j in 0..n {
                let (row, col) = (q * n + j, src * n + j);
                for i in 0..hd {
                    w_x[row * hd + i] = k[i * n4 + col].to_f64() as f32;
                }
                for i in 0..n {
                    w_h[row * n + i] = k[(hd + i) * n4 + col].to_f64() as f32;
                }
                bias[row] = b[col].to_f64() as f32;
            }
        }
        ops.push(FloatOp::Lstm {
            input: 7,
            hidden: n,
            w_x,
            w_h,
            bias,
        });
        let head = |name: &str, m: usize, wt: WeightType, ops: &mut Vec<FloatOp>| {
            let kk = l.tensor(p, &format!("{name}.kernel")).unwrap_or(&[]);
            let bb = l.tensor(p, &format!("{name}.bias")).unwrap_or(&[]);
            ops.push(FloatOp::Dense {
                input: 8,
                out_dim: m,
                weights: transpose(kk, n, m),
                bias: f32s(bb),
                act: FwAct::None,
                weight_type: wt,
            });
        };
        head("policy", cfg.policy_outputs(), WeightType::I8, &mut ops);
        ops.push(FloatOp::Softmax { input: 9 });
        head("value", 1, WeightType::I16, &mut ops);
        ops.push(FloatOp::Linear { input: 11 });
        if cfg.aux > 0 {
            head("aux", cfg.aux, WeightType::I8, &mut ops);
            ops.push(FloatOp::Sigmoid { input: 13 });
        }
        let net = FloatNet {
            input_dim: cfg.inputs,
            ops,
        };
        net.dims().map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(net)
    }
}
