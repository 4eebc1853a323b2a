//! Shared by the `biped` command tests that run model files.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs `biped` with `args` (no backtraces in its messages).
pub fn biped(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_biped"))
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("biped runs")
}

/// Writes an untrained default policy (seed 5) to `dir/m.safetensors`.
pub fn untrained_model(dir: &Path) -> (agent::Policy, PathBuf) {
    let cfg = agent::AgentConfig::default();
    let p = agent::Policy::new(&cfg, &walker::WalkerConfig::default(), 5).unwrap();
    let model = dir.join("m.safetensors");
    std::fs::write(&model, agent::model::encode(&p, "x").unwrap()).unwrap();
    (p, model)
}
