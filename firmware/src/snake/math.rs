//! Stateless pieces of the windowed serpenoid (SPEC A3, A6): stable logistic blends, the
//! blended amplitude and spatial phase along the body, joint angles and the shape Jacobian.

use super::{Shape, Windows, BLEND_K, MODULES, WINDOWS};
use core::f32::consts::FRAC_PI_2;

/// Logistic sigmoid σ(x) = 1 / (1 + e^-x), evaluated without overflow for any x.
///
/// Python's `1/(1+exp(-x))` overflows for x < -709 (f64); this form never does and equals
/// it wherever Python is finite (SPEC A3 "Numerics").
pub fn sigmoid(x: f32) -> f32 {
    if x >= 0.0 {
        1.0 / (1.0 + libm::expf(-x))
    } else {
        let e = libm::expf(x);
        e / (1.0 + e)
    }
}

/// Softplus ζ(x) = ln(1 + e^x), evaluated as max(x, 0) + ln(1 + e^-|x|) (never overflows).
pub fn softplus(x: f32) -> f32 {
    x.max(0.0) + libm::log1pf(libm::expf(-libm::fabsf(x)))
}

/// Window gate g(u) = σ(k(u − lo)) − σ(k(u − hi)): ≈1 inside [lo, hi], ≈0 outside.
pub fn gate(u: f32, lo: f32, hi: f32) -> f32 {
    sigmoid(BLEND_K * (u - lo)) - sigmoid(BLEND_K * (u - hi))
}

/// Smoothed overlap length I(u) = (1/k)[ζ(k(u − l)) − ζ(k(u − r))] of [l, r] with (−∞, u].
///
/// Written as the exact identity ζ(x) = max(x, 0) + ln(1 + e^-|x|) so the large linear
/// parts cancel analytically instead of in f32 (k·u reaches 400, where one f32 ulp is 3e-5).
pub fn overlap(u: f32, l: f32, r: f32) -> f32 {
    let lin = (u - l).max(0.0) - (u - r).max(0.0);
    let tail_l = libm::log1pf(libm::expf(-BLEND_K * libm::fabsf(u - l)));
    let tail_r = libm::log1pf(libm::expf(-BLEND_K * libm::fabsf(u - r)));
    lin + (tail_l - tail_r) / BLEND_K
}

/// Normalised body coordinate of module `m` (1-based, unified order): u = m / 16.
pub fn module_u(m: usize) -> f32 {
    m as f32 / MODULES as f32
}

/// Blended amplitude A(u) and integrated spatial phase Φ(u) at body coordinate `u` (SPEC A3).
pub fn curve(shape: &Shape, win: &Windows, u: f32) -> (f32, f32) {
    let mut amp = 0.0;
    let mut phase = 0.0;
    for j in 0..WINDOWS {
        let (a, s) = (shape.amplitude.get(j), shape.spatial_freq.get(j));
        let (al, ar) = (win.amp_left.get(j), win.amp_right.get(j));
        let (l, r) = (win.spf_left.get(j), win.spf_right.get(j));
        if let (Some(&a), Some(&s), Some(&al), Some(&ar), Some(&l), Some(&r)) = (a, s, al, ar, l, r)
        {
            amp += a * gate(u, al, ar);
            phase += s * overlap(u, l, r);
        }
    }
    (amp, phase)
}

/// Joint angles θ₁..θ₁₆ (unified order, rad) of the blended serpenoid (SPEC A3).
///
/// Odd modules bend, θ = clip(−A cos(Φ − φ), ±π/2); even modules are 0; module 16 is held
/// at −π/2.
pub fn angles(shape: &Shape, win: &Windows, phi: f32) -> [f32; MODULES] {
    let mut theta = [0.0; MODULES];
    for (i, t) in theta.iter_mut().enumerate() {
        let m = i + 1;
        *t = if m == MODULES {
            -FRAC_PI_2
        } else if m % 2 == 1 {
            let (a, p) = curve(shape, win, module_u(m));
            (-a * libm::cosf(p - phi)).clamp(-FRAC_PI_2, FRAC_PI_2)
        } else {
            0.0
        };
    }
    theta
}

/// Which shape Jacobian to build (SPEC A6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum JacobianMode {
    /// The authors' code, bug-compatible: the spatial-frequency loop starts at window 1, so
    /// column 6 (window 0's spatial-frequency force) is always 0. Needed to run the paper's
    /// actor and to replay the robot logs.
    #[default]
    Code,
    /// The code's formula with the loop starting at window 0 (SPEC A6 "Rec": for new training).
    AllWindows,
    /// The exact partial derivative at fixed windows, in the code's sign convention:
    /// J = −∂θ/∂(A, s), so the amplitude columns equal the code's and
    /// J[m, 6+j] = −A(u) sin(Φ − φ) I_j(u) with the overlap length I_j (downstream modules
    /// included); rows whose angle is clipped are 0. This is what finite differences check.
    Exact,
}

/// The 16×12 shape Jacobian (rows: modules 1..16; columns 0..5 amplitude windows, 6..11
/// spatial-frequency windows), SPEC A6. The projection is τ_app = τ_D − Jᵀ τ_ext.
pub fn jacobian(
    shape: &Shape,
    win: &Windows,
    phi: f32,
    mode: JacobianMode,
) -> [[f32; 12]; MODULES] {
    let mut jac = [[0.0; 12]; MODULES];
    let first_spf = if mode == JacobianMode::Code { 1 } else { 0 };
    for (i, row) in jac.iter_mut().enumerate() {
        let m = i + 1;
        if m % 2 == 0 {
            continue;
        }
        let u = module_u(m);
        let (a, p) = curve(shape, win, u);
        let (s, c) = (libm::sinf(p - phi), libm::cosf(p - phi));
        if mode == JacobianMode::Exact && libm::fabsf(a * c) > FRAC_PI_2 {
            continue;
        }
        let (amp_cols, spf_cols) = row.split_at_mut(WINDOWS);
        for (col, (&al, &ar)) in amp_cols
            .iter_mut()
            .zip(win.amp_left.iter().zip(win.amp_right.iter()))
        {
            *col = gate(u, al, ar) * c;
        }
        for (j, (col, (&l, &r))) in spf_cols
            .iter_mut()
            .zip(win.spf_left.iter().zip(win.spf_right.iter()))
            .enumerate()
        {
            if j < first_spf {
                continue;
            }
            let weight = if mode == JacobianMode::Exact {
                overlap(u, l, r)
            } else {
                gate(u, l, r)
            };
            *col = -weight * a * s;
        }
    }
    jac
}

/// Projection τ_app = τ_D − Jᵀ τ_ext (SPEC A6): amplitude forces 0..5, spatial 6..11.
pub fn project(
    jac: &[[f32; 12]; MODULES],
    tau_d: &[f32; 12],
    tau_ext: &[f32; MODULES],
) -> [f32; 12] {
    let mut out = *tau_d;
    for (row, &t) in jac.iter().zip(tau_ext.iter()) {
        for (o, &jv) in out.iter_mut().zip(row.iter()) {
            *o -= jv * t;
        }
    }
    out
}
