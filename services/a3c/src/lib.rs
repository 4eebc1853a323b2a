//! The one A3C core, free of zenoh and of I/O: what the parameter server
//! and the workers compute, as state machines that take and give the wire
//! messages of `proto` as bytes.
//!
//! - [`server`]: `ServerState` (decode, apply, count, judge, progress);
//! - [`inbox`]: the server's bounded, fair inbound queue;
//! - [`judging`]: the judge on its own thread, paced;
//! - [`worker`]: `WorkerState` (load weights, run a round of segments,
//!   encode its gradients and episode reports), seeding, the weights
//!   mailbox;
//! - [`local`]: the in-process driver, which serves N `WorkerState`s and one
//!   `ServerState` in a fixed order, so that a seed gives the same run twice.
//!
//! The services `param-server` and `worker` are zenoh adapters of these
//! types; `lab` drives them in process.

mod error;
pub mod inbox;
pub mod judging;
pub mod local;
pub mod server;
pub mod worker;

pub use error::A3cError;
pub use local::{train_local, LocalOutcome};
pub use server::{BroadcastStats, GradOutcome, ServerState};
pub use worker::{WorkerState, WorkerSummary};
