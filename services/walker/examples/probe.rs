//! How far the best constant action walks under a disturbance level: the
//! calibration of `biped eval`'s `light` and `heavy` presets.
//!
//! `cargo run --release -p walker --example probe -- [servo|spring] VEL_NOISE PUSH_NOISE [SEEDS] [CAP]`
//!
//! For each constant action of a grid, the fewest steps walked over the
//! disturbance seeds (capped); prints the best actions.

use walker::{Action, Hip, StepOutcome, Walker, WalkerConfig};

fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: probe servo|spring VEL_NOISE PUSH_NOISE [SEEDS] [CAP]";
    let hip = match a.first().map(String::as_str) {
        Some("servo") => Hip::Servo,
        Some("spring") => Hip::Spring,
        _ => {
            eprintln!("{usage}");
            std::process::exit(2);
        }
    };
    let num = |i: usize, d: f64| -> f64 {
        a.get(i).map_or(d, |s| {
            s.parse().unwrap_or_else(|e| {
                eprintln!("argument {}: {e}; {usage}", i + 1);
                std::process::exit(2)
            })
        })
    };
    let (vel, push, seeds, cap) = (
        num(1, 0.0),
        num(2, 0.0),
        num(3, 5.0) as u64,
        num(4, 5500.0) as u64,
    );
    let cfg = WalkerConfig {
        hip,
        velocity_noise: vel,
        push_noise: push,
        ..WalkerConfig::default()
    };
    let sa = cfg.sa_absent();
    let mut rows = Vec::new();
    for i in 0..=12 {
        let vp = 0.025 * i as f64;
        for j in 2..=14 {
            let vk = 0.5 * j as f64;
            let mut worst = cap;
            let mut total = 0;
            for seed in 0..seeds {
                let mut w = Walker::new(cfg.clone()).expect("valid config");
                w.reset(seed, 1.25).expect("valid reset");
                let mut n = 0;
                while n < cap {
                    match w.step(Action { vp, vk, sa }).expect("valid action") {
                        StepOutcome::Walked(_) => n += 1,
                        StepOutcome::Fell { .. } => break,
                    }
                }
                worst = worst.min(n);
                total += n;
            }
            rows.push((worst, total, vp, vk));
        }
    }
    rows.sort_by_key(|r| std::cmp::Reverse((r.0, r.1)));
    println!(
        "hip {}, velocity noise {vel} rad/s, push noise {push}: {} actions × {seeds} seeds, cap {cap}",
        hip.as_str(),
        rows.len()
    );
    for (worst, total, vp, vk) in rows.iter().take(5) {
        println!(
            "  V_p {vp:.3} V_k {vk:.1}: fewest {worst}, mean {:.0}",
            *total as f64 / seeds as f64
        );
    }
    let walking = rows.iter().filter(|r| r.0 >= cap).count();
    println!("  {walking} constant actions walk {cap} steps on every seed");
}
