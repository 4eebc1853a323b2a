//! A run's configuration: one TOML file, composed of its sections
//! (`[walker]` from `walker`; `[agent]` and `[net]`, held in this crate's
//! [`crate::agent`] and [`crate::net`] so that no candle or zenoh is built
//! to read them) and the run's own `[run]` and `[train]` tables.

use serde::{Deserialize, Serialize};

use crate::error::ConfigError;

fn bad(key: &str, reason: String) -> ConfigError {
    ConfigError {
        key: key.to_string(),
        reason,
    }
}

/// The `[run]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// Run id: the zenoh keys are `biped/<name>/…`, the directory `runs/<name>`.
    pub name: String,
    /// Seed of the initial weights and of every worker.
    pub seed: u64,
    /// Parent directory of run directories.
    pub dir: String,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            name: "default".into(),
            seed: 1,
            dir: "runs".into(),
        }
    }
}

/// The `[train]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// The training cycle: episodes over all workers.
    pub episodes: u64,
    /// Worker processes `biped train` starts.
    pub workers: usize,
    /// Judge the deterministic policy every this many episodes (0: never).
    pub judge_every: u64,
    /// Steps a judged policy must walk to count as solved.
    pub judge_steps: u64,
    /// `θ̇₀` of a judged run.
    pub judge_theta_dot0: f64,
    /// End training as soon as a judged policy walks `judge_steps`.
    pub stop_when_solved: bool,
    /// Drop gradients more than this many versions old (0: keep all).
    pub max_staleness: u64,
    /// After sending a gradient, a worker waits up to this long (ms) for the
    /// weights that include it before its next segment (A3C's per-segment
    /// synchronisation); 0: never wait, fully asynchronous.
    pub sync_timeout_ms: u64,
    /// Bounded policy lag (as Sample Factory's `max_policy_lag`, counted
    /// in this worker's rounds: one segment of each of its walkers): a
    /// worker computes its next round while up to this many of its rounds
    /// are not wholly in the weights it holds, and waits (up to
    /// `sync_timeout_ms`) only at the bound. 1 (the default): a round
    /// waits for its gradients' round trip, as the paper's worker waits for
    /// each (with one walker per worker it is the paper's). In `1..=8`.
    pub max_policy_lag: u64,
    /// Walkers each worker process runs: every round, each walker runs its
    /// own eq. (5) segment on the same weights. In `1..=64`; 1: the paper's
    /// one walker per worker.
    pub walkers_per_worker: usize,
    /// What a round sends: `each` walker's segment gradient as its own
    /// message (A3C's actor-learners, several to a process: one optimizer
    /// step per segment, as the paper's), or one gradient of the walkers'
    /// `sum`med loss (one message and one step per round).
    pub walker_gradients: WalkerGradients,
    /// How the server applies gradients: `each` (A3C: one optimizer step
    /// per gradient) or `sum` (one step with the sum of the gradients it
    /// drained in one round: fewer, larger steps when many arrive at once).
    pub apply: ApplyMode,
    /// Seconds between checkpoints.
    pub checkpoint_every_s: f64,
    /// Checkpoints kept.
    pub keep_checkpoints: usize,
    /// Progress messages per second.
    pub progress_hz: f64,
    /// A fresh run starts once this many workers are alive: until then the
    /// server sends no weights (and answers no weight query), so that no
    /// worker trains ahead of the others. 0 or 1: at once. A resumed run
    /// (a checkpoint was loaded) never waits: a worker lost meanwhile would
    /// hold it up for good.
    pub wait_for_workers: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            episodes: 2000,
            workers: 3,
            judge_every: 5,
            judge_steps: 5500,
            judge_theta_dot0: 1.25,
            stop_when_solved: true,
            max_staleness: 0,
            sync_timeout_ms: 1000,
            max_policy_lag: 1,
            walkers_per_worker: 1,
            walker_gradients: WalkerGradients::Each,
            apply: ApplyMode::Each,
            checkpoint_every_s: 2.0,
            keep_checkpoints: 3,
            progress_hz: 4.0,
            wait_for_workers: 0,
        }
    }
}

/// `train.walker_gradients`: a gradient per walker's segment, or one of
/// the round's summed loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WalkerGradients {
    /// One gradient per walker's segment.
    #[default]
    Each,
    /// One gradient of the walkers' summed loss.
    Sum,
}

impl TrainConfig {
    /// Gradient messages one round of a worker sends.
    pub fn gradients_per_round(&self) -> usize {
        match self.walker_gradients {
            WalkerGradients::Each => self.walkers_per_worker.max(1),
            WalkerGradients::Sum => 1,
        }
    }

