//! The realism model of the simulated hexapod (`ganglion_hil_sim::realism`), one mechanism at
//! a time: each test turns on one part and compares against the exact world of the same seed,
//! whose physics it must not change (only pushes and randomised bodies move the robot).
//! Run with `--nocapture` for the figures.

use ganglion_hil_sim::hexapod::*;
use ganglion_hil_sim::realism::{HexapodRealism, Randomization, SensorNoise};
use ganglion_protocol::robot::HexapodDescription;

const KP: f32 = HexapodDescription::MODULE_KP;
const KD: f32 = HexapodDescription::MODULE_KD;

/// The robot standing on flat ground, holding its pose, with `realism`.
fn standing(realism: HexapodRealism, seed: u64) -> HexapodWorld {
    let params = HexapodParams {
        realism,
        ..HexapodParams::default()
    };
    let q = params.desc.standing_pose();
    let mut w = HexapodWorld::new(params, q, 0.3, 0.0, seed);
    w.drop_to(0.0);
    w.hold(&q, KP, KD);
    w
}

/// What the controller reads at one tick: the 18 joints and the IMU.
type Reading = ([HexJointSense; 18], ([f32; 4], [f32; 3]));

fn read(w: &HexapodWorld) -> Reading {
    (*w.joints(), w.imu())
}

/// `ticks` readings of a world (stepped by `step`, which may change its commands).
fn readings(
    mut w: HexapodWorld,
    ticks: usize,
    mut step: impl FnMut(usize, &mut HexapodWorld),
) -> Vec<Reading> {
    (0..ticks)
        .map(|t| {
            step(t, &mut w);
            w.step();
            read(&w)
        })
        .collect()
}

/// Only the named part of realism on.
fn only(f: impl FnOnce(&mut HexapodRealism)) -> HexapodRealism {
    let mut r = HexapodRealism::CLEAN;
    f(&mut r);
    r
}

/// Standard deviation (about 0) of a set of errors.
fn rms(e: &[f32]) -> f32 {
    (e.iter().map(|x| x * x).sum::<f32>() / e.len() as f32).sqrt()
}

#[test]
fn sensing_latency_delays_every_reading_by_whole_ticks() {
    for lag in [1usize, 3] {
        let clean = readings(standing(HexapodRealism::CLEAN, 7), 80, |_, _| {});
        let late = readings(
            standing(only(|r| r.sense_latency = lag as u32), 7),
            80,
            |_, _| {},
        );
        for t in lag..80 {
            assert_eq!(late[t], clean[t - lag], "latency {lag}: tick {t}");
        }
        // The robot is moving (settling) early on, so the comparison means something.
        assert_ne!(clean[lag], clean[0]);
    }
}

#[test]
fn actuation_latency_applies_commands_whole_ticks_late() {
    let lag = 3;
    let desc = HexapodDescription::PAPER;
    let mut crouch = desc.standing_pose();
    for leg in crouch.iter_mut() {
        leg[1] += 0.2;
    }
    // The exact world gets the new pose `lag` ticks after the late one does.
    let change = |at: usize| {
        move |t: usize, w: &mut HexapodWorld| {
            if t == at {
                w.hold(&crouch, KP, KD);
            }
        }
    };
    let clean = readings(standing(HexapodRealism::CLEAN, 3), 60, change(20 + lag));
    let late = readings(
        standing(only(|r| r.act_latency = lag as u32), 3),
        60,
        change(20),
    );
    assert_eq!(late, clean, "commands applied {lag} ticks late");
    assert_ne!(clean[59].0, clean[20].0, "the crouch moved the joints");
}

