//! Acting (batch 1 on weights that stay, as a judgement's, on the packed
//! actor; batch 1 on fresh weights, unpacked; and 8 walkers in lockstep) and the gradient of a
//! 10-step segment, one thread, on
//! the paper's S4 networks (3 → 300 → 200 → heads): the hand-written kernel
//! the workers use beside candle's graph (the reference), and one Adam step.
//!
//! `cargo bench -p agent` (RAYON_NUM_THREADS=1 comes from .cargo/config.toml)

use agent::loss::{self, Batch, LossWeights};
use agent::{AgentConfig, Policy};
use criterion::{criterion_group, criterion_main, Criterion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn bench(c: &mut Criterion) {
    let cfg = AgentConfig::default();
    let p = Policy::new(&cfg, &walker::WalkerConfig::default(), 1).expect("policy");
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let obs = [0.3, -0.2, 0.1];
    c.bench_function("act_batch1", |b| {
        b.iter(|| {
            p.act(std::hint::black_box(&obs), Some(&mut rng))
                .expect("act")
        })
    });
    // the first acts on new weights (a worker's: its weights change every
    // segment), before the policy packs the actor, and the packing itself
    let kernel = agent::kernel::Kernel::new(p.net.shape(), p.net.sigma_min(), p.net.policy());
    let flat = p.net.weights().expect("weights");
    c.bench_function("act_batch1_unpacked", |b| {
        b.iter(|| {
            kernel
                .actor(&flat, std::hint::black_box(&obs), 1)
                .expect("act")
        })
    });
    c.bench_function("pack_actor", |b| {
        b.iter(|| {
            kernel
                .pack_actor(std::hint::black_box(&flat))
                .expect("pack")
        })
    });
    // a worker's 8 walkers acting in lockstep: one call for 8 actions
    // (time per action = this / 8)
    let obs8: Vec<f64> = (0..8)
        .flat_map(|k| [0.3 - 0.05 * k as f64, -0.2, 0.1])
        .collect();
    let mut rngs: Vec<ChaCha8Rng> = (0..8).map(ChaCha8Rng::seed_from_u64).collect();
    c.bench_function("act_batch8_lockstep", |b| {
        b.iter(|| {
            let mut r: Vec<&mut ChaCha8Rng> = rngs.iter_mut().collect();
            p.act_batch(std::hint::black_box(&obs8), &mut r)
                .expect("act")
        })
    });
    let n = 10;
    let batch = Batch {
        obs: (0..n * 3).map(|_| rng.random_range(-1.0..1.0)).collect(),
        actions: (0..n * 2).map(|_| rng.random_range(-1.0..1.0)).collect(),
        returns: (0..n).map(|_| rng.random_range(0.0..10.0)).collect(),
    };
    let w = LossWeights {
        policy: 1.0,
        entropy: cfg.entropy_beta,
        critic: cfg.critic_weight,
        mu_penalty: 0.0,
        mu_bound: 0.0,
    };
    c.bench_function("gradient_10_step_segment", |b| {
        b.iter(|| {
            p.gradient_fast(std::hint::black_box(&batch), w)
                .expect("gradient")
        })
    });
    c.bench_function("gradient_10_step_segment_candle", |b| {
        b.iter(|| loss::gradient(&p.net, std::hint::black_box(&batch), w).expect("gradient"))
    });
    c.bench_function("act_batch1_candle", |b| {
        b.iter(|| p.distribution(std::hint::black_box(&obs)).expect("act"))
    });
    let mut learner = agent::Learner::new(&cfg, &p).expect("learner");
    let (g, _) = loss::gradient(&p.net, &batch, w).expect("gradient");
    c.bench_function("adam_apply_124k", |b| {
        b.iter(|| learner.apply(std::hint::black_box(&g)).expect("apply"))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
