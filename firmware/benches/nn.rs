//! Host benchmarks of the fixed-point kernels: one dense 128x128 layer with int8 and one with
//! int16 weights (int16 activations), one LSTM-128 step, the hexapod network for 6 legs, the
//! snake actor for 6 windows.
// `criterion_group!` defines an undocumented `pub fn`.
#![allow(missing_docs)]

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use ganglion_firmware::nn::dense::{dense, pack, Clamp, Weight, MAX_ROWS};
use ganglion_firmware::nn::lstm::{lstm_step, LstmParams, LstmScratch};
use ganglion_firmware::nn::{
    quantize, AgentState, FloatNet, Output, PolicyBank, QuantOptions, Rng, Workspace,
};

fn obs(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| (rng.uniform() * 2.0 - 1.0) as f32).collect()
}

fn benches(c: &mut Criterion) {
    let mut rng = Rng::new(1);
    // Dense 128x128.
    let w: Vec<i8> = (0..128 * 128).map(|_| rng.next_u32() as i8).collect();
    let x: Vec<i16> = (0..128).map(|_| rng.next_u32() as i16).collect();
    bench_dense(c, "dense_i8 128x128", &w, &x);
    // LSTM 128 step.
    let wl: Vec<i8> = (0..512 * 128).map(|_| rng.next_u32() as i8).collect();
    let mut pl = vec![0u8; 512 * 128];
    assert!(pack(&wl, 512, 128, &mut pl));
    let lb = vec![0u8; 4 * 512];
    let lm: Vec<u8> = (0..512).flat_map(|_| (1i32 << 30).to_le_bytes()).collect();
    let ls = vec![45u8; 512];
    let p = LstmParams {
        bias: &lb,
        mult_x: &lm,
        shift_x: &ls,
        mult_h: &lm,
        shift_h: &ls,
        wx: &pl,
        wh: &pl,
    };
    let mut st = AgentState::new();
    let mut scratch = Box::new(LstmScratch::new());
    c.bench_function("lstm_step 128", |b| {
        b.iter(|| {
            lstm_step(
                &p,
                black_box(&x),
                128,
                128,
                13,
                &mut st.h,
                &mut st.c,
                &mut scratch,
            )
        })
    });
    // Whole networks.
    let hex = FloatNet::hexapod(2019);
    let calib: Vec<Vec<Vec<f32>>> = vec![(0..50).map(|_| obs(&mut rng, 7)).collect()];
    let (blob, _) = quantize(&hex, &calib, &QuantOptions::default()).expect("quantize");
    let mut bank = Box::new(PolicyBank::new());
    bank.load_from(&blob).expect("load");
    let policy = bank.policy().expect("policy");
    let mut ws = Box::new(Workspace::new());
    let mut legs: Vec<AgentState> = (0..6).map(|_| AgentState::new()).collect();
    let inputs: Vec<Vec<f32>> = (0..6).map(|_| obs(&mut rng, 7)).collect();
    let mut out = Output::new();
    c.bench_function("hexapod network, 6 legs", |b| {
        b.iter(|| {
            for (s, x) in legs.iter_mut().zip(&inputs) {
                policy.run(&mut ws, s, x, &mut out).expect("run");
            }
            out.argmax
        })
    });
    let json = ganglion_data::read_to_string("deep-sea-snake/converted/model-50000.weights.json")
        .unwrap_or_else(|e| panic!("{e}"));
    let snake = FloatNet::from_paper_snake_json(&json).expect("actor");
    let sx: Vec<Vec<f32>> = (0..6)
        .map(|w| {
            vec![
                0.1 * w as f32,
                1.57,
                9.42,
                3.5 - 0.3 * w as f32,
                0.4,
                0.785,
                9.42,
            ]
        })
        .collect();
    let (sblob, _) =
        quantize(&snake, std::slice::from_ref(&sx), &QuantOptions::default()).expect("quantize");
    let mut sbank = Box::new(PolicyBank::new());
    sbank.load_from(&sblob).expect("load");
    let sp = sbank.policy().expect("policy");
    let mut sst = AgentState::new();
    c.bench_function("snake actor, 6 windows", |b| {
        b.iter(|| {
            for x in &sx {
                sp.run(&mut ws, &mut sst, x, &mut out).expect("run");
            }
            out.argmax
        })
    });
    // Dense 128x128 with int16 weights (its own generator: the data above stay as they were).
    let mut rng = Rng::new(2);
    let w16: Vec<i16> = (0..128 * 128).map(|_| rng.next_u32() as i16).collect();
    bench_dense(c, "dense_i16 128x128", &w16, &x);
}

/// One 128x128 dense layer with the row-major weights `w`: zero bias, M = 2^30, S = 40.
fn bench_dense<W: Weight>(c: &mut Criterion, name: &str, w: &[W], x: &[i16]) {
    let mut packed = vec![0u8; size_of::<W>() * 128 * 128];
    assert!(pack(w, 128, 128, &mut packed));
    let bias = vec![0u8; 4 * 128];
    let mult: Vec<u8> = (0..128).flat_map(|_| (1i32 << 30).to_le_bytes()).collect();
    let shift = vec![40u8; 128];
    let mut acc = Box::new([W::Acc::default(); MAX_ROWS]);
    let mut y = vec![0i16; 128];
    c.bench_function(name, |b| {
        b.iter(|| {
            dense::<W>(
                &packed,
                &bias,
                &mult,
                &shift,
                black_box(x),
                128,
                Clamp::NONE,
                &mut acc,
                &mut y,
            )
        })
    });
}

criterion_group!(nn, benches);
criterion_main!(nn);