#[test]
fn sensor_noise_has_the_configured_spread_and_leaves_the_physics_alone() {
    let n = SensorNoise::REALISTIC;
    let ticks = 300;
    let clean = readings(standing(HexapodRealism::CLEAN, 11), ticks, |_, _| {});
    let noisy = readings(standing(only(|r| r.noise = n), 11), ticks, |_, _| {});
    let (mut ep, mut ev, mut et, mut ea) = (vec![], vec![], vec![], vec![]);
    for (c, m) in clean.iter().zip(&noisy) {
        for (a, b) in c.0.iter().zip(&m.0) {
            ep.push(b.p - a.p);
            ev.push(b.v - a.v);
            et.push(b.t - a.t);
        }
        // Small-angle attitude error: 2 x the vector part of q_true⁻¹ q_sensed.
        let (a, b) = (c.1 .0, m.1 .0);
        let (aw, ax, ay, az) = (a[0], -a[1], -a[2], -a[3]);
        let (bw, bx, by, bz) = (b[0], b[1], b[2], b[3]);
        ea.push(2.0 * (aw * bx + ax * bw + ay * bz - az * by));
        ea.push(2.0 * (aw * by - ax * bz + ay * bw + az * bx));
        ea.push(2.0 * (aw * bz + ax * by - ay * bx + az * bw));
    }
    let measured = [
        ("joint angle", rms(&ep), n.joint_angle),
        ("joint rate", rms(&ev), n.joint_rate),
        ("torque", rms(&et), n.torque),
        ("IMU attitude", rms(&ea), n.imu_angle),
    ];
    for (what, got, want) in measured {
        println!("{what}: error sd {got:.5} (configured {want:.5})");
        assert!(
            (got / want - 1.0).abs() < 0.12,
            "{what}: sd {got} against {want}"
        );
    }
    // Noise is drawn per tick: consecutive errors are uncorrelated (not a fixed offset).
    let lag1: f32 = ep.windows(19).map(|w| w[0] * w[18]).sum::<f32>() / ep.len() as f32;
    assert!(lag1.abs() < 0.1 * rms(&ep).powi(2), "angle noise is white");
}

#[test]
fn quantisation_reads_what_a_reply_frame_carries() {
    let clean = readings(standing(HexapodRealism::CLEAN, 5), 100, |_, _| {});
    let quant = readings(standing(only(|r| r.quantize = true), 5), 100, |_, _| {});
    let l = HexapodDescription::PAPER.limits;
    // The MIT reply: 16-bit angle, 12-bit rate and torque over their symmetric ranges.
    let lsb = [
        2.0 * l.p_max / 65535.0,
        2.0 * l.v_max / 4095.0,
        2.0 * l.t_max / 4095.0,
    ];
    let mut worst = [0.0f32; 3];
    let mut changed = 0;
    for (c, q) in clean.iter().zip(&quant) {
        for (a, b) in c.0.iter().zip(&q.0) {
            let e = [(b.p - a.p).abs(), (b.v - a.v).abs(), (b.t - a.t).abs()];
            for k in 0..3 {
                worst[k] = worst[k].max(e[k] / lsb[k]);
            }
            changed += usize::from(e.iter().any(|&x| x > 0.0));
        }
        assert_eq!(c.1, q.1, "the IMU is not on the actuator codec");
    }
    println!(
        "worst quantisation error in LSBs: angle {:.3} rate {:.3} torque {:.3}; {changed} of {} joint readings changed",
        worst[0],
        worst[1],
        worst[2],
        clean.len() * 18
    );
    for w in worst {
        // Half an LSB, plus the f32 rounding of the codec's scale.
        assert!(w <= 0.5 + 1e-2, "within half an LSB (the codec rounds)");
    }
    assert!(changed > clean.len() * 18 / 2);
}

/// Randomisation with every per-world draw at its nominal value: only the pushes.
fn pushes_only(rate: f32) -> HexapodRealism {
    only(|r| {
        r.randomize = Some(Randomization {
            body_mass_frac: 0.0,
            com_offset: 0.0,
            friction: (0.8, 0.8),
            gain_frac: 0.0,
            torque_limit_frac: 0.0,
            torque_offset: 0.0,
            push_rate: rate,
            push_impulse: Randomization::REALISTIC.push_impulse,
        })
    })
}

