//! The learning half of the paper as a library: actor and critic in candle,
//! the A3C losses, the update period of eq. (5), optimizers over flat
//! vectors, model files and checkpoints, and the judging rule. The A3C loop that
//! drives them is the `a3c` crate's.
//!
//! Knows nothing of zenoh and does no I/O: model files and checkpoints are
//! encoded to and decoded from bytes; the services write them.

pub mod checkpoint;
pub mod config;
mod error;
pub mod eval;
pub mod judge;
pub mod kernel;
pub mod learner;
pub mod loss;
pub mod model;
pub mod networks;
pub mod optim;
pub mod period;
pub mod policy;
pub mod rollout;

pub use config::AgentConfig;
pub use error::AgentError;
pub use eval::{evaluate, EvalResult};
pub use judge::{JudgeRule, JudgedAt, Judgement, Record};
pub use learner::Learner;
pub use policy::Policy;
/// The walker's decision-process interface, re-exported (`walker::mdp`).
pub use walker::{ActionRanges, ObsScaling, Variant};
