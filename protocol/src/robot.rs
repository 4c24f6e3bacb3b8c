//! Robot descriptions with the paper's defaults: geometry, module ids, actuator ranges.
//!
//! Both the controller and the simulator read these, so a change of geometry is made once.

use crate::actuator::Limits;

/// Which robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum RobotKind {
    /// The 16-module SEA snake.
    Snake,
    /// The 18-module hexapod (or its 4-legged variant).
    Hexapod,
}

/// The SEA snake: 16 modules in "unified" order (head = 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SnakeDescription {
    /// Number of modules.
    pub modules: usize,
    /// Length of one module, m.
    pub module_length: f32,
    /// Mass of one module, kg.
    pub module_mass: f32,
    /// Module diameter, m.
    pub module_diameter: f32,
    /// CAN module id of the first module; module m (1-based) has id `first_module_id + m - 1`.
    pub first_module_id: u8,
    /// Peak torque, N m.
    pub peak_torque: f32,
    /// Actuator ranges on the bus.
    pub limits: Limits,
}

impl SnakeDescription {
    /// The paper's robot: 16 modules of 0.0639 m, 205 g, 5.1 cm, 7 N m peak.
    pub const PAPER: SnakeDescription = SnakeDescription {
        modules: 16,
        module_length: 0.0639,
        module_mass: 0.205,
        module_diameter: 0.051,
        first_module_id: 1,
        peak_torque: 7.0,
        limits: Limits {
            p_max: 12.5,
            v_max: 65.0,
            kp_max: 500.0,
            kd_max: 5.0,
            t_max: 18.0,
        },
    };

    /// Is module `m` (1-based, unified order) one of the 8 planar (actuated) joints?
    /// The odd modules bend in the ground plane; the even ones are held straight.
    pub const fn is_planar(m: usize) -> bool {
        m % 2 == 1
    }

    /// CAN module id of module `m` (1-based).
    pub const fn module_id(&self, m: usize) -> u8 {
        self.first_module_id + (m as u8) - 1
    }

    /// Number of planar (actuated) joints.
    pub const fn planar_joints(&self) -> usize {
        self.modules / 2
    }
}

impl Default for SnakeDescription {
    fn default() -> Self {
        Self::PAPER
    }
}

/// Number of hexapod legs.
pub const HEX_LEGS: usize = 6;
/// Joints per leg: two shoulder joints, then the distal joint.
pub const HEX_JOINTS_PER_LEG: usize = 3;

/// The hexapod: 6 legs x 3 joints, body frame +x right, +y forward (SPEC B1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HexapodDescription {
    /// Shoulder positions (x, y, z) in the body frame, m, legs 1..6.
    pub shoulders: [[f32; 3]; HEX_LEGS],
    /// Which legs are fitted (the 4-legged variant removes legs 3 and 4, the middle pair).
    pub legs_present: [bool; HEX_LEGS],
    /// Upper link (shoulder to knee), m.
    pub l1: f32,
    /// Lower link (knee to foot), m.
    pub l2: f32,
    /// Body mass, kg (not published; 5-6 kg total is a fair estimate).
    pub body_mass: f32,
    /// One module's mass, kg.
    pub module_mass: f32,
    /// CAN id of leg l (1-based), joint j (1-based): `first_module_id + 3 (l - 1) + (j - 1)`.
    pub first_module_id: u8,
    /// Peak torque, N m.
    pub peak_torque: f32,
    /// Actuator ranges on the bus.
    pub limits: Limits,
}

impl HexapodDescription {
    /// The paper's hexapod.
    pub const PAPER: HexapodDescription = HexapodDescription {
        shoulders: [
            [0.135, 0.097, 0.0],
            [-0.135, 0.097, 0.0],
            [0.135, 0.0, 0.0],
            [-0.135, 0.0, 0.0],
            [0.135, -0.097, 0.0],
            [-0.135, -0.097, 0.0],
        ],
        legs_present: [true; HEX_LEGS],
        l1: 0.125,
        l2: 0.199_624_6,
        body_mass: 2.0,
        module_mass: 0.205,
        first_module_id: 1,
        peak_torque: 7.0,
        limits: Limits {
            p_max: 12.5,
            v_max: 65.0,
            kp_max: 500.0,
            kd_max: 5.0,
            t_max: 18.0,
        },
    };

    /// The 4-legged variant: the middle legs (3 and 4) removed, nothing else changed.
    pub const fn four_legged() -> HexapodDescription {
        let mut d = Self::PAPER;
        d.legs_present = [true, true, false, false, true, true];
        d
    }

    /// Tripod A (legs 1, 4, 5) and B (2, 3, 6), 0-based.
    pub const TRIPODS: [[usize; 3]; 2] = [[0, 3, 4], [1, 2, 5]];

    /// CAN module id of leg `leg` (0-based), joint `joint` (0-based).
    pub const fn module_id(&self, leg: usize, joint: usize) -> u8 {
        self.first_module_id + (HEX_JOINTS_PER_LEG * leg + joint) as u8
    }

    /// Number of fitted legs.
    pub fn leg_count(&self) -> usize {
        self.legs_present.iter().filter(|&&p| p).count()
    }
}

impl Default for HexapodDescription {
    fn default() -> Self {
        Self::PAPER
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_defaults() {
        let s = SnakeDescription::PAPER;
        assert_eq!(s.planar_joints(), 8);
        assert_eq!((1..=16).filter(|&m| SnakeDescription::is_planar(m)).count(), 8);
        assert_eq!(s.module_id(16), 16);
        let h = HexapodDescription::PAPER;
        assert_eq!(h.module_id(5, 2), 18);
        assert_eq!(HexapodDescription::four_legged().leg_count(), 4);
        assert!((h.l2 - (0.075f32.hypot(0.185))).abs() < 1e-6);
    }
}
