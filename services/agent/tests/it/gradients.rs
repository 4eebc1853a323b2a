//! Analytic gradients against central finite differences, in f64 on a small
//! network.

use agent::loss::{self, Batch, LossWeights};
use agent::{AgentConfig, Policy, Variant};
use candle_core::DType;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn small_policy(variant: Variant, seed: u64) -> Policy {
    let cfg = AgentConfig {
        variant,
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
    let (g, _) = loss::gradient_f64(&p.net, &b, w).unwrap();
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
        let fp = objective(&p, &b, w);
        wp[i] -= 2.0 * h;
        p.net.set_weights_f64(&wp).unwrap();
        let fm = objective(&p, &b, w);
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
        check(
            v,
            LossWeights {
                policy: 1.0,
                entropy: 0.0,
                critic: 0.0,
            },
            true,
        );
    }
}

#[test]
fn entropy_term_matches_finite_differences() {
    for v in [Variant::S2, Variant::S4] {
        check(
            v,
            LossWeights {
                policy: 0.0,
                entropy: 1.0,
                critic: 0.0,
            },
            true,
        );
    }
}

#[test]
fn critic_loss_matches_finite_differences() {
    for v in [Variant::S1, Variant::S4] {
        check(
            v,
            LossWeights {
                policy: 0.0,
                entropy: 0.0,
                critic: 1.0,
            },
            false,
        );
    }
}

#[test]
fn combined_actor_objective_matches_finite_differences() {
    check(
        Variant::S4,
        LossWeights {
            policy: 1.0,
            entropy: 0.01,
            critic: 0.5,
        },
        true,
    );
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
