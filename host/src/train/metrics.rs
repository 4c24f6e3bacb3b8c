//! Per-episode metrics as CSV (`RUN_DIR/metrics.csv`), read back by `ganglion plot`, and the
//! same values as TensorBoard scalars (`RUN_DIR/tensorboard/`, [`super::tensorboard`]).
//!
//! The first column is always `episode`; the others are named by the trainer. Values are
//! written with Rust's shortest round-trip float format; a missing value is `nan` (and no
//! scalar).

use std::io::Write;
use std::path::{Path, PathBuf};

use super::tensorboard::EventWriter;
use crate::error::{fs, CsvError, Error, FileOp};

/// Appends rows to a metrics CSV.
#[derive(Debug)]
pub(crate) struct MetricsWriter {
    file: std::fs::File,
    path: PathBuf,
    columns: Vec<String>,
    /// Lines in the file (header included).
    lines: usize,
    /// The TensorBoard event file beside it.
    tb: EventWriter,
}

impl MetricsWriter {
    /// Opens `path` for the given columns (the first must be `episode`). With `resume_after
    /// = Some(n)`, an existing file with the same header is kept up to and including
    /// episode `n` (rows written after the checkpoint being resumed are dropped); otherwise
    /// the file is started afresh.
    pub(crate) fn open(
        path: &Path,
        columns: &[&str],
        resume_after: Option<u64>,
    ) -> Result<Self, Error> {
        if columns.first() != Some(&"episode") {
            return Err(Error::csv(path)(CsvError::MissingColumn {
                column: "episode".into(),
                needed: "the first metrics column must be `episode`".into(),
            }));
        }
        let header = columns.join(",");
        let mut kept = String::new();
        let mut count = 1;
        if let (Some(n), Ok(text)) = (resume_after, std::fs::read_to_string(path)) {
            let mut lines = text.lines();
            if lines.next() == Some(header.as_str()) {
                for l in lines {
                    let ep: Option<u64> = l.split(',').next().and_then(|v| v.parse().ok());
                    if ep.is_some_and(|e| e <= n) {
                        kept.push_str(l);
                        kept.push('\n');
                        count += 1;
                    }
                }
            }
        }
        let tb_dir = path
            .parent()
            .unwrap_or_else(|| Path::new("."))
            .join("tensorboard");
        let tb = EventWriter::create(&tb_dir).map_err(Error::io(FileOp::Create, &tb_dir))?;
        let mut file = fs::create(path)?;
        writeln!(file, "{header}")
            .and_then(|()| file.write_all(kept.as_bytes()))
            .map_err(Error::io(FileOp::Write, path))?;
        Ok(Self {
            file,
            path: path.to_path_buf(),
            columns: columns.iter().map(|s| s.to_string()).collect(),
            lines: count,
            tb,
        })
    }

    /// Writes one row (one value per column) and flushes it.
    pub(crate) fn row(&mut self, values: &[f64]) -> Result<(), Error> {
        if values.len() != self.columns.len() {
            return Err(Error::csv(&self.path)(CsvError::RowLength {
                row: self.lines + 1,
                got: values.len(),
                expected: self.columns.len(),
            }));
        }
        let line: Vec<String> = values
            .iter()
            .enumerate()
            .map(|(i, v)| {
                if i == 0 {
                    format!("{}", *v as u64)
                } else if v.is_nan() {
                    "nan".into()
                } else {
                    format!("{v}")
                }
            })
            .collect();
        writeln!(self.file, "{}", line.join(","))
            .and_then(|()| self.file.flush())
            .map_err(Error::io(FileOp::Write, &self.path))?;
        self.lines += 1;
        let step = values.first().map_or(0, |v| *v as i64);
        let scalars: Vec<(&str, f32)> = self
            .columns
            .iter()
            .zip(values)
            .skip(1)
            .filter(|(_, v)| v.is_finite())
            .map(|(c, v)| (c.as_str(), *v as f32))
            .collect();
        self.tb
            .scalars(step, &scalars)
            .map_err(Error::io(FileOp::Write, self.tb.path()))?;
        Ok(())
    }
}

/// A metrics CSV read back: column names and rows.
#[derive(Clone, Debug, PartialEq)]
pub struct MetricsTable {
    /// Column names.
    pub columns: Vec<String>,
    /// Rows.
    pub rows: Vec<Vec<f64>>,
}

impl MetricsTable {
    /// Reads a metrics CSV.
    pub fn read(path: &Path) -> Result<Self, Error> {
        let text = fs::read_to_string(path)?;
        let mut lines = text.lines();
        let columns: Vec<String> = lines
            .next()
            .unwrap_or("")
            .split(',')
            .map(str::to_string)
            .collect();
        let rows = lines
            .filter(|l| !l.trim().is_empty())
            .map(|l| {
                l.split(',')
                    .map(|v| v.trim().parse::<f64>().unwrap_or(f64::NAN))
                    .collect()
            })
            .collect();
        Ok(Self { columns, rows })
    }

    /// The values of column `name`.
    pub fn column(&self, name: &str) -> Option<Vec<f64>> {
        let i = self.columns.iter().position(|c| c == name)?;
        Some(
            self.rows
                .iter()
                .map(|r| r.get(i).copied().unwrap_or(f64::NAN))
                .collect(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn write_read_and_resume_truncation() {
        let p = std::env::temp_dir().join(format!("ganglion-metrics-{}.csv", std::process::id()));
        let cols = ["episode", "reward", "loss"];
        let mut w = MetricsWriter::open(&p, &cols, None).unwrap();
        for e in 1..=5 {
            w.row(&[e as f64, -0.5 * e as f64, f64::NAN]).unwrap();
        }
        drop(w);
        let t = MetricsTable::read(&p).unwrap();
        assert_eq!(t.rows.len(), 5);
        assert_eq!(t.column("reward").unwrap()[2], -1.5);
        assert!(t.column("loss").unwrap()[0].is_nan());
        let mut w = MetricsWriter::open(&p, &cols, Some(3)).unwrap();
        w.row(&[4.0, 9.0, 1.0]).unwrap();
        drop(w);
        let t = MetricsTable::read(&p).unwrap();
        assert_eq!(t.column("episode").unwrap(), vec![1.0, 2.0, 3.0, 4.0]);
        assert_eq!(t.column("reward").unwrap()[3], 9.0);
        // A row of the wrong width names the file and the row it would have been.
        let mut w = MetricsWriter::open(&p, &cols, Some(4)).unwrap();
        let e = w.row(&[5.0]).unwrap_err();
        assert_eq!(
            crate::error::Chain(&e).to_string(),
            format!("in {}: row 6: 1 values, expected 3", p.display())
        );
        std::fs::remove_file(&p).unwrap();
    }
}
