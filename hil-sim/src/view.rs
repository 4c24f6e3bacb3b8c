//! What a viewer draws of a simulated robot: simple shapes in world coordinates (m, z up),
//! the static part (ground, pegs) once and the robot's bodies at every tick, with the robot's
//! base pose, joints and contacts beside them.
//!
//! The model knows no file format: the host's MCAP recorder turns it into Foxglove scene
//! entities, frame transforms and joint messages. Each robot says how it looks in its
//! [`crate::run::Logged`] implementation ([`Logged::scene`], [`Logged::snapshot`]), next to its
//! CSV row, so everything a run records of the robot is written in one place.
//!
//! [`Logged::scene`]: crate::run::Logged::scene
//! [`Logged::snapshot`]: crate::run::Logged::snapshot

use crate::hexapod::{HexapodWorld, Terrain, HEX_JOINTS};
use crate::snake::{SnakeWorld, JOINTS, MODULES};
use ganglion_protocol::robot::HEX_LEGS;

/// Red, green, blue, alpha, each in 0..=1.
pub type Rgba = [f32; 4];

/// A shape in world coordinates. Quaternions are (x, y, z, w).
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// A box centred at `center`, turned by `rotation`, with edge lengths `size`.
    Cube {
        /// Centre, m.
        center: [f64; 3],
        /// Orientation.
        rotation: [f64; 4],
        /// Edge lengths along its own x, y, z, m.
        size: [f64; 3],
        /// Colour.
        color: Rgba,
    },
    /// A ball.
    Sphere {
        /// Centre, m.
        center: [f64; 3],
        /// Radius, m.
        radius: f64,
        /// Colour.
        color: Rgba,
    },
    /// An upright cylinder (axis along z).
    Cylinder {
        /// Centre, m.
        center: [f64; 3],
        /// Radius, m.
        radius: f64,
        /// Height, m.
        height: f64,
        /// Colour.
        color: Rgba,
    },
    /// A polyline through `points`.
    Line {
        /// Points, m.
        points: Vec<[f64; 3]>,
        /// Width, m.
        width: f64,
        /// Colour.
        color: Rgba,
    },
    /// Triangles, three points each (a surface such as rocky ground).
    Triangles {
        /// Vertices, three per triangle, m.
        points: Vec<[f64; 3]>,
        /// Colour.
        color: Rgba,
    },
}

/// The robot at one control tick.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Snapshot {
    /// Simulated time, s.
    pub time_s: f64,
    /// The base's position (the hexapod's body, the snake's centroid), m.
    pub position: [f64; 3],
    /// The base's orientation (the snake: its heading about z).
    pub rotation: [f64; 4],
    /// Joint names, in the CSV log's order (`angle_<name>`, `tau_<name>`): constants, so a
    /// snapshot taken every tick allocates no strings.
    pub joint_names: &'static [&'static str],
    /// Joint angles, rad.
    pub angles: Vec<f64>,
    /// Joint torques, N m.
    pub torques: Vec<f64>,
    /// Named contacts (the hexapod's feet) and whether each touches the ground.
    pub contacts: Vec<(&'static str, bool)>,
    /// The robot's bodies to draw.
    pub shapes: Vec<Shape>,
}

/// The hexapod's joints by index (its CSV columns `angle_0` .. `angle_17`).
const HEX_JOINT_NAMES: [&str; HEX_JOINTS] = [
    "0", "1", "2", "3", "4", "5", "6", "7", "8", "9", "10", "11", "12", "13", "14", "15", "16",
    "17",
];
/// The snake's planar joints by 0-based module index (its CSV columns `angle_0` .. `angle_14`).
const SNAKE_JOINT_NAMES: [&str; JOINTS] = ["0", "2", "4", "6", "8", "10", "12", "14"];
/// The hexapod's feet by leg.
const FOOT_NAMES: [&str; HEX_LEGS] = ["foot_0", "foot_1", "foot_2", "foot_3", "foot_4", "foot_5"];

