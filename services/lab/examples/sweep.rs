//! Late-training statistics of a config over several seeds, in process,
//! and the seeds whose last 50 or last 100 episodes fall below 0.9 · T_v
//! (a run that walked and then lost it).
//!
//! `cargo run --release -p lab --example sweep -- CONFIG.toml [SEEDS]`
fn main() {
    let mut a = std::env::args().skip(1);
    let path = a.next().expect("config path");
    let seeds: u64 = a.next().map(|s| s.parse().unwrap()).unwrap_or(6);
    let base = runs::load_config(std::path::Path::new(&path)).unwrap();
    let tv = base.agent.target_reward;
    let (mut lm, mut solved, mut late_eps) = (Vec::new(), 0, Vec::new());
    let (mut low50, mut low100) = (Vec::new(), Vec::new());
    for seed in 1..=seeds {
        let mut cfg = base.clone();
        cfg.run.seed = seed;
        cfg.train.stop_when_solved = false;
        let mut rs = Vec::new();
        let out = a3c::train_local(&cfg, |e| {
            if let a3c::local::Event::Episode(l) = e {
                rs.push(l.reward);
            }
        })
        .unwrap();
        let from = rs.iter().position(|r| *r >= 0.7 * tv);
        let m = from
            .map(|i| rs[i..].iter().sum::<f64>() / (rs.len() - i) as f64)
            .unwrap_or(0.0);
        let last = |n: usize| {
            rs[rs.len().saturating_sub(n)..].iter().sum::<f64>() / (n.min(rs.len()).max(1)) as f64
        };
        let (last50, last100) = (last(50), last(100));
        println!(
            "seed {seed}: late from {from:?} mean {m:.1}; last-50 mean {last50:.1}; last-100 mean {last100:.1}; solved {:?}",
            out.summary.solved_at
        );
        if last50 < 0.9 * tv {
            low50.push(seed);
        }
        if last100 < 0.9 * tv {
            low100.push(seed);
        }
        lm.push(m);
        late_eps.push(from.map(|i| i as f64 + 1.0).unwrap_or(f64::NAN));
        if out.summary.solved_at.is_some() {
            solved += 1;
        }
    }
    let mean = lm.iter().sum::<f64>() / lm.len() as f64;
    println!("{path}: late mean reward over seeds {mean:.1}; solved {solved}/{seeds}; late-from {late_eps:?}");
    println!("seeds whose last-50 mean is below 0.9 · T_v: {low50:?}; last-100: {low100:?}");
}
