use std::path::PathBuf;

use run_config::ConfigError;
use thiserror::Error;

/// What reading or writing a run directory can fail with; every variant
/// names the file.
#[derive(Debug, Error)]
pub enum RunError {
    /// The file system refused.
    #[error("cannot {action} {}: {source}", path.display())]
    Io {
        /// What was being done (`read`, `write`, `create`).
        action: &'static str,
        /// The file or directory.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A line or file that is not what this version writes.
    #[error("{}{}: {reason}", path.display(), line.map(|l| format!(" line {l}")).unwrap_or_default())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The line (from 1), for JSON-lines files.
        line: Option<usize>,
        /// What is wrong.
        reason: String,
    },
    /// Another process holds the run directory's lock: a param-server (or
    /// `biped train`) is running on it.
    #[error("{} is in use by another process ({holder}): a param-server of this run is already running; stop it first, or use another run.name or run directory", path.display())]
    Locked {
        /// The lock file.
        path: PathBuf,
        /// What the lock file says of its holder.
        holder: String,
    },
    /// A config file with a bad key or value.
    #[error("in {}: {source}", path.display())]
    Config {
        /// The file.
        path: PathBuf,
        /// The key and why.
        source: ConfigError,
    },
}
