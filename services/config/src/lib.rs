//! A run's configuration, touching no file: one TOML text of sections,
//! parsed and checked here (every refusal names its key), printed back,
//! hashed and compared key by key. `[walker]` is `walker`'s own type; the
//! `[agent]` ([`agent`]) and `[net]` ([`net`]) tables' types live here so
//! that reading a config builds neither candle nor zenoh; `[run]` and
//! `[train]` are [`run`]'s. [`Overrides`] is the one place command-line
//! flags change keys. `runs` reads the files; `agent` learns with what the
//! tables say (eq. 5 and the judge rule are its).

pub mod agent;
mod error;
pub mod net;
pub mod run;

pub use agent::{param_count, AgentConfig, MAX_PARAMS};
pub use error::ConfigError;
pub use net::{NetConfig, Wire};
pub use run::{ApplyMode, RunConfig, RunSection, TrainConfig, WalkerGradients};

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
