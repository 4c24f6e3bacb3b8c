//! Shared by `tests/snake_calibration.rs` and `examples/calibrate_snake.rs`: the firmware's
//! compliant snake controller (`SnakeGait::compliant_tick`, data-collection options, the
//! code's admittance gains) driving the simulated snake, and the paper's metric.
//!
//! Mapping (as the firmware node does it over CAN): the gait gives θ for modules 1..16 in
//! unified order; planar joint j is module 2j+1, so it takes θ at index 2j as its MIT
//! position command. The sensed torque of planar joint j goes back to τ_ext at index 2j; the
//! even modules (held straight, vertical axis in the real robot) report 0. The sign is the
//! module's own (the torque it applies, positive toward a larger angle); on the robot's
//! compliant logs θ·τ_ext is positive on average (0.76–1.03 N·m·rad per planar module and
//! tick), and the simulator shows the same sign (checked by the calibration test).

#![allow(dead_code)]

use ganglion_firmware::snake::{AdmittanceGains, SnakeGait, SnakeOptions, MODULES};
use ganglion_hil_sim::protocol::actuator::Command;
use ganglion_hil_sim::snake::{
    PegArray, PegArrayParams, SnakeParams, SnakePose, SnakeWorld, JOINTS,
};

/// One gait cycle in control ticks (2π/1.8 s at π/160 s = 177.8; the host's metric uses 177).
pub const GAIT_CYCLE_TICKS: usize = 177;

/// The firmware node's snake module gains (`node::body::SnakeConfig::default().gains`).
pub const KP: f32 = 20.0;
/// Module damping sent with every command.
pub const KD: f32 = 0.5;

/// The setting of one calibration run.
#[derive(Clone, Copy, Debug)]
pub struct Setting {
    /// Physics.
    pub params: SnakeParams,
    /// Peg arrays (one per seed).
    pub pegs: PegArrayParams,
    /// Control ticks per run.
    pub ticks: usize,
}

impl Default for Setting {
    fn default() -> Self {
        Setting {
            params: SnakeParams::default(),
            pegs: PegArrayParams::default(),
            // 12 s: the real forward runs were 14–26 s.
            ticks: 611,
        }
    }
}

/// What one run gives.
#[derive(Clone, Debug)]
pub struct RunResult {
    /// Motion capture after every tick (the first entry is the start).
    pub positions: Vec<[f64; 3]>,
    /// Gait cycles per metre (the host's definition, `ganglion_host::logs`).
    pub cycles_per_metre: f64,
    /// Net displacement along the start heading (+x), m.
    pub forward: f64,
    /// Mean total peg normal force per tick, N.
    pub mean_peg_force: f64,
    /// Fraction of ticks with at least one peg contact.
    pub contact_ticks: f64,
    /// Mean |τ| of the planar modules, N·m.
    pub mean_abs_tau: f64,
    /// Mean θ_cmd·τ per planar module and tick, N·m·rad (> 0 on the robot's logs).
    pub mean_theta_tau: f64,
    /// Mean commanded amplitude force τ_app,A over windows and ticks.
    pub mean_tau_app_amp: f64,
}

/// Mean 3-D displacement over all sliding `window`-tick windows (the host's
/// `mean_window_displacement`), and 1 / it.
pub fn cycles_per_metre(pos: &[[f64; 3]]) -> f64 {
    let mut sum = 0.0;
    let mut n = 0usize;
    for (a, b) in pos.iter().zip(pos.iter().skip(GAIT_CYCLE_TICKS)) {
        sum += ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2) + (b[2] - a[2]).powi(2)).sqrt();
        n += 1;
    }
    if n == 0 || sum <= 0.0 {
        f64::INFINITY
    } else {
        n as f64 / sum
    }
}

/// The start pose: the gait's initial angles, centroid at the origin, head toward +x.
pub fn start_pose(gait: &SnakeGait) -> SnakePose {
    SnakePose::from_module_angles(&gait.angles())
}

/// τ_ext for the gait: planar joint j's sensed torque at index 2j, even modules 0.
pub fn sensed_torques(w: &SnakeWorld) -> [f32; MODULES] {
    let mut tau = [0.0f32; MODULES];
    for (j, s) in w.joints().iter().enumerate() {
        tau[2 * j] = s.t as f32;
    }
    tau
}

/// Run the compliant controller in the peg array of `seed`.
pub fn run(setting: &Setting, seed: u64) -> RunResult {
    let pegs = PegArray::generate(&setting.pegs, seed);
    run_in(setting, pegs, seed)
}

/// Run the compliant controller among given pegs.
pub fn run_in(setting: &Setting, pegs: PegArray, seed: u64) -> RunResult {
    let gains = AdmittanceGains::CODE;
    let mut gait = SnakeGait::new(SnakeOptions::data_collection());
    let mut w = SnakeWorld::new(setting.params, pegs, start_pose(&gait), seed);
    let mut positions = Vec::with_capacity(setting.ticks + 1);
    positions.push(w.mocap());
    let (mut force, mut contact, mut abs_tau, mut th_tau, mut tapp) = (0.0, 0usize, 0.0, 0.0, 0.0);
    for _ in 0..setting.ticks {
        let tau = sensed_torques(&w);
        let theta = gait.compliant_tick(&tau, &gains);
        for j in 0..JOINTS {
            abs_tau += tau[2 * j].abs() as f64;
            th_tau += (theta[2 * j] * tau[2 * j]) as f64;
        }
        tapp += gait.tau_app()[..6].iter().map(|&x| x as f64).sum::<f64>() / 6.0;
        let mut cmds = [Command::default(); JOINTS];
        for (j, c) in cmds.iter_mut().enumerate() {
            *c = Command {
                p_des: theta[2 * j],
                v_des: 0.0,
                kp: KP,
                kd: KD,
                t_ff: 0.0,
            };
        }
        w.step_with(&cmds);
        force += w.peg_force();
        if w.peg_contacts() > 0 {
            contact += 1;
        }
        positions.push(w.mocap());
    }
    let n = setting.ticks.max(1) as f64;
    let forward = positions.last().map_or(0.0, |p| p[0]) - positions[0][0];
    RunResult {
        cycles_per_metre: cycles_per_metre(&positions),
        positions,
        forward,
        mean_peg_force: force / n,
        contact_ticks: contact as f64 / n,
        mean_abs_tau: abs_tau / (n * JOINTS as f64),
        mean_theta_tau: th_tau / (n * JOINTS as f64),
        mean_tau_app_amp: tapp / n,
    }
}

/// Mean and (population) variance.
pub fn mean_var(x: &[f64]) -> (f64, f64) {
    let n = x.len().max(1) as f64;
    let m = x.iter().sum::<f64>() / n;
    (m, x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n)
}