    /// The most gradients a worker keeping to its policy lag has in flight.
    pub fn gradients_in_flight(&self) -> usize {
        self.max_policy_lag as usize * self.gradients_per_round()
    }
}

/// `train.apply`: one optimizer step per gradient, or per round's sum.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ApplyMode {
    /// One step per gradient (A3C).
    #[default]
    Each,
    /// One step with the sum of a round's gradients.
    Sum,
}

/// A whole run's configuration: one TOML file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// `[run]`
    pub run: RunSection,
    /// `[walker]`: the simulator.
    pub walker: walker::WalkerConfig,
    /// `[agent]`: networks, losses, optimizer.
    pub agent: crate::agent::AgentConfig,
    /// `[train]`: the training cycle and the server's duties.
    pub train: TrainConfig,
    /// `[net]`: endpoints.
    pub net: crate::net::NetConfig,
}

impl RunConfig {
    /// Parses TOML; an unknown key, a wrong type or a bad value is an error
    /// that names the key (the caller adds the file).
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let de = toml::Deserializer::new(text);
        let cfg: RunConfig = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            let e = e.into_inner();
            let reason = e.message().trim().to_string();
            let line = e.span().map(|sp| {
                let a = sp.start.min(text.len());
                (text[..a].matches('\n').count() + 1, sp)
            });
            // the key's path (`agent.sigma_init`), or for an unknown key the
            // text the parser points at
            let key = match (&line, path.as_str()) {
                (Some((_, sp)), p)
                    if reason.starts_with("unknown field") || p == "." || p.is_empty() =>
                {
                    let (a, b) = (sp.start.min(text.len()), sp.end.min(text.len()));
                    let at = text[a..b].trim();
                    if p == "." || p.is_empty() {
                        at.to_string()
                    } else if p == at || p.ends_with(&format!(".{at}")) {
                        // the path already names the unknown key
                        p.to_string()
                    } else {
                        format!("{p}.{at}")
                    }
                }
                (_, p) => p.to_string(),
            };
            ConfigError {
                key: if key.is_empty() { "(file)".into() } else { key },
                reason: match line {
                    Some((l, _)) => format!("(line {l}): {reason}"),
                    None => reason,
                },
            }
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The resolved configuration as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// Every key whose value differs between this config and `other` (the
    /// TOML of another resolved config), as `key: other → this`, in key
    /// order; a key only one of them has shows `(none)` on the other side.
    pub fn differences(&self, other: &str) -> Vec<String> {
        fn flatten(
            prefix: &str,
            v: &toml::Value,
            out: &mut std::collections::BTreeMap<String, String>,
        ) {
            match v {
                toml::Value::Table(t) => {
                    for (k, v) in t {
                        let key = if prefix.is_empty() {
                            k.clone()
                        } else {
                            format!("{prefix}.{k}")
                        };
                        flatten(&key, v, out);
                    }
                }
                v => {
                    out.insert(prefix.to_string(), v.to_string());
                }
            }
        }
        let table = |text: &str| {
            let mut out = std::collections::BTreeMap::new();
            if let Ok(v) = text.parse::<toml::Table>() {
                flatten("", &toml::Value::Table(v), &mut out);
            }
            out
        };
        let (mine, theirs) = (table(&self.to_toml()), table(other));
        let keys: std::collections::BTreeSet<&String> = mine.keys().chain(theirs.keys()).collect();
        let none = "(none)".to_string();
        keys.into_iter()
            .filter_map(|k| {
                let (a, b) = (theirs.get(k).unwrap_or(&none), mine.get(k).unwrap_or(&none));
                (a != b).then(|| format!("{k}: {a} → {b}"))
            })
            .collect()
    }

    /// A short hash of the resolved configuration.
    pub fn hash(&self) -> String {
        format!("{:08x}", crc32fast::hash(self.to_toml().as_bytes()))
    }

    /// Checks every section.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !proto::keys::valid_id(&self.run.name) {
            return Err(bad(
                "run.name",
                format!(
                    "must be 1–64 characters of [A-Za-z0-9_.-], got `{}`",
                    self.run.name
                ),
            ));
        }
        if self.run.dir.is_empty() {
            return Err(bad("run.dir", "must not be empty".into()));
        }
        self.walker.validate().map_err(|e| match e {
            walker::WalkerError::Config { field, reason } => {
                bad(&format!("walker.{field}"), reason)
            }
            other => bad("walker", other.to_string()),
        })?;
        self.agent.validate()?;
        self.train.validate()?;
        for (k, v) in [
            ("net.listen", &self.net.listen),
            ("net.connect", &self.net.connect),
        ] {
            if !v.contains('/') {
                return Err(bad(
                    k,
                    format!("must be a zenoh endpoint like tcp/127.0.0.1:7447, got `{v}`"),
                ));
            }
        }
        Ok(())
    }
}

