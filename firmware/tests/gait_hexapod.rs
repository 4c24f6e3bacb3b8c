//! Hexapod gait against the authors' reference vectors (SPEC B2–B7) and its equations.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]

mod gait_common;

use gait_common::{MaxErr, Table};
use ganglion_firmware::hexapod::cpg::{AuthorsCpg, CpgForm, CpgState, Integrator};
use ganglion_firmware::hexapod::estimator::{quat_to_matrix, HeightEstimator};
use ganglion_firmware::hexapod::joints::{self, Q2Limit};
use ganglion_firmware::hexapod::{
    train, HexapodGait, HexapodOptions, AUTHORS_DT, CONTROL_DT, S2_OFF,
};
use ganglion_protocol::robot::HexapodDescription;

const ALL: [bool; 6] = [true; 6];

fn state(r: &gait_common::Row, sfx: &str) -> CpgState {
    CpgState {
        x: r.arr(&format!("x_{sfx}_"), 1),
        y: r.arr(&format!("y_{sfx}_"), 1),
        theta2: r.arr(&format!("theta2_{sfx}_"), 1),
    }
}

#[test]
fn cpg_one_step_vectors() {
    let t = Table::reference("hexapod_cpg.csv");
    let form = CpgForm::Authors(AuthorsCpg::CODE);
    let reach = joints::r0s(joints::R_NOMINAL, S2_OFF);
    let (mut xy, mut q) = (MaxErr::default(), MaxErr::default());
    for r in t.iter() {
        let s = state(&r, "in");
        let u: [f32; 6] = r.arr("dTheta2_", 1);
        let out = form.step(
            &s,
            &u,
            r.u("walking") == 1,
            &ALL,
            AUTHORS_DT,
            Integrator::Euler,
        );
        let want = state(&r, "out");
        xy.add_all(&out.x, &want.x);
        xy.add_all(&out.y, &want.y);
        xy.add_all(&out.theta2, &want.theta2);
        let qa = joints::joint_angles(&out, r.f32("direction"), &reach, Q2Limit::Authors, &ALL);
        let wq: Vec<f32> = (1..=6)
            .flat_map(|l| (1..=3).map(move |j| (l, j)))
            .map(|(l, j)| r.f32(&format!("q_leg{l}_j{j}")))
            .collect();
        q.add_all(&qa, &wq);
    }
    println!("{} rows", t.len());
    xy.check("CPG x, y, theta2 (one step)", 1e-4);
    q.check("CPG joint angles", 2e-4);
}

#[test]
fn superellipse_n2_agrees_with_authors_form() {
    let authors = CpgForm::Authors(AuthorsCpg::CODE);
    let paper = CpgForm::Superellipse(AuthorsCpg::CODE.to_superellipse());
    let mut rng = train::SplitMix64::new(7);
    let mut worst = 0.0f32;
    for _ in 0..500 {
        let s = CpgState {
            x: core::array::from_fn(|_| rng.uniform_f32(-1.0, 1.0)),
            y: core::array::from_fn(|_| rng.uniform_f32(-1.5, 1.5)),
            theta2: core::array::from_fn(|_| rng.uniform_f32(-0.5, 0.5)),
        };
        let u: [f32; 6] = core::array::from_fn(|_| rng.uniform_f32(-1.0, 1.0));
        let (da, dp) = (
            authors.derivatives(&s, &u, true, &ALL),
            paper.derivatives(&s, &u, true, &ALL),
        );
        for i in 0..6 {
            let scale = da.x[i].abs().max(da.y[i].abs()).max(1.0);
            worst = worst
                .max((da.x[i] - dp.x[i]).abs() / scale)
                .max((da.y[i] - dp.y[i]).abs() / scale);
            assert_eq!(da.theta2[i], dp.theta2[i]);
        }
    }
    println!("superellipse n=2 vs authors: max relative derivative difference {worst:.3e}");
    assert!(worst < 1e-5);
}

