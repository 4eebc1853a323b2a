//! How many episodes the in-process trainer needs, over several seeds.
//!
//! `cargo run --release -p agent --example seeds -- [SEEDS] [EPISODES] [WORKERS]`
//!
//! For each seed: the episode at which a judged (deterministic) policy first
//! walked 5,500 steps, the first episode whose reward reached the target,
//! and the wall time.

use agent::{train_in_process, AgentConfig, InProcess};

fn arg(i: usize, default: u64) -> u64 {
    std::env::args()
        .nth(i)
        .map(|s| s.parse().expect("a whole number"))
        .unwrap_or(default)
}

fn main() {
    let (seeds, episodes, workers) = (arg(1, 8), arg(2, 800), arg(3, 2) as usize);
    let cfg = AgentConfig::default();
    let w = walker::WalkerConfig::default();
    let mut solved = Vec::new();
    for seed in 1..=seeds {
        let t0 = std::time::Instant::now();
        let mut run = InProcess::new(workers, episodes, seed);
        run.judge.stop_when_solved = false;
        run.target_reward = cfg.target_reward;
        let out = train_in_process(&cfg, &w, &run, |_| {}).expect("training runs");
        let secs = t0.elapsed().as_secs_f64();
        println!(
            "seed {seed}: walks 5,500 steps after {:?} episodes; first reward >= {} at {:?}; {} updates, {} steps, {secs:.1} s",
            out.solved_at,
            cfg.target_reward,
            out.first_at_target,
            out.updates,
            out.steps
        );
        solved.push(out.solved_at);
    }
    let ok: Vec<u64> = solved.iter().flatten().copied().collect();
    if !ok.is_empty() {
        let mean = ok.iter().sum::<u64>() as f64 / ok.len() as f64;
        println!(
            "{}/{} seeds solved; episodes to solve: mean {mean:.0}, min {}, max {}",
            ok.len(),
            solved.len(),
            ok.iter().min().unwrap(),
            ok.iter().max().unwrap()
        );
    } else {
        println!("0/{} seeds solved", solved.len());
    }
}
