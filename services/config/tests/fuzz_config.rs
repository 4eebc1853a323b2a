//! Fuzzing the config loader (proptest): random text, TOML assembled from
//! the real sections and keys with values of every type, and
//! `configs/default.toml` with lines dropped, doubled or altered. Nothing
//! may panic; every refusal is an error that names a key or a line.
//!
//! `FUZZ_CASES` (default 2,000) sets the cases per property; CI runs more.

use proptest::prelude::*;
use run_config::RunConfig;

fn cases() -> u32 {
    std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2000)
}

const SECTIONS: &[&str] = &[
    "run",
    "train",
    "agent",
    "agent.obs",
    "agent.period",
    "agent.optimizer",
    "walker",
    "net",
    "nope",
];
const KEYS: &[&str] = &[
    "name",
    "seed",
    "dir",
    "episodes",
    "workers",
    "judge_every",
    "judge_steps",
    "gamma",
    "entropy_beta",
    "hidden",
    "sigma_init",
    "sigma_min",
    "variant",
    "mode",
    "base",
    "factor",
    "kind",
    "actor_lr",
    "max_grad_norm",
    "leg_length",
    "hip_mass",
    "hip",
    "hip_accel",
    "sa",
    "vp",
    "rtol",
    "listen",
    "zenoh_config",
    "require_auth",
    "reset_theta_dot",
    "target_reward",
    "bogus",
];
const VALUES: &[&str] = &[
    "0",
    "-1",
    "1",
    "3",
    "1e308",
    "-1e308",
    "nan",
    "inf",
    "-inf",
    "0.5",
    "1.5",
    "\"s4\"",
    "\"fixed\"",
    "\"servo\"",
    "\"spring\"",
    "\"a/b\"",
    "\"\"",
    "true",
    "[]",
    "[300, 200]",
    "[0]",
    "[1e9, 1e9]",
    "{ lo = 1.0, hi = 0.5 }",
    "{ lo = 0.0, hi = 0.6 }",
    "{}",
    "18446744073709551615",
    "9223372036854775807",
    "\"tcp/127.0.0.1:7447\"",
    "1979-05-27",
    "1e-30",
    "1e30",
    "0.001",
    "600001",
    "[2900, 2900]",
    "[65536, 65536]",
];

/// Every key of every section, read off the default config as TOML, so
/// that a key added to a section is fuzzed without editing this list; plus
/// the hand-written `KEYS` (which include unknown ones).
fn all_keys() -> Vec<String> {
    let mut keys: Vec<String> = RunConfig::default()
        .to_toml()
        .lines()
        .filter_map(|l| l.split_once(" = ").map(|(k, _)| k.trim().to_string()))
        .filter(|k| !k.starts_with('['))
        .collect();
    keys.extend(KEYS.iter().map(|k| k.to_string()));
    keys.sort();
    keys.dedup();
    keys
}

fn check(text: &str) -> Result<(), TestCaseError> {
    match RunConfig::from_toml(text) {
        Ok(cfg) => {
            // anything accepted is valid, its durations convert, and it
            // round-trips
            prop_assert!(cfg.validate().is_ok());
            let _ = (
                cfg.train.progress_every(),
                cfg.train.checkpoint_every(),
                cfg.train.sync_timeout(),
            );
            prop_assert_eq!(RunConfig::from_toml(&cfg.to_toml()).ok(), Some(cfg));
        }
        Err(e) => {
            let msg = e.to_string();
            prop_assert!(msg.starts_with("config: `"), "{msg}");
        }
    }
    Ok(())
}

fn assembled() -> impl Strategy<Value = String> {
    let keys = all_keys();
    let line = (0..keys.len(), 0..VALUES.len())
        .prop_map(move |(k, v)| format!("{} = {}\n", keys[k], VALUES[v]));
    let table = (0..SECTIONS.len(), proptest::collection::vec(line, 0..6))
        .prop_map(|(s, lines)| format!("[{}]\n{}", SECTIONS[s], lines.concat()));
    proptest::collection::vec(table, 0..5).prop_map(|t| t.concat())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn random_text_never_panics(text in "\\PC{0,300}") {
        check(&text)?;
    }

    #[test]
    fn assembled_configs_are_accepted_valid_or_refused_by_name(text in assembled()) {
        check(&text)?;
    }

    #[test]
    fn edited_default_configs_never_panic(
        edits in proptest::collection::vec((any::<prop::sample::Index>(), 0u8..3, 0..VALUES.len()), 1..4)
    ) {
        let text = include_str!("../../../configs/default.toml");
        let mut lines: Vec<String> = text.lines().map(String::from).collect();
        for (i, kind, v) in edits {
            let at = i.index(lines.len());
            match kind {
                0 => { lines.remove(at); }
                1 => { let l = lines[at].clone(); lines.insert(at, l); }
                _ => {
                    if let Some((k, _)) = lines[at].split_once('=') {
                        lines[at] = format!("{k}= {}", VALUES[v]);
                    }
                }
            }
        }
        check(&lines.join("\n"))?;
    }
}

#[test]
fn every_key_of_the_default_config_is_fuzzed() {
    let keys = all_keys();
    for k in [
        "progress_hz",
        "checkpoint_every_s",
        "sync_timeout_ms",
        "keep_checkpoints",
        "judge_theta_dot0",
        "insecure",
        "theta_center",
        "nominal_step_time",
        "velocity_noise",
        "max_policy_lag",
        "walkers_per_worker",
        "walker_gradients",
        "apply",
        "shared_memory",
    ] {
        assert!(keys.iter().any(|x| x == k), "{k} is not fuzzed: {keys:?}");
    }
}
