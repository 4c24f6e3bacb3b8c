//! The snake's offline training learns something that shows in the simulator: a short
//! `lookahead-snake` run (the default of `ganglion train snake`) on a collected database
//! takes fewer gait cycles per metre than the compliant controller on development arrays,
//! and the same run with learning off (learning rate 0, same seeds, same database, same
//! export and evaluation) does not. Both go through the whole pipeline: checkpoint, the
//! standardisation folded in at load, int8 export, the firmware engine in the learned loop.

use ganglion_firmware::nn::{PolicyBank, WeightType};
use ganglion_firmware::snake::AdmittanceGains;
use ganglion_host::snake::db::{collect, CollectSpec, Db};
use ganglion_host::snake::eval::{evaluate, table, Controller, Scores};
use ganglion_host::snake::policy::{calibration_states, export_blob, mlp_to_floatnet};
use ganglion_host::snake::sim::{ActionChoice, SimSetting};
use ganglion_host::snake::train::{load_nets, train, SnakeNets, TrainSpec};
use ganglion_host::train::checkpoint;
use ganglion_host::train::Preset;
use std::path::{Path, PathBuf};

/// The database: the recipe's size (310 trials of 15 s, `CollectSpec::default`), seed 31.
/// Smaller databases were less reliable in the short run (see the figures below).
const DB_SEED: u64 = 31;
/// Training seed (weights and episode draws).
const TRAIN_SEED: u64 = 0;
/// Episodes per worker of the short run (the preset's full run is 50,000).
const EPISODES: u64 = 1500;
/// The short run's learning rate, 10x the preset's 1e-4: Adam's step is proportional to it,
/// so 1,500 episodes stand in for roughly 15,000 at 1e-4. At 1e-4, 3,000 episodes did not
/// learn yet (database seed 21 of 40 trials: 4.48 cycles/m against compliant 3.22).
const LR: f64 = 1e-3;
/// Development arrays (`eval snake --seed 1000`, the ones the preset was developed on; the
/// evaluation arrays of the docs are seed 0), 6 of them, 30 s each as `eval snake` runs.
const ARRAYS_SEED: u64 = 1000;
const ARRAYS: usize = 6;
const SECONDS: f64 = 30.0;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ganglion-snake-learns-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

/// The raw tensors of a run's checkpoint (actor then critic), before any folding of the
/// input standardisation: what the optimizer wrote.
fn raw_checkpoint(run: &Path) -> Vec<f32> {
    let nets = SnakeNets::new(0, "mlp").unwrap();
    let (_, tensors) = checkpoint::load_weights(&checkpoint::locate(run).unwrap()).unwrap();
    let mut flat = vec![0.0; nets.layout().len()];
    checkpoint::fill_flat(&nets.layout(), &tensors, "", &mut flat).unwrap();
    flat
}

/// Trains `episodes` per worker at learning rate `lr` into `run`, exports the actor (int8,
/// calibrated on the database as `ganglion export` does) and evaluates it sampled, as
/// deployed, on the development arrays.
fn train_and_evaluate(db: &Db, dbp: &Path, run: &Path, lr: f64, episodes: u64) -> Scores {
    let mut preset = Preset::named("lookahead-snake").unwrap();
    preset.optimizer.lr = lr;
    let mut spec = TrainSpec::from_preset(preset, TRAIN_SEED).unwrap();
    assert!(spec.normalize, "lookahead-snake standardises its inputs");
    spec.deterministic = true;
    spec.episodes = episodes;
    spec.round = episodes;
    let _ = std::fs::remove_dir_all(run);
    let t0 = std::time::Instant::now();
    train(db, dbp, &spec, run, false, false).unwrap();
    println!(
        "{}: {episodes} episodes x 6 at lr {lr}: {:.1} s",
        run.display(),
        t0.elapsed().as_secs_f64()
    );
    let (nets, _) = load_nets(run).unwrap();
    let net = mlp_to_floatnet(&nets.actor, WeightType::I8).unwrap();
    let (blob, _, parity) = export_blob(
        &net,
        &calibration_states(db, 2000),
        &run.join("policy.gnw"),
        1,
    )
    .unwrap();
    println!("export: {parity}");
    let mut bank = Box::new(PolicyBank::new());
    bank.load_from(&blob).unwrap();
    let name = if lr > 0.0 { "learned" } else { "no-learning" };
    evaluate(
        &SimSetting::default(),
        name,
        &Controller::Learned(&bank, ActionChoice::Sample(0x5A4D)),
        ARRAYS_SEED,
        ARRAYS,
        SECONDS,
        None,
        &|| {},
    )
    .unwrap()
}

/// The learned policy must take at most this fraction of the compliant controller's cycles
/// per metre, and the untrained one must not: an untrained policy is about as good as
/// compliant on these arrays (0.992x and 0.986x measured, databases 31 and 22), so a bare
/// "fewer cycles than compliant" would pass without learning anything.
const MARGIN: f64 = 0.9;

