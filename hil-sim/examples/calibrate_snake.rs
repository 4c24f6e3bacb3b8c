//! The compliant snake controller of the firmware in 15 seeded peg arrays: cycles per metre
//! per array, mean and variance, against the real robot's 2.75–3.73 (mean 3.22).
//!
//! `cargo run --release -p ganglion-hil-sim --example calibrate_snake -- [key=value ...]`
//! with keys `mu_t mu_n peg_mu eps peg_k peg_c density radius spacing jitter kp_scale kd_scale
//! joint_damping gravity mass seconds seeds first_seed substeps` overriding the defaults (for
//! sensitivity sweeps; `gravity` scales only the ground friction's normal force, `mass` the
//! module mass, hence both inertia and friction).

#[path = "../tests/support/calib.rs"]
mod calib;

use calib::{mean_var, run, Setting};

fn main() {
    let mut s = Setting::default();
    let mut seeds = 15u64;
    let mut first = 1u64;
    let mut quiet = false;
    for arg in std::env::args().skip(1) {
        if arg == "quiet" {
            quiet = true;
            continue;
        }
        let Some((k, v)) = arg.split_once('=') else {
            eprintln!("expected key=value, got {arg}");
            std::process::exit(2);
        };
        let x: f64 = v.parse().unwrap_or_else(|_| {
            eprintln!("bad number {v}");
            std::process::exit(2)
        });
        match k {
            "mu_t" => s.params.mu_t = x,
            "mu_n" => s.params.mu_n = x,
            "peg_mu" => s.params.peg_mu = x,
            "eps" => s.params.friction_eps = x,
            "peg_k" => s.params.peg_stiffness = x,
            "peg_c" => s.params.peg_damping = x,
            "density" => s.pegs.density = x,
            "radius" => s.pegs.radius = x,
            "spacing" => s.pegs.min_spacing = x,
            "jitter" => s.pegs.jitter = x,
            "kp_scale" => s.params.kp_scale = x,
            "kd_scale" => s.params.kd_scale = x,
            "joint_damping" => s.params.joint_damping = x,
            "gravity" => s.params.gravity = x,
            "mass" => s.params.desc.module_mass = x as f32,
            "substeps" => s.params.substeps = x as u32,
            "seconds" => s.ticks = (x / s.params.dt).round() as usize,
            "seeds" => seeds = x as u64,
            "first_seed" => first = x as u64,
            _ => {
                eprintln!("unknown key {k}");
                std::process::exit(2);
            }
        }
    }
    println!(
        "mu_t {} mu_n {} peg_mu {} eps {} | pegs: density {}/m^2 radius {} m min_spacing {} m jitter {} | kp_scale {} kd_scale {} | {} ticks ({:.1} s)",
        s.params.mu_t,
        s.params.mu_n,
        s.params.peg_mu,
        s.params.friction_eps,
        s.pegs.density,
        s.pegs.radius,
        s.pegs.min_spacing,
        s.pegs.jitter,
        s.params.kp_scale,
        s.params.kd_scale,
        s.ticks,
        s.ticks as f64 * s.params.dt
    );
    if !quiet {
        println!("seed  cycles/m  forward_m  m/cycle  peg_force_N  contact_frac  mean|tau|  theta*tau  tau_app_A");
    }
    let mut cpm = Vec::new();
    let mut fwd = Vec::new();
    let mut tt = Vec::new();
    let mut at = Vec::new();
    let mut ta = Vec::new();
    for seed in first..first + seeds {
        let r = run(&s, seed);
        if !quiet {
            println!(
                "{seed:4}  {:8.3}  {:+9.3}  {:7.3}  {:11.3}  {:12.2}  {:9.3}  {:9.3}  {:9.3}",
                r.cycles_per_metre,
                r.forward,
                1.0 / r.cycles_per_metre,
                r.mean_peg_force,
                r.contact_ticks,
                r.mean_abs_tau,
                r.mean_theta_tau,
                r.mean_tau_app_amp
            );
        }
        cpm.push(r.cycles_per_metre);
        fwd.push(r.forward);
        tt.push(r.mean_theta_tau);
        at.push(r.mean_abs_tau);
        ta.push(r.mean_tau_app_amp);
    }
    let (m, v) = mean_var(&cpm);
    let (fm, _) = mean_var(&fwd);
    let lo = cpm.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = cpm.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    println!(
        "mean |tau| {:.3} N m, theta*tau {:+.3} N m rad, tau_app_A {:.3} (robot logs: median |tau| 0.68-0.79, theta*tau +0.76..+1.03, tau_app_A 3.57-3.77)",
        mean_var(&at).0,
        mean_var(&tt).0,
        mean_var(&ta).0
    );
    println!(
        "cycles/m: mean {m:.3}, variance {v:.4} (sd {:.3}), min {lo:.3}, max {hi:.3}; mean forward {fm:+.3} m; real robot 2.75-3.73 (mean 3.22): {}",
        v.sqrt(),
        if (2.75..=3.73).contains(&m) { "IN RANGE" } else { "out of range" }
    );
}
