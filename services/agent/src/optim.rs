//! Optimizers over flat parameter vectors: RMSProp (as in the A3C paper) and
//! Adam, with separate learning rates for the actor and critic parts and
//! gradient-norm clipping per part.

use serde::{Deserialize, Serialize};
use wide::{f32x8, CmpLt};

use crate::error::AgentError;

pub use run_config::agent::{OptimizerConfig, OptimizerKind};

/// The optimizer and its moments; serializable for checkpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Optimizer {
    /// Hyper-parameters.
    pub config: OptimizerConfig,
    /// Where the critic's parameters begin.
    pub split: usize,
    /// Updates applied so far.
    pub t: u64,
    /// First moment (Adam) — empty for RMSProp.
    pub m: Vec<f32>,
    /// Second moment.
    pub v: Vec<f32>,
}

/// What one update did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateStats {
    /// L2 norm of the actor's part before clipping.
    pub actor_norm: f64,
    /// L2 norm of the critic's part before clipping.
    pub critic_norm: f64,
}

fn norm(g: &[f32]) -> f64 {
    g.iter()
        .map(|&x| (x as f64) * (x as f64))
        .sum::<f64>()
        .sqrt()
}

/// `Σ x²` in one vectorized pass: f32 partial sums in 16 lanes over blocks
/// of 1,024, added up in f64. Not finite when an element is not, or when a
/// block's f32 sum overflows (the caller then falls back to [`norm`]).
fn sum_squares(g: &[f32]) -> f64 {
    let mut total = 0.0f64;
    for block in g.chunks(1024) {
        let mut acc = [0.0f32; 16];
        let mut c = block.chunks_exact(16);
        for x in &mut c {
            for l in 0..16 {
                acc[l] = x[l].mul_add(x[l], acc[l]);
            }
        }
        let tail: f32 = c.remainder().iter().map(|x| x * x).sum();
        total += acc.iter().map(|&a| f64::from(a)).sum::<f64>() + f64::from(tail);
    }
    total
}

impl Optimizer {
    /// A fresh optimizer for `len` parameters whose first `split` are the actor's.
    pub fn new(config: OptimizerConfig, len: usize, split: usize) -> Self {
        let m = match config.kind {
            OptimizerKind::Adam => vec![0.0; len],
            OptimizerKind::Rmsprop => Vec::new(),
        };
        Self {
            config,
            split: split.min(len),
            t: 0,
            m,
            v: vec![0.0; len],
        }
    }

    /// Checks state read from a file against `len` parameters: every
    /// vector's length, the split, and finite moments (a second moment is
    /// never negative). A bad one would panic or poison every later update.
    pub fn validate(&self, len: usize) -> Result<(), String> {
        let m_len = match self.config.kind {
            OptimizerKind::Adam => len,
            OptimizerKind::Rmsprop => 0,
        };
        if self.v.len() != len || self.m.len() != m_len {
            return Err(format!(
                "optimizer moments of {} and {} values, expected {m_len} and {len}",
                self.m.len(),
                self.v.len()
            ));
        }
        if self.split > len {
            return Err(format!(
                "optimizer split {} beyond its {len} parameters",
                self.split
            ));
        }
        if let Some(i) = self.m.iter().position(|x| !x.is_finite()) {
            return Err(format!("non-finite first moment at {i}"));
        }
        if let Some(i) = self.v.iter().position(|x| !(x.is_finite() && *x >= 0.0)) {
            return Err(format!("second moment at {i} is {}", self.v[i]));
        }
        Ok(())
    }

    /// Number of parameters it is sized for.
    pub fn len(&self) -> usize {
        self.v.len()
    }

    /// Whether it is sized for no parameters.
    pub fn is_empty(&self) -> bool {
        self.v.is_empty()
    }

