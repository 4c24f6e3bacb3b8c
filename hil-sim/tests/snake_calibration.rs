//! The simulated snake against the real robot: the firmware's compliant controller
//! (`SnakeGait::compliant_tick`, data-collection options, the code's admittance gains, module
//! gains kp 20 / kd 0.5 as the firmware node sends them) in seeded peg arrays. Run with
//! `--nocapture` to see the figures; `examples/calibrate_snake.rs` prints the full table.

mod support;

use ganglion_hil_sim::snake::{PegArray, SnakeParams, SnakeWorld};
use support::calib::{self, mean_var, Setting, KD, KP};

/// 15 arrays of 12 s each (611 ticks; the robot's forward runs were 14–26 s): the mean gait
/// cycles per metre lies in the range the robot showed under the same controller.
#[test]
fn compliant_controller_matches_robot_cycles_per_metre() {
    let s = Setting::default();
    let mut cpm = Vec::new();
    let mut fwd = Vec::new();
    for seed in 1..=15 {
        let r = calib::run(&s, seed);
        println!(
            "array {seed:2}: {:.3} cycles/m, forward {:+.3} m, peg force {:.2} N",
            r.cycles_per_metre, r.forward, r.mean_peg_force
        );
        cpm.push(r.cycles_per_metre);
        fwd.push(r.forward);
    }
    let (m, v) = mean_var(&cpm);
    println!("15 arrays: mean {m:.3} cycles/m, variance {v:.4} (robot: 2.75-3.73, mean 3.22)");
    assert!((2.75..=3.73).contains(&m), "mean cycles/m {m}");
    // Forward, not just moving: every array takes the snake ahead along its start heading
    // (0.12 m in the worst array, where it turns; 0.78 m on average).
    assert!(fwd.iter().all(|&f| f > 0.05), "forward {fwd:?}");
}

/// Low isotropic friction (mu = 0.05 both ways): sliding free the gait goes nowhere; in peg
/// arrays it moves forward by pushing on the pegs.
#[test]
fn low_friction_peg_array_progress_comes_from_pegs() {
    let params = SnakeParams {
        mu_t: 0.05,
        mu_n: 0.05,
        ..SnakeParams::default()
    };
    let s = Setting {
        params,
        ..Setting::default()
    };
    let free = calib::run_in(&s, PegArray::empty(), 1);
    let mut fwd = Vec::new();
    let mut force = Vec::new();
    for seed in 1..=5 {
        let r = calib::run(&s, seed);
        fwd.push(r.forward);
        force.push(r.mean_peg_force);
    }
    let (f, _) = mean_var(&fwd);
    let (pf, _) = mean_var(&force);
    println!(
        "mu_t = mu_n = 0.05, 12 s: free {:+.3} m; in 5 arrays {fwd:.3?} m (mean {f:+.3}), mean peg force {pf:.2} N",
        free.forward
    );
    assert!(free.forward.abs() < 0.15, "free sliding {}", free.forward);
    assert!(free.mean_peg_force == 0.0);
    assert!(pf > 0.5, "pegs pushed on: {pf} N");
    assert!(f > 0.15 && f > free.forward + 0.2, "progress from pegs {f}");
}

/// Sign convention: the sensed torque is the torque the module applies, positive toward a
/// larger angle, as the SEA modules log it (on the robot's compliant logs θ·τ_ext > 0). A
/// bend the module is commanded into but the environment resists reads a torque of the command's sign;
/// the firmware then raises τ_app,A above τ_DA = 3 (τ_app = τ_D − Jᵀτ_ext, J_A = −θ/A),
/// as on the robot (mean τ_app,A 3.57–3.77 on its logs).
#[test]
fn blocked_bend_reads_positive_theta_tau_like_the_robot() {
    use ganglion_firmware::snake::{AdmittanceGains, SnakeGait, SnakeOptions};
    use ganglion_hil_sim::protocol::actuator::Command;
    use ganglion_hil_sim::snake::{SnakePose, JOINTS};
    // Straight snake; command joint 3 (module 7) to +1 rad while the ground holds the body
    // (mu = 3 both ways: a resisted bend, as against pegs).
    let params = SnakeParams {
        mu_t: 3.0,
        mu_n: 3.0,
        ..SnakeParams::default()
    };
    let mut w = SnakeWorld::new(params, PegArray::empty(), SnakePose::default(), 0);
    let mut cmds = [Command {
        p_des: 0.0,
        v_des: 0.0,
        kp: KP,
        kd: KD,
        t_ff: 0.0,
    }; JOINTS];
    cmds[3].p_des = 1.0;
    for _ in 0..5 {
        w.step_with(&cmds);
    }
    let t = w.joint(3).t;
    let p = w.joint(3).p;
    println!("resisted bend: command +1 rad, reached {p:+.3} rad, sensed {t:+.3} N m");
    assert!(p < 0.8, "the ground resists the bend");
    assert!(t > 1.0, "sensed torque has the command's sign");
    // Through the firmware's projection: the amplitude force rises above τ_DA.
    let mut gait = SnakeGait::new(SnakeOptions::data_collection());
    let theta = gait.angles();
    let mut tau = [0.0f32; 16];
    for j in 0..JOINTS {
        // A module blocked short of its command reads kp x (shortfall) with the command's sign.
        tau[2 * j] = (theta[2 * j] * t as f32) / theta[2 * j].abs().max(1e-3);
    }
    gait.compliant_tick(&tau, &AdmittanceGains::CODE);
    let tapp = gait.tau_app();
    println!("tau_app,A with every module blocked: {:?}", &tapp[..6]);
    assert!(tapp[..6].iter().all(|&a| a >= 3.0) && tapp[..6].iter().any(|&a| a > 3.5));
    // The bias of the unblocked peg array runs stays small (the sim's loads are lighter than
    // the robot's; see README): reported, not asserted.
    let r = calib::run(&Setting::default(), 1);
    println!(
        "array 1: mean |tau| {:.3} N m, theta*tau {:+.3} N m rad, tau_app,A {:.3}",
        r.mean_abs_tau, r.mean_theta_tau, r.mean_tau_app_amp
    );
}
