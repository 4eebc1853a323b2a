//! The run configuration: the documented default file, and refusals that
//! name the key.

use run_config::RunConfig;

#[test]
fn configs_default_toml_is_the_built_in_default() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/default.toml");
    let text = std::fs::read_to_string(path).expect("configs/default.toml exists");
    let cfg = RunConfig::from_toml(&text).expect("it parses");
    assert_eq!(
        cfg,
        RunConfig::default(),
        "configs/default.toml drifted from the defaults"
    );
    // and the resolved config round-trips
    assert_eq!(RunConfig::from_toml(&cfg.to_toml()).unwrap(), cfg);
}

#[test]
fn unknown_keys_wrong_types_and_bad_values_name_the_key() {
    for (text, key) in [
        ("[train]\nepisodez = 3\n", "train.episodez"),
        // an unknown key among known ones
        (
            "[train]\nepisodes = 3\nepisodez = 3\nworkers = 2\n",
            "train.episodez",
        ),
        ("[walker]\nleg_length = \"long\"\n", "walker.leg_length"),
        ("[agent]\nsigma_init = \"wide\"\n", "agent.sigma_init"),
        ("[agent.period]\nbase = 2.5\n", "agent.period.base"),
        ("[train]\nworkers = -1\n", "train.workers"),
        ("[agent]\ngamma = 1.5\n", "agent.gamma"),
        (
            "[agent.optimizer]\nactor_lr = -1.0\n",
            "agent.optimizer.actor_lr",
        ),
        ("[walker]\nhip_mass = 0.0\n", "walker.hip_mass"),
        ("[walker]\nhip = \"pneumatic\"\n", "walker.hip"),
        ("[walker]\nhip_accel = 0.0\n", "walker.hip_accel"),
        ("[walker]\nhip_accel = -60.0\n", "walker.hip_accel"),
        ("[run]\nname = \"a/b\"\n", "run.name"),
        ("[train]\nworkers = 0\n", "train.workers"),
        ("[nett]\n", "nett"),
        // durations and rates that would overflow a Duration, sizes that
        // would not fit a message or the learning thread
        ("[train]\nprogress_hz = 1e-30\n", "train.progress_hz"),
        (
            "[train]\ncheckpoint_every_s = 1e20\n",
            "train.checkpoint_every_s",
        ),
        (
            "[train]\ncheckpoint_every_s = 0.0001\n",
            "train.checkpoint_every_s",
        ),
        (
            "[train]\nsync_timeout_ms = 9223372036854775807\n",
            "train.sync_timeout_ms",
        ),
        ("[train]\njudge_steps = 1000000000\n", "train.judge_steps"),
        (
            "[train]\nkeep_checkpoints = 100000\n",
            "train.keep_checkpoints",
        ),
        ("[agent]\nhidden = [2900, 2900]\n", "agent.hidden"),
        ("[agent]\nhidden = [65536, 65536]\n", "agent.hidden"),
        // the throughput keys
        ("[train]\nmax_policy_lag = 0\n", "train.max_policy_lag"),
        ("[train]\nmax_policy_lag = 9\n", "train.max_policy_lag"),
        (
            "[train]\nwalkers_per_worker = 0\n",
            "train.walkers_per_worker",
        ),
        (
            "[train]\nwalkers_per_worker = 65\n",
            "train.walkers_per_worker",
        ),
        ("[train]\napply = \"mean\"\n", "train.apply"),
        (
            "[train]\nwalker_gradients = \"joint\"\n",
            "train.walker_gradients",
        ),
        ("[net]\nshared_memory = \"yes\"\n", "net.shared_memory"),
    ] {
        let e = RunConfig::from_toml(text).unwrap_err().to_string();
        // the key exactly, as the message quotes it
        assert!(e.contains(&format!("`{key}`")), "{text:?}: {e}");
    }
    let e = RunConfig::from_toml("\n\n[train]\nepisodez = 3\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("line 4"), "{e}");
}

/// The experiment configs are the paper's Table 2 and section 4.2.
#[test]
fn experiment_configs_are_the_papers() {
    use run_config::agent::PeriodMode;
    use walker::Variant;
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs");
    let load = |name: &str| {
        let text = std::fs::read_to_string(format!("{dir}/{name}.toml")).unwrap();
        RunConfig::from_toml(&text).unwrap_or_else(|e| panic!("{name}.toml: {e}"))
    };
    for (name, variant, episodes) in [
        ("s1", Variant::S1, 200),
        ("s2", Variant::S2, 400),
        ("s3", Variant::S3, 200),
        ("s4", Variant::S4, 200),
    ] {
        let c = load(name);
        assert_eq!(c.run.name, name);
        assert_eq!(c.agent.variant, variant);
        assert_eq!(c.agent.target_reward, 150.0);
        assert_eq!(c.train.episodes, episodes);
        assert_eq!(c.agent.period.mode, PeriodMode::Fixed);
        assert!(!c.train.stop_when_solved);
        assert_eq!(
            c.walker.hip,
            walker::Hip::Servo,
            "{name}: the paper's robot"
        );
    }
    for (name, mode) in [("a", PeriodMode::Reward), ("b", PeriodMode::Fixed)] {
        let c = load(name);
        assert_eq!(c.agent.variant, Variant::S4);
        assert_eq!(c.agent.target_reward, 250.0);
        assert_eq!(c.train.episodes, 400);
        assert_eq!(c.agent.period.mode, mode);
        assert_eq!((c.agent.period.base, c.agent.period.factor), (10, 0.8));
        assert_eq!(
            c.walker.hip,
            walker::Hip::Servo,
            "{name}: the paper's robot"
        );
    }
    assert_eq!(load("default").walker.hip, walker::Hip::Servo);
    assert_eq!(load("cluster").walker.hip, walker::Hip::Servo);
}

/// `quick.toml` is the default run with its two keys tuned, and stops when
/// solved (trained on, it loses the gait: docs/RESULTS.md).
#[test]
fn the_quick_config_is_the_default_but_sigma_init_and_actor_lr() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs");
    let text = std::fs::read_to_string(format!("{dir}/quick.toml")).unwrap();
    let quick = RunConfig::from_toml(&text).unwrap();
    let mut d = quick.differences(&RunConfig::default().to_toml());
    d.sort();
    assert_eq!(d.len(), 3, "{d:?}");
    assert!(d[0].starts_with("agent.optimizer.actor_lr: ") && d[0].ends_with(" → 0.001"));
    assert!(d[1].starts_with("agent.sigma_init: ") && d[1].ends_with(" → 1.0"));
    assert!(d[2].starts_with("run.name: "), "{d:?}");
    assert!(quick.train.stop_when_solved);
}

