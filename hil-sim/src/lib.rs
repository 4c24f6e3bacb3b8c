//! The robot, simulated: physics and virtual CAN modules. Knows nothing of the controller.
#![deny(missing_docs)]

pub use ganglion_protocol as protocol;
