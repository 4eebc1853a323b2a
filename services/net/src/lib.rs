//! zenoh session set-up shared by the services: a config from the run's
//! `[net]` table (and an optional zenoh config file), multicast scouting off.

use anyhow::{Context, Result};
use zenoh::Config;

/// How a process joins the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The parameter server: a peer that listens.
    Listen,
    /// Workers and watchers: clients that connect.
    Connect,
}

/// Builds the zenoh config for `role` on `endpoint`.
pub fn config(net: &agent::NetConfig, role: Role, endpoint: &str) -> Result<Config> {
    let mut c = match &net.zenoh_config {
        Some(path) => Config::from_file(path)
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("cannot read the zenoh config file {path}"))?,
        None => Config::default(),
    };
    let set = |c: &mut Config, key: &str, value: &str| -> Result<()> {
        c.insert_json5(key, value)
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("cannot set zenoh `{key}` to {value}"))
    };
    let ep = serde_quote(endpoint);
    match role {
        Role::Listen => {
            set(&mut c, "mode", "\"peer\"")?;
            set(&mut c, "listen/endpoints", &format!("[{ep}]"))?;
        }
        Role::Connect => {
            set(&mut c, "mode", "\"client\"")?;
            set(&mut c, "connect/endpoints", &format!("[{ep}]"))?;
            // do not fail while the server is not up yet; keep retrying
            // (also after it restarts)
            set(&mut c, "connect/exit_on_failure", "false")?;
            set(&mut c, "connect/timeout_ms", "0")?;
            set(
                &mut c,
                "connect/retry",
                r#"{"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2}"#,
            )?;
        }
    }
    set(&mut c, "scouting/multicast/enabled", "false")?;
    if role == Role::Listen && net.require_auth {
        require_auth(&c, net, endpoint)?;
    }
    Ok(c)
}

/// `net.require_auth`: a `quic/` (or `tls/`) endpoint, and a zenoh config with a
/// user/password dictionary (so that every peer must present a user and a
/// password over an encrypted link).
fn require_auth(c: &Config, net: &agent::NetConfig, endpoint: &str) -> Result<()> {
    if !endpoint.starts_with("quic/") && !endpoint.starts_with("tls/") {
        anyhow::bail!(
            "net.require_auth is set but the server would listen on `{endpoint}`: listen on an encrypted endpoint (e.g. --listen quic/0.0.0.0:7447)"
        );
    }
    let file = net.zenoh_config.as_deref().unwrap_or("(none)");
    let dict = c
        .get_json("transport/auth/usrpwd/dictionary_file")
        .unwrap_or_default();
    if dict.is_empty() || dict == "null" {
        anyhow::bail!(
            "net.require_auth is set but the zenoh config {file} names no transport.auth.usrpwd.dictionary_file: add one (see deploy/zenoh/README.md)"
        );
    }
    for key in ["listen_certificate", "listen_private_key"] {
        let v = c
            .get_json(&format!("transport/link/tls/{key}"))
            .unwrap_or_default();
        if v.is_empty() || v == "null" {
            anyhow::bail!(
                "net.require_auth is set but the zenoh config {file} has no transport.link.tls.{key}"
            );
        }
    }
    Ok(())
}

/// The multi-threaded tokio runtime every process runs zenoh on (zenoh
/// needs one; two threads, as the machine has two cores).
pub fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")
}

/// How long a connecting process waits for the server to come up.
pub const CONNECT_WAIT: std::time::Duration = std::time::Duration::from_secs(60);

/// Opens a session for `role` on `endpoint`. A connecting process retries
/// for up to [`CONNECT_WAIT`] while nothing listens there yet.
pub async fn open(net: &agent::NetConfig, role: Role, endpoint: &str) -> Result<zenoh::Session> {
    let cfg = config(net, role, endpoint)?;
    let t0 = std::time::Instant::now();
    let mut said = false;
    loop {
        match zenoh::open(cfg.clone()).await {
            Ok(s) => return Ok(s),
            Err(e) if role == Role::Connect && t0.elapsed() < CONNECT_WAIT => {
                if !said {
                    eprintln!("waiting for a server at {endpoint} ({e})");
                    said = true;
                }
                tokio::time::sleep(std::time::Duration::from_millis(200)).await;
            }
            Err(e) => {
                return Err(anyhow::anyhow!("{e}")).with_context(|| match role {
                    Role::Listen => format!(
                        "cannot listen on {endpoint}: is another server using it? (choose another with --listen)"
                    ),
                    Role::Connect => format!(
                        "cannot connect to {endpoint} within {} s: is the param-server running there?",
                        CONNECT_WAIT.as_secs()
                    ),
                })
            }
        }
    }
}

fn serde_quote(s: &str) -> String {
    let escaped = s.replace('\\', "\\\\").replace('"', "\\\"");
    format!("\"{escaped}\"")
}
