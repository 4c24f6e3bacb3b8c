//! One module per CLI command: each has an `Args` (clap) and a `run`.

pub mod collect;
pub mod controller;
pub mod demo;
pub mod eval_hexapod;
pub mod eval_snake;
pub mod export;
pub mod flash;
pub mod log;
pub mod pil;
pub mod plot;
pub mod policy;
pub mod realism;
pub mod sim;
pub mod train;
pub mod train_snake;
pub mod upload;
