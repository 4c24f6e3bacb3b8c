//! Whole runs for the `ganglion sim` command: the simulated robot on the in-memory bus in
//! lockstep, driven by a built-in open-loop driver (the nominal serpenoid as MIT frames)
//! when no controller is attached, logging one CSV row per control tick.

use crate::node::{NodeConfig, SimNode};
use crate::snake::{PegArray, PegArrayParams, Serpenoid, SnakeParams, SnakeWorld, JOINTS};
use ganglion_protocol::frame::{CanBus, Frame};
use ganglion_protocol::ids;
use ganglion_protocol::mem::{BusConfig, MemBus};
use std::io::Write;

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

/// Run the snake on an in-memory bus in lockstep with the built-in serpenoid driver,
/// writing the CSV log to `out`. Returns the final mocap position.
pub fn run_snake_mem(spec: &SnakeRun, out: &mut dyn Write) -> Result<[f64; 3], RunError> {
    let pegs = match &spec.pegs {
        Some(p) => PegArray::generate(p, spec.seed),
        None => PegArray::empty(),
    };
    let pose = spec.gait.pose(0.0, [0.0, 0.0], 0.0);
    let world = SnakeWorld::new(spec.params, pegs, pose, spec.seed);
    let bus = MemBus::new(BusConfig::CLASSIC_1M);
    let mut node = SimNode::new(
        bus.endpoint("sim"),
        world,
        NodeConfig {
            seed: spec.seed,
            ..NodeConfig::default()
        },
    );
    let mut driver = bus.endpoint("driver");
    let limits = spec.params.desc.limits;
    let ticks = (spec.seconds / spec.params.dt).round() as u64;
    writeln!(out, "{}", snake_header())?;
    let bus_err = |e: &dyn core::fmt::Debug| RunError::Bus(format!("{e:?}"));
    for k in 0..ticks {
        let t = (k + 1) as f64 * spec.params.dt;
        for (j, c) in spec.gait.commands(t).iter().enumerate() {
            let id = ids::actuator_cmd(node.robot().params().desc.module_id(2 * j + 1))
                .ok_or_else(|| RunError::Bus("module id out of range".into()))?;
            let f = Frame::new(id, &c.encode(&limits)).map_err(|e| bus_err(&e))?;
            driver.try_send(&f).map_err(|e| bus_err(&e))?;
        }
        bus.run_until_idle();
        node.poll(bus.now_ns()).map_err(|e| bus_err(&e))?;
        // Let the replies' latency pass, then tick.
        bus.run_until(bus.now_ns() + NodeConfig::default().latency_ns);
        node.poll(bus.now_ns()).map_err(|e| bus_err(&e))?;
        bus.run_until_idle();
        node.tick(bus.now_ns()).map_err(|e| bus_err(&e))?;
        bus.run_until_idle();
        // The driver is open loop: drain what it received.
        while driver.try_recv().map_err(|e| bus_err(&e))?.is_some() {}
        let w = node.robot();
        let m = w.mocap();
        write!(out, "{},{},{},{},{}", k + 1, w.time(), m[0], m[1], m[2])?;
        for a in w.joint_angles() {
            write!(out, ",{a}")?;
        }
        for j in w.joints() {
            write!(out, ",{}", j.t)?;
        }
        writeln!(out)?;
    }
    Ok(node.robot().mocap())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_runs_give_identical_logs() {
        let spec = SnakeRun {
            seconds: 2.0,
            seed: 11,
            params: SnakeParams {
                torque_noise: 0.05,
                ..SnakeParams::default()
            },
            ..SnakeRun::default()
        };
        let mut a = Vec::new();
        let mut b = Vec::new();
        run_snake_mem(&spec, &mut a).unwrap();
        run_snake_mem(&spec, &mut b).unwrap();
        assert_eq!(a, b);
        let text = String::from_utf8(a).unwrap();
        assert_eq!(text.lines().count(), 1 + 102);
        assert!(
            text.starts_with("step,current_time_s,currentpos_x,currentpos_y,currentpos_z,angle_0")
        );
        let mut c = Vec::new();
        run_snake_mem(&SnakeRun { seed: 12, ..spec }, &mut c).unwrap();
        assert_ne!(text.as_bytes(), &c[..]);
    }
}

/// A hexapod run: the robot on the in-memory bus in lockstep, the built-in driver holding the
/// CPG's standing pose through MIT frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HexapodRun {
    /// Physics.
    pub params: crate::hexapod::HexapodParams,
    /// Seed (noise).
    pub seed: u64,
    /// Simulated time, s.
    pub seconds: f64,
    /// Stiffness and damping the driver sends.
    pub kp: f32,
    /// Damping the driver sends.
    pub kd: f32,
}

