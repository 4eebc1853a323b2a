//! The `[agent]` table of a run's TOML: networks, losses, exploration and
//! the optimizer. It lives in `run_config` (which builds no candle), with
//! the run's other sections; re-exported here, where it is used.

pub use run_config::agent::{AgentConfig, PolicyKind, MAX_PARAMS};
