//! The actor and critic networks (docs/MODEL.md, "Learning") in candle, with their
//! parameters in one fixed, documented order.
//!
//! Parameter order of every flat weight or gradient vector:
//!
//! | # | name | shape |
//! |---|---|---|
//! | 0 | `actor.l1.weight` | `h1 × obs` |
//! | 1 | `actor.l1.bias` | `h1` |
//! | 2 | `actor.l2.weight` | `h2 × h1` |
//! | 3 | `actor.l2.bias` | `h2` |
//! | 4 | `actor.head.weight` | `2·act × h2` (rows `0..act` give μ, `act..2·act` give σ) |
//! | 5 | `actor.head.bias` | `2·act` |
//! | 6 | `critic.l1.weight` | `h1 × obs` |
//! | 7 | `critic.l1.bias` | `h1` |
//! | 8 | `critic.l2.weight` | `h2 × h1` |
//! | 9 | `critic.l2.bias` | `h2` |
//! | 10 | `critic.v.weight` | `1 × h2` |
//! | 11 | `critic.v.bias` | `1` |
//!
//! (for any number of hidden layers the pattern is the same). Each tensor is
//! row-major. The actor's parameters come first; [`Net::actor_len`] is where
//! the critic's begin.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Tensor, Var};
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::PolicyKind;
use crate::error::AgentError;

/// Sizes of the two networks.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct NetShape {
    /// Observation length.
    pub obs_dim: usize,
    /// Action length.
    pub act_dim: usize,
    /// Hidden layer widths (300 and 200 in the paper).
    pub hidden: Vec<usize>,
}

impl NetShape {
    /// `(name, shape)` of every parameter, in the flat order.
    pub fn params(&self) -> Vec<(String, Vec<usize>)> {
        let mut out = Vec::new();
        for (net, head, head_out) in [("actor", "head", 2 * self.act_dim), ("critic", "v", 1)] {
            let mut fan_in = self.obs_dim;
            for (i, &h) in self.hidden.iter().enumerate() {
                out.push((format!("{net}.l{}.weight", i + 1), vec![h, fan_in]));
                out.push((format!("{net}.l{}.bias", i + 1), vec![h]));
                fan_in = h;
            }
            out.push((format!("{net}.{head}.weight"), vec![head_out, fan_in]));
            out.push((format!("{net}.{head}.bias"), vec![head_out]));
        }
        out
    }

    /// Total number of parameters.
    pub fn len(&self) -> usize {
        self.params()
            .iter()
            .map(|(_, s)| s.iter().product::<usize>())
            .sum()
    }

    /// Whether there are no parameters (never, for a valid shape).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Number of actor parameters (the critic's start there).
    pub fn actor_len(&self) -> usize {
        self.params()
            .iter()
            .filter(|(n, _)| n.starts_with("actor."))
            .map(|(_, s)| s.iter().product::<usize>())
            .sum()
    }
}

/// How the networks are initialised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Init {
    /// Seed of the initial weights.
    pub seed: u64,
    /// Scale of the actor head's μ rows relative to the default uniform
    /// `±1/√fan_in` (a small value starts μ near the middle of the box).
    pub mu_scale: f64,
    /// Initial σ (in `[−1, 1]` action units), set through the σ rows' bias.
    pub sigma_init: f64,
    /// Floor added to σ.
    pub sigma_min: f64,
    /// The distribution the head's outputs describe.
    pub policy: PolicyKind,
}

/// The flat f32 weights and the generation they were taken at.
type FlatAt = (u64, Arc<Vec<f32>>);

/// Actor and critic.
#[derive(Debug, Clone)]
pub struct Net {
    shape: NetShape,
    vars: Vec<Var>,
    sigma_min: f64,
    policy: PolicyKind,
    dtype: DType,
    device: Device,
    /// Bumped by every weight load, so that copies of the weights (the
    /// flat vector the kernels use) know when they are out of date.
    generation: Arc<AtomicU64>,
    /// The flat f32 weights at a generation (shared by clones, as the
    /// variables are).
    flat: Arc<Mutex<Option<FlatAt>>>,
}

