//! Optimizers, clipping, returns, flush-to-zero and f32/f64 agreement.

use ganglion_host::nn::loss::{discounted_returns, gae, n_step_returns, sample_categorical};
use ganglion_host::nn::{
    clip_global_norm, enable_flush_to_zero, flush_to_zero_enabled, Adam, LstmState, Mlp,
    Parameterized, RecurrentNet, SplitMix64,
};

#[test]
fn adam_and_nadam_match_tensorflow_formulas() {
    // Two steps by hand with TF's ApplyAdam equations.
    for nesterov in [false, true] {
        let mut p = vec![1.0f64, -2.0];
        let g1 = [0.5, -0.1];
        let g2 = [0.2, 0.3];
        let mut opt = if nesterov {
            Adam::<f64>::nadam(2, 0.01)
        } else {
            Adam::<f64>::new(2, 0.01)
        };
        opt.step(&mut p, &g1);
        opt.step(&mut p, &g2);
        let mut q = [1.0f64, -2.0];
        let (mut m, mut v) = ([0.0f64; 2], [0.0f64; 2]);
        for (t, g) in [g1, g2].iter().enumerate() {
            let t = (t + 1) as i32;
            let lr_t = 0.01 * (1.0 - 0.999f64.powi(t)).sqrt() / (1.0 - 0.9f64.powi(t));
            for i in 0..2 {
                m[i] = 0.9 * m[i] + 0.1 * g[i];
                v[i] = 0.999 * v[i] + 0.001 * g[i] * g[i];
                let num = if nesterov {
                    0.9 * m[i] + 0.1 * g[i]
                } else {
                    m[i]
                };
                q[i] -= lr_t * num / (v[i].sqrt() + 1e-8);
            }
        }
        for i in 0..2 {
            assert!(
                (p[i] - q[i]).abs() < 1e-15,
                "nesterov={nesterov}: {} vs {}",
                p[i],
                q[i]
            );
        }
        assert_eq!(opt.t, 2);
    }
}

#[test]
fn adam_minimises_a_quadratic() {
    let mut p = vec![3.0f32, -4.0, 0.5];
    let mut opt = Adam::<f32>::new(3, 0.05);
    for _ in 0..2000 {
        let g: Vec<f32> = p.iter().map(|x| 2.0 * x).collect();
        opt.step(&mut p, &g);
    }
    assert!(p.iter().all(|x| x.abs() < 1e-2), "{p:?}");
}

#[test]
fn global_norm_clipping() {
    let mut a = [3.0f32, 0.0];
    let mut b = [0.0f32, 4.0];
    let n = clip_global_norm(&mut [&mut a[..], &mut b[..]], 1.0);
    assert!((n - 5.0).abs() < 1e-6);
    assert!((a[0] - 0.6).abs() < 1e-6 && (b[1] - 0.8).abs() < 1e-6);
    // Below the threshold nothing changes.
    let mut c = vec![0.3f32, 0.4];
    clip_global_norm(&mut [&mut c[..]], 40.0);
    assert_eq!(c, vec![0.3, 0.4]);
}

#[test]
fn returns_and_gae() {
    let r = [1.0f64, 0.0, 2.0];
    let v = [0.5, 0.4, 0.3];
    let mut out = [0.0; 3];
    discounted_returns(&r, 0.9, 10.0, &mut out);
    assert!((out[2] - (2.0 + 9.0)).abs() < 1e-12);
    assert!((out[0] - (1.0 + 0.9 * (0.0 + 0.9 * 11.0))).abs() < 1e-12);
    let mut full = [0.0; 3];
    n_step_returns(&r, &v, 10.0, 0.9, 100, &mut full);
    assert_eq!(full, out);
    let mut td = [0.0; 3];
    n_step_returns(&r, &v, 10.0, 0.9, 1, &mut td);
    assert!((td[0] - (1.0 + 0.9 * 0.4)).abs() < 1e-12 && (td[2] - 11.0).abs() < 1e-12);
    let mut two = [0.0; 3];
    n_step_returns(&r, &v, 10.0, 0.9, 2, &mut two);
    assert!((two[0] - (1.0 + 0.9 * 0.0 + 0.81 * 0.3)).abs() < 1e-12);
    // GAE with λ = 1 is the discounted return minus V; with λ = 0 the TD error.
    let mut adv = [0.0; 3];
    let mut ret = [0.0; 3];
    gae(&r, &v, 10.0, 0.9, 1.0, &mut adv, Some(&mut ret));
    for i in 0..3 {
        assert!((adv[i] - (out[i] - v[i])).abs() < 1e-12);
        assert!((ret[i] - out[i]).abs() < 1e-12);
    }
    gae(&r, &v, 10.0, 0.9, 0.0, &mut adv, None);
    assert!((adv[1] - (0.0 + 0.9 * 0.3 - 0.4)).abs() < 1e-12);
}