#[test]
fn pushes_arrive_at_their_rate_horizontally_with_their_impulse() {
    let rate = 5.0;
    let seconds = 20.0;
    let mut w = standing(pushes_only(rate), 21);
    let desc = HexapodDescription::PAPER;
    let total_mass = desc.body_mass + 18.0 * desc.module_mass;
    let impulse = Randomization::REALISTIC.push_impulse;
    let ticks = (seconds / w.params().dt) as usize;
    let mut jumps = vec![];
    let mut v0 = w.body_velocity();
    for _ in 0..ticks {
        let before = w.pushes();
        w.step();
        let v = w.body_velocity();
        if w.pushes() > before {
            let dh = ((v[0] - v0[0]).powi(2) + (v[1] - v0[1]).powi(2)).sqrt();
            jumps.push((dh, (v[2] - v0[2]).abs()));
        }
        v0 = v;
    }
    // Without pushes (rate 0) the robot stands still: the largest one-tick change of its
    // horizontal velocity (the ticks after a push, when the legs spring it back, are not calm).
    let mut calm = standing(pushes_only(0.0), 21);
    let mut quiet_worst = 0.0f32;
    let mut v0 = calm.body_velocity();
    for _ in 0..ticks {
        calm.step();
        let v = calm.body_velocity();
        quiet_worst = quiet_worst.max(((v[0] - v0[0]).powi(2) + (v[1] - v0[1]).powi(2)).sqrt());
        v0 = v;
    }
    assert_eq!(calm.pushes(), 0);
    let n = w.pushes() as f32;
    let expected = rate * seconds;
    let mean_dv = jumps.iter().map(|j| j.0).sum::<f32>() / jumps.len().max(1) as f32;
    println!(
        "{n} pushes in {seconds} s (expected {expected} ± {:.0}); mean horizontal Δv {mean_dv:.3} m/s \
         (J/m_total {:.3}, J/m_body {:.3}); largest one-tick Δv standing without pushes {quiet_worst:.3}",
        expected.sqrt(),
        impulse / total_mass,
        impulse / desc.body_mass
    );
    assert!((n - expected).abs() < 4.0 * expected.sqrt(), "Poisson rate");
    // The legs hold the body, so it moves with between the whole robot's mass and its own.
    assert!(mean_dv > 0.5 * impulse / total_mass && mean_dv < 1.2 * impulse / desc.body_mass);
    assert!(quiet_worst < 0.2 * mean_dv, "the jumps are the pushes");
    let vertical = jumps.iter().map(|j| j.1).sum::<f32>() / jumps.len().max(1) as f32;
    assert!(vertical < 0.3 * mean_dv, "pushes are horizontal");

    // Pushes repeat by seed.
    let run = |seed| {
        let mut w = standing(pushes_only(rate), seed);
        for _ in 0..200 {
            w.step();
        }
        (w.pushes(), w.body_position().map(f32::to_bits))
    };
    assert_eq!(run(4), run(4));
    assert_ne!(run(4).1, run(5).1);
}

#[test]
fn randomised_bodies_differ_by_seed_and_repeat() {
    let r = only(|r| {
        r.randomize = Some(Randomization {
            push_rate: 0.0,
            ..Randomization::REALISTIC
        })
    });
    let settle = |realism, seed| {
        let mut w = standing(realism, seed);
        for _ in 0..150 {
            w.step();
        }
        let t: f32 = w.joints().iter().map(|j| j.t.abs()).sum();
        (t, w.body_position()[2])
    };
    let nominal = settle(HexapodRealism::CLEAN, 1);
    let draws: Vec<(f32, f32)> = (1..=6).map(|s| settle(r, s)).collect();
    println!(
        "nominal: sum |tau| {:.3} N m, height {:.4} m",
        nominal.0, nominal.1
    );
    for (s, d) in draws.iter().enumerate() {
        println!(
            "draw {}: sum |tau| {:.3} N m, height {:.4} m",
            s + 1,
            d.0,
            d.1
        );
    }
    assert_eq!(settle(r, 3), draws[2], "a draw repeats by seed");
    for (i, a) in draws.iter().enumerate() {
        assert_ne!(a.0, nominal.0);
        for b in &draws[i + 1..] {
            assert_ne!(a.0, b.0, "each seed draws its own robot");
        }
        // Mass ±10 %, offsets ±0.1 N m per module: the load stays within a loose band.
        assert!((a.0 / nominal.0 - 1.0).abs() < 0.5);
    }
}
