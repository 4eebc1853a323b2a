//! The paper's robot (docs/MODEL.md, "The servo hip"): a position-servo hip that moves the
//! swing leg rest-to-rest onto a fixed strike angle, a stance leg that obeys
//! eq. (1) with the servo's `φ(t)` as input, and a knee that keeps the swing
//! foot clear of the ground until the leg reaches its target.

use crate::ode::{self, Tolerance, Vector};
use crate::params::WalkerConfig;

/// The integrated state of a servo swing: `(θ, θ̇, φ, φ̇, W)`, with `W` the
/// hip work `∫ τ φ̇ dt` (J) since the step's start.
pub type ServoState = Vector<5>;

/// The hip servo's time-optimal rest-to-rest move from `φ₀` to `φ_T` with
/// `|φ̈| ≤ A` and `|φ̇| ≤ V_k`, then a hold at `φ_T`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Profile {
    /// Start angle `φ₀` (rad).
    pub phi0: f64,
    /// Target `φ_T` (rad).
    pub target: f64,
    /// Acceleration bound `A` (rad/s²).
    pub accel: f64,
    /// Rate bound `V_k` (rad/s).
    pub vmax: f64,
    /// End of the acceleration (s).
    pub t1: f64,
    /// End of the cruise (s); equal to `t1` for a triangle.
    pub t2: f64,
    /// Arrival `T_a` (s); infinite when `V_k = 0` and `φ₀ ≠ φ_T`.
    pub arrive: f64,
    /// Highest rate reached, `min(V_k, √(A·|D|))` (rad/s).
    pub peak: f64,
    dir: f64,
}

/// One smooth piece of a profile: constant `φ̈` on `[start, end)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Piece {
    /// Start (s).
    pub start: f64,
    /// End (s), possibly infinite.
    pub end: f64,
    /// `φ̈` on the piece (rad/s²).
    pub accel: f64,
    /// Whether the leg has arrived (the hold).
    pub holding: bool,
}

impl Profile {
    /// The move from `phi0` to `target` under bounds `accel > 0` and
    /// `vmax ≥ 0`.
    pub fn new(phi0: f64, target: f64, accel: f64, vmax: f64) -> Self {
        let d = target - phi0;
        let dir = if d >= 0.0 { 1.0 } else { -1.0 };
        let dist = d.abs();
        let (t1, t2, arrive, peak) = if dist == 0.0 {
            (0.0, 0.0, 0.0, 0.0)
        } else if vmax <= 0.0 {
            (f64::INFINITY, f64::INFINITY, f64::INFINITY, 0.0)
        } else if vmax * vmax / accel >= dist {
            let ta = (dist / accel).sqrt();
            (ta, ta, 2.0 * ta, accel * ta)
        } else {
            let ta = vmax / accel;
            let cruise = dist / vmax - vmax / accel;
            (ta, ta + cruise, 2.0 * ta + cruise, vmax)
        };
        Self {
            phi0,
            target,
            accel,
            vmax,
            t1,
            t2,
            arrive,
            peak,
            dir,
        }
    }

    /// `(φ, φ̇, φ̈)` at time `t ≥ 0` into the step, in closed form.
    pub fn at(&self, t: f64) -> (f64, f64, f64) {
        let (a, s) = (self.accel, self.dir);
        if self.peak == 0.0 {
            (self.phi0, 0.0, 0.0)
        } else if t < self.t1 {
            (self.phi0 + s * 0.5 * a * t * t, s * a * t, s * a)
        } else if t < self.t2 {
            let x = 0.5 * a * self.t1 * self.t1 + self.peak * (t - self.t1);
            (self.phi0 + s * x, s * self.peak, 0.0)
        } else if t < self.arrive {
            let r = self.arrive - t;
            (self.target - s * 0.5 * a * r * r, s * a * r, -s * a)
        } else {
            (self.target, 0.0, 0.0)
        }
    }

    /// The smooth pieces in time order (zero-length ones left out); the last
    /// is the hold, or, when the leg never moves, the whole step.
    pub fn pieces(&self) -> Vec<Piece> {
        let a = self.dir * self.accel;
        let mut out = Vec::with_capacity(4);
        if self.peak == 0.0 {
            out.push(Piece {
                start: 0.0,
                end: f64::INFINITY,
                accel: 0.0,
                holding: self.arrive == 0.0,
            });
            return out;
        }
        for (start, end, accel) in [
            (0.0, self.t1, a),
            (self.t1, self.t2, 0.0),
            (self.t2, self.arrive, -a),
        ] {
            if end > start {
                out.push(Piece {
                    start,
                    end,
                    accel,
                    holding: false,
                });
            }
        }
        out.push(Piece {
            start: self.arrive,
            end: f64::INFINITY,
            accel: 0.0,
            holding: true,
        });
        out
    }
}

