//! The hexapod with rapier3d (f32): a box body and up to 6 legs of 3 revolute joints under
//! position motors, ball feet with friction, on flat ground, a slope or a rock heightfield.
//!
//! World frame: z up, gravity -z; the body frame is the protocol's (+x right, +y forward,
//! +z up). Each leg is built in its zero pose and jointed so that rapier's joint angles are
//! exactly the protocol's `q` of [`HexapodDescription::foot_position`]:
//! - joint 1 (hip) about the body's -z axis at the shoulder;
//! - joint 2 about `d x z` (`d` the leg's horizontal direction at q1 = 0), lifting the upper
//!   link of length `l1`;
//! - joint 3 about the same axis at the knee, turning the straight virtual lower link of
//!   length `l2`, which at q = 0 makes `alpha = pi/2 - THETA_E` with the downward vertical.
//!
//! Module torque: the MIT impedance law `kp (p_des - p) + kd (v_des - v) + t_ff`, saturated
//! at the peak torque, is evaluated every physics sub-step (`substeps` per control tick: 9, 2.22 ms, by default) and applied
//! as equal and opposite torques on the joint's two bodies; the sensed torque is its mean
//! over the tick plus noise. (Rapier's own position motors were tried first: their stored
//! impulses did not give the commanded stiffness in 0.36 with the TGS sub-stepping, so the
//! loop is closed here, which is also what the real module does.)

use crate::realism::HexapodRealism;
use crate::rng::SimRng;
use ganglion_protocol::actuator::{Command, Feedback, Limits};
use ganglion_protocol::robot::{HexapodDescription, HEX_JOINTS_PER_LEG, HEX_LEGS};
use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::prelude::*;
use std::collections::VecDeque;

/// Joints of the full hexapod.
pub const HEX_JOINTS: usize = HEX_LEGS * HEX_JOINTS_PER_LEG;

/// Ground shape. Seed-free, so one spelling names one kind of ground: the rocks' heights
/// come from [`HexapodParams::terrain_seed`].
///
/// Parsed from the command line's spellings by its [`FromStr`](core::str::FromStr) impl:
/// `flat`, `slope:DEG` (|DEG| <= [`Terrain::MAX_SLOPE_DEG`]), `rocks` (amplitude
/// [`Terrain::ROCKS_AMPLITUDE`]) or `rocks:AMPLITUDE_M` (a finite amplitude above 0);
/// surrounding whitespace is ignored.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Terrain {
    /// Flat ground at z = 0.
    Flat,
    /// A plane through the origin rising along +y by this angle, degrees.
    Slope(f32),
    /// A random heightfield (from [`HexapodParams::terrain_seed`]) with this height
    /// amplitude, m.
    Rocks {
        /// Largest height above the mean, m.
        amplitude: f32,
    },
}

impl Terrain {
    /// Steepest slope accepted by the parser, degrees (the physics and the placement's
    /// clearance are exercised up to here; the bus simulator's CLI always had this bound).
    pub const MAX_SLOPE_DEG: f32 = 30.0;
    /// Amplitude of plain `rocks`, m.
    pub const ROCKS_AMPLITUDE: f32 = 0.02;
}

/// Why a terrain spelling was refused (see [`Terrain`]'s accepted forms).
#[derive(Clone, Debug, PartialEq)]
pub enum TerrainError {
    /// Not one of `flat`, `slope:DEG`, `rocks`, `rocks:AMPLITUDE_M`.
    Unknown(String),
    /// `slope:` followed by something that is not a number.
    BadSlope(String),
    /// A slope steeper than [`Terrain::MAX_SLOPE_DEG`] (or not finite).
    SlopeOutOfRange(f32),
    /// `rocks:` followed by something that is not a number.
    BadAmplitude(String),
    /// A rock amplitude that is not finite and above 0.
    AmplitudeOutOfRange(f32),
}

/// The accepted forms, for the error messages.
const TERRAIN_FORMS: &str = "expected flat, slope:DEG or rocks (or rocks:AMPLITUDE_M)";

impl core::fmt::Display for TerrainError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            TerrainError::Unknown(s) => write!(f, "unknown terrain {s:?}: {TERRAIN_FORMS}"),
            TerrainError::BadSlope(s) => {
                write!(f, "terrain slope:{s}: the slope is not a number of degrees")
            }
            TerrainError::SlopeOutOfRange(d) => write!(
                f,
                "terrain slope:{d}: the slope must be within ±{} degrees",
                Terrain::MAX_SLOPE_DEG
            ),
            TerrainError::BadAmplitude(s) => {
                write!(
                    f,
                    "terrain rocks:{s}: the amplitude is not a number of metres"
                )
            }
            TerrainError::AmplitudeOutOfRange(a) => write!(
                f,
                "terrain rocks:{a}: the amplitude must be a finite height above 0 m"
            ),
        }
    }
}

impl std::error::Error for TerrainError {}

impl core::str::FromStr for Terrain {
    type Err = TerrainError;

