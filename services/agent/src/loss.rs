//! n-step returns, the A3C losses and their gradient as one flat vector.

use candle_core::Tensor;

use crate::error::AgentError;
use crate::networks::Net;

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
    adv: Tensor,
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
    let (mu, sigma) = net.actor(&x)?;
    let v = net.critic(&x)?;
    let diff = (&ret - &v)?;
    let adv = diff.detach();
    let z = ((&a - &mu)? / &sigma)?;
    let log_sigma = sigma.log()?;
    // log N(a; μ, σ) summed over the action dimensions
    let logp = ((z.sqr()? * -0.5)? - &log_sigma)?
        .affine(1.0, -0.5 * LN_2PI)?
        .sum(1)?;
    let ent = log_sigma.affine(1.0, 0.5 + 0.5 * LN_2PI)?.sum(1)?;
    let policy = (logp * &adv)?.neg()?.sum_all()?;
    let entropy = ent.sum_all()?;
    let critic = diff.sqr()?.sum_all()?;
    Ok(Graph {
        policy,
        entropy,
        critic,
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

/// The gradient of `policy·P − entropy·H + critic·C` as one flat f64 vector
/// in the net's parameter order, with the loss terms.
pub fn gradient_f64(
    net: &Net,
    b: &Batch,
    w: LossWeights,
) -> Result<(Vec<f64>, LossParts), AgentError> {
    let g = graph(net, b)?;
    let total = (((&g.policy * w.policy)? - (&g.entropy * w.entropy)?)? + (&g.critic * w.critic)?)?;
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
