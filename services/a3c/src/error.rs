use thiserror::Error;

/// What the A3C core can refuse.
#[derive(Debug, Error)]
pub enum A3cError {
    /// The learner refused (a shape, a non-finite number, a config value).
    #[error(transparent)]
    Agent(#[from] agent::AgentError),
    /// A configuration value out of its domain (the key is named).
    #[error("config: `{}` {}", .0.key, .0.reason)]
    Config(#[from] run_config::ConfigError),
    /// A checkpoint that does not fit this run's configuration.
    #[error("{0}")]
    Checkpoint(String),
    /// A thread of the core could not start or died.
    #[error("{0}")]
    Thread(String),
}