impl Default for HexapodRun {
    fn default() -> Self {
        HexapodRun {
            params: crate::hexapod::HexapodParams::default(),
            seed: 0,
            seconds: 10.0,
            kp: 30.0,
            kd: 0.5,
        }
    }
}

/// CSV header of a hexapod log: time, body position, roll/pitch, 18 joint angles, 18 torques.
pub fn hexapod_header() -> String {
    let mut h =
        String::from("step,current_time_s,currentpos_x,currentpos_y,currentpos_z,roll,pitch");
    for j in 0..crate::hexapod::HEX_JOINTS {
        h.push_str(&format!(",angle_{j}"));
    }
    for j in 0..crate::hexapod::HEX_JOINTS {
        h.push_str(&format!(",tau_{j}"));
    }
    h
}

/// Run the hexapod standing (see [`HexapodRun`]), logging to `out`; returns the final body
/// position.
pub fn run_hexapod_mem(spec: &HexapodRun, out: &mut dyn Write) -> Result<[f64; 3], RunError> {
    use crate::hexapod::{default_stance, HexapodWorld, Terrain};
    let desc = spec.params.desc;
    let q = default_stance(&desc);
    let mut world = HexapodWorld::new(spec.params, q, 0.5, 0.0, spec.seed);
    world.drop_to(if matches!(spec.params.terrain, Terrain::Flat) {
        0.0
    } else {
        0.12
    });
    let bus = MemBus::new(BusConfig::CLASSIC_1M);
    let mut node = SimNode::new(
        bus.endpoint("sim"),
        world,
        NodeConfig {
            seed: spec.seed,
            ..NodeConfig::default()
        },
    );
    let mut driver = bus.endpoint("driver");
    let limits = desc.limits;
    let ticks = (spec.seconds / spec.params.dt as f64).round() as u64;
    writeln!(out, "{}", hexapod_header())?;
    let bus_err = |e: &dyn core::fmt::Debug| RunError::Bus(format!("{e:?}"));
    for k in 0..ticks {
        for l in 0..ganglion_protocol::robot::HEX_LEGS {
            if !desc.legs_present[l] {
                continue;
            }
            for jj in 0..3 {
                let c = ganglion_protocol::actuator::Command {
                    p_des: q[l][jj],
                    v_des: 0.0,
                    kp: spec.kp,
                    kd: spec.kd,
                    t_ff: 0.0,
                };
                let id = ids::actuator_cmd(desc.module_id(l, jj))
                    .ok_or_else(|| RunError::Bus("module id out of range".into()))?;
                let f = Frame::new(id, &c.encode(&limits)).map_err(|e| bus_err(&e))?;
                driver.try_send(&f).map_err(|e| bus_err(&e))?;
            }
        }
        bus.run_until_idle();
        node.poll(bus.now_ns()).map_err(|e| bus_err(&e))?;
        bus.run_until(bus.now_ns() + NodeConfig::default().latency_ns);
        node.poll(bus.now_ns()).map_err(|e| bus_err(&e))?;
        bus.run_until_idle();
        node.tick(bus.now_ns()).map_err(|e| bus_err(&e))?;
        bus.run_until_idle();
        while driver.try_recv().map_err(|e| bus_err(&e))?.is_some() {}
        let w = node.robot();
        let p = w.body_position();
        let (r, pi) = w.roll_pitch();
        write!(
            out,
            "{},{},{},{},{},{},{}",
            k + 1,
            w.time(),
            p[0],
            p[1],
            p[2],
            r,
            pi
        )?;
        for j in w.joints() {
            write!(out, ",{}", j.p)?;
        }
        for j in w.joints() {
            write!(out, ",{}", j.t)?;
        }
        writeln!(out)?;
    }
    Ok(node.robot().body_position().map(f64::from))
}

#[cfg(test)]
mod hex_tests {
    use super::*;

    #[test]
    fn hexapod_logs_are_identical_and_it_stands() {
        let spec = HexapodRun {
            seconds: 1.0,
            ..HexapodRun::default()
        };
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let end = run_hexapod_mem(&spec, &mut a).unwrap();
        run_hexapod_mem(&spec, &mut b).unwrap();
        assert_eq!(a, b);
        assert!(end[2] > 0.15, "standing at {end:?}");
        assert_eq!(String::from_utf8(a).unwrap().lines().count(), 1 + 51);
    }
}
