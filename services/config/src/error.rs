use thiserror::Error;

/// A configuration value that cannot be used; `key` is the dotted key.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("config: `{key}` {reason}")]
pub struct ConfigError {
    /// Dotted key, e.g. `agent.gamma`, or the text an unknown key starts at.
    pub key: String,
    /// What it must be.
    pub reason: String,
}
