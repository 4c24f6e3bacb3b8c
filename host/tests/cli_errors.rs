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
