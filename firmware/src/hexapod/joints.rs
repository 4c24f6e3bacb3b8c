//! CPG state → joint angles, with the closed-form IK of the distal joint (SPEC B3).

use super::cpg::CpgState;
use super::{LEGS, S1_OFF, S2_OFF};
use core::f32::consts::FRAC_PI_2;
use ganglion_protocol::robot::HexapodDescription;

/// Side sign c = [1, −1, 1, −1, 1, −1] (right legs +1).
pub const SIDE: [f32; LEGS] = [1.0, -1.0, 1.0, -1.0, 1.0, -1.0];
/// Fore/aft sign σ1 = [−1, −1, 0, 0, 1, 1] of the joint-1 offset.
pub const SIGMA1: [f32; LEGS] = [-1.0, -1.0, 0.0, 0.0, 1.0, 1.0];
/// The CPG's nominal radius r, m.
pub const R_NOMINAL: f32 = 0.10;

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
    let l1 = HexapodDescription::PAPER.l1;
    let rad_c = l1 * libm::cosf(s2off) + 0.0508;
    let r0 = [r, r, rad_c, rad_c, r, r].map(|v| 0.027 + v);
    let mid = 0.027 + rad_c;
    r0.map(|v| v * r / mid)
}

/// The argument of asin in the IK, before clipping: (r0s / cos q1 − L1 cos q2) / L2.
pub fn ik_argument(q1: f32, q2: f32, r0s: f32) -> f32 {
    let d = HexapodDescription::PAPER;
    (r0s / libm::cosf(q1) - d.l1 * libm::cosf(q2)) / d.l2
}

/// The distal joint: q3 = asin(clip(arg, −1, 1)) − q2 − π/2 + θ_e, which keeps the foot's
/// lateral reach at r0s (exactly when |arg| ≤ 1).
pub fn ik_q3(q1: f32, q2: f32, r0s: f32) -> f32 {
    libm::asinf(ik_argument(q1, q2, r0s).clamp(-1.0, 1.0)) - q2 - FRAC_PI_2
        + HexapodDescription::THETA_E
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
