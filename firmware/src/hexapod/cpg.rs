//! The hexapod CPG (SPEC B2): the authors' form and the paper's superellipse form.

use super::{LEGS, S2_OFF};
use core::f32::consts::FRAC_PI_2;
use ganglion_protocol::robot::HexapodDescription;

/// CPG state per leg: oscillator (x, y) and the shoulder offset θ2 (the limit cycle's
/// centre in y; the agents' actions move it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CpgState {
    /// x per leg (drives joint 1).
    pub x: [f32; LEGS],
    /// y per leg (drives joint 2).
    pub y: [f32; LEGS],
    /// θ2 per leg, the offset c_y.
    pub theta2: [f32; LEGS],
}

impl CpgState {
    /// The authors' walking start: x = [1, −1, 1, −1, 1, −1], y = 1, θ2 = 0.
    pub const WALK_START: CpgState = CpgState {
        x: [1.0, -1.0, 1.0, -1.0, 1.0, -1.0],
        y: [1.0; LEGS],
        theta2: [0.0; LEGS],
    };
}

/// The coupling matrix K: +1 within a tripod, −1 across, 0 on the diagonal.
pub fn coupling_matrix() -> [[f32; LEGS]; LEGS] {
    let mut k = [[0.0; LEGS]; LEGS];
    let tripod = |l: usize| usize::from(!HexapodDescription::TRIPODS[0].contains(&l));
    for (i, row) in k.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            if i != j {
                *v = if tripod(i) == tripod(j) { 1.0 } else { -1.0 };
            }
        }
    }
    k
}

/// Which form of the oscillator is integrated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CpgForm {
    /// The authors' n = 2 form: H = b x² + a ỹ², limit cycle H = μ_i² (SPEC B2).
    Authors(AuthorsCpg),
    /// The paper's superellipse form (docs/ARCHITECTURE.md §3).
    Superellipse(SuperellipseCpg),
}

/// The authors' CPG constants (SPEC B2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AuthorsCpg {
    /// Coefficient of ỹ² in H.
    pub a: f32,
    /// Coefficient of x² in H.
    pub b: f32,
    /// Rotation gain ω.
    pub omega: f32,
    /// Radial gain γ.
    pub gamma: f32,
    /// Coupling divisor λ.
    pub lambda: f32,
    /// Limit-cycle size μ per leg.
    pub mu: [f32; LEGS],
}

impl AuthorsCpg {
    /// The code's `cpg0` constants.
    pub const CODE: AuthorsCpg = AuthorsCpg {
        a: 0.03,
        b: 1.0,
        omega: 7.0,
        gamma: 20.0,
        lambda: 6.0,
        mu: [0.0412, 0.0412, 0.0882, 0.0882, 0.0412, 0.0412],
    };

    /// The same oscillator in the paper's superellipse form with exponent 2:
    /// semi-axes μ/√b (x) and μ/√a (y), ω_p = ω μ², γ_p = γ μ⁴, λ_p = 1/λ.
    pub fn to_superellipse(&self) -> SuperellipseCpg {
        let mut p = SuperellipseCpg {
            n: 2.0,
            axis_x: [0.0; LEGS],
            axis_y: [0.0; LEGS],
            omega: [0.0; LEGS],
            gamma: [0.0; LEGS],
            coupling: 1.0 / self.lambda,
        };
        for (i, &mu) in self.mu.iter().enumerate() {
            if let (Some(ax), Some(ay), Some(om), Some(ga)) = (
                p.axis_x.get_mut(i),
                p.axis_y.get_mut(i),
                p.omega.get_mut(i),
                p.gamma.get_mut(i),
            ) {
                *ax = mu / libm::sqrtf(self.b);
                *ay = mu / libm::sqrtf(self.a);
                *om = self.omega * mu * mu;
                *ga = self.gamma * mu * mu * mu * mu;
            }
        }
        p
    }
}

/// The paper's superellipse oscillator: H = |x/a_x|ⁿ + |(y − θ2)/a_y|ⁿ,
/// ẋ = −ω ∂H/∂y + γ(1 − H) ∂H/∂x, ẏ = ω ∂H/∂x + γ(1 − H) ∂H/∂y + λ Σ_j K_ij (y_j − θ2_j) + θ_i.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SuperellipseCpg {
    /// Exponent n (2 = ellipse).
    pub n: f32,
    /// Semi-axis in x per leg.
    pub axis_x: [f32; LEGS],
    /// Semi-axis in y per leg.
    pub axis_y: [f32; LEGS],
    /// Rotation gain per leg.
    pub omega: [f32; LEGS],
    /// Radial gain per leg.
    pub gamma: [f32; LEGS],
    /// Coupling gain λ (multiplies the coupling sum).
    pub coupling: f32,
}

/// Time integration of the CPG.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Integrator {
    /// One explicit Euler step, all from the old values (the authors; matches the vectors).
    #[default]
    Euler,
    /// Classical 4th-order Runge–Kutta; θ2 is clipped after the step.
    Rk4,
}

