//! The distributed trainer learns the toy leveling task (same interface as the hexapod):
//! the greedy success rate rises well above the untrained policy's.

use ganglion_host::env::toy::LevelToy;
use ganglion_host::train::hexapod::{HexapodTrainer, TrainMode, TrainOptions};
use ganglion_host::train::Preset;

#[test]
fn distributed_a3c_learns_the_toy_task() {
    let mut p = Preset::named("paper-hexapod").unwrap();
    p.hexapod.episodes = 120;
    p.hexapod.sequence = 32;
    p.hexapod.updates_per_episode = 4;
    p.hexapod.eval_starts = 0;
    p.hexapod.checkpoint_every = 1000;
    p.optimizer.lr = 2e-3;
    let mut o = TrainOptions::new(p, TrainMode::Distributed, 3);
    o.hidden = 16;
    o.lstm = 16;
    let mut t = HexapodTrainer::new(LevelToy::new(3), o).unwrap();
    let before = t.evaluate_now(40).success_rate();
    let d = std::env::temp_dir().join(format!("ganglion-learns-{}", std::process::id()));
    t.run(&d).unwrap();
    let after = t.evaluate_now(40).success_rate();
    std::fs::remove_dir_all(&d).unwrap();
    assert!(
        after >= 0.8 && after > before + 0.3,
        "greedy success {before} -> {after}"
    );
}
