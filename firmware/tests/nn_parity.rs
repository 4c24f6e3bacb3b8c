//! Fixed-point vs float64 parity: the authors' snake actor on every window state of the real
//! ExperienceReplay logs, and a seeded hexapod-shaped network over a 250-step LSTM roll-out.

use ganglion_firmware::nn::{
    quantize, AgentState, FloatNet, Output, PolicyBank, QuantOptions, Rng, Workspace,
};

/// The converted robot logs and the actor's weights, inside the shipped data.
const DATA_DIR: &str = "deep-sea-snake/converted";

/// Every (row, window) state of the ExperienceReplay logs, one list per log: 7 values each.
fn snake_states_per_log() -> Vec<Vec<Vec<f32>>> {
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
    let mut logs = Vec::new();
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
        let mut out = Vec::new();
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
        logs.push(out);
    }
    logs
}

/// Leave one log out: the actor is quantized on the window states of four logs and compared
/// with the float64 actor on the fifth, for each of the five, so no evaluated state took part
/// in choosing the scales.
#[test]
fn snake_actor_parity_on_real_logs() {
    let json = ganglion_data::read_to_string(&format!("{DATA_DIR}/model-50000.weights.json"))
        .unwrap_or_else(|e| panic!("{e}"));
    let net = FloatNet::from_paper_snake_json(&json).expect("actor");
    let logs = snake_states_per_log();
    let n: usize = logs.iter().map(Vec::len).sum();
    assert_eq!(n, (768 + 522 + 880 + 340 + 691 - 5) * 6);
    let (mut agree, mut max_err, mut sum_err) = (0usize, 0f64, 0f64);
    let mut worst_rate = 1f64;
    for (held_out, eval) in logs.iter().enumerate() {
        let calib: Vec<Vec<f32>> = logs
            .iter()
            .enumerate()
            .filter(|(k, _)| *k != held_out)
            .flat_map(|(_, l)| l.iter().cloned())
            .collect();
        let (blob, report) = quantize(&net, std::slice::from_ref(&calib), &QuantOptions::default())
            .expect("quantize");
        let mut bank = Box::new(PolicyBank::new());
        bank.load_from(&blob).expect("load");
        let policy = bank.policy().expect("policy");
        let mut ws = Box::new(Workspace::new());
        let mut st = AgentState::new();
        let mut fst = net.new_state();
        let mut out = Output::new();
        let (mut fold_agree, mut fold_max) = (0usize, 0f64);
        for s in eval {
            policy.run(&mut ws, &mut st, s, &mut out).expect("run");
            let x: Vec<f64> = s.iter().map(|v| *v as f64).collect();
            let f = net.forward(&mut fst, &x).expect("float");
            if out.argmax == f.argmax {
                fold_agree += 1;
            }
            for (p, q) in out.probabilities().iter().zip(&f.probs) {
                let e = (*p as f64 - q).abs();
                fold_max = fold_max.max(e);
                sum_err += e;
            }
        }
        let rate = fold_agree as f64 / eval.len() as f64;
        println!(
            "held-out log {held_out}: {} window states, calibrated on {}, blob {} bytes, input scale {:.3e}: argmax agreement {:.4} %, max |dp| {fold_max:.5}",
            eval.len(),
            calib.len(),
            blob.len(),
            report.tensor_scales[0],
            100.0 * rate,
        );
        agree += fold_agree;
        max_err = max_err.max(fold_max);
        worst_rate = worst_rate.min(rate);
    }
    let rate = agree as f64 / n as f64;
    let mean_err = sum_err / (9 * n) as f64;
    println!(
        "snake actor parity, held out: {n} window states: argmax agreement {:.4} % (worst log {:.4} %), max |dp| {max_err:.5}, mean |dp| {mean_err:.2e}",
        100.0 * rate,
        100.0 * worst_rate,
    );
    // Measured held out: agreement 99.969 % (worst log 99.924 %), max |dp| 0.00420, mean |dp|
    // 5.93e-4; the bounds leave about 2.5x on the errors.
    assert!(rate >= 0.995, "argmax agreement {rate}");
    assert!(
        worst_rate >= 0.995,
        "argmax agreement on one held-out log {worst_rate}"
    );
    assert!(max_err <= 0.01, "max probability error {max_err}");
    assert!(mean_err <= 1.5e-3, "mean probability error {mean_err}");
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
        "hexapod parity: 6 legs x 250 steps, blob {} bytes, cell frac {:?}: argmax agreement {:.2} %, value error max {:.2e} = {:.3} % of range {:.3}, max |dp| {:.2e}, max aux error {:.2e}",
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
    // Measured: max |dp| 3.15e-4, max aux error 2.96e-4 (agreement 99.80 %, value error
    // 0.693 % of its range); 1e-3 leaves about 3x.
    assert!(pmax_err <= 1e-3, "max probability error {pmax_err}");
    assert!(amax_err <= 1e-3, "max auxiliary error {amax_err}");
    assert!(rate >= 0.99, "argmax agreement {rate}");
    assert!(
        vmax_err <= 0.01 * range,
        "value error {vmax_err} over range {range}"
    );
}
