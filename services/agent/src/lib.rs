//! The learning half of the paper as a library: actor and critic in candle,
//! the A3C losses, the update period of eq. (5), optimizers over flat
//! vectors, model files and checkpoints, and an in-process trainer.
//!
//! Knows nothing of zenoh and does no I/O: model files and checkpoints are
//! encoded to and decoded from bytes; the services write them.

pub mod checkpoint;
pub mod config;
mod error;
pub mod eval;
pub mod judge;
pub mod kernel;
pub mod loss;
pub mod model;
pub mod networks;
pub mod optim;
pub mod period;
pub mod policy;
pub mod rollout;
pub mod trainer;

pub use config::AgentConfig;
pub use error::AgentError;
pub use eval::{evaluate, EvalResult};
pub use judge::{JudgeRule, Judgement, Record};
pub use policy::Policy;
pub use trainer::{train_in_process, EpisodeRecord, InProcess, Learner, TrainOutcome};
/// The walker's decision-process interface, re-exported (`walker::mdp`).
pub use walker::{ActionRanges, ObsScaling, Variant};