/// d/dx of |x/a|ⁿ.
fn dpow(d: f32, axis: f32, n: f32) -> f32 {
    if axis == 0.0 {
        return 0.0;
    }
    let r = d / axis;
    if n == 2.0 {
        2.0 * r / axis
    } else {
        n * libm::copysignf(libm::powf(libm::fabsf(r), n - 1.0), r) / axis
    }
}

impl CpgForm {
    /// Time derivatives (ẋ, ẏ, θ̇2) at state `s` with actions `u` (rad/s).
    /// Absent legs have zero derivatives and do not couple.
    pub fn derivatives(
        &self,
        s: &CpgState,
        u: &[f32; LEGS],
        walking: bool,
        present: &[bool; LEGS],
    ) -> CpgState {
        let k = coupling_matrix();
        let mut yt = [0.0; LEGS];
        for (v, (&y, (&t2, &p))) in yt
            .iter_mut()
            .zip(s.y.iter().zip(s.theta2.iter().zip(present)))
        {
            *v = if p { y - t2 } else { 0.0 };
        }
        let mut d = CpgState {
            x: [0.0; LEGS],
            y: [0.0; LEGS],
            theta2: [0.0; LEGS],
        };
        for i in 0..LEGS {
            let (Some(&p), Some(&x), Some(&ui), Some(&t2), Some(&yti), Some(row)) = (
                present.get(i),
                s.x.get(i),
                u.get(i),
                s.theta2.get(i),
                yt.get(i),
                k.get(i),
            ) else {
                continue;
            };
            if !p {
                continue;
            }
            // Decay of the offset toward the uncorrected stance, plus the agent's action.
            let th = ui - 0.1 * t2;
            let couple: f32 = row.iter().zip(yt.iter()).map(|(&kij, &yj)| kij * yj).sum();
            let (dx, dy) = if !walking {
                (0.0, th)
            } else {
                match self {
                    CpgForm::Authors(c) => {
                        let mu = c.mu.get(i).copied().unwrap_or(0.0);
                        let h = c.b * x * x + c.a * yti * yti;
                        let rad = 2.0 * c.gamma * (mu * mu - h);
                        (
                            -2.0 * c.a * c.omega * yti + rad * c.b * x,
                            2.0 * c.b * c.omega * x + rad * c.a * yti + couple / c.lambda + th,
                        )
                    }
                    CpgForm::Superellipse(c) => {
                        let (ax, ay) = (
                            c.axis_x.get(i).copied().unwrap_or(1.0),
                            c.axis_y.get(i).copied().unwrap_or(1.0),
                        );
                        let (om, ga) = (
                            c.omega.get(i).copied().unwrap_or(0.0),
                            c.gamma.get(i).copied().unwrap_or(0.0),
                        );
                        let h = if c.n == 2.0 {
                            (x / ax) * (x / ax) + (yti / ay) * (yti / ay)
                        } else {
                            libm::powf(libm::fabsf(x / ax), c.n)
                                + libm::powf(libm::fabsf(yti / ay), c.n)
                        };
                        let (hx, hy) = (dpow(x, ax, c.n), dpow(yti, ay, c.n));
                        (
                            -om * hy + ga * (1.0 - h) * hx,
                            om * hx + ga * (1.0 - h) * hy + c.coupling * couple + th,
                        )
                    }
                }
            };
            if let (Some(a), Some(b), Some(c)) =
                (d.x.get_mut(i), d.y.get_mut(i), d.theta2.get_mut(i))
            {
                *a = dx;
                *b = dy;
                *c = th;
            }
        }
        d
    }

    /// One step of length `dt`; θ2 is clipped to [−π/2 − s2Off, π/2 − s2Off] afterwards.
    pub fn step(
        &self,
        s: &CpgState,
        u: &[f32; LEGS],
        walking: bool,
        present: &[bool; LEGS],
        dt: f32,
        integrator: Integrator,
    ) -> CpgState {
        let f = |st: &CpgState| self.derivatives(st, u, walking, present);
        let mut next = match integrator {
            Integrator::Euler => axpy(s, &f(s), dt),
            Integrator::Rk4 => {
                let k1 = f(s);
                let k2 = f(&axpy(s, &k1, dt * 0.5));
                let k3 = f(&axpy(s, &k2, dt * 0.5));
                let k4 = f(&axpy(s, &k3, dt));
                let mut sum = axpy(&axpy(&k1, &k2, 2.0), &k3, 2.0);
                sum = axpy(&sum, &k4, 1.0);
                axpy(s, &sum, dt / 6.0)
            }
        };
        for t in next.theta2.iter_mut() {
            *t = t.clamp(-FRAC_PI_2 - S2_OFF, FRAC_PI_2 - S2_OFF);
        }
        next
    }
}

/// s + h·d, component-wise.
fn axpy(s: &CpgState, d: &CpgState, h: f32) -> CpgState {
    let mut o = *s;
    for (a, &b) in o.x.iter_mut().zip(d.x.iter()) {
        *a += h * b;
    }
    for (a, &b) in o.y.iter_mut().zip(d.y.iter()) {
        *a += h * b;
    }
    for (a, &b) in o.theta2.iter_mut().zip(d.theta2.iter()) {
        *a += h * b;
    }
    o
}
