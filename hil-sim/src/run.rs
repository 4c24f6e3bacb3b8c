//! Whole runs for the `ganglion sim` command: the simulated robot on a bus, driven by a
//! built-in open-loop driver (the nominal serpenoid, or the hexapod's standing pose, as MIT
//! frames) when no controller is attached, logging one CSV row per control tick.
//!
//! The run specs ([`SnakeRun`], [`HexapodRun`]), the built-in [`Driver`] and the CSV log
//! ([`Logged`]) live here, with the robots; the runs themselves are parties on the rig's
//! scheduler (`ganglion_rig::run`), on the in-memory bus or a real one.

use crate::hexapod::{HexapodParams, HexapodWorld, HEX_JOINTS};
use crate::node::SimRobot;
use crate::snake::{PegArrayParams, Serpenoid, SnakeParams, SnakeWorld, JOINTS};
use crate::view::{self, Shape, Snapshot};
use ganglion_protocol::actuator::Command;
use ganglion_protocol::frame::Frame;
use ganglion_protocol::ids;
use ganglion_protocol::robot::{HexapodDescription, SnakeDescription, HEX_LEGS};
use std::io::Write;

/// Errors of a run.
#[derive(Debug)]
pub enum RunError {
    /// Writing the log failed.
    Io(std::io::Error),
    /// The bus failed.
    Bus(String),
}

impl core::fmt::Display for RunError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            RunError::Io(e) => write!(f, "log: {e}"),
            RunError::Bus(e) => write!(f, "bus: {e}"),
        }
    }
}

impl std::error::Error for RunError {}

impl From<std::io::Error> for RunError {
    fn from(e: std::io::Error) -> Self {
        RunError::Io(e)
    }
}

fn bus_err(e: &dyn core::fmt::Debug) -> RunError {
    RunError::Bus(format!("{e:?}"))
}

/// A simulated robot that writes one CSV log row per control tick, and says how it looks
/// ([`crate::view`]) for a recording.
pub trait Logged: SimRobot {
    /// The CSV header line (no newline).
    fn log_header(&self) -> String;
    /// One row (with newline) for control tick `step` (1-based), after it was simulated.
    fn log_row(&self, step: u64, out: &mut dyn Write) -> std::io::Result<()>;
    /// What does not move, drawn (ground, pegs): for a viewer or a recording.
    fn scene(&self) -> Vec<Shape>;
    /// The robot now, drawn, with its base pose, joints and contacts.
    fn snapshot(&self) -> Snapshot;
}

/// CSV header of a snake log: time, the mocap position (`currentpos_*` as in the real
/// robot's converted logs) and the 8 planar joints, named by 0-based module index.
pub fn snake_header() -> String {
    let mut h = String::from("step,current_time_s,currentpos_x,currentpos_y,currentpos_z");
    for j in 0..JOINTS {
        h.push_str(&format!(",angle_{}", 2 * j));
    }
    for j in 0..JOINTS {
        h.push_str(&format!(",tau_{}", 2 * j));
    }
    h
}

impl Logged for SnakeWorld {
    fn log_header(&self) -> String {
        snake_header()
    }
    fn scene(&self) -> Vec<Shape> {
        view::snake_scene(self)
    }
    fn snapshot(&self) -> Snapshot {
        view::snake_snapshot(self)
    }
    fn log_row(&self, step: u64, out: &mut dyn Write) -> std::io::Result<()> {
        let m = self.mocap();
        write!(out, "{},{},{},{},{}", step, self.time(), m[0], m[1], m[2])?;
        for a in self.joint_angles() {
            write!(out, ",{a}")?;
        }
        for j in self.joints() {
            write!(out, ",{}", j.t)?;
        }
        writeln!(out)
    }
}

