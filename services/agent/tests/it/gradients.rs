//! Analytic gradients against central finite differences, in f64 on a small
//! network.

use agent::config::PolicyKind;
use agent::loss::{self, Batch, LossWeights};
use agent::{AgentConfig, Policy, Variant};
use candle_core::DType;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn small_policy(variant: Variant, seed: u64) -> Policy {
    small_policy_of(PolicyKind::Gaussian, variant, seed)
}

fn small_policy_of(policy: PolicyKind, variant: Variant, seed: u64) -> Policy {
    let cfg = AgentConfig {
        variant,
        policy,
        hidden: vec![7, 5],
        mu_init_scale: 1.0,
        sigma_init: 0.4,
        ..AgentConfig::default()
    };
    Policy::with_dtype(&cfg, &walker::WalkerConfig::default(), seed, DType::F64).unwrap()
}

fn batch(p: &Policy, n: usize, seed: u64) -> Batch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let od = p.variant.obs_dim();
    let ad = p.variant.act_dim();
    Batch {
        obs: (0..n * od).map(|_| rng.random_range(-1.5..1.5)).collect(),
        actions: (0..n * ad).map(|_| rng.random_range(-1.2..1.2)).collect(),
        returns: (0..n).map(|_| rng.random_range(0.0..5.0)).collect(),
    }
}

/// The value of `w.policy·P − w.entropy·H + w.critic·C`.
fn objective(p: &Policy, b: &Batch, w: LossWeights) -> f64 {
    let parts = loss::losses(&p.net, b).unwrap();
    w.policy * parts.policy - w.entropy * parts.entropy + w.critic * parts.critic
}

/// Checks the gradient of one weighted objective over the parameter range
/// `range` (the advantage's `V` is held fixed by the loss, so the policy
/// term is only differentiated over the actor's parameters).
fn check(variant: Variant, w: LossWeights, actor_part: bool) {
    let p = small_policy(variant, 3);
    let b = batch(&p, 6, 9);
    check_of(&p, &b, w, actor_part, objective);
}

/// [`check`] of policy `p` on batch `b` against the function `f`.
fn check_of(
    p: &Policy,
    b: &Batch,
    w: LossWeights,
    actor_part: bool,
    f: impl Fn(&Policy, &Batch, LossWeights) -> f64,
) {
    let variant = p.variant;
    let (g, _) = loss::gradient_f64(&p.net, b, w).unwrap();
    let w0 = p.net.weights_f64().unwrap();
    let split = p.net.actor_len();
    let range = if actor_part {
        0..split
    } else {
        split..w0.len()
    };
    let other = if actor_part {
        split..w0.len()
    } else {
        0..split
    };
    let h = 1e-6;
    let mut worst: f64 = 0.0;
    let mut checked = 0;
    for i in range.clone() {
        let mut wp = w0.clone();
        wp[i] += h;
        p.net.set_weights_f64(&wp).unwrap();
        let fp = f(p, b, w);
        wp[i] -= 2.0 * h;
        p.net.set_weights_f64(&wp).unwrap();
        let fm = f(p, b, w);
        let fd = (fp - fm) / (2.0 * h);
        let err = (fd - g[i]).abs() / (1e-6 + fd.abs().max(g[i].abs()));
        worst = worst.max(if fd.abs().max(g[i].abs()) < 1e-7 {
            0.0
        } else {
            err
        });
        checked += 1;
    }
    p.net.set_weights_f64(&w0).unwrap();
    assert!(checked > 50);
    assert!(
        worst < 1e-5,
        "{variant:?} {w:?}: worst relative error {worst:e}"
    );
    // the other network gets no gradient from these terms
    if (actor_part && w.critic == 0.0) || (!actor_part && w.policy == 0.0 && w.entropy == 0.0) {
        assert!(g[other].iter().all(|&x| x == 0.0));
    }
    // and the check is not vacuous
    assert!(g[range].iter().any(|&x| x.abs() > 1e-4));
}

#[test]
fn policy_gradient_term_matches_finite_differences() {
    for v in [Variant::S1, Variant::S3, Variant::S4] {
        check(v, weights(1.0, 0.0, 0.0), true);
    }
}

#[test]
fn entropy_term_matches_finite_differences() {
    for v in [Variant::S2, Variant::S4] {
        check(v, weights(0.0, 1.0, 0.0), true);
    }
}

#[test]
fn critic_loss_matches_finite_differences() {
    for v in [Variant::S1, Variant::S4] {
        check(v, weights(0.0, 0.0, 1.0), false);
    }
}

