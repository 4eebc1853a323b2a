//! The run configuration: the documented default file, and refusals that
//! name the key.

use agent::RunConfig;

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
        ("[train]\nepisodez = 3\n", "episodez"),
        ("[walker]\nleg_length = \"long\"\n", "long"),
        ("[agent]\ngamma = 1.5\n", "agent.gamma"),
        (
            "[agent.optimizer]\nactor_lr = -1.0\n",
            "agent.optimizer.actor_lr",
        ),
        ("[walker]\nhip_mass = 0.0\n", "walker.hip_mass"),
        ("[run]\nname = \"a/b\"\n", "run.name"),
        ("[train]\nworkers = 0\n", "train.workers"),
        ("[nett]\n", "nett"),
    ] {
        let e = RunConfig::from_toml(text).unwrap_err().to_string();
        assert!(e.contains(key), "{text:?}: {e}");
    }
    let e = RunConfig::from_toml("\n\n[train]\nepisodez = 3\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("line 4"), "{e}");
}