const GROUND: Rgba = [0.55, 0.55, 0.5, 1.0];
const PEG: Rgba = [0.45, 0.3, 0.2, 1.0];
const BODY: Rgba = [0.2, 0.4, 0.8, 1.0];
const LEG: Rgba = [0.1, 0.1, 0.1, 1.0];
const FOOT_DOWN: Rgba = [0.1, 0.7, 0.2, 1.0];
const FOOT_UP: Rgba = [0.85, 0.2, 0.15, 1.0];

/// Rotation about the world x axis by `a` rad.
fn about_x(a: f64) -> [f64; 4] {
    let (s, c) = (a / 2.0).sin_cos();
    [s, 0.0, 0.0, c]
}

/// Rotation about the world z axis by `a` rad.
fn about_z(a: f64) -> [f64; 4] {
    let (s, c) = (a / 2.0).sin_cos();
    [0.0, 0.0, s, c]
}

/// Rotate `v` by the unit quaternion `q` (x, y, z, w).
fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let [x, y, z, w] = q;
    // t = 2 (q.xyz × v); v' = v + w t + q.xyz × t
    let t = [
        2.0 * (y * v[2] - z * v[1]),
        2.0 * (z * v[0] - x * v[2]),
        2.0 * (x * v[1] - y * v[0]),
    ];
    [
        v[0] + w * t[0] + (y * t[2] - z * t[1]),
        v[1] + w * t[1] + (z * t[0] - x * t[2]),
        v[2] + w * t[2] + (x * t[1] - y * t[0]),
    ]
}

fn f64s<const N: usize>(v: [f32; N]) -> [f64; N] {
    v.map(f64::from)
}

/// Half the side of the square of ground drawn around the hexapod's start, m.
const HEX_GROUND_HALF: f64 = 1.5;
/// Grid step of the rocks' drawn surface, m.
const ROCK_STEP: f64 = 0.05;

/// The hexapod's ground, drawn.
pub(crate) fn hexapod_scene(w: &HexapodWorld) -> Vec<Shape> {
    let h = HEX_GROUND_HALF;
    match w.params().terrain {
        Terrain::Flat => vec![Shape::Cube {
            center: [0.0, 0.0, -0.005],
            rotation: [0.0, 0.0, 0.0, 1.0],
            size: [2.0 * h, 2.0 * h, 0.01],
            color: GROUND,
        }],
        Terrain::Slope(deg) => {
            // The plane z = y tan(a) through the origin: a thin box turned about x, its top
            // face on the plane.
            let a = f64::from(deg).to_radians();
            let q = about_x(a);
            let down = rotate(q, [0.0, 0.0, -0.005]);
            vec![Shape::Cube {
                center: down,
                rotation: q,
                size: [2.0 * h, 2.0 * h, 0.01],
                color: GROUND,
            }]
        }
        Terrain::Rocks { .. } => {
            let n = (2.0 * h / ROCK_STEP).round() as usize;
            let z = |x: f64, y: f64| f64::from(w.ground_height(x as f32, y as f32).unwrap_or(0.0));
            let mut points = Vec::with_capacity(n * n * 6);
            for i in 0..n {
                for j in 0..n {
                    let (x0, y0) = (-h + i as f64 * ROCK_STEP, -h + j as f64 * ROCK_STEP);
                    let (x1, y1) = (x0 + ROCK_STEP, y0 + ROCK_STEP);
                    let (a, b, c, d) = (
                        [x0, y0, z(x0, y0)],
                        [x1, y0, z(x1, y0)],
                        [x1, y1, z(x1, y1)],
                        [x0, y1, z(x0, y1)],
                    );
                    points.extend_from_slice(&[a, b, c, a, c, d]);
                }
            }
            vec![Shape::Triangles {
                points,
                color: GROUND,
            }]
        }
    }
}

