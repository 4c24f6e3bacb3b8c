//! The CAN-ID plan. Lower ids win arbitration, so the plan *is* the priority order:
//! e-stop > actuator command > actuator feedback > IMU / motion capture > SYNC / heartbeat >
//! telemetry and link messages > bulk weight transfer. The table is in the crate README.
//!
//! All Ganglion ids are 11-bit standard ids, which every CAN controller and every MIT-mode
//! joint module accepts.

use crate::frame::Id;

/// Emergency stop, broadcast by anyone: every module exits motor mode.
pub const ESTOP: u16 = 0x000;
/// Actuator command to module `m` (1..=63): id = `ACTUATOR_CMD_BASE + m`.
pub const ACTUATOR_CMD_BASE: u16 = 0x000;
/// Actuator feedback from module `m` (1..=63): id = `ACTUATOR_FB_BASE + m`.
pub const ACTUATOR_FB_BASE: u16 = 0x040;
/// Largest module id.
pub const MAX_MODULE: u8 = 63;
/// IMU node (orientation quaternion and rates).
pub const IMU: u16 = 0x080;
/// IMU node, second frame (angular rates).
pub const IMU_RATES: u16 = 0x081;
/// Motion-capture node (body centroid).
pub const MOCAP: u16 = 0x084;
/// SYNC from the time master (lockstep simulation): the controller ticks on it.
pub const SYNC: u16 = 0x090;
/// Heartbeat from controller node `n` (0..=15): id = `HEARTBEAT_BASE + n`.
pub const HEARTBEAT_BASE: u16 = 0x0A0;
/// Link messages controller `n` -> host (status, telemetry, errors): `CTRL_TO_HOST_BASE + n`.
pub const CTRL_TO_HOST_BASE: u16 = 0x100;
/// Telemetry records controller `n` -> host: `TELEMETRY_BASE + n`. Apart from the link id so
/// the two streams' transfer ids never share a reassembly session.
pub const TELEMETRY_BASE: u16 = 0x140;
/// Link messages host -> controller `n` (hello, mode, begin/end/commit/abort): `HOST_TO_CTRL_BASE + n`.
pub const HOST_TO_CTRL_BASE: u16 = 0x180;
/// Bulk weight chunks host -> controller `n`: `BULK_BASE + n`. Lowest priority on the bus.
pub const BULK_BASE: u16 = 0x700;
/// Largest controller node number.
pub const MAX_NODE: u8 = 15;

/// Priority classes, highest first; used for bus-load accounting.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Class {
    /// Emergency stop.
    Estop,
    /// Actuator commands.
    ActuatorCommand,
    /// Actuator feedback.
    ActuatorFeedback,
    /// IMU and motion capture.
    Sensor,
    /// SYNC and heartbeats.
    Sync,
    /// Telemetry and link messages.
    Telemetry,
    /// Bulk weight transfer.
    Bulk,
    /// Anything outside the plan.
    Other,
}

impl Class {
    /// All classes in priority order.
    pub const ALL: [Class; 8] = [
        Class::Estop,
        Class::ActuatorCommand,
        Class::ActuatorFeedback,
        Class::Sensor,
        Class::Sync,
        Class::Telemetry,
        Class::Bulk,
        Class::Other,
    ];

    /// Short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Class::Estop => "e-stop",
            Class::ActuatorCommand => "actuator cmd",
            Class::ActuatorFeedback => "actuator fb",
            Class::Sensor => "imu/mocap",
            Class::Sync => "sync/heartbeat",
            Class::Telemetry => "telemetry/link",
            Class::Bulk => "bulk",
            Class::Other => "other",
        }
    }

    /// The class of a frame id.
    pub fn of(id: Id) -> Class {
        let raw = match id {
            Id::Standard(r) => r,
            Id::Extended(_) => return Class::Other,
        };
        match raw {
            ESTOP => Class::Estop,
            0x001..=0x03F => Class::ActuatorCommand,
            0x041..=0x07F => Class::ActuatorFeedback,
            0x080..=0x08F => Class::Sensor,
            0x090..=0x0AF => Class::Sync,
            0x100..=0x18F => Class::Telemetry,
            0x700..=0x70F => Class::Bulk,
            _ => Class::Other,
        }
    }
}

const fn std_id(raw: u16) -> Id {
    Id::Standard(raw)
}

/// Command id of module `m` (1..=63), `None` outside that range.
pub const fn actuator_cmd(m: u8) -> Option<Id> {
    if m >= 1 && m <= MAX_MODULE {
        Some(std_id(ACTUATOR_CMD_BASE + m as u16))
    } else {
        None
    }
}

/// Feedback id of module `m` (1..=63), `None` outside that range.
pub const fn actuator_fb(m: u8) -> Option<Id> {
    if m >= 1 && m <= MAX_MODULE {
        Some(std_id(ACTUATOR_FB_BASE + m as u16))
    } else {
        None
    }
}

/// The module a feedback id comes from.
pub const fn fb_module(id: Id) -> Option<u8> {
    match id {
        Id::Standard(r) if r > ACTUATOR_FB_BASE && r <= ACTUATOR_FB_BASE + MAX_MODULE as u16 => {
            Some((r - ACTUATOR_FB_BASE) as u8)
        }
        _ => None,
    }
}

/// The module a command id addresses.
pub const fn cmd_module(id: Id) -> Option<u8> {
    match id {
        Id::Standard(r) if r > ACTUATOR_CMD_BASE && r <= ACTUATOR_CMD_BASE + MAX_MODULE as u16 => {
            Some((r - ACTUATOR_CMD_BASE) as u8)
        }
        _ => None,
    }
}

const fn node_id(base: u16, n: u8) -> Option<Id> {
    if n <= MAX_NODE {
        Some(std_id(base + n as u16))
    } else {
        None
    }
}

/// Heartbeat id of controller `n`.
pub const fn heartbeat(n: u8) -> Option<Id> {
    node_id(HEARTBEAT_BASE, n)
}
/// Controller `n` -> host link id.
pub const fn ctrl_to_host(n: u8) -> Option<Id> {
    node_id(CTRL_TO_HOST_BASE, n)
}
/// Controller `n` telemetry id.
pub const fn telemetry(n: u8) -> Option<Id> {
    node_id(TELEMETRY_BASE, n)
}
/// Host -> controller `n` link id.
pub const fn host_to_ctrl(n: u8) -> Option<Id> {
    node_id(HOST_TO_CTRL_BASE, n)
}
/// Host -> controller `n` bulk id.
pub const fn bulk(n: u8) -> Option<Id> {
    node_id(BULK_BASE, n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn priority_order_follows_the_plan() {
        let ids = [
            Id::Standard(ESTOP),
            actuator_cmd(63).unwrap(),
            actuator_fb(1).unwrap(),
            Id::Standard(IMU),
            Id::Standard(MOCAP),
            Id::Standard(SYNC),
            heartbeat(15).unwrap(),
            ctrl_to_host(0).unwrap(),
            host_to_ctrl(15).unwrap(),
            bulk(0).unwrap(),
        ];
        for w in ids.windows(2) {
            assert!(w[0].arbitration_key() < w[1].arbitration_key(), "{:?}", w);
            assert!(Class::of(w[0]) <= Class::of(w[1]));
        }
        assert_eq!(fb_module(actuator_fb(17).unwrap()), Some(17));
        assert_eq!(cmd_module(actuator_cmd(5).unwrap()), Some(5));
        assert_eq!(actuator_cmd(0), None);
        assert_eq!(Class::of(bulk(3).unwrap()), Class::Bulk);
    }
}
