//! Kernel-level checks against the float64 path: an LSTM layer alone, softmax and sigmoid
//! heads, residual add, ReLU6; plus bank loading, errors and replayable sampling.

use ganglion_firmware::nn::{
    quantize, sample, Activation, AgentState, FloatNet, FloatOp, NnError, Output, PolicyBank,
    QuantOptions, Rng, WeightType, Workspace,
};

fn rand_vec(rng: &mut Rng, n: usize, a: f64) -> Vec<f32> {
    (0..n)
        .map(|_| ((rng.uniform() * 2.0 - 1.0) * a) as f32)
        .collect()
}

/// in -> dense(relu6) -> add residual(relu) -> LSTM -> dense -> softmax; dense -> sigmoid.
fn small_net(rng: &mut Rng, wt: WeightType) -> FloatNet {
    net_with(rng, wt, true)
}

/// [`small_net`], or with `lstm` false the same graph with the LSTM replaced by a ReLU (an
/// identity on the residual's ReLU output), so that every head depends on dense weights only.
fn net_with(rng: &mut Rng, wt: WeightType, lstm: bool) -> FloatNet {
    let (n, d) = (5, 12);
    let h = if lstm { 16 } else { d };
    FloatNet {
        input_dim: n,
        ops: vec![
            FloatOp::Dense {
                input: 0,
                out_dim: d,
                weights: rand_vec(rng, n * d, 0.8),
                bias: rand_vec(rng, d, 0.2),
                act: Activation::Relu6,
                weight_type: wt,
            },
            FloatOp::Dense {
                input: 1,
                out_dim: d,
                weights: rand_vec(rng, d * d, 0.5),
                bias: rand_vec(rng, d, 0.2),
                act: Activation::None,
                weight_type: wt,
            },
            FloatOp::Add {
                a: 2,
                b: 1,
                act: Activation::Relu,
            },
            // Drawn here, after the two dense layers, so `small_net` keeps its weights.
            if lstm {
                FloatOp::Lstm {
                    input: 3,
                    hidden: h,
                    w_x: rand_vec(rng, 4 * h * d, 0.5),
                    w_h: rand_vec(rng, 4 * h * h, 0.5),
                    bias: rand_vec(rng, 4 * h, 0.3),
                }
            } else {
                FloatOp::Relu { input: 3 }
            },
            FloatOp::Dense {
                input: 4,
                out_dim: 5,
                weights: rand_vec(rng, 5 * h, 1.5),
                bias: rand_vec(rng, 5, 0.3),
                act: Activation::None,
                weight_type: wt,
            },
            FloatOp::Softmax { input: 5 },
            FloatOp::Dense {
                input: 4,
                out_dim: 2,
                weights: rand_vec(rng, 2 * h, 1.5),
                bias: rand_vec(rng, 2, 0.3),
                act: Activation::None,
                weight_type: wt,
            },
            FloatOp::Sigmoid { input: 7 },
            FloatOp::Relu6 { input: 1 },
            FloatOp::Dense {
                input: 9,
                out_dim: 1,
                weights: rand_vec(rng, d, 0.5),
                bias: vec![0.1],
                act: Activation::None,
                weight_type: wt,
            },
            FloatOp::Linear { input: 10 },
        ],
    }
}

/// Largest absolute errors of the fixed-point run against the float64 reference.
#[derive(Debug, Clone, Copy)]
struct Errors {
    /// Action probabilities.
    p: f64,
    /// LSTM hidden state.
    h: f64,
    /// Sigmoid (auxiliary) head.
    aux: f64,
    /// Value head.
    value: f64,
}

/// The same network with every dense layer's weights stored as `wt` (the LSTM stays int8:
/// the quantizer has no other LSTM weight type).
fn with_weight_type(net: &FloatNet, wt: WeightType) -> FloatNet {
    let mut net = net.clone();
    for op in &mut net.ops {
        if let FloatOp::Dense { weight_type, .. } = op {
            *weight_type = wt;
        }
    }
    net
}

/// Four 60-step episodes of inputs in [-2, 2], used both to calibrate and to evaluate.
fn episodes(rng: &mut Rng) -> Vec<Vec<Vec<f32>>> {
    (0..4)
        .map(|_| (0..60).map(|_| rand_vec(rng, 5, 2.0)).collect())
        .collect()
}

/// Quantize `net` on `episodes`, run the blob and the float64 reference over the same
/// episodes, and return the largest errors.
fn errors(net: &FloatNet, episodes: &[Vec<Vec<f32>>]) -> Errors {
    let (blob, _) = quantize(net, episodes, &QuantOptions::default()).expect("quantize");
    let mut bank = Box::new(PolicyBank::new());
    bank.load_from(&blob).expect("load");
    let p = bank.policy().expect("policy");
    let mut ws = Box::new(Workspace::new());
    let mut out = Output::new();
    let mut e = Errors {
        p: 0.0,
        h: 0.0,
        aux: 0.0,
        value: 0.0,
    };
    for ep in episodes {
        let mut st = AgentState::new();
        let mut fs = net.new_state();
        for x in ep {
            p.run(&mut ws, &mut st, x, &mut out).expect("run");
            let f = net
                .forward(&mut fs, &x.iter().map(|v| *v as f64).collect::<Vec<_>>())
                .expect("float");
            for (a, b) in out.probabilities().iter().zip(&f.probs) {
                e.p = e.p.max((*a as f64 - b).abs());
            }
            for (a, b) in st.h.iter().zip(&fs.h) {
                e.h = e.h.max((*a as f64 / 32768.0 - b).abs());
            }
            for (a, b) in out.auxiliary().iter().zip(&f.aux) {
                e.aux = e.aux.max((*a as f64 - b).abs());
            }
            e.value = e.value.max((out.value() as f64 - f.values[0]).abs());
            let sum: f32 = out.probabilities().iter().sum();
            assert!((sum - 1.0).abs() < 1e-3, "probabilities sum to {sum}");
        }
    }
    e
}

