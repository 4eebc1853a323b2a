//! The learning configuration (the `[agent]` and `[train]` tables of a run's
//! TOML).

use serde::{Deserialize, Serialize};
use walker::Range;

use crate::error::AgentError;
use crate::optim::OptimizerConfig;
use crate::period::UpdatePeriod;
use crate::variant::Variant;

/// Observation scaling: each input is `(x − center) / scale`, so that the
/// states a walking biped visits land in roughly `[−1, 1]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObsScaling {
    /// Center of `θ` at a step start (rad).
    pub theta_center: f64,
    /// Scale of `θ` (rad).
    pub theta_scale: f64,
    /// Center of `θ̇` at a step start (rad/s).
    pub theta_dot_center: f64,
    /// Scale of `θ̇` (rad/s).
    pub theta_dot_scale: f64,
    /// Center of the previous step time `T_s` (s).
    pub step_time_center: f64,
    /// Scale of `T_s` (s).
    pub step_time_scale: f64,
}

impl Default for ObsScaling {
    fn default() -> Self {
        Self {
            theta_center: -0.2,
            theta_scale: 0.1,
            theta_dot_center: 1.0,
            theta_dot_scale: 0.5,
            step_time_center: 0.7,
            step_time_scale: 0.2,
        }
    }
}

/// Networks, losses, exploration and the optimizer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentConfig {
    /// `s1`, `s2`, `s3` or `s4` (the paper's Table 2).
    pub variant: Variant,
    /// Hidden layer widths of both networks.
    pub hidden: Vec<usize>,
    /// Discount factor of the n-step returns.
    pub gamma: f64,
    /// Entropy bonus `β_e`.
    pub entropy_beta: f64,
    /// Weight of the critic loss.
    pub critic_weight: f64,
    /// The critic learns returns multiplied by this (so that its targets
    /// stay near `[0, 1]` whatever `γ`); the paper's reward is unchanged.
    pub return_scale: f64,
    /// Initial σ of every action, in `[−1, 1]` units.
    pub sigma_init: f64,
    /// Floor of σ.
    pub sigma_min: f64,
    /// Scale of the actor head's initial weights relative to the default
    /// uniform `±1/√fan_in` (1: μ starts as an ordinary random function of
    /// the state; a small value starts μ flat at the middle of the box).
    pub mu_init_scale: f64,
    /// Observation scaling.
    pub obs: ObsScaling,
    /// `T_s` the state shows at an episode start (s).
    pub nominal_step_time: f64,
    /// Training resets draw `θ̇₀` uniformly from this range (rad/s).
    pub reset_theta_dot: Range,
    /// Target reward `T_v`: an episode ends (a time limit) when its reward
    /// reaches it.
    pub target_reward: f64,
    /// Segment length: eq. (5) or fixed.
    pub period: UpdatePeriod,
    /// Optimizer at the parameter server.
    pub optimizer: OptimizerConfig,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            variant: Variant::S4,
            hidden: vec![300, 200],
            gamma: 0.99,
            entropy_beta: 0.01,
            critic_weight: 0.5,
            return_scale: 1.0,
            sigma_init: 0.1,
            sigma_min: 0.01,
            mu_init_scale: 1.0,
            obs: ObsScaling::default(),
            nominal_step_time: 0.7,
            reset_theta_dot: Range::new(1.25, 1.5),
            target_reward: 150.0,
            period: UpdatePeriod::default(),
            optimizer: OptimizerConfig::default(),
        }
    }
}

fn bad(key: &str, reason: String) -> AgentError {
    AgentError::Config {
        key: key.to_string(),
        reason,
    }
}

