//! Fixed-point vs float64 parity: the authors' snake actor on every window state of the real
//! ExperienceReplay logs, and a seeded hexapod-shaped network over a 250-step LSTM roll-out.

use ganglion_firmware::nn::{
    quantize, AgentState, FloatNet, Output, PolicyBank, QuantOptions, Rng, Workspace,
};

/// The converted robot logs and the actor's weights, inside the shipped data.
const DATA_DIR: &str = "deep-sea-snake/converted";

/// Every (row, window) state of the ExperienceReplay logs: 7 values each.
fn snake_states() -> Vec<Vec<f32>> {
    let files = ganglion_data::files(DATA_DIR, "ExperienceReplay_", ".csv")
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        files.len(),
        5,
        "expected the 5 forward ExperienceReplay logs"
    );
    let fields = [
        "tau", "amp", "spfreq", "tau_amp", "tau_spf", "amp_nom", "spf_nom",
    ];
    let mut out = Vec::new();
    for f in files {
        let text = ganglion_data::read_text(&f).unwrap_or_else(|e| panic!("{e}"));
        let mut lines = text.lines();
        let head: Vec<&str> = lines.next().expect("header").split(',').collect();
        let cols: Vec<Vec<usize>> = (0..6)
            .map(|w| {
                fields
                    .iter()
                    .map(|k| {
                        head.iter()
                            .position(|h| *h == format!("state_w{w}_{k}"))
                            .expect("state column")
                    })
                    .collect()
            })
            .collect();
        for line in lines.filter(|l| !l.trim().is_empty()) {
            let v: Vec<&str> = line.split(',').collect();
            for c in &cols {
                out.push(
                    c.iter()
                        .map(|i| v[*i].parse::<f32>().expect("number"))
                        .collect(),
                );
            }
        }
    }
    out
}

#[test]
fn snake_actor_parity_on_real_logs() {
    let json = ganglion_data::read_to_string(&format!("{DATA_DIR}/model-50000.weights.json"))
        .unwrap_or_else(|e| panic!("{e}"));
    let net = FloatNet::from_paper_snake_json(&json).expect("actor");
    let states = snake_states();
    let (blob, report) = quantize(
        &net,
        std::slice::from_ref(&states),
        &QuantOptions::default(),
    )
    .expect("quantize");
    let mut bank = Box::new(PolicyBank::new());
    bank.load_from(&blob).expect("load");
    let policy = bank.policy().expect("policy");
    let mut ws = Box::new(Workspace::new());
    let mut st = AgentState::new();
    let mut fst = net.new_state();
    let mut out = Output::new();
    let (mut agree, mut max_err, mut sum_err) = (0usize, 0f64, 0f64);
    for s in &states {
        policy.run(&mut ws, &mut st, s, &mut out).expect("run");
        let x: Vec<f64> = s.iter().map(|v| *v as f64).collect();
        let f = net.forward(&mut fst, &x).expect("float");
        if out.argmax == f.argmax {
            agree += 1;
        }
        for (p, q) in out.probabilities().iter().zip(&f.probs) {
            let e = (*p as f64 - q).abs();
            max_err = max_err.max(e);
            sum_err += e;
        }
    }
    let n = states.len();
    let rate = agree as f64 / n as f64;
    println!(
        "snake actor parity: {n} window states, blob {} bytes, input scale {:.3e}: argmax agreement {:.4} %, max |dp| {:.5}, mean |dp| {:.2e}",
        blob.len(),
        report.tensor_scales[0],
        100.0 * rate,
        max_err,
        sum_err / (9 * n) as f64
    );
    assert_eq!(n, (768 + 522 + 880 + 340 + 691 - 5) * 6);
    assert!(rate >= 0.995, "argmax agreement {rate}");
    assert!(max_err <= 0.01, "max probability error {max_err}");
}

