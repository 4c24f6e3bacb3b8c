//! CPG state → joint angles, with the closed-form IK of the distal joint (SPEC B3).

use super::cpg::CpgState;
use super::{LEGS, S1_OFF, S2_OFF};
use core::f32::consts::FRAC_PI_2;
use ganglion_protocol::robot::HexapodDescription;

/// Side sign c = [1, −1, 1, −1, 1, −1] (right legs +1; the robot description's).
pub const SIDE: [f32; LEGS] = HexapodDescription::SIDE;
/// Fore/aft sign σ1 = [−1, −1, 0, 0, 1, 1] of the joint-1 offset (the robot description's).
pub const SIGMA1: [f32; LEGS] = HexapodDescription::FORE_AFT;
/// The CPG's nominal radius r, m (the robot description's).
pub const R_NOMINAL: f32 = HexapodDescription::STANCE_RADIUS;

/// What bounds q2 (SPEC B3 [BUG]: standing, y integrates like θ2 but is never clipped).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Q2Limit {
    /// The authors: q2 = s2Off + max(θ2, y), unbounded.
    #[default]
    Authors,
    /// Clip q2 to [−π/2, π/2] (the same range θ2 + s2Off has).
    ClipQ2,
    /// Clip the state y to θ2's range after every step (so q2 is bounded as well).
    ClipY,
}

/// Target lateral reaches r0s per leg (SPEC B1) for CPG radius `r` and offset `s2off`:
/// r0 = 0.027 + [r, r, radC, radC, r, r] with radC = L1 cos(s2off) + 0.0508, r0s = r0 r / r0₃.
pub fn r0s(r: f32, s2off: f32) -> [f32; LEGS] {
    HexapodDescription::PAPER.reaches(r, s2off)
}

/// The argument of asin in the IK, before clipping: (r0s / cos q1 − L1 cos q2) / L2.
pub fn ik_argument(q1: f32, q2: f32, r0s: f32) -> f32 {
    HexapodDescription::PAPER.ik_argument(q1, q2, r0s)
}

/// The distal joint: q3 = asin(clip(arg, −1, 1)) − q2 − π/2 + θ_e, which keeps the foot's
/// lateral reach at r0s (exactly when |arg| ≤ 1). The robot description's IK (one home).
pub fn ik_q3(q1: f32, q2: f32, r0s: f32) -> f32 {
    HexapodDescription::PAPER.ik_q3(q1, q2, r0s)
}

/// Joint angles from the CPG state for walking direction `direction` (±1), flat index
/// 3 leg + joint. Absent legs get 0.
pub fn joint_angles(
    s: &CpgState,
    direction: f32,
    r0s: &[f32; LEGS],
    limit: Q2Limit,
    present: &[bool; LEGS],
) -> [f32; 3 * LEGS] {
    let mut q = [0.0; 3 * LEGS];
    for (l, leg) in q.chunks_exact_mut(3).enumerate() {
        let vals = (
            present.get(l),
            s.x.get(l),
            s.y.get(l),
            s.theta2.get(l),
            SIDE.get(l),
            SIGMA1.get(l),
            r0s.get(l),
        );
        let (Some(true), Some(&x), Some(&y), Some(&t2), Some(&c), Some(&sg), Some(&r)) = vals
        else {
            continue;
        };
        let q1 = (sg * S1_OFF * direction + x) * c * direction;
        let mut q2 = S2_OFF + t2.max(y);
        if limit == Q2Limit::ClipQ2 {
            q2 = q2.clamp(-FRAC_PI_2, FRAC_PI_2);
        }
        let q3 = ik_q3(q1, q2, r);
        leg.copy_from_slice(&[q1, q2, q3]);
    }
    q
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The gait at rest commands the robot description's standing pose, bit for bit (the
    /// simulators start the robot in that pose, so the first tick holds it).
    #[test]
    fn rest_state_is_the_description_standing_pose() {
        let rest = CpgState {
            x: [0.0; LEGS],
            y: [0.0; LEGS],
            theta2: [0.0; LEGS],
        };
        let q = joint_angles(
            &rest,
            1.0,
            &r0s(R_NOMINAL, S2_OFF),
            Q2Limit::Authors,
            &[true; LEGS],
        );
        let want = HexapodDescription::PAPER.standing_pose();
        for (l, leg) in q.chunks_exact(3).enumerate() {
            assert_eq!(leg, &want[l][..], "leg {l}");
        }
    }
}
