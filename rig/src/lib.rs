//! Ganglion's co-simulation rig: where the firmware core, the simulated robots and the host
//! meet on one bus.
//!
//! ```text
//!            ┌──────────────────────── one bus (ganglion-bus: mem | SocketCAN) ───────────────┐
//!            │                              │                              │                  │
//!   SoftController (firmware Node)   robot party                     host parties        faults
//!   controller::SoftController       robots::ScriptedRobot            (in ganglion-host:  (bus::Faults
//!                                    robots::SnakeSim = SimNode       uploader, online     on any
//!                                    hexapod::HexapodSim = SimNode    trainer, evaluator)  endpoint)
//!                                      + EpisodeOperator hook
//!            └──────────── every one a sched::Party, driven by the one sched::Scheduler ───────┘
//! ```
//!
//! - [`sched`]: the [`Party`] trait (poll at a time, say when to wake) and the scheduler
//!   (virtual time: jump to the next event; real time: sleep until it).
//! - [`controller`]: the soft controller (the firmware's node on Linux), its banks, jitter.
//! - [`robots`]: the robot parties; lockstep is hil-sim's one [`ganglion_hil_sim::gate`].
//! - [`hexapod`]: the simulated hexapod with the operator that places it per episode.
//! - [`pil`]: processor in the loop, the compiled Cortex-M7 image under QEMU as the
//!   controller party (SLCAN over its UART), byte-identical to the soft controller.

pub mod controller;
pub mod hexapod;
pub mod pil;
pub mod robots;
pub mod run;
pub mod sched;

pub use controller::{node_config, Banks, ControllerParty, RobotKind, SoftController};
pub use ganglion_firmware::board::NodeState;
pub use robots::RobotParty;
pub use sched::{Party, RigError, Scheduler};

/// The README's examples, compiled and run as doctests so they stay true.
#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
