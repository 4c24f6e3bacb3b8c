//! The `ganglion` host library: everything the CLI does, callable from tests.
#![deny(missing_docs)]

pub mod cmd;
pub mod logs;
pub mod nn;
pub mod socketcan;
pub mod train;
pub mod env;
pub mod bus;
pub mod online;
pub mod softctl;
pub mod uploader;
