//! `ganglion export CKPT --out P.gnw`: quantize a snake checkpoint's actor into the
//! protocol's policy blob (firmware `FloatNet` + `quantize`) and report the quantization
//! error against float on a calibration set taken from the run's database.

use crate::snake::db::Db;
use crate::snake::policy::{calibration_states, export_blob, mlp_to_floatnet};
use crate::snake::train::load_nets;
use anyhow::Context;
use clap::{Args as ClapArgs, ValueEnum};
use ganglion_firmware::nn::WeightType;
use std::path::{Path, PathBuf};

/// Weight storage of the blob's dense layers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Weights {
    /// int8, one scale per output channel.
    Int8,
    /// int16, one scale per output channel.
    Int16,
}

impl From<Weights> for WeightType {
    fn from(w: Weights) -> Self {
        match w {
            Weights::Int8 => WeightType::I8,
            Weights::Int16 => WeightType::I16,
        }
    }
}

/// Arguments of `ganglion export`.
#[derive(Debug, ClapArgs)]
pub struct Args {
    /// Run directory or checkpoint directory of `ganglion train snake`.
    pub ckpt: PathBuf,
    /// Output blob.
    #[arg(long)]
    pub out: PathBuf,
    /// Weight storage.
    #[arg(long, value_enum, default_value_t = Weights::Int8)]
    pub weights: Weights,
    /// Database for the calibration set (default: the one recorded in the checkpoint).
    #[arg(long)]
    pub db: Option<PathBuf>,
    /// Calibration observations (window states spread evenly over the database).
    #[arg(long, default_value_t = 20000)]
    pub calibration: usize,
    /// Policy id written into the blob.
    #[arg(long, default_value_t = 1)]
    pub policy_id: u32,
}

/// Runs `ganglion export`.
pub fn run(a: Args) -> anyhow::Result<()> {
    let (nets, meta) = load_nets(&a.ckpt)?;
    let db_path = match &a.db {
        Some(p) => p.clone(),
        None => PathBuf::from(
            meta.get("db")
                .and_then(|v| v.as_str())
                .context("checkpoint records no database; pass --db")?,
        ),
    };
    let db = Db::load(Path::new(&db_path))?;
    let calib = calibration_states(&db, a.calibration);
    let net = mlp_to_floatnet(&nets.actor, a.weights.into())?;
    let (blob, rep, parity) = export_blob(&net, &calib, &a.out, a.policy_id)?;
    println!(
        "{}: {} bytes ({:?} weights), actor of {}",
        a.out.display(),
        blob.len(),
        a.weights,
        a.ckpt.display()
    );
    println!("tensor scales {:?}", rep.tensor_scales);
    println!(
        "calibration ranges {:?}",
        rep.tensor_ranges
            .iter()
            .map(|r| (r * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>()
    );
    println!(
        "quantization report on the calibration set from {}: {parity}",
        db_path.display()
    );
    Ok(())
}
