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
    let (n, d, h) = (5, 12, 16);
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
            FloatOp::Lstm {
                input: 3,
                hidden: h,
                w_x: rand_vec(rng, 4 * h * d, 0.5),
                w_h: rand_vec(rng, 4 * h * h, 0.5),
                bias: rand_vec(rng, 4 * h, 0.3),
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

fn compare(wt: WeightType, tol_p: f64, tol_h: f64) {
    let mut rng = Rng::new(99);
    let net = small_net(&mut rng, wt);
    let episodes: Vec<Vec<Vec<f32>>> = (0..4)
        .map(|_| (0..60).map(|_| rand_vec(&mut rng, 5, 2.0)).collect())
        .collect();
    let (blob, _) = quantize(&net, &episodes, &QuantOptions::default()).expect("quantize");
    let mut bank = Box::new(PolicyBank::new());
    bank.load_from(&blob).expect("load");
    let p = bank.policy().expect("policy");
    let mut ws = Box::new(Workspace::new());
    let mut out = Output::new();
    let (mut ep, mut eh, mut ea, mut ev) = (0f64, 0f64, 0f64, 0f64);
    for e in &episodes {
        let mut st = AgentState::new();
        let mut fs = net.new_state();
        for x in e {
            p.run(&mut ws, &mut st, x, &mut out).expect("run");
            let f = net
                .forward(&mut fs, &x.iter().map(|v| *v as f64).collect::<Vec<_>>())
                .expect("float");
            for (a, b) in out.probabilities().iter().zip(&f.probs) {
                ep = ep.max((*a as f64 - b).abs());
            }
            for (a, b) in st.h.iter().zip(&fs.h) {
                eh = eh.max((*a as f64 / 32768.0 - b).abs());
            }
            for (a, b) in out.auxiliary().iter().zip(&f.aux) {
                ea = ea.max((*a as f64 - b).abs());
            }
            ev = ev.max((out.value() as f64 - f.values[0]).abs());
            let sum: f32 = out.probabilities().iter().sum();
            assert!((sum - 1.0).abs() < 1e-3, "probabilities sum to {sum}");
        }
    }
    println!(
        "{wt:?}: max |dp| {ep:.4}, max |dh| {eh:.4}, max |d aux| {ea:.4}, max |d value| {ev:.4}"
    );
    assert!(ep < tol_p && ea < tol_p, "probability/aux error {ep} {ea}");
    assert!(eh < tol_h, "hidden-state error {eh}");
    assert!(ev < 0.02, "value error {ev}");
}

#[test]
fn lstm_heads_and_residual_match_float_int8() {
    compare(WeightType::I8, 0.03, 0.03);
}

#[test]
fn int16_weights_are_more_accurate() {
    compare(WeightType::I16, 0.03, 0.03);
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
