//! The robot, simulated: physics and virtual CAN modules. Knows nothing of the controller.
//!
//! - [`snake`]: the SEA snake on the ground among pegs (hand-written planar multibody model).
//! - [`hexapod`]: the hexapod on flat ground, a slope or rocks (rapier3d).
//! - [`realism`]: sensor noise and quantisation, latency, randomised bodies and pushes.
//! - [`view`]: how each robot looks (shapes in world coordinates) for recordings and viewers.
//! - [`world`]: the one builder of each robot's world (placement, terrain clearance, pegs).
//! - [`node`]: virtual actuator, IMU and motion-capture modules on any [`CanBus`], with the
//!   simulator as SYNC master (lockstep, or gated by the controller's commands over a real
//!   bus) or on a wall clock (real time). Sensor and SYNC payloads are the protocol's
//!   (`ganglion_protocol::sensors`).
//!
//! [`CanBus`]: ganglion_protocol::CanBus
// Dense small-matrix code reads best with explicit indices.
#![allow(clippy::needless_range_loop)]

pub mod gate;
pub mod hexapod;
mod linalg;
pub mod node;
pub mod realism;
pub mod rng;
pub mod run;
pub mod snake;
pub mod view;
pub mod world;

pub use ganglion_protocol as protocol;
