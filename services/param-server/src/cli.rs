//! The command line of the parameter server (the `biped-param-server`
//! binary and `biped param-server`): arguments, the config, the session,
//! then [`crate::run`].

use std::ffi::OsString;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use runs::{RunConfig, RunDir};

/// Options of the parameter server.
#[derive(Debug, Clone, Parser)]
#[command(name = "biped-param-server", about = "The A3C parameter server")]
pub struct Args {
    /// The run's TOML config (default: the run directory's config.toml when
    /// --run-dir names one that has it, else configs/default.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// zenoh endpoint to listen on (overrides net.listen).
    #[arg(long)]
    pub listen: Option<String>,
    /// Run id (overrides run.name).
    #[arg(long)]
    pub run: Option<String>,
    /// Run directory (default: <run.dir>/<run.name>).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// A zenoh config file (JSON5) for TLS or authentication.
    #[arg(long)]
    pub zenoh_config: Option<String>,
    /// Listen beyond loopback without authentication (sets net.insecure):
    /// anyone who reaches the port can join, steer or stop the run.
    #[arg(long)]
    pub insecure: bool,
}

/// The default config file.
pub const DEFAULT_CONFIG: &str = "configs/default.toml";

/// The configuration `args` select, and whether it came from the run
/// directory (which then holds it already).
fn resolve(args: &Args) -> Result<(RunConfig, bool)> {
    let (mut cfg, from_dir) = match (&args.config, &args.run_dir) {
        (Some(path), _) => (runs::load_config(path)?, false),
        (None, Some(d)) if RunDir::new(d).config_path().exists() => {
            (RunDir::new(d).read_config()?, true)
        }
        (None, _) => (
            runs::load_config(std::path::Path::new(DEFAULT_CONFIG))?,
            false,
        ),
    };
    let mut changed = false;
    if let Some(l) = &args.listen {
        cfg.net.listen = l.clone();
        changed = true;
    }
    if let Some(r) = &args.run {
        cfg.run.name = r.clone();
        changed = true;
    }
    if let Some(z) = &args.zenoh_config {
        cfg.net.zenoh_config = Some(z.clone());
        changed = true;
    }
    if args.insecure && !cfg.net.insecure {
        cfg.net.insecure = true;
        changed = true;
    }
    cfg.validate().context("invalid options")?;
    Ok((cfg, from_dir && !changed))
}

/// Runs the server with already-parsed arguments until done or signalled.
pub fn main_with(args: Args) -> Result<()> {
    let (cfg, from_dir) = resolve(&args)?;
    let dir = args
        .run_dir
        .map(RunDir::new)
        .unwrap_or_else(|| RunDir::of(&cfg));
    let rt = process::runtime()?;
    rt.block_on(async move {
        // a file-size limit (RLIMIT_FSIZE) must give a write error, as a
        // full disk does, not kill the server: SIGXFSZ (25 on Linux) gets a
        // handler, which replaces its default action for good
        #[cfg(target_os = "linux")]
        let _xfsz = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::from_raw(25));
        let session = net::open(&cfg.net, net::Role::Listen, &cfg.net.listen).await?;
        if !from_dir {
            // the run directory records the configuration it was started
            // with (once it could start with it), unless a server of the
            // run holds it (then `run` refuses, with nothing touched)
            drop(dir.lock()?);
            dir.write_config(&cfg)?;
        }
        let shutdown = process::shutdown_on_signal();
        let s = crate::run(
            session.clone(),
            crate::ServerOptions {
                config: cfg,
                run_dir: dir.path().to_path_buf(),
            },
            shutdown,
        )
        .await?;
        tracing::info!(
            "{}: {} episodes, version {}, solved at {:?}",
            if s.completed { "finished" } else { "stopped" },
            s.episodes,
            s.version,
            s.solved_at
        );
        let _ = session.close().await;
        Ok(())
    })
}

/// `main` of the binary: logging, one compute thread, the arguments.
pub fn main_from_args(args: impl IntoIterator<Item = OsString>) -> Result<()> {
    process::one_compute_thread();
    net::few_zenoh_threads();
    process::init_tracing();
    main_with(Args::parse_from(args))
}
