//! The policy: observation scaling, the actor's Gaussian, the action mapping.

use std::sync::{Arc, Mutex};

use candle_core::DType;
use rand::Rng;
use rand_distr::StandardNormal;
use walker::{Action, ActionRanges, ObsScaling, StepStart, Variant, WalkerConfig};

use crate::config::{AgentConfig, PolicyKind};
use crate::error::AgentError;
use crate::kernel::{Kernel, Panels};
use crate::loss::{Batch, LossParts, LossWeights};
use crate::networks::{Init, Net, NetShape};

/// Networks plus everything needed to run them on the walker.
#[derive(Debug)]
pub struct Policy {
    /// Actor and critic.
    pub net: Net,
    /// State/action variant.
    pub variant: Variant,
    /// Observation scaling.
    pub obs: ObsScaling,
    /// Action ranges.
    pub ranges: ActionRanges,
    /// `T_s` shown at an episode start.
    pub nominal_step_time: f64,
    /// The robot the policy is made for (hip model, parameters, ranges).
    pub walker: WalkerConfig,
    /// The hand-written passes over the net's flat weights.
    kernel: Kernel,
    /// The actor packed for single acts, once the weights have served
    /// [`PACK_AFTER`] of them (each clone has its own).
    acting: Mutex<Acting>,
}

/// Single acts on the same weights after which [`Policy::act`] packs the
/// actor ([`Kernel::pack_actor`]). For the paper's networks packing takes
/// about 8 µs, what 10 packed acts save (`cargo bench -p agent`), so
/// weights that serve one short segment stay unpacked, and weights that
/// serve a long segment, a judgement or an evaluation are packed after
/// this many acts.
pub const PACK_AFTER: u32 = 64;

/// Which weights the single acts ran on, how many, and their packed actor.
#[derive(Debug, Default)]
struct Acting {
    at: Option<(usize, u64)>,
    acts: u32,
    panels: Option<Arc<Panels>>,
}

impl Clone for Policy {
    fn clone(&self) -> Self {
        Self {
            net: self.net.clone(),
            variant: self.variant,
            obs: self.obs,
            ranges: self.ranges,
            nominal_step_time: self.nominal_step_time,
            walker: self.walker.clone(),
            kernel: self.kernel.clone(),
            acting: Mutex::default(),
        }
    }
}

/// One chosen action.
#[derive(Debug, Clone, PartialEq)]
pub struct Choice {
    /// The raw Gaussian sample: for the paper's Gaussian in `[−1, 1]`
    /// units before clipping, for the squashed one before `tanh`. Its
    /// log-probability is what the policy gradient uses.
    pub raw: Vec<f64>,
    /// The physical action after squashing or clipping, and mapping.
    pub action: Action,
}

impl Policy {
    /// Fresh networks for `cfg` (f32), initialised from `seed`.
    pub fn new(cfg: &AgentConfig, walker: &WalkerConfig, seed: u64) -> Result<Self, AgentError> {
        Self::with_dtype(cfg, walker, seed, DType::F32)
    }

    /// As [`Policy::new`] with a chosen element type (F64 for gradient checks).
    pub fn with_dtype(
        cfg: &AgentConfig,
        walker: &WalkerConfig,
        seed: u64,
        dtype: DType,
    ) -> Result<Self, AgentError> {
        let shape = NetShape {
            obs_dim: cfg.variant.obs_dim(),
            act_dim: cfg.variant.act_dim(),
            hidden: cfg.hidden.clone(),
        };
        let init = Init {
            seed,
            mu_scale: cfg.mu_init_scale,
            sigma_init: cfg.sigma_init,
            sigma_min: cfg.sigma_min,
            policy: cfg.policy,
        };
        Ok(Self::from_parts(
            Net::new(shape, init, dtype)?,
            cfg.variant,
            cfg.obs,
            ActionRanges::of(walker),
            cfg.nominal_step_time,
            walker.clone(),
        ))
    }

    /// Assembles a policy from its parts.
    pub fn from_parts(
        net: Net,
        variant: Variant,
        obs: ObsScaling,
        ranges: ActionRanges,
        nominal_step_time: f64,
        walker: WalkerConfig,
    ) -> Self {
        let kernel = Kernel::new(net.shape(), net.sigma_min(), net.policy());
        Self {
            net,
            variant,
            obs,
            ranges,
            nominal_step_time,
            walker,
            kernel,
            acting: Mutex::default(),
        }
    }

