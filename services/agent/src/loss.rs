//! n-step returns, the A3C losses and their gradient as one flat vector.

use candle_core::Tensor;

use crate::config::PolicyKind;
use crate::error::AgentError;
use crate::networks::{softplus, Net};

/// `ln(2π)`.
pub(crate) const LN_2PI: f64 = 1.837_877_066_409_345_3;

/// n-step discounted returns of a segment, computed backwards from
/// `bootstrap` (the critic's value of the state after the segment, or `None`
/// when the segment ended in a fall, where the return past it is 0).
pub fn n_step_returns(rewards: &[f64], bootstrap: Option<f64>, gamma: f64) -> Vec<f64> {
    let mut r = bootstrap.unwrap_or(0.0);
    let mut out = vec![0.0; rewards.len()];
    for (i, &rew) in rewards.iter().enumerate().rev() {
        r = rew + gamma * r;
        out[i] = r;
    }
    out
}

/// One training batch: a segment's observations, the raw (unclipped)
/// Gaussian samples in `[−1, 1]` units, and the returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// `n × obs`, row-major.
    pub obs: Vec<f64>,
    /// `n × act`, row-major: the samples whose log-probability is taken.
    pub actions: Vec<f64>,
    /// `n` returns.
    pub returns: Vec<f64>,
}

impl Batch {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.returns.len()
    }

    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.returns.is_empty()
    }
}

/// How the three terms are weighed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossWeights {
    /// Weight of the policy-gradient term `−log π(a|s)·(R − V)`.
    pub policy: f64,
    /// Weight `β_e` of the entropy bonus (the loss gets `−β_e·H`).
    pub entropy: f64,
    /// Weight of the critic loss `(R − V)²`.
    pub critic: f64,
    /// Weight of the penalty `max(|m| − mu_bound, 0)²` on each pre-squash
    /// mean `m` (0: none).
    pub mu_penalty: f64,
    /// Where that penalty starts.
    pub mu_bound: f64,
}

impl LossWeights {
    /// The penalty's slope at a pre-squash mean `m`.
    pub fn bound_slope(&self, m: f64) -> f64 {
        let over = m.abs() - self.mu_bound;
        if self.mu_penalty > 0.0 && over > 0.0 {
            2.0 * self.mu_penalty * over * m.signum()
        } else {
            0.0
        }
    }
}

/// Values of the terms, summed over the batch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossParts {
    /// `Σ −log π(a|s)·(R − V)` with `V` held fixed.
    pub policy: f64,
    /// `Σ H[π(·|s)]`.
    pub entropy: f64,
    /// `Σ (R − V)²`.
    pub critic: f64,
    /// Mean advantage `R − V`.
    pub mean_advantage: f64,
}

impl LossParts {
    /// The terms as means over `steps` steps, as the wire carries them
    /// (zeros for an empty batch).
    pub fn per_step(&self, steps: usize) -> proto::Losses {
        if steps == 0 {
            return proto::Losses::default();
        }
        let n = steps as f64;
        proto::Losses {
            policy: (self.policy / n) as f32,
            critic: (self.critic / n) as f32,
            entropy: (self.entropy / n) as f32,
        }
    }
}

struct Graph {
    policy: Tensor,
    entropy: Tensor,
    critic: Tensor,
    /// The pre-squash means `m`, `n × act`.
    means: Tensor,
    adv: Tensor,
}

/// `log(1 − tanh² x) = 2·(ln 2 − x − softplus(−2x))`, stable for any `x`.
fn ln_one_minus_tanh_sq(x: &Tensor) -> candle_core::Result<Tensor> {
    ((x + softplus(&x.affine(-2.0, 0.0)?)?)?.neg()? + std::f64::consts::LN_2)?.affine(2.0, 0.0)
}