// Figures (mean gait cycles per metre on these 6 development arrays, 30 s, sampled; compliant
// 3.172), lookahead-snake at lr 1e-3, 1,500 episodes per worker, training seed 0, measured in
// the dev profile (what this test runs in):
//   database 310 x 15 s seed 24: 2.250 (0.71x);  160 x 10 s seed 25: 2.915 (0.92x: not under
//   the margin);
//   40 x 10 s seed 21: 2.418 (0.76x; training seed 1: 2.272 at 1,000 episodes);
//   80 x 10 s seed 22: 17.6 (still 18.8 at 4,000); 40 x 10 s seed 23: 13.4 at 3,000;
//   310 x 15 s seed 31 (this test's, chosen before it was run): 18.58, learning off 3.148.
// The collapsed runs choose "decrease A" in every state and drive the amplitude to 0 (the
// snake crawls, ~0.55 m in 30 s). Tried on databases 22 and 31, no better: lr 3e-4 (db 22
// 14.8 at 1,000 episodes, db 31 3.72); 500 critic-only episodes before the actor learns (a
// temporary change, not kept: 17.5 and 19.9 at 1,500, the actor collapsing within 500
// episodes of starting, so it is the fitted critic, not an unfitted one, that first rates a
// lower amplitude better everywhere); the shape-only critic (17.7, 18.9). The preset's full
// run (50,000 episodes at 1e-4, about 32 min of CPU in this profile) learns on every database
// tried (docs/figures/README.md); a short run passes the margin on 2 of these 6 databases,
// not on this test's. So the test is ignored by default: it is the check to run
// (`cargo test -p ganglion-host --test snake_learns -- --ignored --nocapture`) once a short
// recipe that learns reliably exists, and it fails today (issue #21, item 2). It takes about
// 4.5 min on a loaded machine (collection 47 s, training 160 s).
#[test]
#[ignore = "a short lookahead-snake run passes on 2 of 6 databases and collapses on this one (18.58 vs compliant 3.172): see the figures above"]
fn a_short_lookahead_run_beats_the_compliant_controller_and_no_learning_does_not() {
    let t0 = std::time::Instant::now();
    let spec = CollectSpec {
        seed: DB_SEED,
        threads: 2,
        ..CollectSpec::default()
    };
    let db = collect(&SimSetting::default(), &spec, &|| {});
    let dbp = tmp("db.gsnk");
    db.save(&dbp).unwrap();
    println!(
        "database: {} trials, {} ticks, {:.1} s",
        db.trials.len(),
        db.total_ticks(),
        t0.elapsed().as_secs_f64()
    );
    let compliant = evaluate(
        &SimSetting::default(),
        "compliant",
        &Controller::Compliant(AdmittanceGains::CODE),
        ARRAYS_SEED,
        ARRAYS,
        SECONDS,
        None,
        &|| {},
    )
    .unwrap();
    // Learning off: learning rate 0 (Adam's step is lr times a finite ratio, so exactly 0),
    // one episode per worker; the same seeds give the same initial weights, so this is the
    // untrained policy through the same export and evaluation.
    let off_run = tmp("no-learning");
    let off = train_and_evaluate(&db, &dbp, &off_run, 0.0, 1);
    let run = tmp("learned");
    let learned = train_and_evaluate(&db, &dbp, &run, LR, EPISODES);
    println!(
        "{}",
        table(&[compliant.clone(), learned.clone(), off.clone()])
    );
    println!(
        "cycles per metre per array: learned {:?}, no-learning {:?}, compliant {:?}; {:.1} s in all",
        learned.per_array,
        off.per_array,
        compliant.per_array,
        t0.elapsed().as_secs_f64()
    );
    // What the optimizer wrote, compared raw: loading folds the standardisation into layer 0,
    // so the folded weights differ from the initial ones even without training.
    let initial = SnakeNets::new(TRAIN_SEED, "mlp").unwrap().flat();
    assert_eq!(
        raw_checkpoint(&off_run),
        initial,
        "lr 0 changed the weights"
    );
    assert_ne!(
        raw_checkpoint(&run),
        initial,
        "training left the weights as they were"
    );
    assert_ne!(
        load_nets(&off_run).unwrap().0.flat(),
        initial,
        "folded differ anyway"
    );
    // The learning result.
    assert_eq!(compliant.stalled(), 0, "{compliant:?}");
    let ratio = |s: &Scores| s.ratio(&compliant).unwrap_or(f64::INFINITY);
    assert!(
        ratio(&learned) < MARGIN,
        "learned {:.3} (stalled {}) vs compliant {:.3}: {:.3}x, not below {MARGIN}x",
        learned.mean(),
        learned.stalled(),
        compliant.mean(),
        ratio(&learned)
    );
    assert!(
        ratio(&off) >= MARGIN,
        "the untrained policy already passes ({:.3} vs {:.3}): the check shows nothing",
        off.mean(),
        compliant.mean()
    );
    // (A stalled no-learning run has an infinite mean: the learned one is below it.)
    assert!(learned.mean() < off.mean(), "{learned:?} vs {off:?}");
}