/// The hexapod now: body box, each leg a line from its shoulder through its links to the
/// foot, feet green on the ground and red in the air.
pub(crate) fn hexapod_snapshot(w: &HexapodWorld) -> Snapshot {
    let desc = &w.params().desc;
    let p = f64s(w.body_position());
    let [qw, qx, qy, qz] = f64s(w.body_quaternion());
    let q = [qx, qy, qz, qw];
    let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
    for s in &desc.shoulders {
        for k in 0..2 {
            lo[k] = lo[k].min(f64::from(s[k]));
            hi[k] = hi[k].max(f64::from(s[k]));
        }
    }
    let mut shapes = vec![Shape::Cube {
        center: p,
        rotation: q,
        size: [hi[0] - lo[0], hi[1] - lo[1], 0.04],
        color: BODY,
    }];
    let mut contacts = Vec::new();
    for l in 0..HEX_LEGS {
        if !w.has_leg(l) {
            continue;
        }
        let s = rotate(q, f64s(desc.shoulders[l]));
        let mut points = vec![[p[0] + s[0], p[1] + s[1], p[2] + s[2]]];
        points.extend((0..3).filter_map(|k| w.link_position(l, k)).map(f64s));
        let down = w.foot_contact(l);
        if let Some(f) = w.foot_world(l) {
            shapes.push(Shape::Sphere {
                center: f64s(f),
                radius: f64::from(w.params().foot_radius),
                color: if down { FOOT_DOWN } else { FOOT_UP },
            });
        }
        shapes.push(Shape::Line {
            points,
            width: 0.01,
            color: LEG,
        });
        contacts.push((FOOT_NAMES[l], down));
    }
    let joints = w.joints();
    Snapshot {
        time_s: w.time(),
        position: p,
        rotation: q,
        joint_names: &HEX_JOINT_NAMES,
        angles: joints.iter().map(|j| f64::from(j.p)).collect(),
        torques: joints.iter().map(|j| f64::from(j.t)).collect(),
        contacts,
        shapes,
    }
}

/// Height of the drawn pegs, m.
const PEG_HEIGHT: f64 = 0.1;

/// The snake's pegs, drawn.
pub(crate) fn snake_scene(w: &SnakeWorld) -> Vec<Shape> {
    let r = w.pegs().radius();
    w.pegs()
        .positions()
        .iter()
        .map(|c| Shape::Cylinder {
            center: [c[0], c[1], PEG_HEIGHT / 2.0],
            radius: r,
            height: PEG_HEIGHT,
            color: PEG,
        })
        .collect()
}

/// The snake now: its modules as balls on a line, head first.
pub(crate) fn snake_snapshot(w: &SnakeWorld) -> Snapshot {
    let m = w.mocap();
    let z = m[2];
    let points: Vec<[f64; 3]> = (0..MODULES)
        .map(|k| {
            let c = w.module_position(k);
            [c[0], c[1], z]
        })
        .collect();
    let radius = f64::from(w.params().desc.module_length) / 2.0;
    let mut shapes: Vec<Shape> = points
        .iter()
        .map(|&c| Shape::Sphere {
            center: c,
            radius: radius.min(z),
            color: BODY,
        })
        .collect();
    shapes.push(Shape::Line {
        points,
        width: 0.01,
        color: LEG,
    });
    let joints = w.joints();
    Snapshot {
        time_s: w.time(),
        position: m,
        rotation: about_z(w.heading()),
        joint_names: &SNAKE_JOINT_NAMES,
        angles: w.joint_angles().to_vec(),
        torques: joints.iter().map(|j| j.t).collect(),
        contacts: Vec::new(),
        shapes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations_turn_the_axes_the_right_way() {
        let q = about_x(std::f64::consts::FRAC_PI_2);
        let v = rotate(q, [0.0, 1.0, 0.0]);
        assert!((v[2] - 1.0).abs() < 1e-12 && v[1].abs() < 1e-12, "{v:?}");
        let q = about_z(std::f64::consts::FRAC_PI_2);
        let v = rotate(q, [1.0, 0.0, 0.0]);
        assert!((v[1] - 1.0).abs() < 1e-12 && v[0].abs() < 1e-12, "{v:?}");
    }
}
