//! A scripted, deterministic stand-in for the robot's modules: answers every actuator command
//! with a feedback frame (the position follows the command through a first-order lag, the
//! torque is a spring on the tracking error plus a deterministic ripple), and sends IMU and
//! motion-capture frames. No physics, no heap, no std: the same script runs in host tests
//! and inside the `qemu-mps2` image, so the two builds' command checksums can be compared.

use ganglion_protocol::actuator::{Command, Feedback, Limits};
use ganglion_protocol::frame::Frame;
use ganglion_protocol::ids;
use ganglion_protocol::sensors::{ImuAttitude, Mocap};

use super::joints::MAX_JOINTS;

/// The scripted modules.
#[derive(Clone, Debug)]
pub struct ScriptedModules {
    first_id: u8,
    count: usize,
    limits: Limits,
    pos: [f32; MAX_JOINTS],
    tick: u32,
    /// Bit i set: joint i does not answer (a dead module).
    pub silent: u32,
    imu: bool,
    mocap: bool,
}

/// FNV-1a over frames: the checksum the QEMU image and the host build compare.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Checksum(pub u32);

impl Default for Checksum {
    fn default() -> Self {
        Checksum(0x811C_9DC5)
    }
}

impl Checksum {
    /// Fold a frame's id and data in.
    pub fn add(&mut self, f: &Frame) {
        let id = f.id().raw().to_le_bytes();
        for b in id.iter().chain(f.data()) {
            self.0 ^= u32::from(*b);
            self.0 = self.0.wrapping_mul(0x0100_0193);
        }
    }
}

impl ScriptedModules {
    /// Modules `first_id..first_id + count`; `imu` / `mocap` select the extra sensor frames.
    pub fn new(first_id: u8, count: usize, limits: Limits, imu: bool, mocap: bool) -> Self {
        ScriptedModules {
            first_id,
            count: count.min(MAX_JOINTS),
            limits,
            pos: [0.0; MAX_JOINTS],
            tick: 0,
            silent: 0,
            imu,
            mocap,
        }
    }

    /// A command frame from the controller; returns the module's feedback frame, if any.
    pub fn on_frame(&mut self, f: &Frame) -> Option<Frame> {
        let m = ids::cmd_module(f.id())?;
        let i = m.wrapping_sub(self.first_id) as usize;
        if i >= self.count || self.silent & (1 << i) != 0 {
            return None;
        }
        let cmd = Command::decode(f.data(), &self.limits).ok()?;
        let p = self.pos.get_mut(i)?;
        let err = cmd.p_des - *p;
        *p += 0.5 * err;
        let phase = (self.tick as f32) * 0.07 + i as f32;
        let t = (0.2 * cmd.kp * err).clamp(-5.0, 5.0) + 0.3 * libm::sinf(phase);
        let fb = Feedback {
            module: m,
            p: *p,
            v: 0.0,
            t,
        };
        Frame::new(ids::actuator_fb(m)?, &fb.encode(&self.limits)).ok()
    }

    /// End of a tick: the sensor frames to deliver before the next one.
    pub fn end_tick(&mut self) -> [Option<Frame>; 2] {
        self.tick = self.tick.wrapping_add(1);
        let t = self.tick as f32 * 0.02;
        let imu = if self.imu {
            // A slow small roll/pitch wobble.
            let (r, p) = (0.05 * libm::sinf(0.9 * t), 0.04 * libm::cosf(0.6 * t));
            let (cr, sr, cp, sp) = (
                libm::cosf(r / 2.0),
                libm::sinf(r / 2.0),
                libm::cosf(p / 2.0),
                libm::sinf(p / 2.0),
            );
            ImuAttitude {
                quat: [cr * cp, sr * cp, cr * sp, -sr * sp],
            }
            .to_frame()
            .ok()
        } else {
            None
        };
        let mocap = if self.mocap {
            Mocap {
                xy: [0.01 * t, 0.002 * libm::sinf(t)],
            }
            .to_frame()
            .ok()
        } else {
            None
        };
        [imu, mocap]
    }
}

/// Run `ticks` control ticks of a node against [`ScriptedModules`] on a virtual clock (timer
/// ticks; feedback 100 µs after each command; sensor frames at the end of each tick) and
/// return the checksum of every actuator command the node sent, with its counters.
///
/// No bus, no heap: the same call runs on the host and in the `qemu-mps2` image, and CI
/// compares the two checksums.
pub fn run_ticks(node: &mut super::Node<'_>, ticks: u32) -> (Checksum, super::NodeStats) {
    let (first, count, limits) = node.body().joint_layout();
    let imu = node.body().kind() == ganglion_protocol::robot::RobotKind::Hexapod;
    let mut modules = ScriptedModules::new(first, count, limits, imu, !imu);
    let mut sum = Checksum::default();
    let period = node.period_ns();
    for k in 0..u64::from(ticks) {
        let now = k * period;
        node.poll(now);
        while let Some(f) = node.pop_tx() {
            if ids::cmd_module(f.id()).is_some() {
                sum.add(&f);
                if let Some(fb) = modules.on_frame(&f) {
                    node.on_frame(now + 100_000, &fb);
                }
            }
        }
        for f in modules.end_tick().into_iter().flatten() {
            node.on_frame(now + period / 2, &f);
        }
    }
    (sum, node.stats())
}

/// The node settings of the reference runs: learned mode (sampling, seed 1), timer ticks.
pub fn reference_config(kind: ganglion_protocol::robot::RobotKind) -> super::NodeConfig {
    use super::body::{BodyConfig, HexapodConfig, SnakeConfig};
    let body = match kind {
        ganglion_protocol::robot::RobotKind::Snake => BodyConfig::Snake(SnakeConfig::default()),
        ganglion_protocol::robot::RobotKind::Hexapod => {
            BodyConfig::Hexapod(HexapodConfig::default())
        }
    };
    let mut cfg = super::NodeConfig::new(body);
    cfg.mode = ganglion_protocol::msg::Mode::Learned;
    cfg
}
