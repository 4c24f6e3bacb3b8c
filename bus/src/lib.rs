//! Ganglion's CAN bus devices, all behind protocol's [`ganglion_protocol::CanBus`] (time
//! passes through it), in the spirit of smoltcp's `Device` implementations:
//!
//! - [`mem`]: the in-memory bus, with exact bit timing and arbitration on virtual time;
//! - [`fault`]: the one fault injector, a wrapper whose faults are switched at run time;
//! - [`candump`]: can-utils logs, written by a wrapper or a bus tap, and parsed;
//! - [`socketcan`]: the Linux SocketCAN adapter;
//! - [`open`]: the `--bus mem|IFACE` factory every command and test opens endpoints with.
//!
//! `protocol` stays the `no_std` contract; everything here needs `std`.

pub mod candump;
pub mod fault;
pub mod mem;
pub mod open;
pub mod socketcan;

pub use fault::{FaultControl, FaultSpec, Faults};
pub use open::{BusSpec, Endpoint, OpenBus};

/// The README's examples, compiled and run as doctests so they stay true.
#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
