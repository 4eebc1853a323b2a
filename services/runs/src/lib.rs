//! The run: its configuration (one TOML file of sections, loaded and
//! validated here: the `[agent]` and `[net]` tables' types live here too,
//! so that this crate builds neither candle nor zenoh) and its directory
//! (`runs/<name>`: the paths, the typed lines of `metrics.jsonl` and
//! `judged.jsonl`, `summary.json`, the model file and the checkpoint files,
//! through [`RunDir`]), and its TensorBoard curves ([`tensorboard`]).
//!
//! The libraries `proto`, `walker`, `agent` and `a3c` encode to and decode
//! from bytes; this crate, `lab` and the services touch files.

pub mod agent;
pub mod config;
pub mod dir;
mod error;
pub mod net;
pub mod tensorboard;

pub use config::{ApplyMode, RunConfig, RunSection, TrainConfig, WalkerGradients};
pub use dir::{write_atomic, JudgedLine, MetricLine, RunDir, RunLock, Summary};
pub use error::{ConfigError, RunError};
pub use net::{NetConfig, Wire};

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
/// else the built-in defaults, so that `biped train` works from anywhere.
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
    Ok((RunConfig::default(), ConfigSource::BuiltIn))
}

/// The command-line flags that override a config's keys, applied in one
/// place; each command fills in the flags it has.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Overrides {
    /// `--run`: `run.name`.
    pub run: Option<String>,
    /// `--listen`: `net.listen` (and `net.connect` with
    /// `listen_is_connect`).
    pub listen: Option<String>,
    /// `biped train --listen`: the workers it starts connect where the
    /// server listens.
    pub listen_is_connect: bool,
    /// `--connect`: `net.connect`.
    pub connect: Option<String>,
    /// `--zenoh-config`: `net.zenoh_config`.
    pub zenoh_config: Option<String>,
    /// `--insecure`: sets `net.insecure`.
    pub insecure: bool,
    /// `--no-shared-memory`: sets `net.shared_memory` false.
    pub no_shared_memory: bool,
    /// `--workers`: `train.workers`.
    pub workers: Option<usize>,
    /// `--walkers`: `train.walkers_per_worker`.
    pub walkers: Option<usize>,
}

impl Overrides {
    /// Applies the flags given to `cfg` and validates the result; returns
    /// whether anything changed.
    pub fn apply(&self, cfg: &mut RunConfig) -> Result<bool, ConfigError> {
        let before = cfg.clone();
        if let Some(r) = &self.run {
            cfg.run.name = r.clone();
        }
        if let Some(l) = &self.listen {
            cfg.net.listen = l.clone();
            if self.listen_is_connect {
                cfg.net.connect = l.clone();
            }
        }
        if let Some(c) = &self.connect {
            cfg.net.connect = c.clone();
        }
        if let Some(z) = &self.zenoh_config {
            cfg.net.zenoh_config = Some(z.clone());
        }
        if self.no_shared_memory {
            cfg.net.shared_memory = false;
        }
        if self.insecure {
            cfg.net.insecure = true;
        }
        if let Some(w) = self.workers {
            cfg.train.workers = w;
        }
        if let Some(w) = self.walkers {
            cfg.train.walkers_per_worker = w;
        }
        cfg.validate()?;
        Ok(*cfg != before)
    }
}
