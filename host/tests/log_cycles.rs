//! The paper's metric on the authors' real forward logs (docs/ARCHITECTURE.md §6, issue 5 "Must show").

use ganglion_host::logs;
use std::path::PathBuf;

/// The authors' converted forward logs of one condition, shipped in data/ (as .csv.gz).
fn logs_of(condition: &str) -> Vec<PathBuf> {
    ganglion_data::files(
        "deep-sea-snake/converted",
        &format!("{condition}_Forward_"),
        ".csv",
    )
    .unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn compliant_forward_logs_give_3_217() {
    let files = logs_of("Compliance");
    assert_eq!(files.len(), 5);
    let (_, mean) = logs::cycles_report(&files).unwrap();
    assert!((mean - 3.217).abs() <= 0.005, "compliant mean {mean}");
}

#[test]
fn learned_forward_logs_give_2_457() {
    let files = logs_of("ExperienceReplay");
    assert_eq!(files.len(), 5);
    let (per_file, mean) = logs::cycles_report(&files).unwrap();
    assert!((mean - 2.457).abs() <= 0.005, "learned mean {mean}");
    assert!(per_file.iter().all(|v| v.is_finite() && *v > 1.0));
}

#[test]
fn file_without_position_columns_is_an_error() {
    let p = std::env::temp_dir().join(format!("ganglion-log-nopos-{}.csv", std::process::id()));
    std::fs::write(&p, "step,reward\n0,0.1\n1,0.2\n").unwrap();
    let e = logs::file_cycles_per_metre(&p).unwrap_err();
    let msg = ganglion_host::Chain(&e).to_string();
    std::fs::remove_file(&p).ok();
    assert!(msg.contains("currentpos_x"), "{msg}");
}