/// Realistic hexapod observations: joint angles (x 2/pi), VE (x 10), torques (x 0.2), as
/// smooth gait-like signals with noise, one phase per leg.
fn hexapod_inputs(leg: usize, steps: usize, rng: &mut Rng) -> Vec<Vec<f32>> {
    let phase = leg as f64 * std::f64::consts::PI / 3.0;
    (0..steps)
        .map(|t| {
            let w = 2.0 * std::f64::consts::PI * t as f64 * 0.02 / 1.1 + phase;
            let n = |rng: &mut Rng, a: f64| (rng.uniform() * 2.0 - 1.0) * a;
            vec![
                (0.35 * w.sin() + n(rng, 0.02)) as f32,
                (0.25 * w.cos() + 0.1 + n(rng, 0.02)) as f32,
                (-0.6 + 0.1 * (2.0 * w).sin() + n(rng, 0.02)) as f32,
                (0.3 * (0.05 * t as f64).sin() + n(rng, 0.05)) as f32,
                (0.4 * w.cos() + n(rng, 0.1)) as f32,
                (0.8 * w.sin() + n(rng, 0.1)) as f32,
                (1.0 * (w + 0.5).sin().max(0.0) + n(rng, 0.1)) as f32,
            ]
        })
        .collect()
}

#[test]
fn hexapod_network_parity_over_a_250_step_rollout() {
    let net = FloatNet::hexapod(2019);
    let mut rng = Rng::new(7);
    // Calibration on other episodes than the evaluation ones.
    let calib: Vec<Vec<Vec<f32>>> = (0..6)
        .map(|leg| hexapod_inputs(leg, 250, &mut rng))
        .collect();
    let (blob, report) = quantize(&net, &calib, &QuantOptions::default()).expect("quantize");
    let mut bank = Box::new(PolicyBank::new());
    let plan = bank.load_from(&blob).expect("load");
    assert_eq!(
        (
            plan.n_actions(),
            plan.n_values(),
            plan.n_aux(),
            plan.lstm_hidden()
        ),
        (3, 1, 2, 128)
    );
    let policy = bank.policy().expect("policy");
    let mut ws = Box::new(Workspace::new());
    let mut out = Output::new();
    let (mut agree, mut total) = (0usize, 0usize);
    let (mut vmax_err, mut vmin, mut vmax, mut pmax_err, mut amax_err) =
        (0f64, f64::MAX, f64::MIN, 0f64, 0f64);
    for leg in 0..6 {
        let inputs = hexapod_inputs(leg, 250, &mut rng);
        let mut st = AgentState::new();
        let mut fst = net.new_state();
        for x in &inputs {
            policy.run(&mut ws, &mut st, x, &mut out).expect("run");
            let xf: Vec<f64> = x.iter().map(|v| *v as f64).collect();
            let f = net.forward(&mut fst, &xf).expect("float");
            total += 1;
            agree += (f.argmax == out.argmax) as usize;
            let v = f.values[0];
            vmin = vmin.min(v);
            vmax = vmax.max(v);
            vmax_err = vmax_err.max((out.value() as f64 - v).abs());
            for (p, q) in out.probabilities().iter().zip(&f.probs) {
                pmax_err = pmax_err.max((*p as f64 - q).abs());
            }
            for (p, q) in out.auxiliary().iter().zip(&f.aux) {
                amax_err = amax_err.max((*p as f64 - q).abs());
            }
        }
    }
    let rate = agree as f64 / total as f64;
    let range = vmax - vmin;
    println!(
        "hexapod parity: 6 legs x 250 steps, blob {} bytes, cell frac {:?}: argmax agreement {:.2} %, value error max {:.2e} = {:.3} % of range {:.3}, max |dp| {:.4}, max aux error {:.4}",
        blob.len(),
        report.cell_frac,
        100.0 * rate,
        vmax_err,
        100.0 * vmax_err / range,
        range,
        pmax_err,
        amax_err
    );
    assert!(blob.len() < ganglion_firmware::nn::MAX_BLOB_LEN);
    assert!(rate >= 0.99, "argmax agreement {rate}");
    assert!(
        vmax_err <= 0.01 * range,
        "value error {vmax_err} over range {range}"
    );
}