fn graph(net: &Net, b: &Batch) -> Result<Graph, AgentError> {
    let n = b.len();
    let act = net.shape().act_dim;
    if n == 0 {
        return Err(AgentError::Shape("empty batch".into()));
    }
    if b.actions.len() != n * act {
        return Err(AgentError::Shape(format!(
            "batch has {} action numbers, expected {n} × {act}",
            b.actions.len()
        )));
    }
    let x = net.batch(&b.obs, n)?;
    let dev = x.device().clone();
    let dt = net.dtype();
    let a = Tensor::from_slice(&b.actions, (n, act), &dev)?.to_dtype(dt)?;
    let ret = Tensor::from_slice(&b.returns, n, &dev)?.to_dtype(dt)?;
    let out = net.actor_out(&x)?;
    let (mu, sigma) = net.heads(&out)?;
    let v = net.critic(&x)?;
    let diff = (&ret - &v)?;
    let adv = diff.detach();
    let z = ((&a - &mu)? / &sigma)?;
    let log_sigma = sigma.log()?;
    // log N(a; μ, σ) summed over the action dimensions
    let mut logp = ((z.sqr()? * -0.5)? - &log_sigma)?
        .affine(1.0, -0.5 * LN_2PI)?
        .sum(1)?;
    let mut ent = log_sigma.affine(1.0, 0.5 + 0.5 * LN_2PI)?.sum(1)?;
    if net.policy() == PolicyKind::Squashed {
        // log π(tanh u) = log N(u) − Σ log(1 − tanh² u); the entropy's
        // E[Σ log(1 − tanh² u)] at u = μ + σ·z, z held
        logp = (logp - ln_one_minus_tanh_sq(&a)?.sum(1)?)?;
        let u = (&mu + (&sigma * z.detach())?)?;
        ent = (ent + ln_one_minus_tanh_sq(&u)?.sum(1)?)?;
    }
    let policy = (logp * &adv)?.neg()?.sum_all()?;
    let entropy = ent.sum_all()?;
    let critic = diff.sqr()?.sum_all()?;
    Ok(Graph {
        policy,
        entropy,
        critic,
        means: out.narrow(1, 0, act)?,
        adv,
    })
}

fn scalar(t: &Tensor) -> Result<f64, AgentError> {
    Ok(t.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?)
}

/// The loss terms at the current weights.
pub fn losses(net: &Net, b: &Batch) -> Result<LossParts, AgentError> {
    let g = graph(net, b)?;
    Ok(LossParts {
        policy: scalar(&g.policy)?,
        entropy: scalar(&g.entropy)?,
        critic: scalar(&g.critic)?,
        mean_advantage: scalar(&g.adv.mean_all()?)?,
    })
}

/// The gradient of `policy·P − entropy·H + critic·C + mu_penalty·B` (`B`
/// the pre-squash means' penalty) as one flat f64 vector
/// in the net's parameter order, with the loss terms.
pub fn gradient_f64(
    net: &Net,
    b: &Batch,
    w: LossWeights,
) -> Result<(Vec<f64>, LossParts), AgentError> {
    let g = graph(net, b)?;
    let mut total =
        (((&g.policy * w.policy)? - (&g.entropy * w.entropy)?)? + (&g.critic * w.critic)?)?;
    if w.mu_penalty > 0.0 {
        let bound = (g.means.abs()? - w.mu_bound)?.relu()?.sqr()?.sum_all()?;
        total = (total + (bound * w.mu_penalty)?)?;
    }
    let grads = total.backward()?;
    let mut flat = Vec::with_capacity(net.len());
    for v in net.vars() {
        match grads.get(v.as_tensor()) {
            Some(gt) => flat.extend(
                gt.flatten_all()?
                    .to_dtype(candle_core::DType::F64)?
                    .to_vec1::<f64>()?,
            ),
            None => flat.extend(std::iter::repeat_n(0.0, v.as_tensor().elem_count())),
        }
    }
    let parts = LossParts {
        policy: scalar(&g.policy)?,
        entropy: scalar(&g.entropy)?,
        critic: scalar(&g.critic)?,
        mean_advantage: scalar(&g.adv.mean_all()?)?,
    };
    Ok((flat, parts))
}

/// [`gradient_f64`] as the f32 vector that goes on the wire; a non-finite
/// entry is an error.
pub fn gradient(net: &Net, b: &Batch, w: LossWeights) -> Result<(Vec<f32>, LossParts), AgentError> {
    let (g, parts) = gradient_f64(net, b, w)?;
    if let Some(i) = g.iter().position(|x| !x.is_finite()) {
        return Err(AgentError::NonFinite {
            what: "gradient",
            index: i,
        });
    }
    Ok((g.into_iter().map(|x| x as f32).collect(), parts))
}
