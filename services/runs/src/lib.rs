//! The run: its configuration (one TOML file composed of each crate's own
//! section, loaded and validated here) and its directory (`runs/<name>`:
//! the paths, the typed lines of `metrics.jsonl` and `judged.jsonl`,
//! `summary.json`, the model file, read and written only through
//! [`RunDir`]), and its TensorBoard curves ([`tensorboard`]).
//!
//! The one library besides the services that touches files: the others
//! (`proto`, `walker`, `agent`) encode to and decode from bytes.

pub mod config;
pub mod dir;
mod error;
pub mod tensorboard;

pub use config::{ApplyMode, RunConfig, RunSection, TrainConfig, WalkerGradients};
pub use dir::{write_atomic, JudgedLine, MetricLine, RunDir, RunLock, Summary};
pub use error::{ConfigError, RunError};

/// Loads and validates a run config file; every error names the file.
pub fn load_config(path: &std::path::Path) -> Result<RunConfig, RunError> {
    let text = std::fs::read_to_string(path).map_err(|source| RunError::Io {
        action: "read the config file",
        path: path.to_path_buf(),
        source,
    })?;
    RunConfig::from_toml(&text).map_err(|source| RunError::Config {
        path: path.to_path_buf(),
        source,
    })
}
