//! The in-process trainer learns to walk: a real assertion on a seeded run.

use agent::{evaluate, train_in_process, AgentConfig, InProcess, Variant};
use walker::WalkerConfig;

#[test]
fn s4_learns_a_policy_that_walks_5500_steps() {
    let cfg = AgentConfig {
        variant: Variant::S4,
        ..AgentConfig::default()
    };
    let w = WalkerConfig::default();
    let run = InProcess::new(2, 800, 3);
    let out = train_in_process(&cfg, &w, &run, |_| {}).unwrap();
    let solved = out.solved_at.expect("a judged policy walked 5,500 steps");
    eprintln!(
        "solved after {solved} episodes, {} updates, {} steps",
        out.updates, out.steps
    );
    // judged independently: the deterministic run of the returned policy
    let r = evaluate(&out.policy, &w, 1.25, 5500, 0, None).unwrap();
    assert_eq!(r.steps_walked, 5500, "fell: {:?}", r.fell);
    // the untrained network does not walk: the assertion is not vacuous
    let fresh = agent::Policy::new(&cfg, &w, 3).unwrap();
    let r0 = evaluate(&fresh, &w, 1.25, 5500, 0, None).unwrap();
    assert!(
        r0.steps_walked < 100,
        "untrained policy walked {}",
        r0.steps_walked
    );
}
