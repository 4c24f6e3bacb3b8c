//! The controller node: sans-IO state machine that turns frames and `now` into frames.
//!
//! (The tick pipeline — gaits, policies, weight banks — is assembled here from the
//! `snake`, `hexapod` and `nn` modules; see [`ticker`] and [`joints`] for scheduling and the
//! watchdog.)

pub mod joints;
pub mod ticker;