#[test]
fn categorical_sampling() {
    let p = [0.2f32, 0.5, 0.3];
    assert_eq!(sample_categorical(&p, 0.0), 0);
    assert_eq!(sample_categorical(&p, 0.69), 1);
    assert_eq!(sample_categorical(&p, 0.71), 2);
    assert_eq!(sample_categorical(&p, 0.999_999_9), 2);
}

#[test]
fn flush_to_zero_flag_and_effect() {
    let on = std::thread::spawn(|| {
        let ok = enable_flush_to_zero();
        let tiny = std::hint::black_box(f32::MIN_POSITIVE);
        let half = std::hint::black_box(0.5f32);
        (ok, flush_to_zero_enabled(), tiny * half)
    })
    .join()
    .unwrap();
    if cfg!(target_arch = "x86_64") {
        assert!(on.0 && on.1);
        assert_eq!(on.2, 0.0, "denormal result must flush to zero");
    }
    // MXCSR is per thread: this thread is untouched unless it enabled it itself.
    let d = std::hint::black_box(f32::MIN_POSITIVE) * std::hint::black_box(0.5f32);
    if !flush_to_zero_enabled() {
        assert!(d > 0.0);
    }
}

#[test]
fn f32_and_f64_builds_agree() {
    // Same seed, same weights (rounded), same inputs: the f32 pass tracks the f64 one.
    let net64 = RecurrentNet::<f64>::hexapod(&mut SplitMix64::new(5));
    let mut net32 = RecurrentNet::<f32>::hexapod(&mut SplitMix64::new(5));
    for (a, b) in net32.params.iter_mut().zip(&net64.params) {
        assert_eq!(*a, *b as f32);
    }
    let mut rng = SplitMix64::new(6);
    let x64: Vec<f64> = (0..32 * 7).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let x32: Vec<f32> = x64.iter().map(|&v| v as f32).collect();
    let mut w64 = net64.workspace(32);
    let mut w32 = net32.workspace(32);
    let o64 = net64
        .forward(&x64, 32, &LstmState::zeros(128), &mut w64)
        .policy_logits
        .to_vec();
    let o32 = net32
        .forward(&x32, 32, &LstmState::zeros(128), &mut w32)
        .policy_logits
        .to_vec();
    let err = o64
        .iter()
        .zip(&o32)
        .map(|(a, b)| (a - *b as f64).abs())
        .fold(0.0, f64::max);
    assert!(err < 1e-4, "f32 vs f64 logits differ by {err}");
}

#[test]
fn step_by_step_inference_equals_sequence_forward() {
    let net = RecurrentNet::<f32>::hexapod(&mut SplitMix64::new(9));
    let x: Vec<f32> = (0..10 * 7)
        .map(|i| ((i * 37) % 11) as f32 / 11.0 - 0.5)
        .collect();
    let mut ws = net.workspace(10);
    let seq = net
        .forward(&x, 10, &net.zero_state(), &mut ws)
        .value
        .to_vec();
    let mut ws1 = net.workspace(1);
    let mut st = net.zero_state();
    // Equal up to rounding: a one-row product and a ten-row product may sum in a different
    // order (the GEMM picks its kernel by shape).
    for t in 0..10 {
        let v = net.forward(&x[t * 7..t * 7 + 7], 1, &st, &mut ws1).value[0];
        assert!(
            (v - seq[t]).abs() <= 1e-5 * (1.0 + seq[t].abs()),
            "tick {t}: {v} vs {}",
            seq[t]
        );
        st = ws1.final_state();
    }
}

#[test]
fn paper_network_shapes_and_names() {
    let mut rng = SplitMix64::new(1);
    let a = Mlp::<f32>::snake_actor(&mut rng);
    assert_eq!(a.layout().len(), 7 * 9 + 9 + 3 * (9 * 9 + 9));
    assert_eq!(
        a.layout().get("actor.dense0.kernel").unwrap().shape,
        vec![7, 9]
    );
    assert_eq!(a.layout().get("actor.dense3.bias").unwrap().shape, vec![9]);
    let c = Mlp::<f32>::paper_snake_critic(&mut rng);
    assert_eq!(c.layout().len(), 7 + 1 + 3 * 2);
    let h = RecurrentNet::<f32>::hexapod(&mut rng);
    let l = h.layout();
    assert_eq!(l.get("lstm.kernel").unwrap().shape, vec![256, 512]);
    assert_eq!(l.get("policy.kernel").unwrap().shape, vec![128, 3]);
    assert_eq!(l.get("aux.kernel").unwrap().shape, vec![128, 2]);
    // Forget-gate block of the bias starts at 1.
    let b = l.tensor(&h.params, "lstm.bias").unwrap();
    assert!(b[256..384].iter().all(|&v| v == 1.0) && b[..256].iter().all(|&v| v == 0.0));
    // Offsets tile the flat vector exactly.
    let mut end = 0;
    for s in l.specs() {
        assert_eq!(s.offset, end);
        end += s.len();
    }
    assert_eq!(end, h.params.len());
}
