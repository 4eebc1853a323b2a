//! Command line of the parameter server (also `biped param-server`).

use std::ffi::OsString;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;

/// Options of the parameter server.
#[derive(Debug, Clone, Parser)]
#[command(name = "biped-param-server", about = "The A3C parameter server")]
pub struct Args {
    /// The run's TOML config.
    #[arg(long, default_value = "configs/default.toml")]
    pub config: PathBuf,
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
}

/// Loads a run config file, naming the file in every error.
pub fn load_config(path: &std::path::Path) -> Result<agent::RunConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the config file {}", path.display()))?;
    agent::RunConfig::from_toml(&text).with_context(|| format!("in {}", path.display()))
}

/// Initialises logging from `RUST_LOG` (default `info`) on stderr, and
/// keeps candle on one thread (DESIGN.md §3) unless `RAYON_NUM_THREADS` says
/// otherwise.
pub fn init_tracing() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    // colours only on a terminal (not in log files or `docker logs`)
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(ansi)
        .try_init();
}

/// Runs the server with already-parsed arguments until done or signalled.
pub fn main_with(args: Args) -> Result<()> {
    let mut cfg = load_config(&args.config)?;
    if let Some(l) = args.listen {
        cfg.net.listen = l;
    }
    if let Some(r) = args.run {
        cfg.run.name = r;
    }
    if let Some(z) = args.zenoh_config {
        cfg.net.zenoh_config = Some(z);
    }
    cfg.validate().context("invalid options")?;
    let run_dir = args
        .run_dir
        .unwrap_or_else(|| PathBuf::from(&cfg.run.dir).join(&cfg.run.name));
    let rt = net::runtime()?;
    rt.block_on(async move {
        let session = net::open(&cfg.net, net::Role::Listen, &cfg.net.listen).await?;
        let (tx, rx) = tokio::sync::watch::channel(false);
        tokio::spawn(async move {
            shutdown_signal().await;
            let _ = tx.send(true);
        });
        let s = crate::run(
            session.clone(),
            crate::ServerOptions {
                config: cfg,
                run_dir,
            },
            rx,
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

/// SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        let mut term = match signal(SignalKind::terminate()) {
            Ok(s) => s,
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
                return;
            }
        };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// `main` of the binary.
pub fn main_from_args(args: impl IntoIterator<Item = OsString>) -> Result<()> {
    init_tracing();
    main_with(Args::parse_from(args))
}
