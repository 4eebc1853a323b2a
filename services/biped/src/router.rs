//! `biped router`: zenoh's own router for the workers and watchers of one
//! host. They connect to it (with shared memory where they share it); it
//! connects to the param-server, so a weights broadcast crosses the link
//! between hosts once per host instead of once per worker. It checks its
//! own clients' passwords and applies its own default-deny access control
//! (deploy/zenoh/router.json5), and logs in to the server as the `router`
//! role, which may carry only what a worker or a watcher may.
//!
//! It runs on zenoh's default runtimes, not on the two threads of
//! [`net::few_zenoh_threads`]: a router forwards its workers' gradients
//! (`CongestionControl::Block`) from its receiving thread into the server
//! link's queue, and with every runtime but transmission on one thread that
//! wait held up the QUIC link's own tasks until zenoh closed it ("Unable to
//! push non droppable network message … Closing transport", every 5 s in
//! deploy/hosts/test with 2 workers per router).

use std::path::PathBuf;

use anyhow::{Context, Result};
use net::ZResultExt;

/// Arguments of `biped router`.
#[derive(Debug, Clone, clap::Args)]
pub struct RouterArgs {
    /// Where this host's workers and watchers connect.
    #[arg(long, default_value = "tcp/127.0.0.1:7448")]
    pub listen: String,
    /// The param-server's endpoint (or another router's).
    #[arg(long)]
    pub connect: String,
    /// A zenoh config file (JSON5): certificates, the password dictionary
    /// of this host's clients and their access control (see
    /// deploy/zenoh/router.json5).
    #[arg(long)]
    pub zenoh_config: Option<String>,
    /// A file holding this router's `user:password` toward the server, one
    /// line (deploy/zenoh/make-certs writes `router.user`).
    #[arg(long)]
    pub login_file: Option<PathBuf>,
    /// Keep zenoh's shared memory off for this host's clients.
    #[arg(long)]
    pub no_shared_memory: bool,
    /// Refuse to start unless listening on quic/ with certificates,
    /// client certificates and passwords (as `net.require_auth`).
    #[arg(long)]
    pub require_auth: bool,
    /// Listen beyond loopback without authentication: anyone who reaches
    /// the port can then join the run.
    #[arg(long)]
    pub insecure: bool,
}

/// The router's `(user, password)` from a login file.
pub fn read_login(path: &std::path::Path) -> Result<(String, String)> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the login file {}", path.display()))?;
    let line = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
    match line.trim().split_once(':') {
        Some((u, p)) if !u.is_empty() && !p.is_empty() => Ok((u.to_string(), p.to_string())),
        _ => anyhow::bail!(
            "the login file {} must hold one line `user:password` (deploy/zenoh/make-certs writes router.user)",
            path.display()
        ),
    }
}

/// The zenoh config of `a`.
pub fn config(a: &RouterArgs) -> Result<zenoh::Config> {
    let login = a.login_file.as_deref().map(read_login).transpose()?;
    let net = net::NetConfig {
        zenoh_config: a.zenoh_config.clone(),
        shared_memory: !a.no_shared_memory,
        require_auth: a.require_auth,
        insecure: a.insecure,
        ..net::NetConfig::default()
    };
    net::router_config(
        &net,
        &a.listen,
        &a.connect,
        login.as_ref().map(|(u, p)| (u.as_str(), p.as_str())),
    )
}

/// Runs the router until SIGINT or SIGTERM.
pub fn run(a: RouterArgs) -> Result<()> {
    let cfg = config(&a)?;
    let rt = process::runtime()?;
    rt.block_on(async move {
        let session = zenoh::open(cfg)
            .await
            .zerr()
            .with_context(|| format!("cannot start the router on {}", a.listen))?;
        eprintln!(
            "router {}: listening on {}, connected to {} (retrying while it is away)",
            session.zid(),
            a.listen,
            a.connect
        );
        process::shutdown_signal().await;
        session.close().await.zerr()
    })
}
