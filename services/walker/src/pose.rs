//! Where the walker's points are: hip and feet in the plane, from a swing
//! state (docs/MODEL.md, "The robot": stance foot at `x0` on the ground, hip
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

/// The servo robot's pose (docs/MODEL.md, "The servo hip"): the swing leg points along
/// `θ − φ` but its knee retracts it, shortening it just enough that its foot
/// stays `clearance` metres above the ground (never longer than `l`). With
/// `clearance = 0` a leg whose full-length foot would be under the ground
/// ends on it; at a heel strike the leg is at full length.
pub fn servo_pose(l: f64, x0: f64, y: &State, clearance: f64) -> Pose {
    let (theta, phi) = (y[0], y[2]);
    let hip = (x0 + l * theta.sin(), l * theta.cos());
    let down = (theta - phi).cos();
    let reach = if down > 0.0 {
        ((hip.1 - clearance.max(0.0)) / down).clamp(0.0, l)
    } else {
        l
    };
    let swing_foot = (hip.0 - reach * (theta - phi).sin(), hip.1 - reach * down);
    Pose {
        stance_foot: (x0, 0.0),
        hip,
        swing_foot,
    }
}
