//! The paper's 2D biped as an exact, fast and deterministic step-level
//! simulator, with two hip models: the paper's robot, a position servo with a
//! fixed strike angle (docs/MODEL.md, "The servo hip"; [`Hip::Servo`], the default), and the
//! hip spring of its equations 1–4 with the sign of eq. 4 fixed (docs/MODEL.md,
//! "The spring hip" and "The impact"; [`Hip::Spring`]).
//!
//! No I/O and no global state; every random draw comes from a generator
//! seeded through [`Walker::reset`].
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
