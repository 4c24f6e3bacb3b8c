//! What the CLI tests share: running the `ganglion` binary, and a scratch directory.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Run `ganglion args` (in `dir` if given); returns (success, stdout, stderr).
pub fn ganglion(args: &[&str], dir: Option<&Path>) -> (bool, String, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_ganglion"));
    c.args(args).env_remove("RUST_BACKTRACE");
    if let Some(d) = dir {
        c.current_dir(d);
    }
    let out = c.output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A fresh scratch directory for one test (`tag` and `name` keep tests apart).
pub fn tmp(tag: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ganglion-{tag}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}