#[test]
fn combined_actor_objective_matches_finite_differences() {
    check(Variant::S4, weights(1.0, 0.01, 0.5), true);
}

/// The policy term is −Σ log N(a; μ, σ)·(R − V), checked against the
/// closed form at one row.
#[test]
fn policy_term_is_the_gaussian_log_likelihood() {
    let p = small_policy(Variant::S1, 5);
    let b = batch(&p, 1, 2);
    let parts = loss::losses(&p.net, &b).unwrap();
    let (mu, sigma) = p.distribution(&b.obs).unwrap();
    let v = p.value(&b.obs).unwrap();
    let logp: f64 = (0..2)
        .map(|j| {
            let z = (b.actions[j] - mu[j]) / sigma[j];
            -0.5 * z * z - sigma[j].ln() - 0.5 * (2.0 * std::f64::consts::PI).ln()
        })
        .sum();
    let ent: f64 = (0..2)
        .map(|j| {
            0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E * sigma[j] * sigma[j]).ln()
        })
        .sum();
    let adv = b.returns[0] - v;
    assert!((parts.policy + logp * adv).abs() < 1e-10);
    assert!((parts.entropy - ent).abs() < 1e-10);
    assert!((parts.critic - adv * adv).abs() < 1e-10);
}

/// `(μ, σ)` of every row of `b`, row-major, through candle.
fn dists(p: &Policy, b: &Batch) -> (Vec<f64>, Vec<f64>) {
    let x = p.net.batch(&b.obs, b.len()).unwrap();
    let (mu, sigma) = p.net.actor(&x).unwrap();
    let flat = |t: candle_core::Tensor| t.flatten_all().unwrap().to_vec1::<f64>().unwrap();
    (flat(mu), flat(sigma))
}

fn weights(policy: f64, entropy: f64, critic: f64) -> LossWeights {
    LossWeights {
        policy,
        entropy,
        critic,
        mu_penalty: 0.0,
        mu_bound: 0.0,
    }
}

/// The squashed policy's log-likelihood differs from its Gaussian's by the
/// change of variables, which holds no weight: the policy term's gradient
/// is still the derivative of the loss.
#[test]
fn squashed_policy_term_matches_finite_differences() {
    for v in [Variant::S1, Variant::S4] {
        let p = small_policy_of(PolicyKind::Squashed, v, 3);
        let b = batch(&p, 6, 9);
        check_of(&p, &b, weights(1.0, 0.0, 0.0), true, objective);
    }
}

/// The clipped policy's likelihood is the Gaussian's of the raw sample on
/// the head's own mean: policy, entropy and critic terms against their
/// finite differences.
#[test]
fn clipped_policy_gradient_matches_finite_differences() {
    for v in [Variant::S1, Variant::S4] {
        let p = small_policy_of(PolicyKind::Clipped, v, 3);
        let b = batch(&p, 6, 9);
        check_of(&p, &b, weights(1.0, 0.0, 0.0), true, objective);
        check_of(&p, &b, weights(0.0, 1.0, 0.0), true, objective);
        check_of(&p, &b, weights(0.0, 0.0, 1.0), false, objective);
    }
}

/// The squashed policy's entropy estimate `Σ ln σ + ½ ln 2πe + log(1 −
/// tanh² u)` at `u = μ + σ·ε`, with each row's noise `ε` held where the
/// batch's action puts it at the first weights: its gradient is that
/// function's derivative.
#[test]
fn squashed_entropy_gradient_is_the_derivative_at_the_held_noise() {
    let p = small_policy_of(PolicyKind::Squashed, Variant::S4, 4);
    let b = batch(&p, 6, 11);
    let (mu0, sigma0) = dists(&p, &b);
    let eps: Vec<f64> = (0..mu0.len())
        .map(|i| (b.actions[i] - mu0[i]) / sigma0[i])
        .collect();
    let estimate = |q: &Policy, b: &Batch, w: LossWeights| {
        let (mu, sigma) = dists(q, b);
        let h: f64 = (0..mu.len())
            .map(|i| {
                let u: f64 = mu[i] + sigma[i] * eps[i];
                let jac = (1.0 - u.tanh().powi(2)).ln();
                sigma[i].ln() + 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln() + jac
            })
            .sum();
        -w.entropy * h
    };
    check_of(&p, &b, weights(0.0, 1.0, 0.0), true, estimate);
}

