//! The paper's 2D biped as an exact, fast and deterministic step-level
//! simulator, with two hip models: the paper's robot, a position servo with a
//! fixed strike angle (docs/MODEL.md, "The servo hip"; [`Hip::Servo`], the default), and the
//! hip spring of its equations 1–4 with the sign of eq. 4 fixed (docs/MODEL.md,
//! "The spring hip" and "The impact"; [`Hip::Spring`]).
//!
//! No I/O and no global state; every random draw comes from a generator
//! seeded through [`Walker::reset`].
//!
//! - `walker.hip` picks the model; [`Walker::step`] dispatches to the servo
//!   or the spring step, which share the action check, the push and its
//!   noise, and the impact's noise draws (push first, then θ̇⁺), so that a
//!   seed gives the same disturbance sequence on both.
//! - **Servo** ([`servo`]): the hip follows the time-optimal rest-to-rest
//!   profile from `φ₀ = 2θ⁺` to the strike angle (`|φ̈| ≤ hip_accel`,
//!   `|φ̇| ≤ V_k`) in closed form; the swing integrates `(θ, θ̇, φ, φ̇, W)`
//!   piece by piece, the strike is the first `θ = φ_T/2` from below (located
//!   on the dense output, refined by Newton on exact steps); the impact is
//!   eq. (4) with `α = φ_T`.
//! - **Spring** ([`dynamics`]): eqs. (1)–(2) as a 2×2 system in closed form
//!   (determinant `1 + β sin² φ`, never zero); the heel strike is the first
//!   `+ → ≤ 0` crossing of `φ − 2θ` with `θ > θ_min`, located and refined
//!   the same way (`|φ − 2θ| < 1e-13`). Its trajectories are unchanged bit
//!   for bit since the servo model was added (a fingerprint test holds it).
//! - [`ode`] is Dormand–Prince 5(4) with Hairer's dense output, generic over
//!   the state's size. Falls are checked at each accepted step.
//!
//! ```
//! use walker::{Action, StepOutcome, Walker, WalkerConfig};
//! let mut w = Walker::new(WalkerConfig::default()).unwrap();
//! w.reset(7, 1.25).unwrap();
//! let sa = w.config().sa_absent(); // the servo strikes at α = π/6
//! let out = w.step(Action { vp: 0.1, vk: 3.0, sa }).unwrap();
//! assert!(matches!(out, StepOutcome::Walked(_)));
//! ```

pub mod dynamics;
mod env;
mod error;
pub mod mdp;
pub mod ode;
mod params;
pub mod pose;
pub mod servo;

pub use env::{swing, Action, FallKind, StepOutcome, StepReport, StepStart, SwingEnd, Walker};
pub use error::WalkerError;
pub use mdp::{ActionRanges, ObsScaling, Variant};
pub use params::{Hip, Range, WalkerConfig, SERVO_SA, SPRING_SA};
pub use pose::{pose, servo_pose, Pose};
