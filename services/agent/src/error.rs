use thiserror::Error;

/// Everything the learner can refuse.
#[derive(Debug, Error)]
pub enum AgentError {
    /// A tensor operation failed.
    #[error("tensor error: {0}")]
    Candle(#[from] candle_core::Error),
    /// Sizes that do not fit together.
    #[error("shape mismatch: {0}")]
    Shape(String),
    /// A flat vector of the wrong length.
    #[error("{what} has {got} numbers, expected {expected}")]
    Length {
        /// What was being loaded.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The length the networks need.
        expected: usize,
    },
    /// A NaN or infinity.
    #[error("{what} has a non-finite number at index {index}")]
    NonFinite {
        /// What was being loaded.
        what: &'static str,
        /// Where.
        index: usize,
    },
    /// A model or checkpoint file that cannot be used.
    #[error("{0}")]
    File(String),
    /// A configuration value out of its domain.
    #[error("config: `{key}` {reason}")]
    Config {
        /// Dotted key, e.g. `agent.gamma`.
        key: String,
        /// What it must be.
        reason: String,
    },
    /// The simulator refused something.
    #[error(transparent)]
    Walker(#[from] walker::WalkerError),
}

impl From<run_config::ConfigError> for AgentError {
    fn from(e: run_config::ConfigError) -> Self {
        AgentError::Config {
            key: e.key,
            reason: e.reason,
        }
    }
}