/// The penalty `Σ max(|m| − b, 0)²` on the pre-squash means, against its
/// finite differences (the squashed policy's μ is `m`).
#[test]
fn the_mean_penalty_matches_finite_differences() {
    let p = small_policy_of(PolicyKind::Squashed, Variant::S4, 5);
    let b = batch(&p, 8, 12);
    let w = LossWeights {
        mu_penalty: 3.0,
        mu_bound: 0.05,
        ..weights(0.0, 0.0, 0.0)
    };
    let (mu, _) = dists(&p, &b);
    assert!(
        mu.iter().any(|m| m.abs() > 0.1),
        "no mean crosses the bound: the check would be vacuous"
    );
    let penalty = |q: &Policy, b: &Batch, w: LossWeights| {
        let (mu, _) = dists(q, b);
        w.mu_penalty
            * mu.iter()
                .map(|m| (m.abs() - w.mu_bound).max(0.0).powi(2))
                .sum::<f64>()
    };
    check_of(&p, &b, w, true, penalty);
}

/// The squashed policy's likelihood is a density on the action box: over a
/// grid of actions `a = tanh u` the loss's `π(a|s)` integrates to 1.
#[test]
fn the_squashed_likelihood_integrates_to_one_over_the_box() {
    let p = small_policy_of(PolicyKind::Squashed, Variant::S1, 6);
    let obs = [0.3, -0.4];
    let v = p.value(&obs).unwrap();
    let n = 400;
    let cell = 2.0 / n as f64;
    let grid: Vec<f64> = (0..n).map(|i| -1.0 + (i as f64 + 0.5) * cell).collect();
    let mut b = Batch {
        obs: Vec::new(),
        actions: Vec::new(),
        returns: Vec::new(),
    };
    for &a1 in &grid {
        for &a2 in &grid {
            b.obs.extend_from_slice(&obs);
            b.actions.extend([a1.atanh(), a2.atanh()]);
            b.returns.push(v + 1.0); // an advantage of 1: the term is −log π
        }
    }
    let mut total = 0.0;
    for r in 0..b.len() {
        let row = Batch {
            obs: b.obs[2 * r..2 * r + 2].to_vec(),
            actions: b.actions[2 * r..2 * r + 2].to_vec(),
            returns: vec![b.returns[r]],
        };
        total += (-loss::losses(&p.net, &row).unwrap().policy).exp() * cell * cell;
    }
    assert!((total - 1.0).abs() < 5e-3, "∫ π(a|s) da = {total}");
}

/// At a mean far past the box's edge the paper's Gaussian gets no gradient
/// back from the entropy bonus (nor any from its likelihood, through
/// `1 − tanh²`), nor does the clipped one (its entropy is σ's alone), while
/// the squashed policy's entropy pulls the mean back. The clipped one's
/// deterministic action there is the box's edge exactly.
#[test]
fn at_a_saturated_mean_only_the_squashed_entropy_pulls_back() {
    for kind in [
        PolicyKind::Gaussian,
        PolicyKind::Squashed,
        PolicyKind::Clipped,
    ] {
        let p = small_policy_of(kind, Variant::S1, 7);
        let mut w0 = p.net.weights_f64().unwrap();
        // the head's first μ bias, pushed far out
        let names = p.net.shape().params();
        let mut off = 0;
        for (name, dims) in &names {
            let n: usize = dims.iter().product();
            if name == "actor.head.bias" {
                w0[off] = 6.0;
                break;
            }
            off += n;
        }
        p.net.set_weights_f64(&w0).unwrap();
        let b = batch(&p, 16, 3);
        let (mu, sigma) = dists(&p, &b);
        // the batch's actions where the policy would sample them
        let b = Batch {
            actions: (0..b.len())
                .flat_map(|r| [mu[2 * r] + 0.5 * sigma[2 * r], b.actions[2 * r + 1]])
                .collect(),
            ..b
        };
        let (g, _) = loss::gradient_f64(&p.net, &b, weights(0.0, 1.0, 0.0)).unwrap();
        match kind {
            PolicyKind::Gaussian => assert_eq!(g[off], 0.0, "{kind:?}"),
            PolicyKind::Clipped => {
                assert_eq!(g[off], 0.0, "{kind:?}");
                assert!(
                    mu.iter().step_by(2).all(|&m| m > 1.0),
                    "{mu:?}: not past the edge"
                );
                let none: Option<&mut ChaCha8Rng> = None;
                let obs = &b.obs[..p.variant.obs_dim()];
                let a = p.act(obs, none).unwrap();
                assert_eq!(a.action, p.to_action(&[1.0, a.raw[1]]), "{a:?}");
                assert_eq!(a.action.vp, p.ranges.vp.hi);
            }
            // gradient descent lowers the mean: a positive slope
            PolicyKind::Squashed => assert!(g[off] > 1.0, "{kind:?}: slope {}", g[off]),
        }
    }
}