#[test]
fn differences_name_each_changed_key_with_both_values() {
    let old = RunConfig::default();
    let mut new = old.clone();
    new.agent.optimizer.actor_lr = 2e-4;
    new.train.episodes = 7;
    let d = new.differences(&old.to_toml());
    assert_eq!(d.len(), 2, "{d:?}");
    assert!(
        d.iter()
            .any(|l| l.starts_with("agent.optimizer.actor_lr: ") && l.ends_with(" → 0.0002")),
        "{d:?}"
    );
    assert!(
        d.iter()
            .any(|l| l.starts_with("train.episodes: ") && l.ends_with(" → 7")),
        "{d:?}"
    );
    assert!(new.differences(&new.to_toml()).is_empty());
    // a key the other config lacks
    let d = new.differences("[train]\nepisodes = 7\n");
    assert!(
        d.iter()
            .any(|l| l.starts_with("agent.optimizer.actor_lr: (none) → ")),
        "{d:?}"
    );
}

#[test]
fn a_round_sends_a_gradient_per_walker_or_one_of_their_sum() {
    let mut t = RunConfig::default().train;
    // the default: one biped per worker process, a round of one gradient
    assert_eq!((t.walkers_per_worker, t.max_policy_lag), (1, 1));
    assert_eq!((t.gradients_per_round(), t.gradients_in_flight()), (1, 1));
    t.walkers_per_worker = 8;
    assert_eq!((t.gradients_per_round(), t.gradients_in_flight()), (8, 8));
    t.max_policy_lag = 4;
    assert_eq!((t.gradients_per_round(), t.gradients_in_flight()), (8, 32));
    t.walker_gradients = run_config::WalkerGradients::Sum;
    assert_eq!((t.gradients_per_round(), t.gradients_in_flight()), (1, 4));
    t.walker_gradients = run_config::WalkerGradients::Each;
    t.walkers_per_worker = 1;
    t.max_policy_lag = 1;
    assert_eq!((t.gradients_per_round(), t.gradients_in_flight()), (1, 1));
    let c = RunConfig::from_toml("[train]\nwalker_gradients = \"sum\"\n").unwrap();
    assert_eq!(c.train.walker_gradients, run_config::WalkerGradients::Sum);
}
