//! The paper's equations (1)–(4), with the sign of eq. (4) corrected as in
//! docs/MODEL.md ("The impact").

use crate::ode::State;
use crate::params::WalkerConfig;

/// The swing-phase vector field for one step's hip drive.
///
/// Equations (1) and (2) form a 2×2 linear system in `(θ̈, φ̈)` whose
/// determinant is `1 + β sin² φ > 0`, so it is solved in closed form.
#[derive(Debug, Clone, Copy)]
pub struct Swing {
    beta: f64,
    g_over_l: f64,
    /// `k / (m l²)`, i.e. `V_k²`.
    spring: f64,
    /// Rest angle of the spring, `Sa`.
    rest: f64,
}

impl Swing {
    /// The field for spring constant `k` (N·m/rad) and rest angle `sa`.
    pub fn new(cfg: &WalkerConfig, k: f64, sa: f64) -> Self {
        let l = cfg.leg_length;
        Self {
            beta: cfg.beta(),
            g_over_l: cfg.gravity / l,
            spring: k / (cfg.foot_mass * l * l),
            rest: sa,
        }
    }

    /// `d/dt (θ, θ̇, φ, φ̇)`.
    #[inline]
    pub fn rhs(&self, y: &State) -> State {
        let (th, thd, ph, phd) = (y[0], y[1], y[2], y[3]);
        let (s_ph, c_ph) = ph.sin_cos();
        let (s_th, c_th) = th.sin_cos();
        // sin(θ − φ) = sin θ cos φ − cos θ sin φ
        let s_thph = s_th * c_ph - c_th * s_ph;
        let b = self.beta;
        let one_c = 1.0 - c_ph;
        let a11 = 1.0 + 2.0 * b * one_c;
        let a12 = -b * one_c;
        let a21 = -one_c;
        // a22 = 1
        let r1 = -2.0 * b * phd * thd * s_ph + b * phd * phd * s_ph
            - b * self.g_over_l * (s_thph - s_th)
            + self.g_over_l * s_th;
        let r2 = thd * thd * s_ph + self.g_over_l * s_thph - self.spring * (ph - self.rest);
        let det = a11 - a12 * a21;
        let thdd = (r1 - a12 * r2) / det;
        let phdd = (a11 * r2 - a21 * r1) / det;
        State::new(thd, thdd, phd, phdd)
    }

    /// Total mechanical energy divided by `M l²` (kinetic, gravity and the
    /// spring's `½ k (φ − Sa)²`), from the Lagrangian that yields (1)–(2):
    ///
    /// `T = ½ M l² θ̇² + ½ m l² (θ̇² + (θ̇ − φ̇)² − 2 θ̇ (θ̇ − φ̇) cos φ)`,
    /// `V = (M + m) g l cos θ − m g l cos(θ − φ) + ½ k (φ − Sa)²`.
    pub fn energy(&self, y: &State) -> f64 {
        let (th, thd, ph, phd) = (y[0], y[1], y[2], y[3]);
        let b = self.beta;
        let rel = thd - phd;
        let kinetic =
            0.5 * thd * thd + 0.5 * b * (thd * thd + rel * rel - 2.0 * thd * rel * ph.cos());
        let gravity = (1.0 + b) * self.g_over_l * th.cos() - b * self.g_over_l * (th - ph).cos();
        let spring = 0.5 * b * self.spring * (ph - self.rest) * (ph - self.rest);
        kinetic + gravity + spring
    }
}

/// Heel-strike event function `φ − 2θ`.
#[inline]
pub fn strike_gap(y: &State) -> f64 {
    y[2] - 2.0 * y[0]
}

/// Its time derivative `φ̇ − 2θ̇`.
#[inline]
pub fn strike_gap_rate(y: &State) -> f64 {
    y[3] - 2.0 * y[1]
}

/// The state at a step start with both feet down: `φ = 2θ`,
/// `φ̇ = θ̇ (1 − cos 2θ)`.
pub fn double_support(theta: f64, theta_dot: f64) -> State {
    State::new(
        theta,
        theta_dot,
        2.0 * theta,
        theta_dot * (1.0 - (2.0 * theta).cos()),
    )
}

/// Impact with push-off, eq. (4) corrected: with `α = 2θ⁻`,
/// `θ⁺ = −θ⁻`, `θ̇⁺ = θ̇⁻ cos α + P/(M l) sin α`, `φ⁺ = −2θ⁻`,
/// `φ̇⁺ = θ̇⁺ (1 − cos α)`.
pub fn impact(cfg: &WalkerConfig, theta_minus: f64, theta_dot_minus: f64, push: f64) -> State {
    let alpha = 2.0 * theta_minus;
    let (s, c) = alpha.sin_cos();
    let thd_plus = theta_dot_minus * c + push / (cfg.hip_mass * cfg.leg_length) * s;
    State::new(-theta_minus, thd_plus, -alpha, thd_plus * (1.0 - c))
}

/// Hip position `l (sin θ, cos θ)` relative to the stance foot.
pub fn hip(cfg: &WalkerConfig, theta: f64) -> (f64, f64) {
    (cfg.leg_length * theta.sin(), cfg.leg_length * theta.cos())
}

/// Swing-foot position `H − l (sin(θ−φ), cos(θ−φ))` relative to the stance foot.
pub fn swing_foot(cfg: &WalkerConfig, theta: f64, phi: f64) -> (f64, f64) {
    let (hx, hy) = hip(cfg, theta);
    (
        hx - cfg.leg_length * (theta - phi).sin(),
        hy - cfg.leg_length * (theta - phi).cos(),
    )
}
