//! The `ganglion` host library: everything the CLI does, callable from tests.
#![deny(missing_docs)]

pub mod bus;
pub mod bustrain;
pub mod cmd;
pub mod env;
pub mod hexport;
pub mod hil;
pub mod logs;
pub mod nn;
pub mod online;
pub mod snake;
pub mod train;
pub mod uploader;
