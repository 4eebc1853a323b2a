//! How many episodes the in-process driver needs, over several seeds.
//!
//! `cargo run --release -p a3c --example seeds -- [SEEDS] [EPISODES] [WORKERS]`
//!
//! For each seed: the episode at which a judged (deterministic) policy first
//! walked 5,500 steps, the first episode whose reward reached the target,
//! and the wall time.

fn arg(i: usize, default: u64) -> u64 {
    std::env::args()
        .nth(i)
        .map(|s| s.parse().expect("a whole number"))
        .unwrap_or(default)
}

fn main() {
    let (seeds, episodes, workers) = (arg(1, 8), arg(2, 800), arg(3, 2) as usize);
    let mut solved = Vec::new();
    for seed in 1..=seeds {
        let mut cfg = run_config::RunConfig::default();
        cfg.run.seed = seed;
        cfg.train.episodes = episodes;
        cfg.train.workers = workers;
        cfg.train.stop_when_solved = false;
        let out = a3c::train_local(&cfg, |_| {}).expect("training runs");
        let s = &out.summary;
        println!(
            "seed {seed}: walks 5,500 steps after {:?} episodes; first reward >= {} at {:?}; {} updates, {} steps, {:.1} s",
            s.solved_at, cfg.agent.target_reward, s.first_at_target, s.version, s.steps, s.wall_s
        );
        solved.push(s.solved_at);
    }
    let ok: Vec<u64> = solved.iter().flatten().copied().collect();
    match (ok.iter().min(), ok.iter().max()) {
        (Some(lo), Some(hi)) => {
            let mean = ok.iter().sum::<u64>() as f64 / ok.len() as f64;
            println!(
                "{}/{} seeds solved; episodes to solve: mean {mean:.0}, min {lo}, max {hi}",
                ok.len(),
                solved.len()
            );
        }
        _ => println!("0/{} seeds solved", solved.len()),
    }
}