/// CSV header of a hexapod log: time, body position, roll/pitch, 18 joint angles, 18 torques.
pub fn hexapod_header() -> String {
    let mut h =
        String::from("step,current_time_s,currentpos_x,currentpos_y,currentpos_z,roll,pitch");
    for j in 0..HEX_JOINTS {
        h.push_str(&format!(",angle_{j}"));
    }
    for j in 0..HEX_JOINTS {
        h.push_str(&format!(",tau_{j}"));
    }
    h
}

impl Logged for HexapodWorld {
    fn log_header(&self) -> String {
        hexapod_header()
    }
    fn scene(&self) -> Vec<Shape> {
        view::hexapod_scene(self)
    }
    fn snapshot(&self) -> Snapshot {
        view::hexapod_snapshot(self)
    }
    fn log_row(&self, step: u64, out: &mut dyn Write) -> std::io::Result<()> {
        let p = self.body_position();
        let (r, pi) = self.roll_pitch();
        write!(
            out,
            "{},{},{},{},{},{},{}",
            step,
            self.time(),
            p[0],
            p[1],
            p[2],
            r,
            pi
        )?;
        for j in self.joints() {
            write!(out, ",{}", j.p)?;
        }
        for j in self.joints() {
            write!(out, ",{}", j.t)?;
        }
        writeln!(out)
    }
}

/// The built-in open-loop driver: the command frames a controller would send for the tick
/// that simulates time `t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Driver {
    /// The serpenoid to the 8 planar modules, 0 rad at the gait's gains to the 8 vertical
    /// ones (all 16, as the robot's controller does).
    Snake {
        /// The gait.
        gait: Serpenoid,
        /// Ids and ranges.
        desc: SnakeDescription,
    },
    /// Hold a pose.
    Hexapod {
        /// Joint angles per leg, rad.
        stance: [[f32; 3]; HEX_LEGS],
        /// Stiffness sent.
        kp: f32,
        /// Damping sent.
        kd: f32,
        /// Ids, legs present and ranges.
        desc: HexapodDescription,
    },
}

impl Driver {
    /// The command frames for the tick that simulates time `t`, s.
    pub fn frames(&self, t: f64) -> Result<Vec<Frame>, RunError> {
        let mut out = Vec::with_capacity(18);
        let mut push = |module: u8, c: Command, l| -> Result<(), RunError> {
            let id = ids::actuator_cmd(module)
                .ok_or_else(|| RunError::Bus(format!("module id {module} out of range")))?;
            out.push(Frame::new(id, &c.encode(l)).map_err(|e| bus_err(&e))?);
            Ok(())
        };
        match self {
            Driver::Snake { gait, desc } => {
                let planar = gait.commands(t);
                for m in 1..=desc.modules {
                    let c = if SnakeDescription::is_planar(m) {
                        planar.get(m / 2).copied().unwrap_or_default()
                    } else {
                        Command {
                            p_des: 0.0,
                            v_des: 0.0,
                            kp: gait.kp as f32,
                            kd: gait.kd as f32,
                            t_ff: 0.0,
                        }
                    };
                    push(desc.module_id(m), c, &desc.limits)?;
                }
            }
            Driver::Hexapod {
                stance,
                kp,
                kd,
                desc,
            } => {
                for (l, q) in stance.iter().enumerate() {
                    if !desc.legs_present.get(l).copied().unwrap_or(false) {
                        continue;
                    }
                    for (jj, &p) in q.iter().enumerate() {
                        let c = Command {
                            p_des: p,
                            v_des: 0.0,
                            kp: *kp,
                            kd: *kd,
                            t_ff: 0.0,
                        };
                        push(desc.module_id(l, jj), c, &desc.limits)?;
                    }
                }
            }
        }
        Ok(out)
    }
}

/// What to run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SnakeRun {
    /// Physics.
    pub params: SnakeParams,
    /// Peg array (`None`: open ground).
    pub pegs: Option<PegArrayParams>,
    /// Seed of pegs and noise.
    pub seed: u64,
    /// Simulated time, s.
    pub seconds: f64,
    /// The open-loop gait the built-in driver sends.
    pub gait: Serpenoid,
}

