//! The learning half of the paper as a library: actor and critic in candle,
//! the A3C losses, the update period of eq. (5), optimizers over flat
//! vectors, model files and checkpoints, and the judging rule. The A3C loop that
//! drives them is the `a3c` crate's.
//!
//! Knows nothing of zenoh and does no I/O: model files and checkpoints are
//! encoded to and decoded from bytes; the services write them.
//!
//! - **Flat parameters**, in order: actor `l1.weight, l1.bias, l2.weight,
//!   l2.bias, head.weight, head.bias`, then critic `l1…, v.weight, v.bias`,
//!   row-major ([`networks`]). The actor's head has `2·act` rows: the means
//!   `m`, then σ (softplus plus `sigma_min`). `agent.policy` says what they
//!   describe: `"squashed"` acts `tanh u`, `u ~ N(m, σ)`; `"gaussian"` (the
//!   paper's) acts `clip(u, −1, 1)`, `u ~ N(tanh m, σ)`; the deterministic
//!   action is `tanh m` for both; `"clipped"` acts `clip(u, −1, 1)`, `u ~
//!   N(m, σ)`, deterministically `clip(m, −1, 1)`.
//! - **Losses** per segment, summed over its rows ([`loss`]):
//!   `−log π(a)·(R − V)` with `V` detached, `−β_e·H`,
//!   `critic_weight·(R − V)²`, `mu_penalty·Σ max(|m| − mu_bound, 0)²`;
//!   returns bootstrap from `V` unless the segment ended in a fall (the
//!   target reward is a time limit, bootstrapped).
//! - **Acting and gradients** on the workers run on [`kernel`], hand-written
//!   f32 forward and backward passes over the flat layout, held to candle's
//!   graph in the tests; candle stays the model format.
//! - **Optimizers** ([`optim`]) clip the actor's and the critic's gradient
//!   norms separately, with separate learning rates.
//! - **Eq. 5** is [`period::steps`]; the judging rule ([`JudgeRule`],
//!   [`Record`]) is one for the service and the in-process driver.
//! - **A table policy** ([`table`]) is the other kind of model file: one
//!   action per cell of `θ̇`, what `biped optimum` writes.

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
pub mod table;

pub use config::AgentConfig;
pub use error::AgentError;
pub use eval::{evaluate, walk, EvalResult};
pub use judge::{JudgeRule, JudgedAt, Judgement, Record};
pub use learner::Learner;
pub use policy::Policy;
/// The walker's decision-process interface, re-exported (`walker::mdp`).
pub use walker::{ActionRanges, ObsScaling, Variant};
