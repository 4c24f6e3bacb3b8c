//! The `ganglion` host library: everything the CLI does, callable from tests.
#![deny(missing_docs)]
#![warn(unreachable_pub)]

pub(crate) mod bus;
pub mod bustrain;
pub mod cmd;
pub mod env;
pub mod error;
pub mod hexport;
pub(crate) mod hil;
pub mod logs;
pub mod nn;
pub(crate) mod online;
pub mod record;
pub mod signing;
pub mod snake;
pub mod train;
pub mod uploader;

pub use error::{Chain, Error};