    /// Applies `grad` to `params` in place (descent). A wrong length or a
    /// non-finite gradient is refused and changes nothing.
    pub fn apply(&mut self, params: &mut [f32], grad: &[f32]) -> Result<UpdateStats, AgentError> {
        let n = self.len();
        if params.len() != n || grad.len() != n {
            return Err(AgentError::Length {
                what: "gradient",
                got: grad.len().min(params.len()),
                expected: n,
            });
        }
        let c = self.config;
        let split = self.split;
        // one pass for both the finiteness check and the norms
        let (mut actor_norm, mut critic_norm) = (
            sum_squares(&grad[..split]).sqrt(),
            sum_squares(&grad[split..]).sqrt(),
        );
        if !(actor_norm.is_finite() && critic_norm.is_finite()) {
            if let Some(i) = grad.iter().position(|x| !x.is_finite()) {
                return Err(AgentError::NonFinite {
                    what: "gradient",
                    index: i,
                });
            }
            // finite, but a block's f32 sum overflowed: exactly, in f64
            actor_norm = norm(&grad[..split]);
            critic_norm = norm(&grad[split..]);
        }
        let scale = |nrm: f64| {
            if c.max_grad_norm > 0.0 && nrm > c.max_grad_norm {
                c.max_grad_norm / nrm
            } else {
                1.0
            }
        };
        let (sa, sc) = (scale(actor_norm) as f32, scale(critic_norm) as f32);
        // no element's square may overflow f32: a second moment that turns
        // infinite freezes its parameter for good (every element is at most
        // its part's norm, so this bound is enough)
        let limit = f64::from(f32::MAX.sqrt());
        if actor_norm * f64::from(sa) >= limit || critic_norm * f64::from(sc) >= limit {
            return Err(AgentError::NonFinite {
                what: "squared gradient (norm over 1.8e19)",
                index: 0,
            });
        }
        self.t += 1;
        let decay = c.decay as f32;
        let eps = c.eps as f32;
        let (pa, pc) = params.split_at_mut(split);
        let (ga, gc) = grad.split_at(split);
        match c.kind {
            OptimizerKind::Rmsprop => {
                let (va, vc) = self.v.split_at_mut(split);
                rmsprop(pa, ga, va, sa, c.actor_lr as f32, decay, eps);
                rmsprop(pc, gc, vc, sc, c.critic_lr as f32, decay, eps);
            }
            OptimizerKind::Adam => {
                let b1 = c.momentum as f32;
                // the step count as f64: exact to 2^53 updates, and no
                // wrap-around (an i32 exponent turns negative after 2^31)
                let t = self.t as f64;
                let bc1 = 1.0 - (c.momentum).powf(t);
                let bc2 = 1.0 - (c.decay).powf(t);
                let step_a = (c.actor_lr * bc2.sqrt() / bc1) as f32;
                let step_c = (c.critic_lr * bc2.sqrt() / bc1) as f32;
                let (ma, mc) = self.m.split_at_mut(split);
                let (va, vc) = self.v.split_at_mut(split);
                adam(pa, ga, ma, va, sa, step_a, b1, decay, eps);
                adam(pc, gc, mc, vc, sc, step_c, b1, decay, eps);
            }
        }
        Ok(UpdateStats {
            actor_norm,
            critic_norm,
        })
    }
}

/// Moments below this are flushed to 0 (see [`adam`]).
const TINY: f32 = 1e-30;
/// Gradient entries below this are taken as 0: their squares would be
/// subnormal (see [`adam`]).
const TINY_GRAD: f32 = 1e-18;

fn rmsprop(p: &mut [f32], g: &[f32], v: &mut [f32], scale: f32, lr: f32, decay: f32, eps: f32) {
    for ((p, &g), v) in p.iter_mut().zip(g).zip(v.iter_mut()) {
        let g = g * scale;
        let g = if g.abs() < TINY_GRAD { 0.0 } else { g };
        let vn = decay * *v + (1.0 - decay) * g * g;
        *v = if vn < TINY { 0.0 } else { vn };
        *p -= lr * g / (*v + eps).sqrt();
    }
}

