//! Simulated walking steps per second on one core at the default accuracy,
//! and the step-time error of that accuracy against a tight-tolerance run.
//!
//! `cargo bench -p walker`

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use walker::{Action, StepOutcome, Walker, WalkerConfig};

const GAITS: [(f64, f64); 5] = [
    (0.04, 1.0),
    (0.06, 3.0),
    (0.08, 2.0),
    (0.1, 1.5),
    (0.05, 4.0),
];

fn step_times(cfg: &WalkerConfig, vp: f64, vk: f64, n: usize) -> Vec<f64> {
    let mut w = Walker::new(cfg.clone()).expect("valid config");
    w.reset(0, 1.25).expect("valid reset");
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        match w.step(Action { vp, vk, sa: 0.0 }).expect("valid action") {
            StepOutcome::Walked(r) => out.push(r.step_time),
            StepOutcome::Fell { .. } => break,
        }
    }
    out
}

fn accuracy_report() {
    let default = WalkerConfig::default();
    let mut tight = default.clone();
    tight.rtol = 1e-13;
    tight.atol = 1e-14;
    let mut worst: f64 = 0.0;
    let mut steps = 0;
    for (vp, vk) in GAITS {
        let a = step_times(&default, vp, vk, 1000);
        let b = step_times(&tight, vp, vk, 1000);
        assert_eq!(
            a.len(),
            b.len(),
            "the tight run walked a different number of steps"
        );
        steps += a.len();
        for (x, y) in a.iter().zip(&b) {
            worst = worst.max((x - y).abs());
        }
    }
    println!(
        "step-time error at default accuracy (rtol {:e}, atol {:e}) vs rtol 1e-13 over {steps} steps: max {worst:.3e} s",
        default.rtol, default.atol
    );
}

fn bench_steps(c: &mut Criterion) {
    accuracy_report();
    let cfg = WalkerConfig::default();
    let mut g = c.benchmark_group("walker");
    const N: u64 = 100;
    g.throughput(Throughput::Elements(N * GAITS.len() as u64));
    g.bench_function("steps_default_accuracy", |b| {
        let mut w = Walker::new(cfg.clone()).expect("valid config");
        b.iter(|| {
            let mut walked = 0;
            for (vp, vk) in GAITS {
                w.reset(0, 1.25).expect("valid reset");
                for _ in 0..N {
                    if let StepOutcome::Walked(_) =
                        w.step(Action { vp, vk, sa: 0.0 }).expect("valid action")
                    {
                        walked += 1;
                    }
                }
            }
            assert_eq!(walked, N * GAITS.len() as u64);
        })
    });
    g.finish();
}

criterion_group!(benches, bench_steps);
criterion_main!(benches);
