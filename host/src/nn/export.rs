//! Conversion of trained networks into the firmware's float description
//! ([`ganglion_firmware::nn::FloatNet`]), which the quantizer turns into a policy blob.
//!
//! Differences of convention handled here: our dense kernels are `[in, out]`, the firmware's
//! `[out][in]`; our LSTM gate blocks are ordered i, g, f, o (TensorFlow's), the firmware's
//! i, f, g, o; our LSTM kernel stacks the input and recurrent halves `[in + h, 4h]`, the
//! firmware keeps `w_x` `[4h][in]` and `w_h` `[4h][h]`. Both fold the forget bias into the
//! bias vector.
//!
//! This is the only converter from our networks to the firmware's: the snake actor export
//! (`ganglion export` of a snake run), the hexapod export and the sidecar of
//! `policy probs --float` all come through here, and `policy import-paper` (whose actor the
//! firmware parses itself) applies the same [`WeightRule`]. The weight type of every layer
//! is decided by [`WeightRule`] alone.

use super::{Float, LayerActivation, Mlp, RecurrentNet};
use ganglion_firmware::nn::{Activation, FloatNet, FloatNetError, FloatOp, NnError, WeightType};

/// Why a network could not be converted into the firmware's form, quantized into a blob,
/// or checked against its float reference.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// A layer's activation has no fused firmware op.
    #[error("the firmware has no fused {0} activation")]
    Activation(&'static str),
    /// Only single-head policies fit a blob (one softmax).
    #[error("only single-head policies can be exported ({0} heads)")]
    Heads(usize),
    /// The converted float network is malformed.
    #[error(transparent)]
    Net(#[from] FloatNetError),
    /// No calibration observations were given.
    #[error("no calibration observations")]
    NoCalibration,
    /// The quantizer refused the network.
    #[error("quantizing")]
    Quantize(#[source] FloatNetError),
    /// The quantized blob failed its check against the float network.
    #[error("checking the quantized blob")]
    Check(#[source] EngineError),
}

/// Why a blob could not be run in the firmware's fixed-point engine, or its float reference
/// could not be run beside it.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// The blob does not load into a firmware bank.
    #[error("the blob does not load")]
    Load(#[source] NnError),
    /// The fixed-point engine failed on an observation.
    #[error("fixed-point engine")]
    Fixed(#[source] NnError),
    /// The float network failed on an observation.
    #[error("float reference")]
    Float(#[source] FloatNetError),
    /// The bank holds no policy.
    #[error("no policy in the bank")]
    NoPolicy,
}

type Result<T> = std::result::Result<T, ExportError>;

/// The weight type of every layer of an exported network: one rule for every export path.
///
/// - A value layer (a single-output dense layer whose output is a linear head: a critic's
///   last layer, the recurrent net's value head) always keeps int16 weights. Its output is
///   used as a number, not squashed by a softmax, so int8 rounding shows up in it directly;
///   int16 halves its error (the firmware's reference network `FloatNet::hexapod` says
///   the same) for 2 bytes per input, a few hundred bytes at most.
/// - Every other dense layer (hidden layers, the policy logits, the auxiliary logits) gets
///   [`WeightRule::dense`] (`WeightType::I8` or `I16`), the `ganglion export --weights` /
///   `policy import-paper --int16` choice: int8 by default (half the bytes of int16; the
///   argmax agrees with float on 95 % of the snake's states and all of the hexapod
///   fixture's, docs/ARCHITECTURE.md) or int16.
/// - LSTM weights are int8 whatever the choice: the firmware has no int16 LSTM kernel.
///
/// There is no float storage: the firmware runs fixed point only; the float network is the
/// [`FloatNet`] itself (the blob's float sidecar).
///
/// Why not "the choice for every layer": that would quantize a value layer to int8 and,
/// for a single-output chain, put a softmax (constantly 1) on it. Under `--weights int16`
/// the two agree (every dense layer int16).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WeightRule {
    /// Storage of every dense layer but the value layers.
    pub dense: WeightType,
}

impl WeightRule {
    /// int8 dense layers (the default of `ganglion export`).
    pub const INT8: Self = Self {
        dense: WeightType::I8,
    };
    /// int16 dense layers.
    pub const INT16: Self = Self {
        dense: WeightType::I16,
    };

    /// The storage of one dense layer.
    pub fn layer(self, value_layer: bool) -> WeightType {
        if value_layer {
            WeightType::I16
        } else {
            self.dense
        }
    }

    /// Applies the rule to every dense layer of a firmware float network that was not made
    /// here (the authors' actor, which the firmware parses itself): a value layer is a dense
    /// op with one output that a `Linear` head reads.
    pub fn apply(self, net: &mut FloatNet) {
        let heads: Vec<usize> = net
            .ops
            .iter()
            .filter_map(|op| match op {
                FloatOp::Linear { input } => Some(*input),
                _ => None,
            })
            .collect();
        for (i, op) in net.ops.iter_mut().enumerate() {
            if let FloatOp::Dense {
                out_dim,
                weight_type,
                ..
            } = op
            {
                // Tensor i + 1 is op i's output (tensor 0 is the input).
                *weight_type = self.layer(*out_dim == 1 && heads.contains(&(i + 1)));
            }
        }
    }
}

impl Default for WeightRule {
    fn default() -> Self {
        Self::INT8
    }
}

fn fw_act(a: LayerActivation) -> Result<Activation> {
    Ok(match a {
        LayerActivation::Identity => Activation::None,
        LayerActivation::Relu => Activation::Relu,
        LayerActivation::Relu6 => Activation::Relu6,
        other => return Err(ExportError::Activation(other.name())),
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
    /// [`Self::to_firmware_floatnet_with`] the default rule (int8 dense layers).
    pub fn to_firmware_floatnet(&self) -> Result<FloatNet> {
        self.to_firmware_floatnet_with(WeightRule::default())
    }

    /// The firmware float description of this chain: one `Dense` op per layer (activation
    /// fused), then a `Softmax` head if there are several outputs (a policy, e.g. the snake
    /// actor) or a `Linear` head for a single output (a critic). Weight types by `weights`
    /// (a critic's last layer is a value layer: int16).
    pub fn to_firmware_floatnet_with(&self, weights: WeightRule) -> Result<FloatNet> {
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
                weight_type: weights.layer(value_layer),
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
        net.dims()?;
        Ok(net)
    }
}

impl<T: Float> RecurrentNet<T> {
    /// [`Self::to_firmware_floatnet_with`] the default rule (int8 dense layers, int16 value
    /// head).
    pub fn to_firmware_floatnet(&self) -> Result<FloatNet> {
        self.to_firmware_floatnet_with(WeightRule::default())
    }

    /// The firmware float description (same op list as `FloatNet::hexapod`): tensors
    /// t1 = dense0, t2..t4 = dense1..3 (ReLU), t5 = dense4, t6 = relu(t5 + t1),
    /// t7 = dense5 (ReLU), t8 = LSTM, t9/t10 = policy logits/softmax, t11/t12 = value
    /// (a value layer: int16 weights)/linear, t13/t14 = aux logits/sigmoid (if aux > 0).
    /// Weight types by `weights`.
    ///
    /// Only single-head policies can be exported (the blob has one softmax); the factored
    /// centralized baseline is a training-only comparison.
    pub fn to_firmware_floatnet_with(&self, weights: WeightRule) -> Result<FloatNet> {
        let cfg = self.config();
        if cfg.policy_heads.len() != 1 {
            return Err(ExportError::Heads(cfg.policy_heads.len()));
        }
        let (hd, n) = (cfg.hidden, cfg.lstm);
        let acts = [
            Activation::None,
            Activation::Relu,
            Activation::Relu,
            Activation::Relu,
            Activation::None,
            Activation::Relu,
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
                weight_type: weights.layer(false),
            });
            if i == 4 {
                ops.push(FloatOp::Add {
                    a: 5,
                    b: 1,
                    act: Activation::Relu,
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
        let head = |name: &str, m: usize, value_layer: bool, ops: &mut Vec<FloatOp>| {
            let kk = l.tensor(p, &format!("{name}.kernel")).unwrap_or(&[]);
            let bb = l.tensor(p, &format!("{name}.bias")).unwrap_or(&[]);
            ops.push(FloatOp::Dense {
                input: 8,
                out_dim: m,
                weights: transpose(kk, n, m),
                bias: f32s(bb),
                act: Activation::None,
                weight_type: weights.layer(value_layer),
            });
        };
        head("policy", cfg.policy_outputs(), false, &mut ops);
        ops.push(FloatOp::Softmax { input: 9 });
        head("value", 1, true, &mut ops);
        ops.push(FloatOp::Linear { input: 11 });
        if cfg.aux > 0 {
            head("aux", cfg.aux, false, &mut ops);
            ops.push(FloatOp::Sigmoid { input: 13 });
        }
        let net = FloatNet {
            input_dim: cfg.inputs,
            ops,
        };
        net.dims()?;
        Ok(net)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::layers::softmax;
    use crate::nn::SplitMix64;
    use crate::snake::policy::compare;
    use ganglion_firmware::nn::{quantize, QuantOptions};

    fn weight_types(net: &FloatNet) -> Vec<WeightType> {
        net.ops
            .iter()
            .filter_map(|op| match op {
                FloatOp::Dense { weight_type, .. } => Some(*weight_type),
                _ => None,
            })
            .collect()
    }

    /// Converts `mlp`, checks the float description against our forward pass, quantizes
    /// it on `obs` and returns the firmware engine's parity with the float network.
    fn through_the_converter(
        mlp: &Mlp,
        rule: WeightRule,
        obs: &[Vec<f32>],
    ) -> crate::snake::policy::Parity {
        let net = mlp.to_firmware_floatnet_with(rule).unwrap();
        let n = mlp.outputs();
        let mut ws = mlp.workspace(1);
        for x in obs.iter().take(20) {
            let mut p = vec![0f32; n];
            softmax(mlp.forward(x, 1, &mut ws), &mut p);
            let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
            let o = net.forward(&mut net.new_state(), &x64).unwrap();
            for (a, b) in o.probs.iter().zip(&p) {
                assert!((a - *b as f64).abs() < 1e-5, "float {a} vs ours {b}");
            }
        }
        let (blob, _) = quantize(&net, &[obs.to_vec()], &QuantOptions::default()).unwrap();
        compare(&net, &blob, obs).unwrap()
    }

    fn observations(rng: &mut SplitMix64, n: usize) -> Vec<Vec<f32>> {
        (0..n)
            .map(|_| (0..7).map(|_| rng.uniform(-2.0, 2.0) as f32).collect())
            .collect()
    }

    #[test]
    fn snake_and_hexapod_shaped_mlps_match_the_engine_through_one_converter() {
        use LayerActivation::*;
        let mut rng = SplitMix64::new(21);
        let snake: Mlp = Mlp::snake_actor(&mut rng);
        // The hexapod leg's observation and action sizes through a 128-wide dense trunk.
        let hexapod: Mlp = Mlp::new(
            "hex",
            &[7, 128, 128, 128, 3],
            &[Identity, Relu, Relu, Identity],
            &mut rng,
        );
        let obs = observations(&mut rng, 500);
        for rule in [WeightRule::INT8, WeightRule::INT16] {
            // The tolerances of the snake pipeline's export and of `ganglion export`'s
            // hexapod test.
            let p = through_the_converter(&snake, rule, &obs);
            assert!(
                p.argmax_agreement > 0.95 && p.max_prob_error < 0.05,
                "snake {rule:?}: {p}"
            );
            let p = through_the_converter(&hexapod, rule, &obs);
            assert!(
                p.argmax_agreement > 0.9 && p.max_prob_error < 0.1,
                "hexapod-shaped {rule:?}: {p}"
            );
        }
    }

    #[test]
    fn the_rule_keeps_value_layers_int16_and_applies_the_choice_elsewhere() {
        use WeightType::{I16, I8};
        let mut rng = SplitMix64::new(22);
        let actor: Mlp = Mlp::snake_actor(&mut rng);
        let critic: Mlp = Mlp::snake_critic(&mut rng);
        let hex: RecurrentNet = RecurrentNet::hexapod(&mut rng);
        for (rule, all) in [(WeightRule::INT8, I8), (WeightRule::INT16, I16)] {
            let a = actor.to_firmware_floatnet_with(rule).unwrap();
            assert_eq!(weight_types(&a), vec![all; 4]);
            let c = critic.to_firmware_floatnet_with(rule).unwrap();
            assert_eq!(weight_types(&c), vec![all, all, I16]);
            // dense0..5, policy, value, aux.
            let h = hex.to_firmware_floatnet_with(rule).unwrap();
            let mut want = vec![all; 9];
            want[7] = I16;
            assert_eq!(weight_types(&h), want);
            // `apply` on a network made elsewhere gives what the converter gives.
            for net in [a, c, h] {
                let mut other = net.clone();
                let flip = if all == I8 { I16 } else { I8 };
                WeightRule { dense: flip }.apply(&mut other);
                rule.apply(&mut other);
                assert_eq!(weight_types(&other), weight_types(&net));
            }
        }
        // The firmware's own reference network follows the same rule.
        let mut fw = FloatNet::hexapod(3);
        let before = weight_types(&fw);
        WeightRule::INT8.apply(&mut fw);
        assert_eq!(weight_types(&fw), before);
    }
}