    /// A copy with its own variables.
    pub fn deep_clone(&self) -> Result<Self, AgentError> {
        Ok(Self::from_parts(
            self.net.deep_clone()?,
            self.variant,
            self.obs,
            self.ranges,
            self.nominal_step_time,
            self.walker.clone(),
        ))
    }

    /// The scaled observation of a step start, given the previous step time.
    pub fn observe(&self, s: StepStart, last_step_time: f64) -> Vec<f64> {
        self.obs.observe(self.variant, s, last_step_time)
    }

    /// Maps `[−1, 1]` units (clipped) to a physical action; `Sa` is the
    /// walker's `sa_absent` when the variant has none.
    pub fn to_action(&self, u: &[f64]) -> Action {
        self.ranges.to_action(self.variant, u)
    }

    /// A raw sample in `[−1, 1]` units: itself for the paper's Gaussian
    /// (clipped when mapped), `tanh` of it for the squashed one.
    pub fn squash(&self, raw: &[f64]) -> Vec<f64> {
        match self.net.policy() {
            PolicyKind::Gaussian | PolicyKind::Clipped => raw.to_vec(),
            PolicyKind::Squashed => raw.iter().map(|x| x.tanh()).collect(),
        }
    }

    /// `(μ, σ)` for one observation, by the hand-written kernel over the
    /// flat f32 weights (the path acting takes; equal to
    /// [`Policy::distribution`] to f32 rounding).
    pub fn distribution_fast(&self, obs: &[f64]) -> Result<(Vec<f64>, Vec<f64>), AgentError> {
        if obs.len() != self.net.shape().obs_dim {
            return Err(AgentError::Shape(format!(
                "observation has {} numbers, expected {}",
                obs.len(),
                self.net.shape().obs_dim
            )));
        }
        let at = self.net.generation();
        let w = self.net.shared_weights()?;
        match self.packed(at, &w)? {
            Some(panels) => self.kernel.actor_packed(&panels, obs),
            None => self.kernel.actor(&w, obs, 1),
        }
    }

    /// Whether the next single act runs on the packed actor: the current
    /// weights have served more than [`PACK_AFTER`] acts.
    pub fn acting_is_packed(&self) -> bool {
        let at = self.net.generation();
        self.acting
            .lock()
            .map(|a| a.at == Some(at) && a.panels.is_some())
            .unwrap_or(false)
    }

    /// Counts a single act on the weights `w` of generation `at`, and gives
    /// their packed actor once they have served [`PACK_AFTER`] acts.
    fn packed(&self, at: (usize, u64), w: &[f32]) -> Result<Option<Arc<Panels>>, AgentError> {
        let Ok(mut a) = self.acting.lock() else {
            return Ok(None);
        };
        if a.at != Some(at) {
            *a = Acting {
                at: Some(at),
                ..Acting::default()
            };
        }
        a.acts = a.acts.saturating_add(1);
        if a.panels.is_none() && a.acts > PACK_AFTER {
            a.panels = Some(Arc::new(self.kernel.pack_actor(w)?));
        }
        Ok(a.panels.clone())
    }

    /// `(μ, σ)` for one observation, through candle.
    pub fn distribution(&self, obs: &[f64]) -> Result<(Vec<f64>, Vec<f64>), AgentError> {
        let x = self.net.batch(obs, 1)?;
        let (mu, sigma) = self.net.actor(&x)?;
        let mu = mu.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
        let sigma = sigma
            .to_dtype(DType::F64)?
            .flatten_all()?
            .to_vec1::<f64>()?;
        Ok((mu, sigma))
    }

    /// Samples an action from `N(μ, σ)` with `rng`, or takes `μ` when `rng`
    /// is `None` (the deterministic mode of evaluation).
    pub fn act<R: Rng>(&self, obs: &[f64], rng: Option<&mut R>) -> Result<Choice, AgentError> {
        let (mu, sigma) = self.distribution_fast(obs)?;
        self.choose(&mu, &sigma, rng, 0)
    }

