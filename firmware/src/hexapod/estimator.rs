//! Body leveling estimate (SPEC B4): IMU rotation → shoulder heights, stance plane → body
//! height, 10-sample median, zErr and the per-leg vertical error VE.

use super::LEGS;
use ganglion_protocol::robot::HexapodDescription;

/// Length of the height history.
pub const HISTORY: usize = 10;
/// Desired body height while training, m.
pub const H_STAR_TRAINING: f32 = 0.18;
/// Desired body height deployed, m.
pub const H_STAR_DEPLOYED: f32 = 0.16;

/// Rotation matrix (body → world) of a unit quaternion [w, x, y, z] (normalised here).
pub fn quat_to_matrix(q: [f32; 4]) -> [[f32; 3]; 3] {
    let n = libm::sqrtf(q.iter().map(|v| v * v).sum());
    let [w, x, y, z] = if n > 0.0 {
        q.map(|v| v / n)
    } else {
        [1.0, 0.0, 0.0, 0.0]
    };
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// One estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeightEstimate {
    /// Stance tripod: 0 = T_A (legs 1, 4, 5), 1 = T_B (2, 3, 6).
    pub stance: usize,
    /// The legs whose feet define the plane (0-based).
    pub plane_legs: [usize; 3],
    /// Unnormalised plane normal n = (a − b) × (a − c) (body frame).
    pub normal: [f32; 3],
    /// Body height over the plane |n·a / n_z|, m.
    pub z_dist: f32,
    /// Median of the height history, m.
    pub median: f32,
    /// zErr = h* − median.
    pub z_err: f32,
    /// Shoulder heights (R p_l)_z, m.
    pub shoulder_z: [f32; LEGS],
    /// Vertical errors VE_l = z^S_l − zErr, m (0 for absent legs).
    pub ve: [f32; LEGS],
    /// The code's on_ground: z_l ≤ max z over the stance tripod.
    pub on_ground: [bool; LEGS],
}

/// The estimator's state: the height ring buffer.
#[derive(Clone, Debug)]
pub struct HeightEstimator {
    h_star: f32,
    hist: [f32; HISTORY],
    next: usize,
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl HeightEstimator {
    /// A fresh estimator: the history filled with h*, write index 0.
    pub fn new(h_star: f32) -> Self {
        HeightEstimator {
            h_star,
            hist: [h_star; HISTORY],
            next: 0,
        }
    }

    /// The desired height h*.
    pub fn h_star(&self) -> f32 {
        self.h_star
    }

    /// Index the next sample is written to.
    pub fn next_index(&self) -> usize {
        self.next
    }

    /// Pick the plane's three legs: the lower tripod (mean foot z of its fitted legs), and,
    /// when legs are missing (4-legged robot), the lowest fitted feet of the other tripod
    /// fill it up to three. With all six legs this is exactly the authors' rule.
    fn plane_legs(feet: &[[f32; 3]; LEGS], present: &[bool; LEGS]) -> (usize, [usize; 3]) {
        let mean = |t: &[usize; 3]| {
            let (s, n) = t
                .iter()
                .filter(|&&l| present.get(l).copied().unwrap_or(false))
                .fold((0.0, 0.0), |(s, n), &l| {
                    (s + feet.get(l).map_or(0.0, |f| f[2]), n + 1.0)
                });
            if n > 0.0 {
                s / n
            } else {
                f32::INFINITY
            }
        };
        let [ta, tb] = HexapodDescription::TRIPODS;
        let stance = if mean(&ta) < mean(&tb) { 0 } else { 1 };
        let (own, other) = if stance == 0 { (ta, tb) } else { (tb, ta) };
        let mut legs = [0usize; 3];
        let mut n = 0;
        for &l in own
            .iter()
            .filter(|&&l| present.get(l).copied().unwrap_or(false))
        {
            if let Some(slot) = legs.get_mut(n) {
                *slot = l;
                n += 1;
            }
        }
        let mut rest = other;
        rest.sort_unstable_by(|&a, &b| {
            let z = |l: usize| feet.get(l).map_or(f32::INFINITY, |f| f[2]);
            z(a).total_cmp(&z(b))
        });
        for &l in rest
            .iter()
            .filter(|&&l| present.get(l).copied().unwrap_or(false))
        {
            if let Some(slot) = legs.get_mut(n) {
                *slot = l;
                n += 1;
            }
        }
        (stance, legs)
    }

    /// One update from the body → world rotation `r`, body-frame foot positions and shoulder
    /// positions. The authors level the feet with a yaw-only rotation, which leaves every
    /// height unchanged, so the plane is computed in the body frame directly (SPEC B4).
    pub fn update(
        &mut self,
        r: &[[f32; 3]; 3],
        feet: &[[f32; 3]; LEGS],
        shoulders: &[[f32; 3]; LEGS],
        present: &[bool; LEGS],
    ) -> HeightEstimate {
        let (stance, legs) = Self::plane_legs(feet, present);
        let f = |l: usize| feet.get(l).copied().unwrap_or([0.0; 3]);
        let (a, b, c) = (f(legs[0]), f(legs[1]), f(legs[2]));
        let normal = cross(sub(a, b), sub(a, c));
        let z_dist = if normal[2] != 0.0 {
            libm::fabsf(dot(normal, a) / normal[2])
        } else {
            self.h_star
        };
        if let Some(slot) = self.hist.get_mut(self.next) {
            *slot = z_dist;
        }
        self.next = (self.next + 1) % HISTORY;
        let mut sorted = self.hist;
        sorted.sort_unstable_by(|x, y| x.total_cmp(y));
        let median = 0.5 * (sorted[HISTORY / 2 - 1] + sorted[HISTORY / 2]);
        let z_err = self.h_star - median;
        let max_stance = legs
            .iter()
            .map(|&l| f(l)[2])
            .fold(f32::NEG_INFINITY, f32::max);
        let mut est = HeightEstimate {
            stance,
            plane_legs: legs,
            normal,
            z_dist,
            median,
            z_err,
            shoulder_z: [0.0; LEGS],
            ve: [0.0; LEGS],
            on_ground: [false; LEGS],
        };
        for l in 0..LEGS {
            let (Some(p), Some(&fitted)) = (shoulders.get(l), present.get(l)) else {
                continue;
            };
            let zs = r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2];
            if let (Some(s), Some(v), Some(g)) = (
                est.shoulder_z.get_mut(l),
                est.ve.get_mut(l),
                est.on_ground.get_mut(l),
            ) {
                *s = zs;
                if fitted {
                    *v = zs - z_err;
                    *g = f(l)[2] <= max_stance;
                }
            }
        }
        est
    }
}