impl TrainConfig {
    /// Checks the `[train]` table.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_counts()?;
        self.check_judging()?;
        self.check_schedules()
    }

    /// Episodes, workers, walkers, the policy lag and the sync timeout.
    fn check_counts(&self) -> Result<(), ConfigError> {
        let t = self;
        if t.episodes == 0 {
            return Err(bad("train.episodes", "must be at least 1".into()));
        }
        if t.workers == 0 || t.workers > 256 {
            return Err(bad(
                "train.workers",
                format!("must be in 1..=256, got {}", t.workers),
            ));
        }
        if t.wait_for_workers > 256 {
            return Err(bad(
                "train.wait_for_workers",
                format!(
                    "must be in 0..=256 (0: start at once), got {}",
                    t.wait_for_workers
                ),
            ));
        }
        if !(1..=MAX_POLICY_LAG).contains(&t.max_policy_lag) {
            return Err(bad(
                "train.max_policy_lag",
                format!(
                    "must be in 1..={MAX_POLICY_LAG} (1: wait for every gradient's round trip), got {}",
                    t.max_policy_lag
                ),
            ));
        }
        if !(1..=64).contains(&t.walkers_per_worker) {
            return Err(bad(
                "train.walkers_per_worker",
                format!("must be in 1..=64, got {}", t.walkers_per_worker),
            ));
        }
        if t.sync_timeout_ms > 600_000 {
            return Err(bad(
                "train.sync_timeout_ms",
                format!("must be at most 600000 (10 min), got {}", t.sync_timeout_ms),
            ));
        }
        Ok(())
    }

    /// The judge's start and length.
    fn check_judging(&self) -> Result<(), ConfigError> {
        let t = self;
        if !(t.judge_theta_dot0.is_finite()
            && t.judge_theta_dot0 > 0.0
            && t.judge_theta_dot0 <= 10.0)
        {
            return Err(bad(
                "train.judge_theta_dot0",
                format!("must be in (0, 10], got {}", t.judge_theta_dot0),
            ));
        }
        if t.judge_every > 0 && !(1..=MAX_JUDGE_STEPS).contains(&t.judge_steps) {
            return Err(bad(
                "train.judge_steps",
                format!(
                    "must be in 1..={MAX_JUDGE_STEPS} when judging, got {}",
                    t.judge_steps
                ),
            ));
        }
        Ok(())
    }

    /// Checkpoints and progress.
    fn check_schedules(&self) -> Result<(), ConfigError> {
        let t = self;
        if !(t.checkpoint_every_s.is_finite() && (0.01..=86_400.0).contains(&t.checkpoint_every_s))
        {
            return Err(bad(
                "train.checkpoint_every_s",
                format!(
                    "must be in [0.01, 86400] seconds, got {}",
                    t.checkpoint_every_s
                ),
            ));
        }
        if !(1..=1000).contains(&t.keep_checkpoints) {
            return Err(bad(
                "train.keep_checkpoints",
                format!("must be in 1..=1000, got {}", t.keep_checkpoints),
            ));
        }
        if !(t.progress_hz.is_finite() && (0.01..=100.0).contains(&t.progress_hz)) {
            return Err(bad(
                "train.progress_hz",
                format!("must be in [0.01, 100], got {}", t.progress_hz),
            ));
        }
        Ok(())
    }
}

/// The most steps a judgement may walk (a judgement runs on the server's
/// learning thread).
pub const MAX_JUDGE_STEPS: u64 = 1_000_000;

/// The largest `train.max_policy_lag` (the server's inbox keeps
/// [`TrainConfig::gradients_in_flight`] + 4 gradients per worker, so a
/// worker at its bound is never shed).
pub const MAX_POLICY_LAG: u64 = 8;

impl TrainConfig {
    /// Time between progress messages (`1 / progress_hz`); valid for a
    /// validated config.
    pub fn progress_every(&self) -> std::time::Duration {
        std::time::Duration::try_from_secs_f64(1.0 / self.progress_hz)
            .unwrap_or(std::time::Duration::from_secs(100))
    }

    /// Time between checkpoints.
    pub fn checkpoint_every(&self) -> std::time::Duration {
        std::time::Duration::try_from_secs_f64(self.checkpoint_every_s)
            .unwrap_or(std::time::Duration::from_secs(86_400))
    }

    /// A worker's wait for the weights that include its gradient.
    pub fn sync_timeout(&self) -> std::time::Duration {
        std::time::Duration::from_millis(self.sync_timeout_ms)
    }
}