    /// The choice from one row's `(μ, σ)`: a sample drawn with `rng`, or
    /// `μ` without one; a non-finite action is an error at `first` + its
    /// index (the row's place in a batch).
    fn choose<R: Rng>(
        &self,
        mu: &[f64],
        sigma: &[f64],
        rng: Option<&mut R>,
        first: usize,
    ) -> Result<Choice, AgentError> {
        let raw: Vec<f64> = match rng {
            Some(rng) => mu
                .iter()
                .zip(sigma)
                .map(|(m, s)| {
                    let z: f64 = rng.sample(StandardNormal);
                    m + s * z
                })
                .collect(),
            None => mu.to_vec(),
        };
        if let Some(i) = raw.iter().position(|x| !x.is_finite()) {
            return Err(AgentError::NonFinite {
                what: "action",
                index: first + i,
            });
        }
        let action = self.to_action(&self.squash(&raw));
        Ok(Choice { raw, action })
    }

    /// [`Policy::act`] for `n = rngs.len()` observations (`obs`, `n × obs`
    /// row-major) in one forward pass, row `r` sampled with `rngs[r]`: the
    /// kernel computes every row as it computes a single one, so each
    /// choice is bit for bit what `act` on that row with that generator
    /// gives, while each weight is loaded once for 4 rows.
    pub fn act_batch<R: Rng>(
        &self,
        obs: &[f64],
        rngs: &mut [&mut R],
    ) -> Result<Vec<Choice>, AgentError> {
        let n = rngs.len();
        let (mu, sigma) = self.kernel.actor(&self.net.shared_weights()?, obs, n)?;
        let a = mu.len() / n.max(1);
        rngs.iter_mut()
            .enumerate()
            .map(|(r, rng)| {
                let row = r * a..(r + 1) * a;
                self.choose(&mu[row.clone()], &sigma[row], Some(&mut **rng), r * a)
            })
            .collect()
    }

    /// The critic's values of `n` observations (`n × obs` row-major) in one
    /// pass, each as [`Policy::value_fast`] gives it.
    pub fn values_fast(&self, obs: &[f64], n: usize) -> Result<Vec<f64>, AgentError> {
        self.kernel.critic(&self.net.shared_weights()?, obs, n)
    }

    /// σ of each action (`[−1, 1]` units) with flat `weights` at the
    /// judge's start state (`θ = −α/2`, `θ̇ = theta_dot0`, `T_s` nominal):
    /// one number per action for the curves, without loading the weights.
    pub fn sigma_at(&self, weights: &[f32], theta_dot0: f64) -> Result<Vec<f64>, AgentError> {
        let start = StepStart {
            theta: -self.walker.alpha / 2.0,
            theta_dot: theta_dot0,
        };
        let obs = self.observe(start, self.nominal_step_time);
        Ok(self.kernel.actor(weights, &obs, 1)?.1)
    }

    /// The critic's value of one observation, by the kernel.
    pub fn value_fast(&self, obs: &[f64]) -> Result<f64, AgentError> {
        Ok(self.values_fast(obs, 1)?[0])
    }

    /// The A3C gradient of a batch by the kernel (the function
    /// [`crate::loss::gradient`] takes through candle), as the f32 vector
    /// that goes on the wire; a non-finite entry is an error.
    pub fn gradient_fast(
        &self,
        b: &Batch,
        w: LossWeights,
    ) -> Result<(Vec<f32>, LossParts), AgentError> {
        let mut g = Vec::new();
        let parts = self.gradient_fast_into(b, w, &mut g)?;
        Ok((g, parts))
    }

    /// [`Policy::gradient_fast`] into `g` (resized to the parameter count):
    /// a buffer the caller keeps saves an allocation, and its page faults,
    /// per gradient.
    pub fn gradient_fast_into(
        &self,
        b: &Batch,
        w: LossWeights,
        g: &mut Vec<f32>,
    ) -> Result<LossParts, AgentError> {
        g.clear();
        g.resize(self.kernel.len(), 0.0);
        let parts = self.kernel.gradient(&self.net.shared_weights()?, b, w, g)?;
        // a vectorized scan first, the index only when there is one
        if !proto::all_finite(g) {
            let i = g.iter().position(|x| !x.is_finite()).unwrap_or(0);
            return Err(AgentError::NonFinite {
                what: "gradient",
                index: i,
            });
        }
        Ok(parts)
    }

    /// The critic's value of one observation, through candle.
    pub fn value(&self, obs: &[f64]) -> Result<f64, AgentError> {
        let x = self.net.batch(obs, 1)?;
        let v = self.net.critic(&x)?;
        Ok(v.to_dtype(DType::F64)?.to_vec1::<f64>()?[0])
    }
}
