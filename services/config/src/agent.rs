//! The `[agent]` table of a run's TOML: networks, losses, exploration,
//! the settings of the update period (`[agent.period]`) and the
//! optimizer. The `agent` crate learns with them (eq. 5 itself is
//! `agent::period`'s); this crate only holds and checks them, so that
//! reading a run's config builds no candle.

use serde::{Deserialize, Serialize};
use walker::{ObsScaling, Range, Variant};

use crate::ConfigError;

/// Parameters of the actor and the critic (`obs_dim` inputs, `hidden`
/// widths; the actor's head has `2 · act_dim` outputs, the critic's one),
/// weights and biases: the length of every weights and gradient vector.
pub fn param_count(obs_dim: usize, act_dim: usize, hidden: &[usize]) -> usize {
    let net = |out: usize| {
        let mut fan_in = obs_dim;
        let mut n = 0;
        for &h in hidden {
            n += h * fan_in + h;
            fan_in = h;
        }
        n + out * fan_in + out
    };
    net(2 * act_dim) + net(1)
}

/// The most parameters the networks may have: a weights or gradient message
/// carries them as f32 and must stay under `proto::MAX_MESSAGE_BYTES`
/// (64 MiB), with room for its header.
pub const MAX_PARAMS: usize = (proto::MAX_MESSAGE_BYTES - (1 << 20)) / 4;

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
    /// The actor's distribution on the action box (docs/MODEL.md).
    pub policy: PolicyKind,
    /// Weight of the penalty `Σ max(|m| − mu_bound, 0)²` on the actor
    /// head's pre-squash mean `m` (0: no penalty).
    pub mu_penalty: f64,
    /// Where that penalty starts, in pre-squash units (`tanh(1.5) ≈ 0.905`
    /// of the box).
    pub mu_bound: f64,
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
            policy: PolicyKind::default(),
            mu_penalty: 0.0,
            mu_bound: 1.5,
            obs: ObsScaling::default(),
            nominal_step_time: 0.7,
            reset_theta_dot: Range::new(1.25, 1.5),
            target_reward: 150.0,
            period: UpdatePeriod::default(),
            optimizer: OptimizerConfig::default(),
        }
    }
}

/// The actor's distribution over the action box `[−1, 1]ᵏ`, from the
/// head's outputs `m` (a mean) and `σ` (softplus plus the floor).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PolicyKind {
    /// The paper's: a Gaussian `N(tanh m, σ)` whose samples are clipped to
    /// the box; its log-likelihood is the Gaussian's. Near the box's edge
    /// `tanh` gives the gradient nothing back (`1 − tanh² m → 0`).
    Gaussian,
    /// A squashed Gaussian (as SAC's): `u ~ N(m, σ)`, action `tanh u`, the
    /// log-likelihood by the change of variables, and the entropy bonus on
    /// the action's own entropy, `H[u] + E[Σ log(1 − tanh² u)]`, which pulls
    /// `m` back from the edge. The default.
    #[default]
    Squashed,
    /// A Gaussian on the head's own mean, as SB3's PPO and A2C: `u ~ N(m,
    /// σ)`, action `clip(u, −1, 1)`, the log-likelihood the Gaussian's of
    /// `u`, the deterministic action `clip(m, −1, 1)`. Nothing pulls `m`
    /// back from the edge, so a mean past it acts the edge exactly.
    Clipped,
}

fn bad(key: &str, reason: String) -> ConfigError {
    ConfigError {
        key: key.to_string(),
        reason,
    }
}

impl AgentConfig {
    /// Checks every field; the error names the dotted key.
    pub fn validate(&self) -> Result<(), ConfigError> {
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
            ("agent.mu_penalty", self.mu_penalty),
            ("agent.mu_bound", self.mu_bound),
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
        self.check_obs()?;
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
        self.check_size()?;
        self.optimizer.validate("agent.optimizer")?;
        Ok(())
    }

    /// The observation's scales and centres, the nominal step time and the
    /// target reward.
    fn check_obs(&self) -> Result<(), ConfigError> {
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
        Ok(())
    }

    /// The networks fit a message.
    fn check_size(&self) -> Result<(), ConfigError> {
        let params = param_count(self.variant.obs_dim(), self.variant.act_dim(), &self.hidden);
        if params > MAX_PARAMS {
            return Err(bad(
                "agent.hidden",
                format!(
                    "{:?} gives {params} parameters; at most {MAX_PARAMS} fit a weights or gradient message (64 MiB)",
                    self.hidden
                ),
            ));
        }
        Ok(())
    }
}

/// Which optimizer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OptimizerKind {
    /// `g ← α g + (1−α) ∇²`, `θ ← θ − lr ∇ / √(g + ε)`.
    Rmsprop,
    /// Adam with bias correction.
    Adam,
}

/// Hyper-parameters of the optimizer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimizerConfig {
    /// `rmsprop` or `adam`.
    pub kind: OptimizerKind,
    /// Learning rate of the actor's parameters.
    pub actor_lr: f64,
    /// Learning rate of the critic's parameters.
    pub critic_lr: f64,
    /// Clip the actor's and the critic's gradient to this L2 norm each
    /// (0 turns clipping off).
    pub max_grad_norm: f64,
    /// RMSProp's decay α, or Adam's β₂.
    pub decay: f64,
    /// Adam's β₁ (unused by RMSProp).
    pub momentum: f64,
    /// ε in the denominator.
    pub eps: f64,
}

impl Default for OptimizerConfig {
    fn default() -> Self {
        Self {
            kind: OptimizerKind::Adam,
            actor_lr: 1e-4,
            critic_lr: 1e-3,
            max_grad_norm: 0.0,
            decay: 0.999,
            momentum: 0.9,
            eps: 1e-8,
        }
    }
}

impl OptimizerConfig {
    /// Checks every field; the error names it.
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let bad = |k: &str, r: &str| ConfigError {
            key: format!("{prefix}.{k}"),
            reason: r.into(),
        };
        for (k, v) in [
            ("actor_lr", self.actor_lr),
            ("critic_lr", self.critic_lr),
            ("eps", self.eps),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(k, &format!("must be a finite number > 0, got {v}")));
            }
        }
        if !(self.max_grad_norm.is_finite() && self.max_grad_norm >= 0.0) {
            return Err(bad("max_grad_norm", "must be a finite number >= 0"));
        }
        for (k, v) in [("decay", self.decay), ("momentum", self.momentum)] {
            if !(v.is_finite() && (0.0..1.0).contains(&v)) {
                return Err(bad(k, &format!("must be in [0, 1), got {v}")));
            }
        }
        Ok(())
    }
}

/// How long a worker's segment is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UpdatePeriod {
    /// `reward` (eq. 5, experiment A) or `fixed` (experiment B).
    pub mode: PeriodMode,
    /// The base period: 10 in the paper.
    pub base: usize,
    /// The fraction of the target reward past which the period grows: 0.8.
    pub factor: f64,
}

/// Eq. (5) or a fixed period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PeriodMode {
    /// `N = base` while `C_v ≤ factor·T_v`, else `base + C_v − factor·T_v`.
    Reward,
    /// `N = base` always.
    Fixed,
}

impl Default for UpdatePeriod {
    fn default() -> Self {
        Self {
            mode: PeriodMode::Reward,
            base: 10,
            factor: 0.8,
        }
    }
}
