//! Crash safety of a training run: `ganglion train hexapod` killed (SIGKILL) at random
//! moments, again and again, each time restarted with `--resume`, never leaves a checkpoint
//! that does not load, and the run it finally completes equals an uninterrupted one: the
//! same weights bit for bit and the same metrics rows (deterministic mode; the wall-clock
//! column aside).

mod common;

use std::process::Command;
use std::time::{Duration, Instant};

use ganglion_host::train::checkpoint;

/// A small, fast run: 40 short episodes on flat ground, a checkpoint after every one.
const PRESET: &str = r#"
name = "kill-test"
[optimizer]
kind = "adam"
lr = 1e-3
beta1 = 0.9
beta2 = 0.999
eps = 1e-8
clip_norm = 40.0
[loss]
gamma = 0.9
gae_lambda = 1.0
entropy = 0.01
value = 0.5
aux = 0.5
[hexapod]
episodes = 40
max_ticks = 24
sequence = 8
pool_episodes = 2
updates_per_episode = 1
terrain = "flat"
eval_starts = 0
eval_every = 1000
checkpoint_every = 1
"#;

fn args(run: &str, resume: bool) -> Vec<&str> {
    let mut a = vec![
        "train",
        "hexapod",
        "--preset",
        "kill.toml",
        "--deterministic",
        "--seed",
        "3",
        "--width",
        "8",
        "--quiet",
        "--clean",
        "--run-dir",
        run,
    ];
    if resume {
        a.push("--resume");
    }
    a
}

/// The metrics rows without the wall-clock column.
fn rows(dir: &std::path::Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let wall = head.iter().position(|c| *c == "wall_s");
    lines
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| Some(*i) != wall)
                .map(|(_, v)| v)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

fn weights(dir: &std::path::Path) -> Vec<(String, Vec<u32>)> {
    let (_, tensors) = checkpoint::load_weights(dir).unwrap_or_else(|e| panic!("{e}"));
    tensors
        .into_iter()
        .map(|t| (t.name, t.data.iter().map(|x| x.to_bits()).collect()))
        .collect()
}

#[cfg(unix)]
#[test]
fn a_run_killed_at_random_moments_resumes_to_the_same_result() {
    let d = common::tmp("kill", "run");
    std::fs::write(d.join("kill.toml"), PRESET).unwrap();
    // The reference, uninterrupted.
    let t0 = Instant::now();
    let (ok, _, err) = common::ganglion(&args("ref", false), Some(&d));
    assert!(ok, "{err}");
    let full = t0.elapsed();
    let (ref_rows, ref_w) = (rows(&d.join("ref")), weights(&d.join("ref")));
    assert_eq!(ref_rows.len(), 40);
    // Killed at moments drawn over the run's length, resumed each time.
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    let (mut kills, mut resumed, mut finished) = (0, 0, false);
    for round in 0..100 {
        let resume =
            d.join("killed/checkpoint").exists() || d.join("killed/checkpoint.old").exists();
        let mut c = Command::new(env!("CARGO_BIN_EXE_ganglion"));
        c.args(args("killed", resume))
            .current_dir(&d)
            .env_remove("RUST_BACKTRACE");
        c.stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped());
        let mut child = c.spawn().unwrap();
        resumed += usize::from(resume);
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        // 3 % to 30 % of a whole run: a resumed run has only what is left to do.
        let wait = full.mul_f64(0.03 + (x % 1000) as f64 / 1000.0 * 0.27);
        let start = Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break Some(s);
            }
            if start.elapsed() >= wait {
                break None;
            }
            std::thread::sleep(Duration::from_millis(2));
        };
        match status {
            Some(s) => {
                let out = child.wait_with_output().unwrap();
                assert!(
                    s.success(),
                    "round {round}: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
                finished = true;
                break;
            }
            None => {
                child.kill().unwrap();
                let _ = child.wait();
                kills += 1;
            }
        }
        // Whatever the moment, what is on disk loads.
        if d.join("killed/checkpoint").exists() || d.join("killed/checkpoint.old").exists() {
            let _ = weights(&d.join("killed"));
        }
    }
    println!(
        "killed {kills} times (a full run takes {:.2} s), resumed {resumed} times, then finished",
        full.as_secs_f64()
    );
    assert!(finished, "the run never finished within 100 rounds");
    assert!(
        kills >= 3,
        "only {kills} kills: the moments drawn were too late"
    );
    assert_eq!(
        rows(&d.join("killed")),
        ref_rows,
        "the metrics differ from the uninterrupted run"
    );
    assert!(
        weights(&d.join("killed")) == ref_w,
        "the weights differ from the uninterrupted run"
    );
    let _ = std::fs::remove_dir_all(d);
}