/// The stance dynamics of eq. (1) with `φ(t)` prescribed by the servo, on
/// one piece of constant `φ̈`, and the hip torque of eq. (2).
#[derive(Debug, Clone, Copy)]
pub struct ServoField {
    beta: f64,
    g_over_l: f64,
    /// `m l²` (kg m²).
    ml2: f64,
    /// `φ̈` on this piece.
    pub accel: f64,
    /// `(sin φ, cos φ)` of a hold, where `φ` is constant.
    held: Option<(f64, f64)>,
}

impl ServoField {
    /// The field of piece `accel` (rad/s²) for these parameters.
    pub fn new(cfg: &WalkerConfig, accel: f64) -> Self {
        let l = cfg.leg_length;
        Self {
            beta: cfg.beta(),
            g_over_l: cfg.gravity / l,
            ml2: cfg.foot_mass * l * l,
            accel,
            held: None,
        }
    }

    /// The field of a hold at `phi` (`φ̇ = φ̈ = 0`), with `sin φ` and `cos φ`
    /// computed once.
    pub fn hold(cfg: &WalkerConfig, phi: f64) -> Self {
        Self {
            held: Some(phi.sin_cos()),
            ..Self::new(cfg, 0.0)
        }
    }

    /// `θ̈` from eq. (1) and the hip torque `τ` from eq. (2) (N·m).
    #[inline]
    pub fn accel_and_torque(&self, y: &ServoState) -> (f64, f64) {
        let (th, thd, ph, phd) = (y[0], y[1], y[2], y[3]);
        let a = self.accel;
        let (s_ph, c_ph) = self.held.unwrap_or_else(|| ph.sin_cos());
        let (s_th, c_th) = th.sin_cos();
        // sin(θ − φ)
        let s_thph = s_th * c_ph - c_th * s_ph;
        let b = self.beta;
        let one_c = 1.0 - c_ph;
        let r1 = b * one_c * a - 2.0 * b * phd * thd * s_ph + b * phd * phd * s_ph
            - b * self.g_over_l * (s_thph - s_th)
            + self.g_over_l * s_th;
        let thdd = r1 / (1.0 + 2.0 * b * one_c);
        let tau = self.ml2 * (-one_c * thdd + a - thd * thd * s_ph - self.g_over_l * s_thph);
        (thdd, tau)
    }

    /// `d/dt (θ, θ̇, φ, φ̇, W)`.
    #[inline]
    pub fn rhs(&self, y: &ServoState) -> ServoState {
        let (thdd, tau) = self.accel_and_torque(y);
        ServoState::from([y[1], thdd, y[3], self.accel, tau * y[3]])
    }
}

/// Mechanical energy, kinetic plus gravity (J), of `(θ, θ̇, φ, φ̇)` from the
/// Lagrangian that yields eqs. (1)–(2):
/// `T = ½ M l² θ̇² + ½ m l² (θ̇² + (θ̇ − φ̇)² − 2 θ̇ (θ̇ − φ̇) cos φ)`,
/// `V = (M + m) g l cos θ − m g l cos(θ − φ)`.
pub fn energy(cfg: &WalkerConfig, th: f64, thd: f64, ph: f64, phd: f64) -> f64 {
    let (big_m, m, l, g) = (cfg.hip_mass, cfg.foot_mass, cfg.leg_length, cfg.gravity);
    let rel = thd - phd;
    let kinetic = 0.5 * big_m * l * l * thd * thd
        + 0.5 * m * l * l * (thd * thd + rel * rel - 2.0 * thd * rel * ph.cos());
    let gravity = (big_m + m) * g * l * th.cos() - m * g * l * (th - ph).cos();
    kinetic + gravity
}

