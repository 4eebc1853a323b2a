//! Running a policy on the walker without learning.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use walker::{FallKind, StepOutcome, Walker, WalkerConfig};

use crate::error::AgentError;
use crate::policy::Policy;

/// What an evaluation run did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    /// Completed steps before a fall (or the cap).
    pub steps_walked: u64,
    /// How it fell, if it did.
    pub fell: Option<FallKind>,
    /// Every completed step's time (s).
    pub step_times: Vec<f64>,
    /// Distance walked (m).
    pub distance: f64,
}

impl EvalResult {
    /// Mean speed in km/h.
    pub fn speed_kmh(&self) -> f64 {
        let t: f64 = self.step_times.iter().sum();
        if t > 0.0 {
            self.distance / t * 3.6
        } else {
            0.0
        }
    }
}

/// Walks at most `max_steps` from the reset `θ̇₀` with the policy's mean
/// action (`sample_seed: None`) or sampled actions.
pub fn evaluate(
    policy: &Policy,
    walker: &WalkerConfig,
    theta_dot0: f64,
    max_steps: u64,
    seed: u64,
    sample_seed: Option<u64>,
) -> Result<EvalResult, AgentError> {
    let mut rng = sample_seed.map(ChaCha8Rng::seed_from_u64);
    walk(
        walker,
        theta_dot0,
        max_steps,
        seed,
        policy.nominal_step_time,
        |s, last_t| {
            let o = policy.observe(s, last_t);
            Ok(policy.act(&o, rng.as_mut())?.action)
        },
    )
}

/// Walks at most `max_steps` from the reset `θ̇₀` (disturbance seed
/// `seed`) with the actions `act` gives for the step start and the previous
/// step time (`first_step_time` before the first step): any controller,
/// a network's ([`evaluate`]) or a table's ([`crate::table::TablePolicy`]).
pub fn walk(
    walker: &WalkerConfig,
    theta_dot0: f64,
    max_steps: u64,
    seed: u64,
    first_step_time: f64,
    mut act: impl FnMut(walker::StepStart, f64) -> Result<walker::Action, AgentError>,
) -> Result<EvalResult, AgentError> {
    let mut w = Walker::new(walker.clone())?;
    w.reset(seed, theta_dot0)?;
    let mut last_t = first_step_time;
    let mut out = EvalResult {
        steps_walked: 0,
        fell: None,
        step_times: Vec::new(),
        distance: 0.0,
    };
    while out.steps_walked < max_steps {
        match w.step(act(w.state(), last_t)?)? {
            StepOutcome::Walked(r) => {
                out.steps_walked += 1;
                out.step_times.push(r.step_time);
                out.distance += r.step_length;
                last_t = r.step_time;
            }
            StepOutcome::Fell { kind, .. } => {
                out.fell = Some(kind);
                break;
            }
        }
    }
    Ok(out)
}
