//! `biped health`: a container health check. Exit 0 when the server (or
//! this host's worker) shows its liveliness token on the run's keys.

use std::time::Duration;

use anyhow::{bail, Result};
use net::ZResultExt;

/// What to check.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Role {
    /// A param-server of the run is alive.
    Server,
    /// A worker started on this host (id `w-<hostname>-…`) is alive.
    Worker,
}

/// Arguments of `biped health`.
#[derive(Debug, Clone, clap::Args)]
pub struct HealthArgs {
    /// Endpoint of the param-server.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    pub connect: String,
    /// Run id.
    #[arg(long, default_value = "default")]
    pub run: String,
    /// server or worker.
    #[arg(long, value_enum, default_value_t = Role::Server)]
    pub role: Role,
    /// Seconds to wait for an answer, in (0, 86400].
    #[arg(long, value_parser = crate::args::seconds, default_value_t = 5.0)]
    pub timeout: f64,
    /// A zenoh config file (JSON5) for TLS or authentication.
    #[arg(long)]
    pub zenoh_config: Option<String>,
}

/// Prints `alive: <key>`, or fails.
pub fn run(a: HealthArgs) -> Result<()> {
    let k = check(
        &a.connect,
        &a.run,
        a.role,
        a.zenoh_config,
        Duration::from_secs_f64(a.timeout),
    )?;
    println!("alive: {k}");
    Ok(())
}

/// Checks within `within`; returns the key found.
pub fn check(
    connect: &str,
    run: &str,
    role: Role,
    zenoh_config: Option<String>,
    within: Duration,
) -> Result<String> {
    let net = net::NetConfig {
        connect: connect.to_string(),
        zenoh_config,
        shared_memory: false,
        ..net::NetConfig::default()
    };
    let host = std::env::var("HOSTNAME").unwrap_or_default();
    let rt = process::runtime()?;
    let found = rt.block_on(async {
        tokio::time::timeout(within, async {
            let session = net::open(&net, net::Role::Connect, connect).await?;
            let (key, prefix) = match role {
                Role::Server => (proto::keys::alive_all(run, "server"), String::new()),
                Role::Worker => (proto::keys::alive_all(run, "worker"), format!("w-{host}-")),
            };
            let replies = session
                .liveliness()
                .get(&key)
                .timeout(within)
                .await
                .zerr()?;
            let mut found = None;
            while let Ok(r) = replies.recv_async().await {
                if let Ok(s) = r.result() {
                    let k = s.key_expr().as_str().to_string();
                    if proto::keys::last(&k).starts_with(&prefix) {
                        found = Some(k);
                        break;
                    }
                }
            }
            let _ = session.close().await;
            anyhow::Ok(found)
        })
        .await
    });
    match found {
        Ok(Ok(Some(k))) => Ok(k),
        Ok(Ok(None)) => bail!("no {role:?} of run `{run}` is alive at {connect}"),
        Ok(Err(e)) => Err(e),
        Err(_) => bail!("no answer from {connect} within {within:?}"),
    }
}
