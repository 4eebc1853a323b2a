//! The command line of a worker (the `biped-worker` binary and `biped
//! worker`): arguments, the config, the session, then [`crate::run`].

use std::ffi::OsString;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;

/// Options of a worker.
#[derive(Debug, Clone, Parser)]
#[command(name = "biped-worker", about = "An A3C worker: one simulated biped")]
pub struct Args {
    /// The run's TOML config (default: the run directory's config.toml when
    /// --run-dir names one that has it, else configs/default.toml when it
    /// exists, else the built-in defaults: the server's rule).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// A run directory on this host whose config.toml to use (what
    /// `biped train` passes).
    #[arg(long, conflicts_with = "config")]
    pub run_dir: Option<PathBuf>,
    /// zenoh endpoint of the parameter server (overrides net.connect).
    #[arg(long)]
    pub connect: Option<String>,
    /// Run id (overrides run.name).
    #[arg(long)]
    pub run: Option<String>,
    /// This worker's id (default: w-<hostname>-<pid>, unique in containers
    /// too, where every worker is pid 1).
    #[arg(long)]
    pub id: Option<String>,
    /// A zenoh config file (JSON5) for TLS or authentication.
    #[arg(long)]
    pub zenoh_config: Option<String>,
    /// Pass nothing through zenoh's shared memory (sets
    /// net.shared_memory = false): for a process that shares a host, or an
    /// IPC namespace, with peers it must not share memory with.
    #[arg(long)]
    pub no_shared_memory: bool,
}

/// Runs a worker with already-parsed arguments until told to stop or signalled.
pub fn main_with(args: Args) -> Result<()> {
    let (mut cfg, _) = runs::select_config(args.config.as_deref(), args.run_dir.as_deref())?;
    run_config::Overrides {
        connect: args.connect.clone(),
        run: args.run.clone(),
        zenoh_config: args.zenoh_config.clone(),
        no_shared_memory: args.no_shared_memory,
        ..Default::default()
    }
    .apply(&mut cfg)
    .context("invalid options")?;
    let id = args.id.unwrap_or_else(default_id);
    if !proto::keys::valid_id(&id) {
        anyhow::bail!("--id `{id}` must be 1–64 characters of [A-Za-z0-9_.-]");
    }
    let rt = process::runtime()?;
    rt.block_on(async move {
        let shm = net::shm::Plan::for_run(&cfg);
        let session =
            net::open(&shm.net_config(&cfg), net::Role::Connect, &cfg.net.connect).await?;
        let rx = process::shutdown_on_signal();
        let s = crate::run(
            session.clone(),
            crate::WorkerOptions {
                config: cfg,
                id: id.clone(),
                shm,
            },
            rx,
        )
        .await?;
        tracing::info!(
            "worker {id}: {} gradients, {} episodes, {} weight updates{}",
            s.gradients,
            s.episodes,
            s.weight_updates,
            if s.told_to_stop { ", told to stop" } else { "" }
        );
        let _ = session.close().await;
        Ok(())
    })
}

/// `main` of the binary.
pub fn main_from_args(args: impl IntoIterator<Item = OsString>) -> Result<()> {
    process::one_compute_thread();
    net::few_zenoh_threads();
    process::init_tracing();
    main_with(Args::parse_from(args))
}

/// `w-<hostname>-<pid>` with only the characters a key allows.
fn default_id() -> String {
    let host = std::env::var("HOSTNAME")
        .ok()
        .or_else(|| std::fs::read_to_string("/etc/hostname").ok())
        .unwrap_or_default();
    let host: String = host
        .trim()
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || *c == '-' || *c == '_')
        .take(40)
        .collect();
    if host.is_empty() {
        format!("w-{}", std::process::id())
    } else {
        format!("w-{host}-{}", std::process::id())
    }
}