/// Run a CPG from `s` and return (period s, phase pattern) measured on leg 0's upward zero
/// crossings of x after a settling time.
fn limit_cycle(s: CpgState, dt: f32, integ: Integrator) -> (f32, CpgState, Vec<CpgState>) {
    let form = CpgForm::Authors(AuthorsCpg::CODE);
    let mut s = s;
    let settle = (40.0 / dt) as usize;
    for _ in 0..settle {
        s = form.step(&s, &[0.0; 6], true, &ALL, dt, integ);
    }
    let mut crossings = Vec::new();
    let mut samples = Vec::new();
    let mut prev = s;
    for k in 0..(20.0 / dt) as usize {
        let n = form.step(&prev, &[0.0; 6], true, &ALL, dt, integ);
        if prev.x[0] < 0.0 && n.x[0] >= 0.0 {
            let frac = -prev.x[0] / (n.x[0] - prev.x[0]);
            crossings.push((k as f32 + frac) * dt);
        }
        samples.push(n);
        prev = n;
    }
    let periods: Vec<f32> = crossings.windows(2).map(|w| w[1] - w[0]).collect();
    let mean = periods.iter().sum::<f32>() / periods.len() as f32;
    for p in &periods {
        assert!((p - mean).abs() < 0.01 * mean, "periodic: {periods:?}");
    }
    (mean, prev, samples)
}

#[test]
fn cpg_reaches_tripod_limit_cycle_from_random_starts() {
    let mut rng = train::SplitMix64::new(42);
    let mut periods = Vec::new();
    for trial in 0..6 {
        let s0 = CpgState {
            x: core::array::from_fn(|_| rng.uniform_f32(-1.0, 1.0)),
            y: core::array::from_fn(|_| rng.uniform_f32(-1.0, 1.0)),
            theta2: [0.0; 6],
        };
        for (dt, integ) in [
            (CONTROL_DT, Integrator::Euler),
            (CONTROL_DT, Integrator::Rk4),
            (AUTHORS_DT, Integrator::Euler),
        ] {
            let (period, _, samples) = limit_cycle(s0, dt, integ);
            periods.push(period);
            // Phase pattern of K: legs of one tripod in phase, the tripods in anti-phase.
            let corr = |i: usize, j: usize| {
                let (mut sij, mut sii, mut sjj) = (0.0f64, 0.0f64, 0.0f64);
                for s in &samples {
                    sij += (s.x[i] * s.x[j]) as f64;
                    sii += (s.x[i] * s.x[i]) as f64;
                    sjj += (s.x[j] * s.x[j]) as f64;
                }
                sij / (sii * sjj).sqrt()
            };
            let amp_x = samples.iter().map(|s| s.x[0].abs()).fold(0.0, f32::max);
            let amp_y = samples.iter().map(|s| s.y[0].abs()).fold(0.0, f32::max);
            for (i, j) in [(0, 3), (0, 4), (1, 2), (1, 5)] {
                assert!(
                    corr(i, j) > 0.99,
                    "trial {trial} {integ:?} dt {dt}: legs {i},{j} in phase: {}",
                    corr(i, j)
                );
            }
            for (i, j) in [(0, 1), (0, 2), (3, 5), (4, 1)] {
                assert!(
                    corr(i, j) < -0.99,
                    "trial {trial} {integ:?} dt {dt}: legs {i},{j} anti-phase: {}",
                    corr(i, j)
                );
            }
            if trial == 0 {
                println!("{integ:?} dt {dt}: period {period:.4} s, |x| {amp_x:.3}, |y| {amp_y:.3}");
            }
            assert!(
                amp_x > 0.1 && amp_x < 0.2 && amp_y > 0.8 && amp_y < 1.1,
                "{amp_x} {amp_y}"
            );
        }
    }
    // Expected period: the converged ODE's (RK4 at dt = 5 ms). The linearised rotation
    // 2ω√(ab) = 2.425 rad/s gives 2π/2.425 = 2.59 s; the nonlinear cycle is ~10 % slower.
    let (expected, _, _) = limit_cycle(CpgState::WALK_START, 0.005, Integrator::Rk4);
    let c = AuthorsCpg::CODE;
    let linear = 2.0 * std::f32::consts::PI / (2.0 * c.omega * (c.a * c.b).sqrt());
    let (lo, hi) = periods
        .iter()
        .fold((f32::MAX, 0.0f32), |(l, h), &p| (l.min(p), h.max(p)));
    println!(
        "periods {lo:.4}..{hi:.4} s; converged ODE {expected:.4} s; linear estimate {linear:.4} s"
    );
    // Euler at 0.02 s is within 2 %, at the authors' 0.04 s within 4 %, of the converged period.
    assert!((lo - expected).abs() < 0.04 * expected && (hi - expected).abs() < 0.04 * expected);
    assert!((expected - linear).abs() < 0.15 * linear);
}