impl AgentConfig {
    /// Checks every field; the error names the dotted key.
    pub fn validate(&self) -> Result<(), AgentError> {
        if self.hidden.is_empty() || self.hidden.iter().any(|&h| h == 0 || h > 65536) {
            return Err(bad(
                "agent.hidden",
                format!(
                    "must be a non-empty list of widths in 1..=65536, got {:?}",
                    self.hidden
                ),
            ));
        }
        if !(self.gamma.is_finite() && self.gamma > 0.0 && self.gamma <= 1.0) {
            return Err(bad(
                "agent.gamma",
                format!("must be in (0, 1], got {}", self.gamma),
            ));
        }
        for (k, v) in [
            ("agent.entropy_beta", self.entropy_beta),
            ("agent.critic_weight", self.critic_weight),
            ("agent.return_scale", self.return_scale),
            ("agent.sigma_min", self.sigma_min),
            ("agent.mu_init_scale", self.mu_init_scale),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(k, format!("must be a finite number >= 0, got {v}")));
            }
        }
        if !(self.sigma_init.is_finite() && self.sigma_init > self.sigma_min) {
            return Err(bad(
                "agent.sigma_init",
                format!(
                    "must be finite and above sigma_min ({}), got {}",
                    self.sigma_min, self.sigma_init
                ),
            ));
        }
        let o = &self.obs;
        for (k, v) in [
            ("agent.obs.theta_scale", o.theta_scale),
            ("agent.obs.theta_dot_scale", o.theta_dot_scale),
            ("agent.obs.step_time_scale", o.step_time_scale),
            ("agent.nominal_step_time", self.nominal_step_time),
            ("agent.target_reward", self.target_reward),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(k, format!("must be a finite number > 0, got {v}")));
            }
        }
        for (k, v) in [
            ("agent.obs.theta_center", o.theta_center),
            ("agent.obs.theta_dot_center", o.theta_dot_center),
            ("agent.obs.step_time_center", o.step_time_center),
        ] {
            if !v.is_finite() {
                return Err(bad(k, format!("must be finite, got {v}")));
            }
        }
        let r = self.reset_theta_dot;
        if !(r.lo.is_finite() && r.hi.is_finite() && r.lo > 0.0 && r.hi >= r.lo && r.hi <= 10.0) {
            return Err(bad(
                "agent.reset_theta_dot",
                format!(
                    "must be a range 0 < lo <= hi <= 10, got [{}, {}]",
                    r.lo, r.hi
                ),
            ));
        }
        if self.period.base == 0 || self.period.base > 100_000 {
            return Err(bad(
                "agent.period.base",
                format!("must be in 1..=100000, got {}", self.period.base),
            ));
        }
        if !(self.period.factor.is_finite() && self.period.factor >= 0.0) {
            return Err(bad(
                "agent.period.factor",
                format!("must be a finite number >= 0, got {}", self.period.factor),
            ));
        }
        self.optimizer.validate("agent.optimizer")?;
        Ok(())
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
    /// Seconds between checkpoints.
    pub checkpoint_every_s: f64,
    /// Checkpoints kept.
    pub keep_checkpoints: usize,
    /// Progress messages per second.
    pub progress_hz: f64,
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
            checkpoint_every_s: 2.0,
            keep_checkpoints: 3,
            progress_hz: 4.0,
        }
    }
}

/// The `[net]` table: zenoh endpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetConfig {
    /// Where the parameter server listens.
    pub listen: String,
    /// Where workers and watchers connect.
    pub connect: String,
    /// An optional zenoh config file (JSON5) for TLS or authentication;
    /// the endpoints above are set on top of it.
    pub zenoh_config: Option<String>,
    /// The param-server refuses to start unless it listens on an encrypted
    /// (`quic/`) endpoint with a zenoh config that names a user/password
    /// dictionary and a listen certificate.
    pub require_auth: bool,
}

impl Default for NetConfig {
    fn default() -> Self {
        Self {
            listen: "tcp/127.0.0.1:7447".into(),
            connect: "tcp/127.0.0.1:7447".into(),
            zenoh_config: None,
            require_auth: false,
        }
    }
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
    pub agent: AgentConfig,
    /// `[train]`: the training cycle and the server's duties.
    pub train: TrainConfig,
    /// `[net]`: endpoints.
    pub net: NetConfig,
}

impl RunConfig {
    /// Parses TOML; an unknown key, a wrong type or a bad value is an error
    /// that names the key (the caller adds the file).
    pub fn from_toml(text: &str) -> Result<Self, AgentError> {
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
                    } else {
                        format!("{p}.{at}")
                    }
                }
                (_, p) => p.to_string(),
            };
            AgentError::Config {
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

    /// A short hash of the resolved configuration.
    pub fn hash(&self) -> String {
        format!("{:08x}", crc32fast::hash(self.to_toml().as_bytes()))
    }

    /// Checks every section.
    pub fn validate(&self) -> Result<(), AgentError> {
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
            other => AgentError::Walker(other),
        })?;
        self.agent.validate()?;
        let t = &self.train;
        if t.episodes == 0 {
            return Err(bad("train.episodes", "must be at least 1".into()));
        }
        if t.workers == 0 || t.workers > 256 {
            return Err(bad(
                "train.workers",
                format!("must be in 1..=256, got {}", t.workers),
            ));
        }
        if !(t.judge_theta_dot0.is_finite()
            && t.judge_theta_dot0 > 0.0
            && t.judge_theta_dot0 <= 10.0)
        {
            return Err(bad(
                "train.judge_theta_dot0",
                format!("must be in (0, 10], got {}", t.judge_theta_dot0),
            ));
        }
        if t.judge_every > 0 && t.judge_steps == 0 {
            return Err(bad(
                "train.judge_steps",
                "must be at least 1 when judging".into(),
            ));
        }
        if !(t.checkpoint_every_s.is_finite() && t.checkpoint_every_s > 0.0) {
            return Err(bad(
                "train.checkpoint_every_s",
                format!("must be > 0, got {}", t.checkpoint_every_s),
            ));
        }
        if t.keep_checkpoints == 0 {
            return Err(bad("train.keep_checkpoints", "must be at least 1".into()));
        }
        if !(t.progress_hz.is_finite() && t.progress_hz > 0.0 && t.progress_hz <= 100.0) {
            return Err(bad(
                "train.progress_hz",
                format!("must be in (0, 100], got {}", t.progress_hz),
            ));
        }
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
