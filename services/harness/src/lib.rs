//! What `biped` runs besides training and the science: the measuring
//! harnesses (`bench` = `biped bench-server`, `bench_train` = `biped
//! bench-train`), the churn harness (`soak`) and its flooder (`flood`), and
//! the watch client (`watch`, also `biped train`'s view), each a
//! `run(args)` over its clap arguments; `args` holds the value parsers the
//! commands share.

use anyhow::Result;

pub mod args;
pub mod bench;
pub mod bench_train;
pub mod flood;
pub mod soak;
pub mod watch;

/// The configuration of a command with a `--config` flag, by the one
/// rule (`runs::select_config`): the file given, else configs/default.toml
/// when it exists here, else the built-in defaults (a note on stderr says
/// so), so that `biped train` works from anywhere.
pub fn load_config(path: Option<&std::path::Path>) -> Result<runs::RunConfig> {
    let (cfg, source) = runs::select_config(path, None)?;
    if source == runs::ConfigSource::BuiltIn {
        eprintln!(
            "note: {} not found here; using the built-in defaults",
            runs::DEFAULT_CONFIG
        );
    }
    Ok(cfg)
}