    fn from_str(s: &str) -> Result<Terrain, TerrainError> {
        let s = s.trim();
        if s == "flat" {
            return Ok(Terrain::Flat);
        }
        if s == "rocks" {
            return Ok(Terrain::Rocks {
                amplitude: Terrain::ROCKS_AMPLITUDE,
            });
        }
        if let Some(d) = s.strip_prefix("slope:") {
            let deg: f32 = d
                .trim()
                .parse()
                .map_err(|_| TerrainError::BadSlope(d.into()))?;
            if !(deg.is_finite() && deg.abs() <= Terrain::MAX_SLOPE_DEG) {
                return Err(TerrainError::SlopeOutOfRange(deg));
            }
            return Ok(Terrain::Slope(deg));
        }
        if let Some(a) = s.strip_prefix("rocks:") {
            let amplitude: f32 = a
                .trim()
                .parse()
                .map_err(|_| TerrainError::BadAmplitude(a.into()))?;
            if !(amplitude.is_finite() && amplitude > 0.0) {
                return Err(TerrainError::AmplitudeOutOfRange(amplitude));
            }
            return Ok(Terrain::Rocks { amplitude });
        }
        Err(TerrainError::Unknown(s.into()))
    }
}

/// Physical parameters of the simulated hexapod.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HexapodParams {
    /// Geometry, masses, legs present, ids, actuator ranges.
    pub desc: HexapodDescription,
    /// Control tick, s (default 0.02: the hexapod controller's tick, 50 Hz).
    pub dt: f32,
    /// Physics steps per control tick. The module torques are explicit (held over a
    /// physics step), so this sets their stability, which depends on the step length: at
    /// kp = 30, kd = 0.5, 9 (2.22 ms at dt = 0.02 s) stands still and moves legs with joint
    /// rates bounded (18 rad/s at touchdown); 8 (2.5 ms) kicks joints to 31 rad/s at
    /// touchdown; 6 steps of 3.3 ms ring up to 60 rad/s; 4 and fewer jitter standing.
    pub substeps: u32,
    /// Rapier solver sub-steps per physics step (`IntegrationParameters::num_solver_iterations`).
    pub solver_iterations: u32,
    /// Rapier stabilization passes per solver sub-step (0 lets the standing robot wobble).
    pub stabilization_iterations: u32,
    /// Warm-start joint impulses (rapier's `warmstart_joints`; no gain measured).
    pub warmstart_joints: bool,
    /// Gauss-Seidel passes per solver sub-step (more did not allow fewer `substeps`).
    pub pgs_iterations: u32,
    /// Ground.
    pub terrain: Terrain,
    /// Seed of the rocks' heights (unused by flat ground and slopes).
    pub terrain_seed: u64,
    /// Foot-ground friction coefficient.
    pub foot_friction: f32,
    /// Foot ball radius, m.
    pub foot_radius: f32,
    /// Mass of the lower (virtual) link with its foot, kg.
    pub lower_link_mass: f32,
    /// Torque limit of each module, N m.
    pub torque_limit: f32,
    /// Sensor noise and quantisation, latency, randomised body and modules, pushes
    /// (default: none, the exact world).
    pub realism: HexapodRealism,
}

impl Default for HexapodParams {
    fn default() -> Self {
        HexapodParams {
            desc: HexapodDescription::PAPER,
            dt: 0.02,
            substeps: 9,
            solver_iterations: 4,
            stabilization_iterations: 1,
            warmstart_joints: false,
            pgs_iterations: 1,
            terrain: Terrain::Flat,
            terrain_seed: 0,
            foot_friction: 0.8,
            foot_radius: 0.02,
            lower_link_mass: 0.05,
            torque_limit: HexapodDescription::PAPER.peak_torque,
            realism: HexapodRealism::CLEAN,
        }
    }
}

/// Sensed state of one joint.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct HexJointSense {
    /// Angle, rad.
    pub p: f32,
    /// Velocity, rad/s.
    pub v: f32,
    /// Torque, N m.
    pub t: f32,
}

struct Leg {
    bodies: [RigidBodyHandle; 3],
    joints: [ImpulseJointHandle; 3],
    parents: [RigidBodyHandle; 3],
    foot: ColliderHandle,
}

/// The simulated hexapod.
pub struct HexapodWorld {
    params: HexapodParams,
    gravity: Vector,
    ip: IntegrationParameters,
    pipeline: PhysicsPipeline,
    islands: IslandManager,
    broad: BroadPhaseBvh,
    narrow: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    joints: ImpulseJointSet,
    multibody: MultibodyJointSet,
    soft: SoftBodySet,
    ccd: CCDSolver,
    body: RigidBodyHandle,
    ground: ColliderHandle,
    legs: [Option<Leg>; HEX_LEGS],
    commands: [Command; HEX_JOINTS],
    enabled: [bool; HEX_JOINTS],
    sensed: [HexJointSense; HEX_JOINTS],
    imu_reading: ImuReading,
    /// Readings not yet seen (sensing latency): newest at the back.
    sense_line: VecDeque<([HexJointSense; HEX_JOINTS], ImuReading)>,
    /// Commands not yet applied (actuation latency): newest at the back.
    cmd_line: VecDeque<[Command; HEX_JOINTS]>,
    /// This world's draws of the modules (1 and 0 for the nominal robot).
    modules: ModuleDraws,
    /// IMU rate bias, rad/s (a random walk from 0).
    imu_bias: [f32; 3],
    time: f64,
    /// Sensor noise.
    rng: SimRng,
    /// Pushes (a stream of its own, so noise settings do not move them).
    push_rng: SimRng,
    /// Pushes applied so far.
    pushes: u32,
}

