//! Simulated walking steps per second on one core at the default accuracy,
//! for the servo (the default) and the spring model, and the step-time error
//! of that accuracy against a tight-tolerance run.
//!
//! `cargo bench -p walker`

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use walker::{Action, Hip, StepOutcome, Walker, WalkerConfig};

/// Constant actions that walk, per hip model.
fn gaits(hip: Hip) -> [(f64, f64); 5] {
    match hip {
        Hip::Spring => [
            (0.04, 1.0),
            (0.06, 3.0),
            (0.08, 2.0),
            (0.1, 1.5),
            (0.05, 4.0),
        ],
        Hip::Servo => [(0.1, 3.0), (0.15, 2.0), (0.05, 5.0), (0.2, 7.0), (0.0, 5.0)],
    }
}

fn config(hip: Hip) -> WalkerConfig {
    WalkerConfig {
        hip,
        ..WalkerConfig::default()
    }
}

/// The servo at `rtol = 3e-7`, `atol = 3e-8`: the speed within the issue's
/// 1e-6 s error budget.
fn loose() -> WalkerConfig {
    WalkerConfig {
        rtol: 3e-7,
        atol: 3e-8,
        ..config(Hip::Servo)
    }
}

fn step_times(cfg: &WalkerConfig, vp: f64, vk: f64, n: usize) -> (Vec<f64>, u64) {
    let mut w = Walker::new(cfg.clone()).expect("valid config");
    w.reset(0, 1.25).expect("valid reset");
    let sa = cfg.sa_absent();
    let mut out = Vec::with_capacity(n);
    let mut evals = 0;
    for _ in 0..n {
        match w.step(Action { vp, vk, sa }).expect("valid action") {
            StepOutcome::Walked(r) => {
                out.push(r.step_time);
                evals += r.evals;
            }
            StepOutcome::Fell { .. } => break,
        }
    }
    (out, evals)
}

fn accuracy_report(name: &str, default: WalkerConfig) {
    let hip = default.hip;
    let mut tight = default.clone();
    tight.rtol = 1e-13;
    tight.atol = 1e-14;
    let mut worst: f64 = 0.0;
    let mut steps = 0;
    let mut evals = 0;
    for (vp, vk) in gaits(hip) {
        let (a, n) = step_times(&default, vp, vk, 1000);
        let (b, _) = step_times(&tight, vp, vk, 1000);
        evals += n;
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
        "{}: step-time error at rtol {:e}, atol {:e} vs rtol 1e-13 over {steps} steps: max {worst:.3e} s; {:.0} right-hand sides per step",
        name,
        default.rtol,
        default.atol,
        evals as f64 / steps as f64
    );
}

fn bench_steps(c: &mut Criterion) {
    let mut g = c.benchmark_group("walker");
    const N: u64 = 100;
    for (name, cfg) in [
        ("servo_steps_default_accuracy", config(Hip::Servo)),
        ("servo_steps_rtol_3e-7", loose()),
        ("spring_steps_default_accuracy", config(Hip::Spring)),
    ] {
        accuracy_report(name, cfg.clone());
        let hip = cfg.hip;
        let sa = cfg.sa_absent();
        g.throughput(Throughput::Elements(N * gaits(hip).len() as u64));
        g.bench_function(name, |b| {
            let mut w = Walker::new(cfg.clone()).expect("valid config");
            b.iter(|| {
                let mut walked = 0;
                for (vp, vk) in gaits(hip) {
                    w.reset(0, 1.25).expect("valid reset");
                    for _ in 0..N {
                        if let StepOutcome::Walked(_) =
                            w.step(Action { vp, vk, sa }).expect("valid action")
                        {
                            walked += 1;
                        }
                    }
                }
                assert_eq!(walked, N * gaits(hip).len() as u64);
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench_steps);
criterion_main!(benches);