#[test]
fn ik_vectors_and_foot_where_asked() {
    let t = Table::reference("hexapod_ik.csv");
    let desc = HexapodDescription::PAPER;
    let (mut q3e, mut arg, mut reach_err) =
        (MaxErr::default(), MaxErr::default(), MaxErr::default());
    for r in t.iter() {
        let l = r.u("leg") - 1;
        let r0s = joints::r0s(r.f32("r"), r.f32("s2Off"))[l];
        arg.add(r0s, r.f("r0s"));
        let (q1, q2) = (r.f32("q1"), r.f32("q2"));
        arg.add(joints::ik_argument(q1, q2, r0s), r.f("sin_arg_unclipped"));
        let q3 = joints::ik_q3(q1, q2, r0s);
        q3e.add(q3, r.f("q3"));
        if r.u("clipped") == 0 {
            // The foot's lateral reach (away from the shoulder, along the body's x) is r0s.
            let f = desc.foot_position(l, [q1, q2, q3]);
            let lateral = (f[0] - desc.shoulders[l][0]) * desc.side(l);
            reach_err.add(lateral, r0s as f64);
        }
    }
    arg.check("IK r0s and asin argument", 1e-5);
    q3e.check("IK q3", 2e-4);
    reach_err.check("FK(IK) lateral reach vs r0s (m)", 1e-5);
}

#[test]
fn height_estimator_vectors() {
    let t = Table::reference("hexapod_height.csv");
    let desc = HexapodDescription::PAPER;
    let mut est = HeightEstimator::new(0.18);
    let mut seq = usize::MAX;
    let (mut z, mut ve) = (MaxErr::default(), MaxErr::default());
    for row in t.iter() {
        if row.u("seq") != seq {
            seq = row.u("seq");
            est = HeightEstimator::new(0.18);
        }
        assert_eq!(est.next_index(), row.u("hist_index_written"));
        let rm: [f32; 9] = core::array::from_fn(|i| row.f32(&format!("R{}{}", i / 3, i % 3)));
        let r = [
            [rm[0], rm[1], rm[2]],
            [rm[3], rm[4], rm[5]],
            [rm[6], rm[7], rm[8]],
        ];
        let feet: [[f32; 3]; 6] = core::array::from_fn(|l| {
            let p = l + 1;
            [
                row.f32(&format!("foot{p}_x")),
                row.f32(&format!("foot{p}_y")),
                row.f32(&format!("foot{p}_z")),
            ]
        });
        let e = est.update(&r, &feet, &desc.shoulders, &ALL);
        assert_eq!(est.next_index(), row.u("hist_index_next"));
        z.add(e.z_dist, row.f("zDist"));
        z.add(e.median, row.f("zHistory_median"));
        z.add(e.z_err, row.f("zErr"));
        z.add(e.normal[2].abs(), row.f("n_z").abs());
        for l in 0..6 {
            ve.add(e.shoulder_z[l], row.f(&format!("shoulderZ_{}", l + 1)));
            ve.add(e.ve[l], row.f(&format!("VE_{}", l + 1)));
            assert_eq!(
                e.on_ground[l],
                row.u(&format!("on_ground_{}", l + 1)) == 1,
                "seq {seq} k {} leg {}",
                row.s("k"),
                l + 1
            );
        }
    }
    z.check("height: zDist, median, zErr, |n_z|", 1e-5);
    ve.check("height: shoulder z and VE", 1e-5);
}

