//! The command line of the parameter server (the `biped-param-server`
//! binary and `biped param-server`): arguments, the config, the session,
//! then [`crate::run`].

use std::ffi::OsString;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use run_config::RunConfig;
use runs::RunDir;

/// Options of the parameter server.
#[derive(Debug, Clone, Parser)]
#[command(name = "biped-param-server", about = "The A3C parameter server")]
pub struct Args {
    /// The run's TOML config (default: the run directory's config.toml when
    /// --run-dir names one that has it, else configs/default.toml when it
    /// exists, else the built-in defaults).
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
    /// Pass nothing through zenoh's shared memory (sets
    /// net.shared_memory = false): for a process that shares a host, or an
    /// IPC namespace, with peers it must not share memory with.
    #[arg(long)]
    pub no_shared_memory: bool,
}

/// The configuration `args` select (`runs::select_config`, then the
/// flags), and whether it came from the run directory unchanged (which
/// then holds it already).
fn resolve(args: &Args) -> Result<(RunConfig, bool)> {
    let (mut cfg, source) = runs::select_config(args.config.as_deref(), args.run_dir.as_deref())?;
    let changed = run_config::Overrides {
        listen: args.listen.clone(),
        run: args.run.clone(),
        zenoh_config: args.zenoh_config.clone(),
        no_shared_memory: args.no_shared_memory,
        insecure: args.insecure,
        ..Default::default()
    }
    .apply(&mut cfg)
    .context("invalid options")?;
    Ok((
        cfg,
        matches!(source, runs::ConfigSource::RunDir(_)) && !changed,
    ))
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
        let shm = net::shm::Plan::for_run(&cfg);
        let session = net::open(&shm.net_config(&cfg), net::Role::Listen, &cfg.net.listen).await?;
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
                shm,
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
