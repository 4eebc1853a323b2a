//! Diagnose a collapse: train one seed, then show μ, σ of the final and the
//! best judged policy at a few states.
//!
//! `cargo run --release -p lab --example diag -- CONFIG.toml [SEED]`
fn main() {
    let mut a = std::env::args().skip(1);
    let path = a.next().expect("config path");
    let seed: u64 = a.next().map(|s| s.parse().unwrap()).unwrap_or(1);
    let mut cfg = runs::load_config(std::path::Path::new(&path)).unwrap();
    cfg.run.seed = seed;
    cfg.train.stop_when_solved = false;
    let mut rs: Vec<u64> = Vec::new();
    let out = a3c::train_local(&cfg, |e| {
        if let a3c::local::Event::Episode(l) = e {
            rs.push(l.reward as u64);
        }
    })
    .unwrap();
    println!("rewards {:?}", rs.iter().step_by(10).collect::<Vec<_>>());
    for j in out.judgements.iter().step_by(8) {
        println!(
            "judge ep {} walked {} a {:?}",
            j.episode, j.steps_walked, j.mean_action_at_reset
        );
    }
    let s = &out.server;
    let policy = || agent::Policy::new(&cfg.agent, &cfg.walker, cfg.run.seed).unwrap();
    let best = policy();
    best.net
        .set_weights(s.record().model_weights(s.weights()))
        .unwrap();
    let fin = policy();
    fin.net.set_weights(s.weights()).unwrap();
    for (name, p) in [("best", &best), ("final", &fin)] {
        for thd in [1.1, 1.25, 1.4, 1.6, 1.8] {
            for ts in [0.4, 0.6, 0.8] {
                let o = p.observe(
                    walker::StepStart {
                        theta: -cfg.walker.alpha / 2.0,
                        theta_dot: thd,
                    },
                    ts,
                );
                let (mu, sd) = p.distribution_fast(&o).unwrap();
                print!("{name} θ̇ {thd} Ts {ts}: μ {:.3?} σ {:.3?} | ", mu, sd);
            }
            println!();
        }
    }
}