/// An IMU reading: orientation (w, x, y, z) and body rates, rad/s.
type ImuReading = ([f32; 4], [f32; 3]);

/// Per-module draws of a randomised robot.
#[derive(Clone, Copy, Debug)]
struct ModuleDraws {
    gain: [f32; HEX_JOINTS],
    torque_limit: [f32; HEX_JOINTS],
    torque_offset: [f32; HEX_JOINTS],
}

impl ModuleDraws {
    const NOMINAL: ModuleDraws = ModuleDraws {
        gain: [1.0; HEX_JOINTS],
        torque_limit: [1.0; HEX_JOINTS],
        torque_offset: [0.0; HEX_JOINTS],
    };
}

fn v3(a: [f32; 3]) -> Vector {
    Vector::new(a[0], a[1], a[2])
}

impl HexapodWorld {
    /// A hexapod with its body at `height` (m) above the origin, yawed by `yaw` (rad), legs at
    /// `q` (fitted legs only are built), at rest. `seed` drives the sensor noise.
    pub fn new(
        params: HexapodParams,
        q: [[f32; 3]; HEX_LEGS],
        height: f32,
        yaw: f32,
        seed: u64,
    ) -> HexapodWorld {
        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let mut joints = ImpulseJointSet::new();
        let d = params.desc;
        // The randomised robot: its own stream, drawn once per world (= per episode).
        let mut draw = SimRng::new(seed, 0x7261_6e64); // "rand"
        let mut body_mass = d.body_mass;
        let mut com = Vector::ZERO;
        let mut friction = params.foot_friction;
        let mut modules = ModuleDraws::NOMINAL;
        if let Some(r) = params.realism.randomize {
            let f = r.body_mass_frac as f64;
            body_mass *= draw.range(1.0 - f, 1.0 + f) as f32;
            let c = r.com_offset as f64;
            com = Vector::new(draw.range(-c, c) as f32, draw.range(-c, c) as f32, 0.0);
            friction = draw.range(r.friction.0 as f64, r.friction.1 as f64) as f32;
            for j in 0..HEX_JOINTS {
                let g = r.gain_frac as f64;
                modules.gain[j] = draw.range(1.0 - g, 1.0 + g) as f32;
                let t = r.torque_limit_frac as f64;
                modules.torque_limit[j] = draw.range(1.0 - t, 1.0 + t) as f32;
                let b = r.torque_offset as f64;
                modules.torque_offset[j] = draw.range(-b, b) as f32;
            }
        }
        // Ground.
        let ground = match params.terrain {
            Terrain::Flat => colliders.insert(
                ColliderBuilder::cuboid(20.0, 20.0, 0.5)
                    .translation(Vector::new(0.0, 0.0, -0.5))
                    .friction(params.foot_friction),
            ),
            Terrain::Slope(deg) => {
                let rot = Rotation::from_axis_angle(Vector::X, deg.to_radians());
                let centre = rot * Vector::new(0.0, 0.0, -0.5);
                colliders.insert(
                    ColliderBuilder::cuboid(20.0, 20.0, 0.5)
                        .position(Pose::from_parts(centre, rot))
                        .friction(params.foot_friction),
                )
            }
            Terrain::Rocks { amplitude } => {
                let n = 81usize;
                let mut rng = SimRng::new(params.terrain_seed, 0x726f_636b); // "rock"
                let raw: Vec<f32> = (0..n * n).map(|_| rng.range(-1.0, 1.0) as f32).collect();
                // One box-blur pass: rocks of a few cells rather than white noise.
                let mut h = vec![0.0f32; n * n];
                for i in 0..n {
                    for j in 0..n {
                        let mut s = 0.0;
                        let mut c = 0.0;
                        for di in -1i32..=1 {
                            for dj in -1i32..=1 {
                                let (a, b) = (i as i32 + di, j as i32 + dj);
                                if a >= 0 && b >= 0 && (a as usize) < n && (b as usize) < n {
                                    s += raw[a as usize * n + b as usize];
                                    c += 1.0;
                                }
                            }
                        }
                        h[i * n + j] = amplitude * s / c;
                    }
                }
                let heights = Array2::new(n, n, h);
                // Heightfields live on rapier's x-z plane (y up): turn y up into z up.
                let rot = Rotation::from_axis_angle(Vector::X, core::f32::consts::FRAC_PI_2);
                colliders.insert(
                    ColliderBuilder::heightfield(heights, Vector::new(8.0, 1.0, 8.0))
                        .position(Pose::from_parts(Vector::ZERO, rot))
                        .friction(params.foot_friction),
                )
            }
        };
        let base_rot = Rotation::from_axis_angle(Vector::Z, yaw);
        let base = Vector::new(0.0, 0.0, height);
        let world = |p: Vector| base + base_rot * p;
        let body = bodies.insert(
            RigidBodyBuilder::dynamic()
                .pose(Pose::from_parts(base, base_rot))
                .can_sleep(false),
        );
        colliders.insert_with_parent(
            ColliderBuilder::cuboid(0.12, 0.14, 0.03)
                .translation(com)
                .mass(body_mass)
                .friction(0.5),
            body,
            &mut bodies,
        );
        let mut legs: [Option<Leg>; HEX_LEGS] = Default::default();
        let alpha0 = core::f32::consts::FRAC_PI_2 - HexapodDescription::THETA_E;
        for l in 0..HEX_LEGS {
            if !d.legs_present[l] {
                continue;
            }
            let s = d.side(l);
            let sh = v3(d.shoulders[l]);
            let d0 = Vector::new(s, 0.0, 0.0);
            let k2 = d0.cross(Vector::Z);
            let knee = sh + d0 * d.l1;
            let foot = knee + (d0 * alpha0.sin() - Vector::Z * alpha0.cos()) * d.l2;
            let mk = |bodies: &mut RigidBodySet, at: Vector| {
                bodies.insert(
                    RigidBodyBuilder::dynamic()
                        .pose(Pose::from_parts(world(at), base_rot))
                        .can_sleep(false),
                )
            };
            // Hip: the two shoulder modules; upper link: the knee module; lower link: foot.
            let hip = mk(&mut bodies, sh);
            colliders.insert_with_parent(
                ColliderBuilder::ball(0.02)
                    .mass(2.0 * d.module_mass)
                    .collision_groups(InteractionGroups::none()),
                hip,
                &mut bodies,
            );
            let upper = mk(&mut bodies, knee);
            colliders.insert_with_parent(
                ColliderBuilder::ball(0.02)
                    .mass(d.module_mass)
                    .collision_groups(InteractionGroups::none()),
                upper,
                &mut bodies,
            );
            let lower = mk(&mut bodies, foot);
            let foot_col = colliders.insert_with_parent(
                ColliderBuilder::ball(params.foot_radius)
                    .mass(params.lower_link_mass)
                    .friction(friction),
                lower,
                &mut bodies,
            );
            let axes = [-Vector::Z, k2, k2];
            let anchors = [sh, sh, knee];
            let chain = [(body, hip), (hip, upper), (upper, lower)];
            let centres = [Vector::ZERO, sh, knee];
            let child_centres = [sh, knee, foot];
            let mut jh = [ImpulseJointHandle::invalid(); 3];
            for k in 0..3 {
                let mut j = RevoluteJointBuilder::new(axes[k])
                    .local_anchor1(anchors[k] - centres[k])
                    .local_anchor2(anchors[k] - child_centres[k])
                    .build();
                j.data.set_contacts_enabled(false);
                jh[k] = joints.insert(chain[k].0, chain[k].1, j, true);
            }
            legs[l] = Some(Leg {
                bodies: [hip, upper, lower],
                joints: jh,
                parents: [body, hip, upper],
                foot: foot_col,
            });
        }
        let ip = IntegrationParameters {
            dt: params.dt / params.substeps.max(1) as f32,
            num_solver_iterations: params.solver_iterations.max(1) as usize,
            num_internal_stabilization_iterations: params.stabilization_iterations as usize,
            warmstart_joints: params.warmstart_joints,
            num_internal_pgs_iterations: params.pgs_iterations.max(1) as usize,
            ..IntegrationParameters::default()
        };
        let mut w = HexapodWorld {
            params,
            gravity: Vector::new(0.0, 0.0, -9.81),
            ip,
            pipeline: PhysicsPipeline::new(),
            islands: IslandManager::new(),
            broad: BroadPhaseBvh::new(),
            narrow: NarrowPhase::new(),
            bodies,
            colliders,
            joints,
            multibody: MultibodyJointSet::new(),
            soft: SoftBodySet::new(),
            ccd: CCDSolver::new(),
            body,
            ground,
            legs,
            commands: [Command::default(); HEX_JOINTS],
            enabled: [true; HEX_JOINTS],
            sensed: [HexJointSense::default(); HEX_JOINTS],
            imu_reading: ([1.0, 0.0, 0.0, 0.0], [0.0; 3]),
            sense_line: VecDeque::new(),
            cmd_line: VecDeque::new(),
            modules,
            imu_bias: [0.0; 3],
            time: 0.0,
            rng: SimRng::new(seed, 0x6865_7861),      // "hexa"
            push_rng: SimRng::new(seed, 0x7075_7368), // "push"
            pushes: 0,
        };
        w.set_leg_angles(&q);
        w
    }

