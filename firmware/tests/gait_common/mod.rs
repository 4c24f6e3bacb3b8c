//! CSV helpers for the gait tests: read the reference vectors (host-only, std).
#![allow(
    dead_code,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing
)]

use std::collections::HashMap;
use std::path::PathBuf;

/// The reference vectors' folder inside the shipped data (`data/reference-vectors`).
pub const REF_DIR: &str = "reference-vectors";

/// The converted robot logs' folder inside the shipped data.
pub const SNAKE_LOG_DIR: &str = "deep-sea-snake/converted";

/// A CSV table: header and string cells.
pub struct Table {
    pub cols: HashMap<String, usize>,
    pub rows: Vec<Vec<String>>,
}

/// One row with typed access.
pub struct Row<'a> {
    t: &'a Table,
    r: &'a [String],
}

impl Table {
    /// A CSV file anywhere (plain or gzip).
    pub fn load(path: PathBuf) -> Table {
        Table::parse(&ganglion_data::read_text(&path).unwrap_or_else(|e| panic!("{e}")))
    }

    /// A file of the shipped data, by its path inside `data/` (e.g. `deep-sea-snake/converted/x.csv`).
    pub fn data(name: &str) -> Table {
        Table::parse(&ganglion_data::read_to_string(name).unwrap_or_else(|e| panic!("{e}")))
    }

    fn parse(text: &str) -> Table {
        let mut lines = text.lines();
        let header = lines.next().expect("header");
        let cols = header
            .split(',')
            .enumerate()
            .map(|(i, c)| (c.trim().to_string(), i))
            .collect();
        let rows = lines
            .filter(|l| !l.trim().is_empty())
            .map(|l| l.split(',').map(|c| c.trim().to_string()).collect())
            .collect();
        Table { cols, rows }
    }

    /// A reference-vector table by its file name (e.g. `hexapod_cpg.csv`).
    pub fn reference(name: &str) -> Table {
        Table::data(&format!("{REF_DIR}/{name}"))
    }

    pub fn iter(&self) -> impl Iterator<Item = Row<'_>> {
        self.rows.iter().map(move |r| Row { t: self, r })
    }

    pub fn len(&self) -> usize {
        self.rows.len()
    }

    pub fn has(&self, col: &str) -> bool {
        self.cols.contains_key(col)
    }
}

impl Row<'_> {
    pub fn s(&self, col: &str) -> &str {
        let i = *self
            .t
            .cols
            .get(col)
            .unwrap_or_else(|| panic!("no column {col}"));
        &self.r[i]
    }
    /// f64 value (NaN for an empty cell).
    pub fn f(&self, col: &str) -> f64 {
        let s = self.s(col);
        if s.is_empty() {
            f64::NAN
        } else {
            s.parse().unwrap_or_else(|e| panic!("{col}={s}: {e}"))
        }
    }
    pub fn f32(&self, col: &str) -> f32 {
        self.f(col) as f32
    }
    pub fn u(&self, col: &str) -> usize {
        self.f(col) as usize
    }
    /// `N` consecutive columns named `{prefix}{start + i}`.
    pub fn arr<const N: usize>(&self, prefix: &str, start: usize) -> [f32; N] {
        core::array::from_fn(|i| self.f32(&format!("{prefix}{}", start + i)))
    }
}

/// Track the largest absolute error of a quantity.
///
/// Starts at minus infinity (the maximum over no samples), not 0: a comparison that never ran
/// must not pass as "error 0". Callers that merge per-file trackers with `a.0 = a.0.max(b.0)`
/// keep that property, since `max` with minus infinity is the other operand.
#[derive(Debug, Clone, Copy)]
pub struct MaxErr(pub f64);

impl Default for MaxErr {
    fn default() -> Self {
        MaxErr(f64::NEG_INFINITY)
    }
}

impl MaxErr {
    pub fn add(&mut self, got: f32, want: f64) {
        let e = (got as f64 - want).abs();
        assert!(!e.is_nan(), "NaN comparing {got} with {want}");
        if e > self.0 {
            self.0 = e;
        }
    }
    pub fn add_all(&mut self, got: &[f32], want: &[f32]) {
        for (&g, &w) in got.iter().zip(want) {
            self.add(g, w as f64);
        }
    }
    pub fn check(&self, what: &str, tol: f64) {
        println!("max |err| {what}: {:.3e} (tolerance {tol:.1e})", self.0);
        // Every `add` raises the maximum to >= 0; still minus infinity means nothing compared.
        assert!(self.0 >= 0.0, "{what}: no samples compared");
        assert!(
            self.0 <= tol,
            "{what}: max error {:.3e} > {tol:.1e}",
            self.0
        );
    }
}

/// A tracker that never saw a sample must fail its check, including after a merge of empty
/// trackers the way `compliant_loop_replays_robot_logs` merges its per-file ones.
#[test]
#[should_panic(expected = "no samples compared")]
fn max_err_check_fails_on_zero_samples() {
    let (mut all, one) = (MaxErr::default(), MaxErr::default());
    all.0 = all.0.max(one.0);
    all.check("nothing", 1.0);
}

/// One exact sample is error 0, within a tolerance of 0 (the -inf start does not leak out).
#[test]
fn max_err_check_passes_within_tolerance() {
    let mut e = MaxErr::default();
    e.add(1.0, 1.0);
    e.check("exact", 0.0);
}

/// Angle difference wrapped to [-π, π].
pub fn wrap_pi(d: f64) -> f64 {
    let t = std::f64::consts::TAU;
    (d + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI
}
