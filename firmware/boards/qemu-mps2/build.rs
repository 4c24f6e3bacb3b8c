//! Quantize the measured networks into blobs (in OUT_DIR) and select what main.rs measures.
//!
//! `GANGLION_MEASURE` = none | dense | lstm | hexapod | snake picks the kernel main.rs calls
//! `GANGLION_REPS` times; scripts/count-insns.sh builds one image per kernel and subtracts the
//! `none` run, so callees are counted too.

use ganglion_firmware::nn::{quantize, FloatNet, QuantOptions, Rng};
use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-env-changed=GANGLION_MEASURE");
    println!("cargo:rerun-if-env-changed=GANGLION_REPS");
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo::rustc-check-cfg=cfg(measure, values(\"none\", \"dense\", \"lstm\", \"hexapod\", \"snake\"))");
    let m = std::env::var("GANGLION_MEASURE").unwrap_or_else(|_| "none".into());
    println!("cargo:rustc-cfg=measure=\"{m}\"");
    let reps: u32 = std::env::var("GANGLION_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("OUT_DIR"));
    std::fs::write(
        out.join("reps.rs"),
        format!("pub const REPS: u32 = {reps};\n"),
    )
    .expect("write reps");
    // memory.x next to the linker script of cortex-m-rt.
    std::fs::copy("memory.x", out.join("memory.x")).expect("copy memory.x");
    println!("cargo:rustc-link-search={}", out.display());

    // Hexapod network, seeded, calibrated on gait-like observations.
    let mut rng = Rng::new(3);
    let calib: Vec<Vec<Vec<f32>>> = vec![(0..60)
        .map(|t| {
            let w = t as f64 * 0.114;
            (0..7)
                .map(|k| ((w + k as f64).sin() * 0.5 + (rng.uniform() - 0.5) * 0.1) as f32)
                .collect()
        })
        .collect()];
    let (hex, _) = quantize(
        &FloatNet::hexapod(2019),
        &calib,
        &QuantOptions {
            policy_id: 2,
            ..Default::default()
        },
    )
    .expect("quantize hexapod");
    std::fs::write(out.join("hexapod.blob"), hex).expect("write hexapod blob");

    // The authors' snake actor.
    let json_path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../../shared/data/deep-sea-snake/converted/model-50000.weights.json");
    println!("cargo:rerun-if-changed={}", json_path.display());
    let json = std::fs::read_to_string(&json_path).expect("snake actor weights (shared/data)");
    let snake = FloatNet::from_paper_snake_json(&json).expect("snake actor");
    let states: Vec<Vec<f32>> = (0..60)
        .map(|t| {
            let tau = (t % 20) as f32 / 20.0;
            vec![
                tau,
                1.5708,
                9.4248,
                3.5 - 0.05 * t as f32,
                0.02 * t as f32 - 0.6,
                0.7854,
                9.4248,
            ]
        })
        .collect();
    let (sb, _) = quantize(
        &snake,
        &[states],
        &QuantOptions {
            policy_id: 1,
            ..Default::default()
        },
    )
    .expect("quantize snake");
    std::fs::write(out.join("snake.blob"), sb).expect("write snake blob");
}
