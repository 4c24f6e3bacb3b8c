//! The CLI as a new user meets it: arguments that would make a command do nothing are
//! refused, errors name the file and say what is wrong in words (no Rust Debug forms), and
//! `plot` draws the columns a run has.

mod common;
use common::ganglion;

/// No Debug forms: `Name { field: ... }` or `Some(..)` in what a user reads.
fn no_debug(s: &str) {
    for bad in [" { ", "Some(", "Err(", "Ok("] {
        assert!(!s.contains(bad), "a Debug form in: {s}");
    }
}

#[test]
fn commands_that_would_do_nothing_are_refused() {
    let d = common::tmp("cli", "nothing");
    let (ok, _, err) = ganglion(&["train", "hexapod", "--episodes", "0"], Some(&d));
    assert!(!ok);
    assert!(
        err.contains("nothing to train") && err.contains("--episodes 0"),
        "{err}"
    );
    no_debug(&err);
    std::fs::write(d.join("empty.toml"), "\n").unwrap();
    let (ok, _, err) = ganglion(&["train", "hexapod", "--preset", "empty.toml"], Some(&d));
    assert!(!ok);
    assert!(err.contains("empty.toml") && err.contains("empty"), "{err}");
    let (ok, _, err) = ganglion(
        &["train", "snake", "--db", "no-such.db", "--episodes", "0"],
        Some(&d),
    );
    assert!(!ok);
    assert!(err.contains("nothing to train"), "{err}");
    assert!(
        !d.join("runs").exists(),
        "a refused run left a run directory"
    );
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn a_truncated_blob_is_named_and_described_in_words() {
    let d = common::tmp("cli", "blob");
    let blob = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/fixtures/hexapod-slope10.gnw"
    ))
    .unwrap();
    std::fs::write(d.join("cut.gnw"), &blob[..1000]).unwrap();
    let (ok, _, err) = ganglion(&["upload", "cut.gnw", "--bus", "mem", "--quiet"], Some(&d));
    assert!(!ok);
    assert!(err.contains("cut.gnw"), "{err}");
    assert!(err.contains("got 1000"), "{err}");
    no_debug(&err);
    // Repeated prefixes ("policy blob: policy blob: ...").
    assert!(
        err.matches("policy blob:").count() <= 1,
        "a repeated prefix: {err}"
    );
    let (ok, _, err) = ganglion(&["upload", "missing.gnw", "--bus", "mem"], Some(&d));
    assert!(!ok);
    assert!(err.contains("missing.gnw"), "{err}");
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn plot_draws_the_columns_a_snake_run_has() {
    let d = common::tmp("cli", "plot");
    let run = d.join("snake-run");
    std::fs::create_dir_all(&run).unwrap();
    let mut csv =
        String::from("episode,reward_w0,reward_mean,policy_loss,entropy,value_loss,wall_s\n");
    for e in 0..30 {
        let x = e as f64;
        csv.push_str(&format!(
            "{e},{},{},{},{},{},{}\n",
            -x,
            -x / 2.0,
            1.0 / (x + 1.0),
            2.0 - x / 30.0,
            0.5,
            x * 0.1
        ));
    }
    std::fs::write(run.join("metrics.csv"), csv).unwrap();
    let (ok, out, err) = ganglion(&["plot", "snake-run"], Some(&d));
    assert!(ok, "{err}");
    for c in ["reward_mean", "policy_loss", "entropy", "value_loss"] {
        assert!(
            run.join(format!("{c}.svg")).exists(),
            "{c}.svg missing: {out}"
        );
    }
    assert!(!run.join("eval_success.svg").exists());
    // A column asked for by name that the run lacks: the file and the columns it has.
    let (ok, _, err) = ganglion(
        &["plot", "snake-run", "--columns", "eval_success"],
        Some(&d),
    );
    assert!(!ok);
    assert!(
        err.contains("metrics.csv") && err.contains("reward_mean"),
        "{err}"
    );
    // No metrics at all.
    std::fs::create_dir_all(d.join("empty-run")).unwrap();
    let (ok, _, err) = ganglion(&["plot", "empty-run"], Some(&d));
    assert!(!ok);
    assert!(
        err.contains("empty-run") && err.contains("metrics.csv"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(d);
}

/// What a damaged copy of a file holds.
#[derive(Clone, Copy, Debug)]
enum Damage {
    /// Cut short (for text, inside a line, where the cut cannot leave a valid file).
    Truncated,
    /// One byte changed in the middle (for text, to a byte that is not UTF-8).
    Corrupted,
    /// No bytes.
    Empty,
    /// Another kind of file under this name.
    WrongKind,
}

/// Every file the CLI reads, damaged every way: the command refuses it, names the file, says
/// what is wrong in words (no Debug forms) and does not panic. The `.npz` export and the
/// candump logs are only written by the CLI (NumPy and can-utils read them), so they are not
/// in the table.
#[test]
fn every_file_the_cli_reads_refuses_truncation_corruption_emptiness_and_the_wrong_kind() {
    let d = common::tmp("cli", "damage");
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let read = |p: &str| std::fs::read(format!("{root}/{p}")).unwrap();
    let blob = read("tests/fixtures/hexapod-slope10.gnw");
    let preset = read("host/presets/stable-hexapod.toml");
    let weights = read("data/deep-sea-snake/converted/model-50000.weights.json");
    let log = read("data/deep-sea-snake/converted/Compliance_Forward_Experiment_50457.csv.gz");
    // A small database and a run with a checkpoint, made by the CLI itself.
    let made = |args: &[&str]| {
        let (ok, out, err) = ganglion(args, Some(&d));
        assert!(ok, "{args:?}: {out}{err}");
    };
    made(&[
        "collect",
        "snake",
        "--trials",
        "2",
        "--seconds",
        "1",
        "--seed",
        "1",
        "--out",
        "db.gsnk",
    ]);
    made(&[
        "train",
        "snake",
        "--db",
        "db.gsnk",
        "--episodes",
        "2",
        "--run-dir",
        "run",
        "--quiet",
    ]);
    let db = std::fs::read(d.join("db.gsnk")).unwrap();
    let ckpt = "run/checkpoint/weights.safetensors";
    let weights_file = std::fs::read(d.join(ckpt)).unwrap();
    // (file, its good bytes, another kind of file, text?, the command that reads it)
    type Case<'a> = (&'a str, Vec<u8>, Vec<u8>, bool, Vec<&'a str>);
    let table: Vec<Case> = vec![
        (
            "p.gnw",
            blob.clone(),
            preset.clone(),
            false,
            vec!["eval", "hexapod", "--policy", "p.gnw", "--starts", "1"],
        ),
        (
            "d.gsnk",
            db.clone(),
            log.clone(),
            false,
            vec![
                "train",
                "snake",
                "--db",
                "d.gsnk",
                "--episodes",
                "1",
                "--run-dir",
                "r",
            ],
        ),
        (
            ckpt,
            weights_file.clone(),
            db.clone(),
            false,
            vec!["export", "run", "--out", "o.gnw"],
        ),
        (
            "p.toml",
            preset.clone(),
            blob.clone(),
            true,
            vec![
                "train",
                "hexapod",
                "--preset",
                "p.toml",
                "--episodes",
                "1",
                "--run-dir",
                "r",
            ],
        ),
        (
            "w.weights.json",
            weights.clone(),
            blob.clone(),
            true,
            vec![
                "policy",
                "import-paper",
                "--weights",
                "w.weights.json",
                "--out",
                "o.gnw",
                "--db",
                "db.gsnk",
            ],
        ),
        (
            "log.csv.gz",
            log.clone(),
            preset.clone(),
            false,
            vec!["log", "cycles", "log.csv.gz"],
        ),
    ];
    let mut failures = Vec::new();
    for (file, good, other, text, cmd) in &table {
        for damage in [
            Damage::Truncated,
            Damage::Corrupted,
            Damage::Empty,
            Damage::WrongKind,
        ] {
            let bytes = match damage {
                Damage::Truncated if *text => {
                    // Inside a bracket that starts a line (a TOML table header, a JSON
                    // array): `[na` with no `]` is never a valid file. (A preset cut at a
                    // line's end can be a valid, shorter preset: TOML has no length.)
                    let half = good.len() / 2;
                    let at = good[..half]
                        .windows(2)
                        .rposition(|w| w[0] == b'\n' && matches!(w[1], b'[' | b' '))
                        .expect("a line in the first half")
                        + 4;
                    good[..at].to_vec()
                }
                Damage::Truncated => good[..good.len() / 2].to_vec(),
                Damage::Corrupted => {
                    let mut b = good.clone();
                    let mid = b.len() / 2;
                    b[mid] = if *text { 0xFF } else { b[mid] ^ 0x55 };
                    b
                }
                Damage::Empty => Vec::new(),
                Damage::WrongKind => other.clone(),
            };
            std::fs::write(d.join(file), &bytes).unwrap();
            let (ok, out, err) = ganglion(cmd, Some(&d));
            let name = std::path::Path::new(file)
                .file_name()
                .unwrap()
                .to_str()
                .unwrap();
            let case = format!("{file} {damage:?}: `ganglion {}`", cmd.join(" "));
            if ok {
                failures.push(format!("{case} succeeded: {out}"));
            } else if !err.contains(name) {
                failures.push(format!("{case} does not name the file: {err}"));
            } else if err.contains("panicked") {
                failures.push(format!("{case} panicked: {err}"));
            } else if [" { ", "Some(", "Err(", "Ok("]
                .iter()
                .any(|b| err.contains(b))
            {
                failures.push(format!("{case}: a Debug form: {err}"));
            } else {
                println!("{case}\n    {}", err.trim().replace('\n', "\n    "));
            }
            std::fs::write(d.join(file), good).unwrap();
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    let _ = std::fs::remove_dir_all(d);
}
