//! Dormand–Prince 5(4) with Hairer's dense output.
//!
//! The swing phase is smooth and four-dimensional, and the simulator needs
//! two things the common Rust ODE crates do not give together: an accepted
//! step's continuous extension (to locate the heel strike inside a step) and
//! the ability to take one exact step of a chosen size from a chosen state (to
//! refine that root to machine precision). Both are a few lines on top of the
//! classical tableau, so the stepper lives here.

use nalgebra::{SVector, Vector4};

/// State vector of the spring model's swing phase: `(θ, θ̇, φ, φ̇)`.
pub type State = Vector4<f64>;

/// A state of any dimension `N` (the servo model integrates
/// `(θ, θ̇, φ, φ̇, W)`).
pub type Vector<const N: usize> = SVector<f64, N>;

// Butcher tableau of DOPRI5 (the field is autonomous, so the nodes c_i are unused) (Hairer, Nørsett & Wanner, vol. I, table 5.2).
const A21: f64 = 1.0 / 5.0;
const A31: f64 = 3.0 / 40.0;
const A32: f64 = 9.0 / 40.0;
const A41: f64 = 44.0 / 45.0;
const A42: f64 = -56.0 / 15.0;
const A43: f64 = 32.0 / 9.0;
const A51: f64 = 19372.0 / 6561.0;
const A52: f64 = -25360.0 / 2187.0;
const A53: f64 = 64448.0 / 6561.0;
const A54: f64 = -212.0 / 729.0;
const A61: f64 = 9017.0 / 3168.0;
const A62: f64 = -355.0 / 33.0;
const A63: f64 = 46732.0 / 5247.0;
const A64: f64 = 49.0 / 176.0;
const A65: f64 = -5103.0 / 18656.0;
const A71: f64 = 35.0 / 384.0;
const A73: f64 = 500.0 / 1113.0;
const A74: f64 = 125.0 / 192.0;
const A75: f64 = -2187.0 / 6784.0;
const A76: f64 = 11.0 / 84.0;
// Error estimate: 5th-order minus embedded 4th-order weights.
const E1: f64 = 71.0 / 57600.0;
const E3: f64 = -71.0 / 16695.0;
const E4: f64 = 71.0 / 1920.0;
const E5: f64 = -17253.0 / 339200.0;
const E6: f64 = 22.0 / 525.0;
const E7: f64 = -1.0 / 40.0;
// Dense output (Hairer's CONTD5).
const D1: f64 = -12715105075.0 / 11282082432.0;
const D3: f64 = 87487479700.0 / 32700410799.0;
const D4: f64 = -10690763975.0 / 1880347072.0;
const D5: f64 = 701980252875.0 / 199316789632.0;
const D6: f64 = -1453857185.0 / 822651844.0;
const D7: f64 = 69997945.0 / 29380423.0;

/// One attempted step: the new state, its error estimate, the derivative at
/// the new point (first-same-as-last) and the dense-output coefficients.
#[derive(Debug, Clone)]
pub struct Step<const N: usize = 4> {
    /// Start time of the step.
    pub t0: f64,
    /// Step size.
    pub h: f64,
    /// State at `t0 + h`.
    pub y1: Vector<N>,
    /// Derivative at `t0`.
    pub f0: Vector<N>,
    /// Derivative at `t0 + h`.
    pub f1: Vector<N>,
    /// Scaled error norm; the step is acceptable when it is `<= 1`.
    pub err: f64,
    rcont: [Vector<N>; 5],
}

impl<const N: usize> Step<N> {
    /// The continuous extension at `t` in `[t0, t0 + h]` (4th order accurate).
    pub fn dense(&self, t: f64) -> Vector<N> {
        let s = (t - self.t0) / self.h;
        let s1 = 1.0 - s;
        let r = &self.rcont;
        r[0] + (r[1] + (r[2] + (r[3] + r[4] * s1) * s) * s1) * s
    }

    /// State at `t0`.
    pub fn rcont_start(&self) -> &Vector<N> {
        &self.rcont[0]
    }