/// Joint angles that put every foot at body-frame height `-h` (on flat ground in the body
/// frame), found with the IK of the controller at a standing q2 and a bisection on q2.
fn stance_for_height(h: f32) -> [f32; 18] {
    let desc = HexapodDescription::PAPER;
    let reach = joints::r0s(joints::R_NOMINAL, S2_OFF);
    let mut q = [0.0f32; 18];
    for l in 0..6 {
        let q1 = 0.0;
        let (mut lo, mut hi) = (-1.2f32, 1.2f32);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            let z = desc.foot_position(l, [q1, mid, joints::ik_q3(q1, mid, reach[l])])[2];
            // Raising q2 lifts the knee and the foot (z grows).
            if z > -h {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        let q2 = 0.5 * (lo + hi);
        q[3 * l..3 * l + 3].copy_from_slice(&[q1, q2, joints::ik_q3(q1, q2, reach[l])]);
    }
    q
}

/// Rotate body-frame feet on the ground plane: with body rotation R, a foot on level ground
/// at world height −h below the body origin stays at R^T(world); we emulate it by giving the
/// estimator feet expressed in the body frame of a tilted body over flat ground.
fn tilted_feet(feet: [[f32; 3]; 6], r: [[f32; 3]; 3], h: f32) -> [[f32; 3]; 6] {
    // Project each foot (x, y) of the level pose to world, drop it to z = −h, back to body.
    feet.map(|f| {
        let w = [f[0], f[1], -h];
        // body = R^T w
        [
            r[0][0] * w[0] + r[1][0] * w[1] + r[2][0] * w[2],
            r[0][1] * w[0] + r[1][1] * w[1] + r[2][1] * w[2],
            r[0][2] * w[0] + r[1][2] * w[1] + r[2][2] * w[2],
        ]
    })
}

#[test]
fn vertical_error_zero_when_level_and_signed_under_errors() {
    let desc = HexapodDescription::PAPER;
    let h_star = 0.18;
    let q = stance_for_height(h_star);
    let feet: [[f32; 3]; 6] =
        core::array::from_fn(|l| desc.foot_position(l, [q[3 * l], q[3 * l + 1], q[3 * l + 2]]));
    for f in &feet {
        assert!((f[2] + h_star).abs() < 1e-5);
    }
    let run = |r: [[f32; 3]; 3], feet: [[f32; 3]; 6]| {
        let mut e = HeightEstimator::new(h_star);
        let mut last = None;
        for _ in 0..10 {
            last = Some(e.update(&r, &feet, &desc.shoulders, &ALL));
        }
        last.unwrap().ve
    };
    // Level at the desired height, through the whole gait API too.
    let mut g = HexapodGait::new(HexapodOptions::training(desc));
    let mut ve = [1.0; 6];
    for _ in 0..10 {
        g.observe(&q, &[0.0; 18], [1.0, 0.0, 0.0, 0.0]);
        ve = g.vertical_errors();
    }
    println!("level VE: {ve:?}");
    assert!(ve.iter().all(|v| v.abs() < 1e-5));
    assert!(g.contacts().iter().all(|&c| c));
    // Too high by 2 cm: every VE is +0.02.
    let high = run(
        quat_to_matrix([1.0, 0.0, 0.0, 0.0]),
        feet.map(|f| [f[0], f[1], f[2] - 0.02]),
    );
    assert!(high.iter().all(|v| (v - 0.02).abs() < 1e-5), "{high:?}");
    let low = run(
        quat_to_matrix([1.0, 0.0, 0.0, 0.0]),
        feet.map(|f| [f[0], f[1], f[2] + 0.03]),
    );
    assert!(low.iter().all(|v| (v + 0.03).abs() < 1e-5), "{low:?}");
    // Nose up (pitch about +x, front legs 1, 2 at y > 0 rise): front VE > 0, rear < 0, middle ≈ 0.
    let a = 0.1f32;
    let pitch = quat_to_matrix([(a / 2.0).cos(), (a / 2.0).sin(), 0.0, 0.0]);
    let v = run(pitch, tilted_feet(feet, pitch, h_star));
    println!("pitch VE: {v:?}");
    assert!(
        v[0] > 0.005 && v[1] > 0.005 && v[4] < -0.005 && v[5] < -0.005,
        "{v:?}"
    );
    assert!((v[0] - 0.097 * a.sin()).abs() < 2e-3);
    // Roll about +y (the right side x > 0 goes down for a positive rotation): right VE < 0.
    let roll = quat_to_matrix([(a / 2.0).cos(), 0.0, (a / 2.0).sin(), 0.0]);
    let v = run(roll, tilted_feet(feet, roll, h_star));
    println!("roll VE: {v:?}");
    for l in 0..6 {
        let want = -0.135 * a.sin() * desc.side(l);
        assert!(
            (v[l] - want).abs() < 3e-3 && v[l].signum() == want.signum(),
            "{v:?}"
        );
    }
}

#[test]
fn reward_labels_and_done_vectors() {
    let t = Table::reference("hexapod_reward.csv");
    let mut eps: Vec<usize> = t.iter().map(|r| r.u("episode")).collect();
    eps.dedup();
    let (mut f_err, mut r_err) = (MaxErr::default(), MaxErr::default());
    for ep in eps {
        let rows: Vec<_> = t.iter().filter(|r| r.u("episode") == ep).collect();
        let n = rows[0].u("n_steps");
        assert_eq!(rows.len(), n);
        let mut z: Vec<f32> = rows.iter().map(|r| train::z_err(r.f32("VE"))).collect();
        for (i, r) in rows.iter().enumerate() {
            f_err.add(z[i], r.f("Zerr"));
            assert_eq!(
                train::too_high_label(r.f32("VE")) as f64,
                r.f("too_high_label")
            );
            assert_eq!(
                train::on_ground_label(r.f32("f_z")) as f64,
                r.f("on_ground_label")
            );
            assert_eq!(
                train::leg_done(z[i], train::MIN_STEPS_BEFORE_DONE),
                r.u("done_flag") == 1
            );
        }
        z.push(rows[0].f32("Zerr_bootstrap"));
        let g: Vec<f32> = rows.iter().map(|r| r.f32("on_ground_label")).collect();
        let mut rew = vec![0.0; n];
        train::rewards(&z, &g, train::TRAIN_DT, false, &mut rew);
        for (i, r) in rows.iter().enumerate() {
            f_err.add(train::filtered(&z, i, false), r.f("Zerr_filtered_i"));
            f_err.add(train::filtered(&z, i + 1, false), r.f("Zerr_filtered_next"));
            r_err.add(rew[i], r.f("reward"));
        }
        // The bootstrap value never matters with the authors' filter.
        let mut z2 = z.clone();
        *z2.last_mut().unwrap() += 100.0;
        let mut rew2 = vec![0.0; n];
        train::rewards(&z2, &g, train::TRAIN_DT, false, &mut rew2);
        assert_eq!(rew, rew2);
        train::rewards(&z2, &g, train::TRAIN_DT, true, &mut rew2);
        assert_ne!(rew[n - 1], rew2[n - 1]);
    }
    f_err.check("Zerr and its moving mean", 1e-5);
    r_err.check("reward", 2e-3);
    assert!(train::episode_done(&[true; 6], &ALL, 20));
    assert!(!train::episode_done(
        &[true, true, false, true, true, true],
        &ALL,
        20
    ));
    assert!(train::episode_done(
        &[true, true, false, false, true, true],
        &HexapodDescription::four_legged().legs_present,
        20
    ));
    assert!(train::episode_done(&[false; 6], &ALL, 256));
}

#[test]
fn initial_pose_properties() {
    let t = Table::reference("hexapod_initial_pose.csv");
    let check = |q: &[f32; 18]| {
        let pi = std::f32::consts::PI;
        for l in 0..6 {
            let q1 = q[3 * l];
            let (lo, hi) = match l {
                2 | 3 => (-pi / 4.0, pi / 4.0),
                0 | 5 => (-5.0 * pi / 12.0, -pi / 4.0),
                _ => (pi / 4.0, 5.0 * pi / 12.0),
            };
            assert!(q1 >= lo - 1e-6 && q1 <= hi + 1e-6, "leg {l} q1 {q1}");
            assert!(q[3 * l + 1].abs() <= pi / 3.0 + 1e-6);
            assert!(q[3 * l + 2] <= 0.0);
        }
        for tri in HexapodDescription::TRIPODS {
            let s: Vec<bool> = tri.iter().map(|&l| q[3 * l + 1] >= 0.0).collect();
            assert!(
                s.iter().all(|&v| v == s[0]),
                "shared q2 sign in a tripod: {q:?}"
            );
        }
    };
    let mut map_err = MaxErr::default();
    for r in t.iter() {
        let q: [f32; 18] =
            core::array::from_fn(|i| r.f32(&format!("q_leg{}_j{}", i / 3 + 1, i % 3 + 1)));
        check(&q);
        let s = train::pose_to_cpg(&q);
        map_err.add_all(&s.x, &r.arr::<6>("x0_", 1));
        map_err.add_all(&s.theta2, &r.arr::<6>("theta2_0_", 1));
        map_err.add_all(&s.y, &r.arr::<6>("y0_", 1));
        // q3 follows from the IK of q1, q2.
        let reach = joints::r0s(joints::R_NOMINAL, S2_OFF);
        for l in 0..6 {
            map_err.add(
                joints::ik_q3(q[3 * l], q[3 * l + 1], reach[l]),
                r.f(&format!("q_leg{}_j3", l + 1)),
            );
        }
    }
    map_err.check("initial pose mapping and q3", 1e-5);
    // Our sampler: same properties, deterministic by seed, mostly both tripods up.
    let mut rng = train::SplitMix64::new(1000);
    let mut both_up = 0;
    for _ in 0..2000 {
        let p = train::random_initial_pose(&mut rng);
        check(&p.q);
        both_up += usize::from(p.q[1] > 0.0 && p.q[4] > 0.0);
    }
    let frac = both_up as f32 / 2000.0;
    println!(
        "sampler: {:.1}% of accepted poses have both tripods at q2 > 0",
        100.0 * frac
    );
    assert!(frac > 0.8 && frac < 0.97);
    let a = train::random_initial_pose(&mut train::SplitMix64::new(5));
    let b = train::random_initial_pose(&mut train::SplitMix64::new(5));
    assert_eq!(a, b);
}

#[test]
fn gait_tick_four_legs_and_options() {
    // 4 legs: absent legs get zero commands/observations, the rest walks as before.
    let opts = HexapodOptions {
        walking: true,
        ..HexapodOptions::deployment(HexapodDescription::four_legged())
    };
    let mut g = HexapodGait::new(opts);
    let q0 = stance_for_height(0.16);
    let mut q = q0;
    for _ in 0..200 {
        let cmd = g.tick(&q, &[0.5; 18], [1.0, 0.0, 0.0, 0.0], &[2; 6]);
        assert!(cmd[6..12].iter().all(|&v| v == 0.0));
        assert!(cmd.iter().all(|v| v.is_finite()));
        q = cmd;
    }
    let obs = g.observations();
    assert!(obs[2].iter().chain(obs[3].iter()).all(|&v| v == 0.0));
    assert!(obs[0].iter().all(|v| v.is_finite()) && (obs[0][4] - 0.1).abs() < 1e-6);
    // Standing with +1 saturates θ2 and, as the authors, q2 grows without bound; ClipQ2 holds it.
    for (limit, bounded) in [
        (Q2Limit::Authors, false),
        (Q2Limit::ClipQ2, true),
        (Q2Limit::ClipY, true),
    ] {
        let mut g = HexapodGait::new(HexapodOptions {
            dt: AUTHORS_DT,
            q2_limit: limit,
            ..HexapodOptions::training(HexapodDescription::PAPER)
        });
        let mut cmd = [0.0; 18];
        for _ in 0..260 {
            cmd = g.step(&[2; 6]);
        }
        println!("{limit:?}: q2 after 260 steps {:.3}", cmd[1]);
        assert_eq!(cmd[1] <= std::f32::consts::FRAC_PI_2 + 1e-6, bounded);
    }
    // Row-major torque index reproduces the authors' bug.
    let mut tau = [0.0f32; 18];
    for (i, t) in tau.iter_mut().enumerate() {
        *t = i as f32;
    }
    let mut g = HexapodGait::new(HexapodOptions {
        torque_index: ganglion_firmware::hexapod::TorqueIndex::RowMajor,
        ..HexapodOptions::training(HexapodDescription::PAPER)
    });
    let o = g.observe(&q0, &tau, [1.0, 0.0, 0.0, 0.0]);
    assert_eq!(o[1][4..7], [0.2 * 1.0, 0.2 * 7.0, 0.2 * 13.0]);
    let mut g = HexapodGait::new(HexapodOptions::training(HexapodDescription::PAPER));
    let o = g.observe(&q0, &tau, [1.0, 0.0, 0.0, 0.0]);
    assert_eq!(o[1][4..7], [0.2 * 3.0, 0.2 * 4.0, 0.2 * 5.0]);
}
