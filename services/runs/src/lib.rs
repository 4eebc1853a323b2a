//! A run's files: its directory (`runs/<name>`: the paths, the typed lines
//! of `metrics.jsonl` and `judged.jsonl`, `summary.json`, the model file
//! and the checkpoint files, through [`RunDir`]), its TensorBoard curves
//! ([`tensorboard`]), the one writer of them while it trains
//! ([`RunWriter`]), and which config file a command runs
//! ([`select_config`]). The configuration itself is `run_config`'s, which
//! touches no file.
//!
//! The libraries `proto`, `walker`, `run_config`, `agent` and `a3c` encode
//! to and decode from bytes; this crate, `lab` and the services touch
//! files.

pub mod dir;
mod error;
pub mod tensorboard;
pub mod writer;

pub use dir::{write_atomic, JudgedLine, MetricLine, RunDir, RunLock, Summary};
pub use error::RunError;
pub use writer::{Final, RunWriter};

use run_config::RunConfig;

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

/// The default config file, relative to the working directory.
pub const DEFAULT_CONFIG: &str = "configs/default.toml";

/// Where [`select_config`] found the configuration.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ConfigSource {
    /// A config file: `--config`, or [`DEFAULT_CONFIG`].
    File(std::path::PathBuf),
    /// The run directory's `config.toml` (which then holds it already).
    RunDir(std::path::PathBuf),
    /// Neither was there: the built-in defaults (`RunConfig::default()`,
    /// which `configs/default.toml` documents key by key).
    BuiltIn,
}

/// The one rule for which configuration a command runs: `config` when
/// given; else the `config.toml` of `run_dir` when it names a run
/// directory that has one; else [`DEFAULT_CONFIG`] when it exists here;
/// else the built-in defaults, so that `biped train` works from anywhere
/// (said in the log, at info: the one place that note is written).
pub fn select_config(
    config: Option<&std::path::Path>,
    run_dir: Option<&std::path::Path>,
) -> Result<(RunConfig, ConfigSource), RunError> {
    if let Some(p) = config {
        return Ok((load_config(p)?, ConfigSource::File(p.to_path_buf())));
    }
    if let Some(d) = run_dir {
        let dir = RunDir::new(d);
        if dir.config_path().exists() {
            return Ok((dir.read_config()?, ConfigSource::RunDir(dir.config_path())));
        }
    }
    let default = std::path::Path::new(DEFAULT_CONFIG);
    if default.exists() {
        return Ok((load_config(default)?, ConfigSource::File(default.into())));
    }
    tracing::info!("{DEFAULT_CONFIG} not found here; using the built-in defaults");
    Ok((RunConfig::default(), ConfigSource::BuiltIn))
}
