//! Fuzzing the config loader (proptest): random text, TOML assembled from
//! the real sections and keys with values of every type, and
//! `configs/default.toml` with lines dropped, doubled or altered. Nothing
//! may panic; every refusal is an error that names a key or a line.
//!
//! `FUZZ_CASES` (default 2,000) sets the cases per property; CI runs more.

use proptest::prelude::*;
use runs::RunConfig;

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
];

fn check(text: &str) -> Result<(), TestCaseError> {
    match RunConfig::from_toml(text) {
        Ok(cfg) => {
            // anything accepted is valid and round-trips
            prop_assert!(cfg.validate().is_ok());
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
    let line = (0..KEYS.len(), 0..VALUES.len())
        .prop_map(|(k, v)| format!("{} = {}\n", KEYS[k], VALUES[v]));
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