    /// End time of the step.
    pub fn t1(&self) -> f64 {
        self.t0 + self.h
    }
}

/// Tolerances of the adaptive stepper.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerance {
    /// Relative tolerance per component.
    pub rtol: f64,
    /// Absolute tolerance per component.
    pub atol: f64,
}

/// Take one DOPRI5 step of size `h` from `(t0, y0)` with `f0 = f(y0)`.
pub fn step<F, const N: usize>(
    f: &F,
    t0: f64,
    y0: &Vector<N>,
    f0: &Vector<N>,
    h: f64,
    tol: Tolerance,
) -> Step<N>
where
    F: Fn(&Vector<N>) -> Vector<N>,
{
    step_controlled(f, t0, y0, f0, h, tol, N)
}

/// [`step`] whose error estimate covers only the first `controlled`
/// components (the others, such as a quadrature, follow along).
pub fn step_controlled<F, const N: usize>(
    f: &F,
    t0: f64,
    y0: &Vector<N>,
    f0: &Vector<N>,
    h: f64,
    tol: Tolerance,
    controlled: usize,
) -> Step<N>
where
    F: Fn(&Vector<N>) -> Vector<N>,
{
    let controlled = controlled.clamp(1, N);
    let k1 = *f0;
    let k2 = f(&(y0 + k1 * (h * A21)));
    let k3 = f(&(y0 + (k1 * A31 + k2 * A32) * h));
    let k4 = f(&(y0 + (k1 * A41 + k2 * A42 + k3 * A43) * h));
    let k5 = f(&(y0 + (k1 * A51 + k2 * A52 + k3 * A53 + k4 * A54) * h));
    let k6 = f(&(y0 + (k1 * A61 + k2 * A62 + k3 * A63 + k4 * A64 + k5 * A65) * h));
    let y1 = y0 + (k1 * A71 + k3 * A73 + k4 * A74 + k5 * A75 + k6 * A76) * h;
    let k7 = f(&y1);
    let e = (k1 * E1 + k3 * E3 + k4 * E4 + k5 * E5 + k6 * E6 + k7 * E7) * h;
    let mut acc = 0.0;
    for i in 0..controlled {
        let sc = tol.atol + tol.rtol * y0[i].abs().max(y1[i].abs());
        let r = e[i] / sc;
        acc += r * r;
    }
    let err = (acc / controlled as f64).sqrt();
    let r1 = y1 - y0;
    let r2 = k1 * h - r1;
    let r3 = r1 - k7 * h - r2;
    let r4 = (k1 * D1 + k3 * D3 + k4 * D4 + k5 * D5 + k6 * D6 + k7 * D7) * h;
    Step {
        t0,
        h,
        y1,
        f0: k1,
        f1: k7,
        err: if err.is_finite() { err } else { f64::INFINITY },
        rcont: [*y0, r1, r2, r3, r4],
    }
}

/// Adaptive driver: integrates from `(t0, y0)` and hands every accepted step
/// to `on_step`, which returns `false` to stop. Returns the number of
/// right-hand-side evaluations, or `None` if the step size underflowed (the
/// solution is not finite).
pub fn integrate<F, O, const N: usize>(
    f: &F,
    t0: f64,
    y0: Vector<N>,
    h0: f64,
    h_max: f64,
    tol: Tolerance,
    on_step: O,
) -> Option<u64>
where
    F: Fn(&Vector<N>) -> Vector<N>,
    O: FnMut(&Step<N>) -> bool,
{
    integrate_until(f, t0, y0, h0, h_max, f64::INFINITY, tol, N, on_step).map(|(n, _)| n)
}

