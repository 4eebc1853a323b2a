//! The `[agent]` table of a run's TOML: networks, losses, exploration and
//! the optimizer.

use serde::{Deserialize, Serialize};
use walker::{ObsScaling, Range, Variant};

use crate::error::AgentError;
use crate::optim::OptimizerConfig;
use crate::period::UpdatePeriod;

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
        let params = crate::networks::NetShape {
            obs_dim: self.variant.obs_dim(),
            act_dim: self.variant.act_dim(),
            hidden: self.hidden.clone(),
        }
        .len();
        if params > MAX_PARAMS {
            return Err(bad(
                "agent.hidden",
                format!(
                    "{:?} gives {params} parameters; at most {MAX_PARAMS} fit a weights or gradient message (64 MiB)",
                    self.hidden
                ),
            ));
        }
        self.optimizer.validate("agent.optimizer")?;
        Ok(())
    }
}
