//! The learner: the weights, their version and the optimizer, as the
//! parameter server holds them (`a3c::ServerState`).

use crate::config::AgentConfig;
use crate::error::AgentError;
use crate::optim::{Optimizer, UpdateStats};
use crate::policy::Policy;

/// The parameter server's state: the weights, their version, the optimizer.
#[derive(Debug, Clone)]
pub struct Learner {
    /// Current weights, flat.
    pub weights: Vec<f32>,
    /// Bumped by every applied gradient.
    pub version: u64,
    /// The optimizer and its moments.
    pub optimizer: Optimizer,
}

impl Learner {
    /// A learner starting from `policy`'s weights.
    pub fn new(cfg: &AgentConfig, policy: &Policy) -> Result<Self, AgentError> {
        let weights = policy.net.weights()?;
        let optimizer = Optimizer::new(cfg.optimizer, weights.len(), policy.net.actor_len());
        Ok(Self {
            weights,
            version: 0,
            optimizer,
        })
    }

    /// Applies one gradient and bumps the version.
    pub fn apply(&mut self, grad: &[f32]) -> Result<UpdateStats, AgentError> {
        let st = self.optimizer.apply(&mut self.weights, grad)?;
        self.version += 1;
        Ok(st)
    }
}
