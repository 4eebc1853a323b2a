//! The paper's 2D biped (its equations 1–4, with the sign of eq. 4 fixed) as
//! an exact, fast and deterministic step-level simulator.
//!
//! No I/O and no global state; every random draw comes from a generator
//! seeded through [`Walker::reset`].
//!
//! ```
//! use walker::{Action, StepOutcome, Walker, WalkerConfig};
//! let mut w = Walker::new(WalkerConfig::default()).unwrap();
//! w.reset(7, 1.25).unwrap();
//! let out = w.step(Action { vp: 0.06, vk: 3.0, sa: 0.0 }).unwrap();
//! assert!(matches!(out, StepOutcome::Walked(_)));
//! ```

pub mod dynamics;
mod env;
mod error;
pub mod ode;
mod params;
pub mod pose;

pub use env::{swing, Action, FallKind, StepOutcome, StepReport, StepStart, SwingEnd, Walker};
pub use error::WalkerError;
pub use params::{Range, WalkerConfig};
pub use pose::{pose, Pose};
