//! Ganglion's control core: `#![no_std]`, no heap, no panics on bus data.
#![cfg_attr(not(feature = "std"), no_std)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::indexing_slicing,
        clippy::panic
    )
)]

pub use ganglion_protocol as protocol;

pub mod board;
pub mod hexapod;
pub mod nn;
pub mod node;
pub mod snake;