fn compare(wt: WeightType, tol_p: f64, tol_h: f64) -> Errors {
    let mut rng = Rng::new(99);
    let net = small_net(&mut rng, wt);
    let e = errors(&net, &episodes(&mut rng));
    println!(
        "{wt:?}: max |dp| {:.4}, max |dh| {:.4}, max |d aux| {:.4}, max |d value| {:.4}",
        e.p, e.h, e.aux, e.value
    );
    assert!(
        e.p < tol_p && e.aux < tol_p,
        "probability/aux error {} {}",
        e.p,
        e.aux
    );
    assert!(e.h < tol_h, "hidden-state error {}", e.h);
    assert!(e.value < 0.02, "value error {}", e.value);
    e
}

#[test]
fn lstm_heads_and_residual_match_float_int8() {
    compare(WeightType::I8, 0.03, 0.03);
}

/// One float network, quantized once with int8 and once with int16 dense weights (same
/// calibration episodes, same evaluation inputs, same float64 reference): int16 must be
/// clearly closer to the reference wherever the dense weights set the error.
#[test]
fn int16_weights_are_more_accurate() {
    let ratios = |lstm: bool| {
        let mut rng = Rng::new(99);
        let net8 = net_with(&mut rng, WeightType::I8, lstm);
        let net16 = with_weight_type(&net8, WeightType::I16);
        let eps = episodes(&mut rng);
        let (e8, e16) = (errors(&net8, &eps), errors(&net16, &eps));
        println!("lstm {lstm}: int8 dense weights  {e8:?}");
        println!("lstm {lstm}: int16 dense weights {e16:?}");
        let r = [e8.p / e16.p, e8.aux / e16.aux, e8.value / e16.value];
        let h = if lstm {
            format!(", h {:.2}x", e8.h / e16.h)
        } else {
            String::new()
        };
        println!(
            "lstm {lstm}: int8 / int16 error: p {:.1}x, aux {:.1}x, value {:.1}x{h}",
            r[0], r[1], r[2]
        );
        r
    };
    // Without the LSTM every head is dense layers only. Measured: p 61.6x, aux 29.3x, value
    // 96.3x (int8 errors 0.015 / 0.0059 / 0.0147, int16 2.5e-4 / 2.0e-4 / 1.5e-4); 10x leaves
    // a margin of 3x below the smallest measured gain and is still far from "about equal".
    let [p, aux, value] = ratios(false);
    assert!(
        p >= 10.0,
        "probabilities: int16 only {p:.1}x better than int8"
    );
    assert!(
        aux >= 10.0,
        "aux head: int16 only {aux:.1}x better than int8"
    );
    assert!(
        value >= 10.0,
        "value head: int16 only {value:.1}x better than int8"
    );
    // With it, the probability and aux heads read the LSTM, whose weights stay int8 (the
    // quantizer has no int16 LSTM), so only the value head (dense layers off the first
    // layer) shows the int16 gain. Measured: value 73.4x; p 1.0x, aux 1.2x, h 1.05x, i.e. the
    // LSTM's int8 error sets those, and asserting a gain there would assert nothing of int16.
    let [_, _, value] = ratios(true);
    assert!(
        value >= 10.0,
        "value head: int16 only {value:.1}x better than int8"
    );
}

#[test]
fn bank_errors_and_replayable_sampling() {
    let mut rng = Rng::new(4);
    let net = small_net(&mut rng, WeightType::I8);
    let calib = vec![(0..20)
        .map(|_| rand_vec(&mut rng, 5, 2.0))
        .collect::<Vec<_>>()];
    let (blob, _) = quantize(
        &net,
        &calib,
        &QuantOptions {
            policy_id: 9,
            policy_version: 4,
            ..Default::default()
        },
    )
    .expect("quantize");
    let mut bank = Box::new(PolicyBank::new());
    assert!(bank.policy().is_none());
    let mut bad = blob.clone();
    bad[100] ^= 0x10;
    assert!(matches!(bank.load_from(&bad), Err(NnError::Blob(_))));
    assert!(bank.policy().is_none());
    let plan = bank.load_from(&blob).expect("load");
    assert_eq!(
        (plan.header().policy_id, plan.header().policy_version),
        (9, 4)
    );
    let p = bank.policy().expect("policy");
    let mut ws = Box::new(Workspace::new());
    let mut out = Output::new();
    let mut st = AgentState::new();
    assert_eq!(
        p.run(&mut ws, &mut st, &[0.0; 4], &mut out),
        Err(NnError::InputLength {
            expected: 5,
            got: 4
        })
    );
    let draws = |seed: u64| -> Vec<usize> {
        let mut r = Rng::new(seed);
        let mut st = AgentState::new();
        let mut ws = Box::new(Workspace::new());
        let mut out = Output::new();
        (0..50)
            .map(|t| {
                p.run(
                    &mut ws,
                    &mut st,
                    &[0.1 * t as f32, -0.5, 0.3, 1.0, -1.0],
                    &mut out,
                )
                .expect("run");
                sample(&out, &mut r)
            })
            .collect()
    };
    assert_eq!(draws(77), draws(77));
    assert_ne!(draws(77), draws(78));
    assert!(p
        .run(
            &mut ws,
            &mut st,
            &[f32::NAN, f32::INFINITY, -1e30, 0.0, 1.0],
            &mut out
        )
        .is_ok());
}
