//! Where the walker's points are: hip and feet in the plane, from a swing
//! state (DESIGN.md §1 conventions: stance foot at `x0` on the ground, hip
//! `H = foot + l(sin θ, cos θ)`, swing foot `F = H − l(sin(θ−φ), cos(θ−φ))`).

use crate::ode::State;

/// A point `(x, y)` in metres; `y` up from the ground.
pub type Point = (f64, f64);

/// The walker's points at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// The stance foot, on the ground.
    pub stance_foot: Point,
    /// The hip.
    pub hip: Point,
    /// The swing foot.
    pub swing_foot: Point,
}

/// The pose of state `y = (θ, θ̇, φ, φ̇)` for legs of length `l` with the
/// stance foot at `x0`.
pub fn pose(l: f64, x0: f64, y: &State) -> Pose {
    let (theta, phi) = (y[0], y[2]);
    let hip = (x0 + l * theta.sin(), l * theta.cos());
    let swing_foot = (
        hip.0 - l * (theta - phi).sin(),
        hip.1 - l * (theta - phi).cos(),
    );
    Pose {
        stance_foot: (x0, 0.0),
        hip,
        swing_foot,
    }
}
