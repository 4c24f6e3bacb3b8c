//! The contract between every part of Ganglion.
//!
//! `no_std` by default; the `std` feature adds `std::error::Error` impls and the
//! host-side bus tools (in-memory bus, fault injector, candump writer).
#![cfg_attr(not(feature = "std"), no_std)]
#![deny(missing_docs)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::indexing_slicing,
        clippy::panic
    )
)]

pub mod actuator;
pub mod blob;
pub mod crc;
pub mod frame;
pub mod ids;
pub mod msg;
pub mod rng;
pub mod robot;
pub mod sensors;
pub mod transfer;
pub mod upload;

#[cfg(feature = "std")]
pub mod candump;
#[cfg(feature = "std")]
pub mod fault;
#[cfg(feature = "std")]
pub mod mem;

pub use frame::{CanBus, Frame, FrameError, Id, TxError};
