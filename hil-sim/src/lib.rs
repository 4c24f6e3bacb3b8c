//! The robot, simulated: physics and virtual CAN modules. Knows nothing of the controller.
//!
//! - [`snake`]: the SEA snake on the ground among pegs (hand-written planar multibody model).
//! - [`hexapod`]: the hexapod on flat ground, a slope or rocks (rapier3d).
//! - [`node`]: virtual actuator, IMU and motion-capture modules on any [`CanBus`], with the
//!   simulator as SYNC master (lockstep) or on a wall clock (real time).
//! - [`wire`]: the payloads of the sensor and SYNC frames.
//!
//! [`CanBus`]: ganglion_protocol::CanBus
#![deny(missing_docs)]
// Dense small-matrix code reads best with explicit indices.
#![allow(clippy::needless_range_loop)]

pub mod hexapod;
mod linalg;
pub mod node;
pub mod rng;
pub mod run;
pub mod snake;
pub mod wire;

pub use ganglion_protocol as protocol;