/// How a servo swing ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ServoEnd {
    /// Heel strike at time `t` with state `y`.
    Strike {
        /// Time into the step (s).
        t: f64,
        /// State at the strike.
        y: ServoState,
    },
    /// The body reached the strike angle before the leg did.
    Stumble {
        /// Time into the step (s).
        t: f64,
    },
    /// `θ̇ ≤ 0` while `θ < 0`.
    Backward {
        /// Time into the step (s).
        t: f64,
    },
    /// The step lasted longer than `max_step_time`.
    Timeout {
        /// Time into the step (s).
        t: f64,
    },
}

/// What [`swing`] found besides the end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoSwing {
    /// How it ended.
    pub end: ServoEnd,
    /// Right-hand-side evaluations.
    pub evals: u64,
    /// Largest `|τ|` at the integrator's points (N·m).
    pub peak_torque: f64,
    /// The move the servo made.
    pub profile: Profile,
}

/// First trial step (s).
const H0: f64 = 0.02;
/// Largest step (s).
const H_MAX: f64 = 0.1;
/// Components under error control: `θ` and `θ̇`. The profile's `φ`, `φ̇`
/// are integrated exactly (their field is a polynomial of degree ≤ 2 in
/// time) and the work `W` is a quadrature that follows.
const CONTROLLED: usize = 2;
/// The strike is refined until `|θ − φ_T/2|` is below this (rad).
const GAP_TOL: f64 = 1e-13;

/// Integrates one servo swing from `(θ, θ̇)` (swing leg at rest at `2θ`)
/// towards the strike angle `target`, with the hip rate bound `vk`, until the
/// heel strike or a fall. `observe` sees every accepted integrator step.
/// `None` when the integrator failed (a non-finite state).
pub fn swing(
    cfg: &WalkerConfig,
    theta: f64,
    theta_dot: f64,
    target: f64,
    vk: f64,
    mut observe: impl FnMut(&ode::Step<5>),
) -> Option<ServoSwing> {
    let tol = Tolerance {
        rtol: cfg.rtol,
        atol: cfg.atol,
    };
    let profile = Profile::new(2.0 * theta, target, cfg.hip_accel, vk);
    let half = 0.5 * target;
    let mut y = ServoState::from([theta, theta_dot, 2.0 * theta, 0.0, 0.0]);
    let mut h = H0;
    let mut evals = 0u64;
    let mut peak: f64 = 0.0;
    for piece in profile.pieces() {
        // The profile is exact: start each piece on it.
        let (ph, phd, _) = profile.at(piece.start);
        let field = if piece.holding {
            ServoField::hold(cfg, ph)
        } else {
            ServoField::new(cfg, piece.accel)
        };
        y[2] = ph;
        y[3] = phd;
        peak = peak.max(field.accel_and_torque(&y).1.abs());
        let f = |y: &ServoState| field.rhs(y);
        let mut end = None;
        let mut last = y;
        let (n, h_next) = ode::integrate_until(
            &f,
            piece.start,
            y,
            h,
            H_MAX,
            piece.end,
            tol,
            CONTROLLED,
            |s| {
                let (ga, gb) = (s.rcont_start()[0] - half, s.y1[0] - half);
                if ga < 0.0 && gb >= 0.0 {
                    let (t, ys, k) = refine(&f, s, tol, half);
                    evals += k;
                    observe(s);
                    end = Some(if piece.holding {
                        ServoEnd::Strike { t, y: ys }
                    } else {
                        ServoEnd::Stumble { t }
                    });
                    return false;
                }
                observe(s);
                last = s.y1;
                peak = peak.max(field.accel_and_torque(&s.y1).1.abs());
                let t1 = s.t1();
                if s.y1[0] < 0.0 && s.y1[1] <= 0.0 {
                    end = Some(ServoEnd::Backward { t: t1 });
                } else if t1 > cfg.max_step_time {
                    end = Some(ServoEnd::Timeout { t: t1 });
                }
                end.is_none()
            },
        )?;
        evals += n;
        if let Some(end) = end {
            return Some(ServoSwing {
                end,
                evals,
                peak_torque: peak,
                profile,
            });
        }
        if !last.iter().all(|v| v.is_finite()) {
            return None;
        }
        y = last;
        h = h_next;
    }
    None
}

/// Locates `θ = half` inside an accepted step (see [`ode::locate`]).
fn refine<F>(f: &F, s: &ode::Step<5>, tol: Tolerance, half: f64) -> (f64, ServoState, u64)
where
    F: Fn(&ServoState) -> ServoState,
{
    ode::locate(f, s, tol, CONTROLLED, |y| y[0] - half, |y| y[1], GAP_TOL)
}