impl Default for SnakeRun {
    fn default() -> Self {
        SnakeRun {
            params: SnakeParams::default(),
            pegs: Some(PegArrayParams::default()),
            seed: 0,
            seconds: 10.0,
            gait: Serpenoid::default(),
        }
    }
}

/// A run spec: its world, the built-in driver for it, its length and seed. Whatever runs a
/// spec (the rig's lockstep runs, `ganglion sim` on a wall clock) takes any of them.
pub trait RunSpec {
    /// The world it builds.
    type World: Logged;
    /// The world, built.
    fn world(&self) -> Self::World;
    /// The built-in driver.
    fn driver(&self) -> Driver;
    /// Control ticks of the run.
    fn ticks(&self) -> u64;
    /// Seed of the world and the module noise.
    fn seed(&self) -> u64;
}

impl RunSpec for SnakeRun {
    type World = SnakeWorld;
    fn world(&self) -> SnakeWorld {
        SnakeRun::world(self)
    }
    fn driver(&self) -> Driver {
        SnakeRun::driver(self)
    }
    fn ticks(&self) -> u64 {
        SnakeRun::ticks(self)
    }
    fn seed(&self) -> u64 {
        self.seed
    }
}

impl RunSpec for HexapodRun {
    type World = HexapodWorld;
    fn world(&self) -> HexapodWorld {
        HexapodRun::world(self)
    }
    fn driver(&self) -> Driver {
        HexapodRun::driver(self)
    }
    fn ticks(&self) -> u64 {
        HexapodRun::ticks(self)
    }
    fn seed(&self) -> u64 {
        self.seed
    }
}

impl SnakeRun {
    /// The world: pegs from the seed, the body in the gait's start pose.
    pub fn world(&self) -> SnakeWorld {
        let pose = self.gait.pose(0.0, [0.0, 0.0], 0.0);
        crate::world::build_snake(self.params, self.pegs.as_ref(), pose, self.seed)
    }
    /// The built-in driver.
    pub fn driver(&self) -> Driver {
        Driver::Snake {
            gait: self.gait,
            desc: self.params.desc,
        }
    }
    /// Control ticks in `seconds`.
    pub fn ticks(&self) -> u64 {
        (self.seconds / self.params.dt).round() as u64
    }
}

/// A hexapod run: the robot on the in-memory bus in lockstep, the built-in driver holding the
/// CPG's standing pose through MIT frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HexapodRun {
    /// Physics.
    pub params: HexapodParams,
    /// Seed (noise).
    pub seed: u64,
    /// Simulated time, s.
    pub seconds: f64,
    /// Stiffness the driver sends.
    pub kp: f32,
    /// Damping the driver sends.
    pub kd: f32,
}

impl Default for HexapodRun {
    fn default() -> Self {
        HexapodRun {
            params: HexapodParams::default(),
            seed: 0,
            seconds: 10.0,
            kp: HexapodDescription::MODULE_KP,
            kd: HexapodDescription::MODULE_KD,
        }
    }
}

impl HexapodRun {
    /// The world: the standing pose placed on the terrain as every path places it
    /// ([`crate::world::build_hexapod`]: dropped to the terrain's clearance), the modules
    /// holding it at `kp`, `kd` until the first command arrives (so an external controller
    /// that connects a few ticks late finds the robot standing).
    pub fn world(&self) -> HexapodWorld {
        let q = self.params.desc.standing_pose();
        let mut world = crate::world::build_hexapod(self.params, &q, 0.0, self.seed);
        world.hold(&q, self.kp, self.kd);
        world
    }
    /// The built-in driver: the standing pose at `kp`, `kd`.
    pub fn driver(&self) -> Driver {
        Driver::Hexapod {
            stance: self.params.desc.standing_pose(),
            kp: self.kp,
            kd: self.kd,
            desc: self.params.desc,
        }
    }
    /// Control ticks in `seconds`.
    pub fn ticks(&self) -> u64 {
        (self.seconds / f64::from(self.params.dt)).round() as u64
    }
}