#[allow(clippy::too_many_arguments)]
fn adam(
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    scale: f32,
    step: f32,
    b1: f32,
    b2: f32,
    eps: f32,
) {
    // one fused pass, 8 lanes at a time (the same operations in the same
    // order as the scalar tail, so every lane rounds as it would alone).
    // Moments below TINY, and gradients below TINY_GRAD, are flushed to 0:
    // a parameter whose gradient stays 0 (a dead ReLU) otherwise decays its
    // moments into the subnormal range, where every operation on them takes
    // a microcode assist (measured: Adam 10× slower in a real run). Their
    // share of an update is below 1e-22 of the learning rate.
    let one = |p: &mut f32, g: f32, m: &mut f32, v: &mut f32| {
        let g = g * scale;
        let g = if g.abs() < TINY_GRAD { 0.0 } else { g };
        let mn = b1 * *m + (1.0 - b1) * g;
        let vn = b2 * *v + (1.0 - b2) * g * g;
        *m = if mn.abs() < TINY { 0.0 } else { mn };
        *v = if vn < TINY { 0.0 } else { vn };
        *p -= step * *m / (v.sqrt() + eps);
    };
    let (pc, pt) = p.as_chunks_mut::<8>();
    let (gc, gt) = g.as_chunks::<8>();
    let (mc, mt) = m.as_chunks_mut::<8>();
    let (vc, vt) = v.as_chunks_mut::<8>();
    let (sc, b1v, b2v, stv, epsv) = (
        f32x8::splat(scale),
        f32x8::splat(b1),
        f32x8::splat(b2),
        f32x8::splat(step),
        f32x8::splat(eps),
    );
    let (c1, c2) = (f32x8::splat(1.0 - b1), f32x8::splat(1.0 - b2));
    let (tiny, tiny_g, zero) = (f32x8::splat(TINY), f32x8::splat(TINY_GRAD), f32x8::ZERO);
    for (((p, g), m), v) in pc.iter_mut().zip(gc).zip(mc.iter_mut()).zip(vc.iter_mut()) {
        let g = f32x8::from(*g) * sc;
        let g = g.abs().cmp_lt(tiny_g).blend(zero, g);
        let mn = b1v * f32x8::from(*m) + c1 * g;
        let vn = b2v * f32x8::from(*v) + c2 * g * g;
        let mn = mn.abs().cmp_lt(tiny).blend(zero, mn);
        let vn = vn.cmp_lt(tiny).blend(zero, vn);
        let pn = f32x8::from(*p) - stv * mn / (vn.sqrt() + epsv);
        *m = mn.to_array();
        *v = vn.to_array();
        *p = pn.to_array();
    }
    for (((p, &g), m), v) in pt.iter_mut().zip(gt).zip(mt.iter_mut()).zip(vt.iter_mut()) {
        one(p, g, m, v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad_grad(p: &[f32]) -> Vec<f32> {
        // f = Σ (p_i − i)²
        p.iter()
            .enumerate()
            .map(|(i, &x)| 2.0 * (x - i as f32))
            .collect()
    }

    #[test]
    fn moments_of_a_parameter_whose_gradient_stops_never_turn_subnormal() {
        for kind in [OptimizerKind::Adam, OptimizerKind::Rmsprop] {
            let cfg = OptimizerConfig {
                kind,
                ..OptimizerConfig::default()
            };
            // 19 parameters: the vector lanes and the scalar tail
            let mut o = Optimizer::new(cfg, 19, 9);
            let mut p = vec![0.5f32; 19];
            o.apply(&mut p, &[1.0; 19]).unwrap();
            let before = p.clone();
            let zero = vec![0.0f32; 19];
            let mut flushed_at = None;
            for step in 0..200_000 {
                o.apply(&mut p, &zero).unwrap();
                let all = o.m.iter().chain(&o.v);
                assert!(
                    all.clone().all(|x| *x == 0.0 || x.is_normal()),
                    "{kind:?}: a subnormal moment after {step} zero gradients"
                );
                if flushed_at.is_none() && o.v.iter().all(|&x| x == 0.0) {
                    flushed_at = Some(step);
                }
            }
            assert!(flushed_at.is_some(), "{kind:?}: v never reached 0");
            // the moments' last tiny values moved the parameters by nothing
            // measurable: the steps after the first are bounded by Adam's
            // own decay, and the parameters stay finite
            assert!(p
                .iter()
                .zip(&before)
                .all(|(a, b)| a.is_finite() && (a - b).abs() < 0.1));
            // a gradient too small to square in f32 counts as 0
            let mut q = vec![0.5f32; 19];
            let mut o2 = Optimizer::new(cfg, 19, 9);
            o2.apply(&mut q, &[1e-20; 19]).unwrap();
            assert!(o2.v.iter().all(|&x| x == 0.0) && q == vec![0.5f32; 19]);
        }
    }

    #[test]
    fn the_vector_lanes_and_the_scalar_tail_update_alike() {
        // the same gradient in a lane (index 3) and in the tail (index 17)
        let cfg = OptimizerConfig::default();
        let mut o = Optimizer::new(cfg, 19, 19);
        let mut p = vec![0.25f32; 19];
        for k in 0..50 {
            let mut g = vec![0.0f32; 19];
            g[3] = (k as f32 * 0.37).sin();
            g[17] = g[3];
            o.apply(&mut p, &g).unwrap();
            assert_eq!(p[3].to_bits(), p[17].to_bits(), "step {k}");
            assert_eq!(o.m[3].to_bits(), o.m[17].to_bits());
            assert_eq!(o.v[3].to_bits(), o.v[17].to_bits());
        }
    }

    #[test]
    fn both_optimizers_minimise_a_quadratic() {
        for kind in [OptimizerKind::Adam, OptimizerKind::Rmsprop] {
            let cfg = OptimizerConfig {
                kind,
                actor_lr: 0.05,
                critic_lr: 0.05,
                max_grad_norm: 0.0,
                decay: 0.99,
                ..OptimizerConfig::default()
            };
            let mut p = vec![0.0f32; 4];
            let mut o = Optimizer::new(cfg, 4, 2);
            for _ in 0..2000 {
                let g = quad_grad(&p);
                o.apply(&mut p, &g).unwrap();
            }
            for (i, x) in p.iter().enumerate() {
                assert!((x - i as f32).abs() < 0.05, "{kind:?}: {p:?}");
            }
        }
    }

    #[test]
    fn separate_rates_and_clipping() {
        let cfg = OptimizerConfig {
            kind: OptimizerKind::Rmsprop,
            actor_lr: 0.0 + 1e-12,
            critic_lr: 0.1,
            max_grad_norm: 1.0,
            decay: 0.0,
            ..OptimizerConfig::default()
        };
        let mut p = vec![0.0f32; 4];
        let mut o = Optimizer::new(cfg, 4, 2);
        let st = o.apply(&mut p, &[3.0, 4.0, 0.0, 10.0]).unwrap();
        assert!((st.actor_norm - 5.0).abs() < 1e-9);
        assert!((st.critic_norm - 10.0).abs() < 1e-9);
        assert!(
            p[0].abs() < 1e-9 && p[1].abs() < 1e-9,
            "actor barely moves: {p:?}"
        );
        // decay 0: step = lr · g/|g| = 0.1 on the clipped coordinate
        assert!((p[3] + 0.1).abs() < 1e-5, "{p:?}");
    }

    #[test]
    fn bad_gradients_are_refused_and_change_nothing() {
        let mut p = vec![1.0f32; 3];
        let mut o = Optimizer::new(OptimizerConfig::default(), 3, 1);
        assert!(o.apply(&mut p, &[1.0, f32::NAN, 0.0]).is_err());
        assert!(o.apply(&mut p, &[1.0, 0.0]).is_err());
        assert_eq!(p, vec![1.0; 3]);
        assert_eq!(o.t, 0);
    }

    #[test]
    fn a_huge_finite_gradient_is_refused_before_it_poisons_a_moment() {
        for kind in [OptimizerKind::Adam, OptimizerKind::Rmsprop] {
            // clipping off, as every experiment config has it
            let cfg = OptimizerConfig {
                kind,
                max_grad_norm: 0.0,
                ..OptimizerConfig::default()
            };
            let mut o = Optimizer::new(cfg, 2, 1);
            let mut p = vec![1.0f32; 2];
            // 2e19² overflows f32: it would make v infinite for good
            assert!(o.apply(&mut p, &[2e19, 0.0]).is_err(), "{kind:?}");
            assert_eq!((o.t, p.clone()), (0, vec![1.0; 2]));
            assert!(o.v.iter().all(|v| v.is_finite()));
            // the largest still taken leaves every moment and weight finite
            o.apply(&mut p, &[1e19, 0.0]).unwrap();
            o.apply(&mut p, &[1.0, 0.0]).unwrap();
            assert!(o.validate(2).is_ok(), "{kind:?}: {:?}", o.v);
            assert!(p.iter().all(|x| x.is_finite()), "{kind:?}: {p:?}");
        }
    }

    #[test]
    fn the_adam_step_count_has_no_wrap_around() {
        let mut o = Optimizer::new(OptimizerConfig::default(), 2, 1);
        // past i32::MAX updates: the bias corrections are ~1, not garbage
        o.t = u64::from(u32::MAX) + 7;
        let mut p = vec![0.0f32; 2];
        o.apply(&mut p, &[1.0, 1.0]).unwrap();
        assert!(p.iter().all(|x| x.is_finite() && *x < 0.0), "{p:?}");
    }

    #[test]
    fn validate_names_what_is_wrong_with_stored_state() {
        let good = Optimizer::new(OptimizerConfig::default(), 4, 2);
        assert!(good.validate(4).is_ok());
        assert!(good
            .validate(5)
            .unwrap_err()
            .contains("of 4 and 4 values, expected 5 and 5"));
        let mut m_short = good.clone();
        m_short.m.pop();
        assert!(m_short.validate(4).unwrap_err().contains("moments of 3"));
        let mut split = good.clone();
        split.split = 9;
        assert!(split.validate(4).unwrap_err().contains("split 9"));
        let mut inf = good.clone();
        inf.v[1] = f32::INFINITY;
        assert!(inf.validate(4).unwrap_err().contains("second moment at 1"));
        let mut neg = good.clone();
        neg.v[2] = -1.0;
        assert!(neg.validate(4).is_err());
        let mut nan = good;
        nan.m[0] = f32::NAN;
        assert!(nan.validate(4).unwrap_err().contains("first moment at 0"));
    }
}