    /// Put each fitted leg at its joint angles (body pose kept; everything at rest).
    pub fn set_leg_angles(&mut self, q: &[[f32; 3]; HEX_LEGS]) {
        let Some(b) = self.bodies.get(self.body) else {
            return;
        };
        let bp = *b.position();
        let d = self.params.desc;
        for l in 0..HEX_LEGS {
            let Some(leg) = &self.legs[l] else { continue };
            let s = d.side(l);
            let [q1, q2, q3] = q[l];
            let r1 = Rotation::from_axis_angle(-Vector::Z, q1);
            let k2 = r1 * Vector::new(s, 0.0, 0.0).cross(Vector::Z);
            let r2 = Rotation::from_axis_angle(k2, q2) * r1;
            let r3 = Rotation::from_axis_angle(k2, q2 + q3) * r1;
            let sh = v3(d.shoulders[l]);
            let knee = v3(d.knee_position(l, q[l]));
            let foot = v3(d.foot_position(l, q[l]));
            let poses = [(sh, r1), (knee, r2), (foot, r3)];
            for k in 0..3 {
                if let Some(rb) = self.bodies.get_mut(leg.bodies[k]) {
                    let (p, r) = poses[k];
                    rb.set_position(
                        Pose::from_parts(bp.translation + bp.rotation * p, bp.rotation * r),
                        true,
                    );
                    rb.set_linvel(Vector::ZERO, true);
                    rb.set_angvel(Vector::ZERO, true);
                }
                let j = l * 3 + k;
                self.commands[j] = Command {
                    p_des: q[l][k],
                    v_des: 0.0,
                    kp: 0.0,
                    kd: 0.0,
                    t_ff: 0.0,
                };
            }
        }
        if let Some(b) = self.bodies.get_mut(self.body) {
            b.set_linvel(Vector::ZERO, true);
            b.set_angvel(Vector::ZERO, true);
        }
        // A new placement: nothing in flight.
        self.sense_line.clear();
        self.cmd_line.clear();
        self.sense(0.0);
    }