/// [`integrate`] that also stops exactly at `t_end` (the last step is cut
/// to land on it) and controls the error of the first `controlled`
/// components only. Returns the evaluations and the next step size, so that
/// a piecewise integration can carry it on.
#[allow(clippy::too_many_arguments)]
pub fn integrate_until<F, O, const N: usize>(
    f: &F,
    t0: f64,
    y0: Vector<N>,
    h0: f64,
    h_max: f64,
    t_end: f64,
    tol: Tolerance,
    controlled: usize,
    mut on_step: O,
) -> Option<(u64, f64)>
where
    F: Fn(&Vector<N>) -> Vector<N>,
    O: FnMut(&Step<N>) -> bool,
{
    const SAFETY: f64 = 0.9;
    const MIN_FACTOR: f64 = 0.2;
    const MAX_FACTOR: f64 = 5.0;
    let mut t = t0;
    let mut y = y0;
    let mut fy = f(&y);
    let mut h = h0.min(h_max);
    let mut evals = 1u64;
    loop {
        let last = t + h >= t_end;
        let hs = if last { t_end - t } else { h };
        let s = step_controlled(f, t, &y, &fy, hs, tol, controlled);
        evals += 6;
        if s.err <= 1.0 {
            if !on_step(&s) || last {
                return Some((evals, h));
            }
            t = s.t1();
            y = s.y1;
            fy = s.f1;
            let factor = if s.err == 0.0 {
                MAX_FACTOR
            } else {
                (SAFETY * s.err.powf(-0.2)).clamp(MIN_FACTOR, MAX_FACTOR)
            };
            h = (h * factor).min(h_max);
        } else {
            let factor = if s.err.is_finite() {
                (SAFETY * s.err.powf(-0.2)).clamp(MIN_FACTOR, 1.0)
            } else {
                MIN_FACTOR
            };
            h = hs * factor;
            if h < 1e-14 || !y.iter().all(|v| v.is_finite()) {
                return None;
            }
        }
    }
}

/// Locates the root of the event `gap` inside an accepted step `s` in which
/// it changes sign: Illinois on the dense output, then up to four Newton
/// corrections (with `rate`, the event's time derivative) on exact steps
/// from the step's start, so that the state returned is integrated, not
/// interpolated, and `|gap| < gap_tol` where Newton converges. Returns the
/// time, the state and the right-hand-side evaluations spent.
#[allow(clippy::too_many_arguments)]
pub fn locate<F, G, R, const N: usize>(
    f: &F,
    s: &Step<N>,
    tol: Tolerance,
    controlled: usize,
    gap: G,
    rate: R,
    gap_tol: f64,
) -> (f64, Vector<N>, u64)
where
    F: Fn(&Vector<N>) -> Vector<N>,
    G: Fn(&Vector<N>) -> f64,
    R: Fn(&Vector<N>) -> f64,
{
    let (mut a, mut b) = (s.t0, s.t1());
    let (mut ga, mut gb) = (gap(s.rcont_start()), gap(&s.y1));
    let mut side = 0i8;
    for _ in 0..100 {
        if (b - a).abs() <= 1e-15 * (1.0 + b.abs()) {
            break;
        }
        let c = (a * gb - b * ga) / (gb - ga);
        let gc = gap(&s.dense(c));
        if gc == 0.0 {
            a = c;
            b = c;
            break;
        }
        if (gc > 0.0) == (ga > 0.0) {
            a = c;
            ga = gc;
            if side == -1 {
                gb *= 0.5;
            }
            side = -1;
        } else {
            b = c;
            gb = gc;
            if side == 1 {
                ga *= 0.5;
            }
            side = 1;
        }
    }
    let mut t = 0.5 * (a + b);
    let y0 = *s.rcont_start();
    let mut evals = 0;
    let mut y = s.dense(t);
    for _ in 0..4 {
        let st = step_controlled(f, s.t0, &y0, &s.f0, t - s.t0, tol, controlled);
        evals += 6;
        y = st.y1;
        let g = gap(&y);
        if g.abs() < gap_tol {
            break;
        }
        let r = rate(&y);
        if r == 0.0 || !r.is_finite() {
            break;
        }
        t = (t - g / r).clamp(s.t0, s.t1());
    }
    (t, y, evals)
}