pub(crate) fn softplus(x: &Tensor) -> candle_core::Result<Tensor> {
    // log(1 + e^x) = max(x, 0) + log(1 + e^{−|x|}), stable for any x
    x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?
}

fn inv_softplus(y: f64) -> f64 {
    // x with log(1 + e^x) = y
    if y > 20.0 {
        y
    } else {
        (y.exp() - 1.0).ln()
    }
}

impl Net {
    /// Fresh networks: PyTorch-style uniform `±1/√fan_in` weights from a
    /// seeded generator, the actor head's weights and μ bias scaled by
    /// `mu_scale`, the σ rows' bias set
    /// so that σ starts at `sigma_init`.
    pub fn new(shape: NetShape, init: Init, dtype: DType) -> Result<Self, AgentError> {
        if shape.obs_dim == 0 || shape.act_dim == 0 || shape.hidden.contains(&0) {
            return Err(AgentError::Shape(format!(
                "network sizes must be positive, got obs {} act {} hidden {:?}",
                shape.obs_dim, shape.act_dim, shape.hidden
            )));
        }
        if !(init.sigma_init.is_finite()
            && init.sigma_init > init.sigma_min
            && init.sigma_min >= 0.0)
        {
            return Err(AgentError::Shape(format!(
                "sigma_init ({}) must be finite and above sigma_min ({})",
                init.sigma_init, init.sigma_min
            )));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(init.seed);
        let device = Device::Cpu;
        let act = shape.act_dim;
        let mut vars = Vec::new();
        let params = shape.params();
        let mut fan_in_of_bias = 1usize;
        for (name, dims) in &params {
            let n: usize = dims.iter().product();
            let fan_in = if dims.len() == 2 {
                dims[1]
            } else {
                fan_in_of_bias
            };
            if dims.len() == 2 {
                fan_in_of_bias = dims[1];
            }
            let bound = 1.0 / (fan_in as f64).sqrt();
            let mut data: Vec<f64> = (0..n).map(|_| rng.random_range(-bound..bound)).collect();
            if name == "actor.head.weight" {
                for v in data.iter_mut() {
                    *v *= init.mu_scale;
                }
            }
            if name == "actor.head.bias" {
                for (i, v) in data.iter_mut().enumerate() {
                    *v = if i < act {
                        *v * init.mu_scale
                    } else {
                        inv_softplus(init.sigma_init - init.sigma_min)
                    };
                }
            }
            let t = Tensor::from_vec(data, dims.as_slice(), &device)?.to_dtype(dtype)?;
            vars.push(Var::from_tensor(&t)?);
        }
        Ok(Self {
            shape,
            vars,
            sigma_min: init.sigma_min,
            policy: init.policy,
            dtype,
            device,
            generation: Arc::new(AtomicU64::new(0)),
            flat: Arc::new(Mutex::new(None)),
        })
    }

    /// Identifies the current weights: which variables (their counter's
    /// address) and how many loads they have seen.
    pub fn generation(&self) -> (usize, u64) {
        (
            Arc::as_ptr(&self.generation) as usize,
            self.generation.load(Ordering::SeqCst),
        )
    }

    /// All parameters as one flat f32 vector, shared: taken from the last
    /// [`Net::set_weights`] when nothing has changed since, read from the
    /// variables otherwise (the path the hand-written kernels take).
    pub fn shared_weights(&self) -> Result<Arc<Vec<f32>>, AgentError> {
        let generation = self.generation.load(Ordering::SeqCst);
        if let Ok(slot) = self.flat.lock() {
            if let Some((g, w)) = slot.as_ref() {
                if *g == generation {
                    return Ok(w.clone());
                }
            }
        }
        let w = Arc::new(self.weights()?);
        if let Ok(mut slot) = self.flat.lock() {
            *slot = Some((generation, w.clone()));
        }
        Ok(w)
    }

    /// The sizes.
    pub fn shape(&self) -> &NetShape {
        &self.shape
    }

    /// σ floor.
    pub fn sigma_min(&self) -> f64 {
        self.sigma_min
    }

    /// The distribution the actor's head describes.
    pub fn policy(&self) -> PolicyKind {
        self.policy
    }

    /// The element type of the parameters.
    pub fn dtype(&self) -> DType {
        self.dtype
    }

    /// Parameters in the flat order.
    pub fn vars(&self) -> &[Var] {
        &self.vars
    }

    /// Number of parameters.
    pub fn len(&self) -> usize {
        self.shape.len()
    }

    /// Whether there are no parameters.
    pub fn is_empty(&self) -> bool {
        self.shape.is_empty()
    }

    /// Where the critic's parameters begin in the flat order.
    pub fn actor_len(&self) -> usize {
        self.shape.actor_len()
    }

    fn n_hidden(&self) -> usize {
        self.shape.hidden.len()
    }

    /// A batch tensor `n × obs` from rows of observations.
    pub fn batch(&self, rows: &[f64], n: usize) -> Result<Tensor, AgentError> {
        if rows.len() != n * self.shape.obs_dim {
            return Err(AgentError::Shape(format!(
                "observation batch has {} numbers, expected {n} × {}",
                rows.len(),
                self.shape.obs_dim
            )));
        }
        Ok(
            Tensor::from_slice(rows, (n, self.shape.obs_dim), &self.device)?
                .to_dtype(self.dtype)?,
        )
    }

    fn mlp(&self, x: &Tensor, first: usize) -> candle_core::Result<Tensor> {
        let mut h = x.clone();
        for i in 0..self.n_hidden() {
            let w = self.vars[first + 2 * i].as_tensor();
            let b = self.vars[first + 2 * i + 1].as_tensor();
            h = h.matmul(&w.t()?)?.broadcast_add(b)?.relu()?;
        }
        let w = self.vars[first + 2 * self.n_hidden()].as_tensor();
        let b = self.vars[first + 2 * self.n_hidden() + 1].as_tensor();
        h.matmul(&w.t()?)?.broadcast_add(b)
    }

    /// Actor: `(μ, σ)`, each `n × act`: for the paper's Gaussian μ is
    /// `tanh m` in `(−1, 1)`, for the squashed one the pre-squash mean `m`
    /// itself; σ by softplus plus the floor.
    pub fn actor(&self, x: &Tensor) -> Result<(Tensor, Tensor), AgentError> {
        self.heads(&self.actor_out(x)?)
    }

    /// The actor's last layer, `n × 2·act`: the pre-squash means `m`, then
    /// σ's pre-softplus values.
    pub fn actor_out(&self, x: &Tensor) -> Result<Tensor, AgentError> {
        Ok(self.mlp(x, 0)?)
    }

    /// `(μ, σ)` of [`Net::actor`] from the last layer's `out`.
    pub fn heads(&self, out: &Tensor) -> Result<(Tensor, Tensor), AgentError> {
        let act = self.shape.act_dim;
        let m = out.narrow(1, 0, act)?;
        let mu = match self.policy {
            PolicyKind::Gaussian => m.tanh()?,
            PolicyKind::Squashed | PolicyKind::Clipped => m,
        };
        let sigma = (softplus(&out.narrow(1, act, act)?)? + self.sigma_min)?;
        Ok((mu, sigma))
    }

    /// Critic: `V`, shape `n`.
    pub fn critic(&self, x: &Tensor) -> Result<Tensor, AgentError> {
        let first = 2 * (self.n_hidden() + 1);
        Ok(self.mlp(x, first)?.squeeze(1)?)
    }

    fn flat<T: candle_core::WithDType>(&self) -> Result<Vec<T>, AgentError> {
        let mut out = Vec::with_capacity(self.len());
        for v in &self.vars {
            out.extend(
                v.as_tensor()
                    .flatten_all()?
                    .to_dtype(T::DTYPE)?
                    .to_vec1::<T>()?,
            );
        }
        Ok(out)
    }

    /// All parameters as one flat f64 vector in the documented order.
    pub fn weights_f64(&self) -> Result<Vec<f64>, AgentError> {
        self.flat()
    }

    /// All parameters as one flat f32 vector in the documented order.
    pub fn weights(&self) -> Result<Vec<f32>, AgentError> {
        self.flat()
    }

    /// Loads a flat vector; a wrong length or a non-finite number is an
    /// error and leaves the networks unchanged.
    pub fn set_weights(&self, flat: &[f32]) -> Result<(), AgentError> {
        self.set_weights_vec(flat.to_vec())
    }

    /// As [`Net::set_weights`], keeping `flat` itself as the shared flat
    /// copy (one copy fewer).
    pub fn set_weights_vec(&self, flat: Vec<f32>) -> Result<(), AgentError> {
        if self.dtype != DType::F32 {
            let flat64: Vec<f64> = flat.iter().map(|&x| x as f64).collect();
            return self.set_weights_f64(&flat64);
        }
        // a vectorized scan first (a worker loads weights every round), the
        // index only when there is one
        let bad = if proto::all_finite(&flat) {
            None
        } else {
            flat.iter().position(|x| !x.is_finite())
        };
        self.check_flat(flat.len(), bad)?;
        let mut off = 0;
        for v in &self.vars {
            let dims = v.as_tensor().dims().to_vec();
            let n: usize = dims.iter().product();
            v.set(&Tensor::from_slice(
                &flat[off..off + n],
                dims.as_slice(),
                &self.device,
            )?)?;
            off += n;
        }
        let generation = self.generation.fetch_add(1, Ordering::SeqCst) + 1;
        if let Ok(mut slot) = self.flat.lock() {
            *slot = Some((generation, Arc::new(flat)));
        }
        Ok(())
    }

    fn check_flat(&self, len: usize, non_finite: Option<usize>) -> Result<(), AgentError> {
        if len != self.len() {
            return Err(AgentError::Length {
                what: "weight vector",
                got: len,
                expected: self.len(),
            });
        }
        if let Some(i) = non_finite {
            return Err(AgentError::NonFinite {
                what: "weight vector",
                index: i,
            });
        }
        Ok(())
    }

    /// Loads a flat f64 vector (see [`Net::set_weights`]).
    pub fn set_weights_f64(&self, flat: &[f64]) -> Result<(), AgentError> {
        self.check_flat(flat.len(), flat.iter().position(|x| !x.is_finite()))?;
        let mut off = 0;
        for v in &self.vars {
            let dims = v.as_tensor().dims().to_vec();
            let n: usize = dims.iter().product();
            let t = Tensor::from_slice(&flat[off..off + n], dims.as_slice(), &self.device)?
                .to_dtype(self.dtype)?;
            v.set(&t)?;
            off += n;
        }
        self.generation.fetch_add(1, Ordering::SeqCst);
        Ok(())
    }

    /// A deep copy (candle's `Clone` shares the variables).
    pub fn deep_clone(&self) -> Result<Self, AgentError> {
        let mut vars = Vec::with_capacity(self.vars.len());
        for v in &self.vars {
            vars.push(Var::from_tensor(&v.as_tensor().copy()?)?);
        }
        Ok(Self {
            shape: self.shape.clone(),
            vars,
            sigma_min: self.sigma_min,
            policy: self.policy,
            dtype: self.dtype,
            device: self.device.clone(),
            generation: Arc::new(AtomicU64::new(0)),
            flat: Arc::new(Mutex::new(None)),
        })
    }
}