    /// Lower the whole robot (rigidly) so its lowest fitted foot touches z = `ground`.
    pub fn drop_to(&mut self, ground: f32) {
        let mut lowest = f32::MAX;
        for leg in self.legs.iter().flatten() {
            if let Some(rb) = self.bodies.get(leg.bodies[2]) {
                lowest = lowest.min(rb.translation().z - self.params.foot_radius);
            }
        }
        if lowest == f32::MAX {
            return;
        }
        let dz = Vector::new(0.0, 0.0, ground - lowest);
        for (_, rb) in self.bodies.iter_mut() {
            let mut p = *rb.position();
            p.translation += dz;
            rb.set_position(p, true);
        }
    }

    /// Parameters.
    pub fn params(&self) -> &HexapodParams {
        &self.params
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Joint index of leg `leg`, joint `joint` (both 0-based); CAN id = index + 1.
    pub fn index(leg: usize, joint: usize) -> usize {
        leg * HEX_JOINTS_PER_LEG + joint
    }

    /// Set joint `j`'s MIT command (ignored for missing legs).
    pub fn set_command(&mut self, j: usize, cmd: Command) {
        if let Some(c) = self.commands.get_mut(j) {
            *c = cmd;
        }
    }

    /// Hold every fitted joint at `q` with stiffness `kp` and damping `kd`.
    pub fn hold(&mut self, q: &[[f32; 3]; HEX_LEGS], kp: f32, kd: f32) {
        for l in 0..HEX_LEGS {
            for k in 0..3 {
                self.commands[l * 3 + k] = Command {
                    p_des: q[l][k],
                    v_des: 0.0,
                    kp,
                    kd,
                    t_ff: 0.0,
                };
            }
        }
    }

    /// Motor on or off for joint `j`.
    pub fn set_enabled(&mut self, j: usize, on: bool) {
        if let Some(e) = self.enabled.get_mut(j) {
            *e = on;
        }
    }

    /// Advance one control tick: `substeps` physics steps, each applying the modules'
    /// impedance law as a pair of torques on the joint's two bodies.
    pub fn step(&mut self) {
        let n = self.params.substeps.max(1);
        let mut sum = [0.0f32; HEX_JOINTS];
        let realism = self.params.realism;
        // Actuation latency: the modules apply the command set `act_latency` ticks ago.
        self.cmd_line.push_back(self.commands);
        while self.cmd_line.len() > realism.act_latency as usize + 1 {
            self.cmd_line.pop_front();
        }
        let commands = self.cmd_line.front().copied().unwrap_or(self.commands);
        if let Some(r) = realism.randomize {
            let dt = self.params.dt as f64;
            if self.push_rng.chance(r.push_rate as f64 * dt) {
                let a = self.push_rng.range(0.0, core::f64::consts::TAU) as f32;
                if let Some(b) = self.bodies.get_mut(self.body) {
                    b.apply_impulse(Vector::new(a.cos(), a.sin(), 0.0) * r.push_impulse, true);
                    self.pushes += 1;
                }
            }
        }
        for _ in 0..n {
            for (_, rb) in self.bodies.iter_mut() {
                rb.reset_torques(false);
            }
            let mut applied = [0.0f32; HEX_JOINTS];
            for l in 0..HEX_LEGS {
                let Some(leg) = &self.legs[l] else { continue };
                for k in 0..3 {
                    let j = l * 3 + k;
                    let Some((p, v, axis)) = self.joint_state(leg, k) else {
                        continue;
                    };
                    let t = if self.enabled[j] {
                        let c = commands[j];
                        let g = self.modules.gain[j];
                        let t = g * c.kp.max(0.0) * (c.p_des - p)
                            + g * c.kd.max(0.0) * (c.v_des - v)
                            + c.t_ff;
                        let limit = self.params.torque_limit * self.modules.torque_limit[j];
                        if t.is_finite() {
                            t.clamp(-limit, limit)
                        } else {
                            0.0
                        }
                    } else {
                        0.0
                    };
                    applied[j] = t;
                    if let Some(rb) = self.bodies.get_mut(leg.bodies[k]) {
                        rb.add_torque(axis * t, true);
                    }
                    if let Some(rb) = self.bodies.get_mut(leg.parents[k]) {
                        rb.add_torque(-axis * t, true);
                    }
                }
            }
            self.pipeline.step(
                self.gravity,
                &self.ip,
                &mut self.islands,
                &mut self.broad,
                &mut self.narrow,
                &mut self.bodies,
                &mut self.colliders,
                &mut self.joints,
                &mut self.multibody,
                &mut self.soft,
                &mut self.ccd,
                &(),
                &(),
            );
            for j in 0..HEX_JOINTS {
                sum[j] += applied[j];
            }
        }
        self.time += self.params.dt as f64;
        for x in sum.iter_mut() {
            // Mean module torque over the tick.
            *x /= n as f32;
        }
        self.sense_with(&sum);
    }

    /// Angle, rate and world axis of joint `k` of `leg`.
    fn joint_state(&self, leg: &Leg, k: usize) -> Option<(f32, f32, Vector)> {
        let j = self.joints.get(leg.joints[k])?;
        let a = self.bodies.get(leg.parents[k])?;
        let b = self.bodies.get(leg.bodies[k])?;
        let rev = j.data.as_revolute()?;
        let p = rev.angle(a.rotation(), b.rotation());
        let axis = *a.rotation() * (j.data.local_frame1.rotation * Vector::X);
        let v = (b.angvel() - a.angvel()).dot(axis);
        Some((p, v, axis))
    }

    fn sense(&mut self, _t: f32) {
        let t = [0.0; HEX_JOINTS];
        self.sense_with(&t);
    }

    fn sense_with(&mut self, torque: &[f32; HEX_JOINTS]) {
        let realism = self.params.realism;
        let noise = realism.noise;
        let limits = self.params.desc.limits;
        let mut sensed = [HexJointSense::default(); HEX_JOINTS];
        for l in 0..HEX_LEGS {
            let Some(leg) = &self.legs[l] else { continue };
            for k in 0..3 {
                let (Some(j), Some(a), Some(b)) = (
                    self.joints.get(leg.joints[k]),
                    self.bodies.get(leg.parents[k]),
                    self.bodies.get(leg.bodies[k]),
                ) else {
                    continue;
                };
                let Some(rev) = j.data.as_revolute() else {
                    continue;
                };
                let i = l * 3 + k;
                let p = rev.angle(a.rotation(), b.rotation());
                let axis = *a.rotation() * (j.data.local_frame1.rotation * Vector::X);
                let v = (b.angvel() - a.angvel()).dot(axis);
                let mut s = HexJointSense {
                    p: p + self.rng.noise(noise.joint_angle as f64) as f32,
                    v: v + self.rng.noise(noise.joint_rate as f64) as f32,
                    t: torque[i]
                        + self.modules.torque_offset[i]
                        + self.rng.noise(noise.torque as f64) as f32,
                };
                if realism.quantize {
                    // What the module's reply frame can carry: the bus's own codec.
                    let f = Feedback {
                        module: 0,
                        p: s.p,
                        v: s.v,
                        t: s.t,
                    };
                    if let Ok(q) = Feedback::decode(&f.encode(&limits), &limits) {
                        s = HexJointSense {
                            p: q.p,
                            v: q.v,
                            t: q.t,
                        };
                    }
                }
                sensed[i] = s;
            }
        }
        let imu = self.imu_now();
        // Sensing latency: what the controller reads is `sense_latency` ticks old (the first
        // reading of a placement stands in for the ones before it).
        let lag = realism.sense_latency as usize;
        if self.sense_line.is_empty() {
            for _ in 0..lag {
                self.sense_line.push_back((sensed, imu));
            }
        }
        self.sense_line.push_back((sensed, imu));
        while self.sense_line.len() > lag + 1 {
            self.sense_line.pop_front();
        }
        if let Some(&(s, i)) = self.sense_line.front() {
            self.sensed = s;
            self.imu_reading = i;
        }
    }

    /// The IMU's reading of the body now: orientation with small-angle noise, rates with noise
    /// and the bias (which walks on).
    fn imu_now(&mut self) -> ImuReading {
        let n = self.params.realism.noise;
        let mut q = self
            .bodies
            .get(self.body)
            .map_or(Rotation::IDENTITY, |b| *b.rotation());
        if n.imu_angle > 0.0 {
            let e = Vector::new(
                self.rng.noise(n.imu_angle as f64) as f32,
                self.rng.noise(n.imu_angle as f64) as f32,
                self.rng.noise(n.imu_angle as f64) as f32,
            );
            q *= Rotation::from_scaled_axis(e);
        }
        let walk = n.imu_bias_walk as f64 * (self.params.dt as f64).sqrt();
        let w = self.body_rates();
        let mut r = [0.0; 3];
        for k in 0..3 {
            self.imu_bias[k] += self.rng.noise(walk) as f32;
            r[k] = w[k] + self.imu_bias[k] + self.rng.noise(n.imu_rate as f64) as f32;
        }
        ([q.w, q.x, q.y, q.z], r)
    }

    /// Sensed joint `j` (index = 3 leg + joint).
    pub fn joint(&self, j: usize) -> HexJointSense {
        self.sensed.get(j).copied().unwrap_or_default()
    }

    /// All 18 sensed joints (missing legs read zero).
    pub fn joints(&self) -> &[HexJointSense; HEX_JOINTS] {
        &self.sensed
    }

    /// Body position (world, m).
    pub fn body_position(&self) -> [f32; 3] {
        self.bodies.get(self.body).map_or([0.0; 3], |b| {
            let t = b.translation();
            [t.x, t.y, t.z]
        })
    }

    /// Body linear velocity (world, m/s), true value.
    pub fn body_velocity(&self) -> [f32; 3] {
        self.bodies.get(self.body).map_or([0.0; 3], |b| {
            let v = b.linvel();
            [v.x, v.y, v.z]
        })
    }

    /// Random pushes applied to the body so far ([`crate::realism::Randomization::push_rate`]).
    pub fn pushes(&self) -> u32 {
        self.pushes
    }

    /// Body orientation quaternion (w, x, y, z), true value.
    pub fn body_quaternion(&self) -> [f32; 4] {
        self.bodies
            .get(self.body)
            .map_or([1.0, 0.0, 0.0, 0.0], |b| {
                let r = b.rotation();
                [r.w, r.x, r.y, r.z]
            })
    }

    /// Body roll (about body y, forward) and pitch (about body x, right), rad: the angles of
    /// the body's up axis from the world vertical.
    pub fn roll_pitch(&self) -> (f32, f32) {
        self.bodies.get(self.body).map_or((0.0, 0.0), |b| {
            let up = *b.rotation() * Vector::Z;
            let right = *b.rotation() * Vector::X;
            let fwd = *b.rotation() * Vector::Y;
            let _ = up;
            (
                right.z.clamp(-1.0, 1.0).asin(),
                fwd.z.clamp(-1.0, 1.0).asin(),
            )
        })
    }

    /// Body rates in the body frame, rad/s (true value).
    pub fn body_rates(&self) -> [f32; 3] {
        self.bodies.get(self.body).map_or([0.0; 3], |b| {
            let w = b.rotation().inverse() * b.angvel();
            [w.x, w.y, w.z]
        })
    }

    /// IMU reading: orientation (w, x, y, z) with small-angle noise and rates with noise and
    /// bias, as sensed at the last tick and delayed by the sensing latency (the world's
    /// [`HexapodRealism`]).
    pub fn imu(&self) -> ([f32; 4], [f32; 3]) {
        self.imu_reading
    }

    /// Centre of link `k` of leg `l` in the world (0: the shoulder module, 1: the upper
    /// link, 2: the lower link's end, the foot), m (None for a missing leg).
    pub fn link_position(&self, l: usize, k: usize) -> Option<[f32; 3]> {
        let leg = self.legs.get(l)?.as_ref()?;
        let t = self.bodies.get(*leg.bodies.get(k)?)?.translation();
        Some([t.x, t.y, t.z])
    }

    /// Foot position of leg `l` in the world, m (None for a missing leg).
    pub fn foot_world(&self, l: usize) -> Option<[f32; 3]> {
        let leg = self.legs.get(l)?.as_ref()?;
        let t = self.bodies.get(leg.bodies[2])?.translation();
        Some([t.x, t.y, t.z])
    }

    /// Foot position of leg `l` in the body frame, m.
    pub fn foot_in_body(&self, l: usize) -> Option<[f32; 3]> {
        let f = v3(self.foot_world(l)?);
        let b = self.bodies.get(self.body)?;
        let p = b.rotation().inverse() * (f - b.translation());
        Some([p.x, p.y, p.z])
    }

    /// Height of the ground under (x, y) (world, m), by a ray cast straight down onto the
    /// terrain; `None` off its edge.
    pub fn ground_height(&self, x: f32, y: f32) -> Option<f32> {
        let g = self.colliders.get(self.ground)?;
        let top = 5.0;
        // Straight down but for a hair: parry's heightfield traversal misses an exactly
        // vertical ray (it walks the grid along the ray's horizontal direction).
        let dir = Vector::new(1e-5, 1e-5, -1.0).normalize();
        let ray = Ray::new(Vector::new(x, y, top), dir);
        g.shape()
            .cast_ray(g.position(), &ray, 4.0 * top, true)
            .map(|toi| top + toi * dir.z)
    }

    /// Height of the body's origin above the ground under it, m.
    pub fn body_height_above_ground(&self) -> Option<f32> {
        let [x, y, z] = self.body_position();
        self.ground_height(x, y).map(|g| z - g)
    }

    /// Is leg `l`'s foot touching the ground?
    pub fn foot_contact(&self, l: usize) -> bool {
        let Some(Some(leg)) = self.legs.get(l) else {
            return false;
        };
        self.narrow
            .contact_pairs_with(leg.foot)
            .any(|p| p.has_any_active_contact())
    }

    /// Number of feet down.
    pub fn feet_down(&self) -> usize {
        (0..HEX_LEGS).filter(|&l| self.foot_contact(l)).count()
    }

    /// The modules' fixed-point ranges.
    pub fn limits(&self) -> Limits {
        self.params.desc.limits
    }

    /// Is leg `l` fitted?
    pub fn has_leg(&self, l: usize) -> bool {
        matches!(self.legs.get(l), Some(Some(_)))
    }
}

impl HexapodWorld {
    /// A random start pose from a seed: each fitted leg's joints perturbed around the
    /// standing pose (q1 +-0.3, q2 +-0.4, q3 +-0.4 rad) and the body yawed at random,
    /// redrawn until at least 3 feet lie within 1 cm of the lowest one, then placed on
    /// `params.terrain` by [`crate::world::build_hexapod`] and held at the module gains.
    pub fn random_start(params: HexapodParams, seed: u64) -> HexapodWorld {
        let mut rng = SimRng::new(seed, 0x7374_6172); // "star"
        let base = params.desc.standing_pose();
        loop {
            let mut q = base;
            for leg in q.iter_mut() {
                leg[0] += rng.range(-0.3, 0.3) as f32;
                leg[1] += rng.range(-0.4, 0.4) as f32;
                leg[2] += rng.range(-0.4, 0.4) as f32;
            }
            let zs: Vec<f32> = (0..HEX_LEGS)
                .filter(|&l| params.desc.legs_present[l])
                .map(|l| params.desc.foot_position(l, q[l])[2])
                .collect();
            let low = zs.iter().copied().fold(f32::MAX, f32::min);
            if zs.iter().filter(|&&z| z < low + 0.01).count() >= 3 {
                let yaw =
                    rng.range(-core::f32::consts::PI as f64, core::f32::consts::PI as f64) as f32;
                let mut w = crate::world::build_hexapod(params, &q, yaw, seed);
                w.hold(
                    &q,
                    HexapodDescription::MODULE_KP,
                    HexapodDescription::MODULE_KD,
                );
                return w;
            }
        }
    }
}

impl crate::node::SimRobot for HexapodWorld {
    fn joint_count(&self) -> usize {
        HEX_JOINTS
    }
    fn module_id(&self, joint: usize) -> u8 {
        self.params.desc.module_id(joint / 3, joint % 3)
    }
    fn limits(&self) -> Limits {
        self.params.desc.limits
    }
    fn set_command(&mut self, joint: usize, cmd: Command) {
        HexapodWorld::set_command(self, joint, cmd)
    }
    fn set_enabled(&mut self, joint: usize, on: bool) {
        HexapodWorld::set_enabled(self, joint, on)
    }
    fn joint_feedback(&self, joint: usize) -> (f64, f64, f64) {
        let j = self.joint(joint);
        (j.p as f64, j.v as f64, j.t as f64)
    }
    fn step(&mut self) {
        HexapodWorld::step(self)
    }
    fn dt(&self) -> f64 {
        self.params.dt as f64
    }
    fn mocap(&self) -> [f64; 3] {
        self.body_position().map(f64::from)
    }
    fn imu(&mut self) -> Option<([f64; 4], [f64; 3])> {
        let (q, w) = HexapodWorld::imu(self);
        Some((q.map(f64::from), w.map(f64::from)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_terrain_spelling_parses() {
        for (s, want) in [
            ("flat", Terrain::Flat),
            (" flat\n", Terrain::Flat),
            ("slope:10", Terrain::Slope(10.0)),
            ("slope:-7.5", Terrain::Slope(-7.5)),
            ("slope:30", Terrain::Slope(30.0)),
            ("slope:0", Terrain::Slope(0.0)),
            ("rocks", Terrain::Rocks { amplitude: 0.02 }),
            ("rocks:0.03", Terrain::Rocks { amplitude: 0.03 }),
        ] {
            assert_eq!(s.parse::<Terrain>(), Ok(want), "{s:?}");
        }
    }

    #[test]
    fn bad_terrain_spellings_give_the_documented_error() {
        for (s, want, msg) in [
            (
                "hills",
                TerrainError::Unknown("hills".into()),
                "expected flat, slope:DEG or rocks",
            ),
            ("", TerrainError::Unknown("".into()), "unknown terrain"),
            ("Flat", TerrainError::Unknown("Flat".into()), "slope:DEG"),
            (
                "slope:ten",
                TerrainError::BadSlope("ten".into()),
                "not a number of degrees",
            ),
            (
                "slope:80",
                TerrainError::SlopeOutOfRange(80.0),
                "within ±30",
            ),
            (
                "slope:NaN",
                TerrainError::SlopeOutOfRange(f32::NAN),
                "within ±30",
            ),
            (
                "rocks:big",
                TerrainError::BadAmplitude("big".into()),
                "not a number of metres",
            ),
            (
                "rocks:0",
                TerrainError::AmplitudeOutOfRange(0.0),
                "above 0 m",
            ),
        ] {
            let e = s.parse::<Terrain>().unwrap_err();
            // NaN != NaN: compare the variant through its message.
            assert_eq!(e.to_string(), want.to_string(), "{s:?}");
            assert!(e.to_string().contains(msg), "{s:?}: {e}");
        }
    }
}
