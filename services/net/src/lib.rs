//! zenoh set-up shared by the services and `biped`: the run's `[net]` table
//! ([`NetConfig`]), a zenoh config from it (and an optional zenoh config
//! file) with multicast scouting off, opening a session, and turning zenoh's
//! errors into `anyhow` ones ([`ZResultExt`]).

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use zenoh::Config;

/// The `[net]` table: zenoh endpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetConfig {
    /// Where the parameter server listens.
    pub listen: String,
    /// Where workers and watchers connect.
    pub connect: String,
    /// An optional zenoh config file (JSON5) for TLS or authentication;
    /// the endpoints above are set on top of it.
    pub zenoh_config: Option<String>,
    /// The param-server refuses to start unless it listens on an encrypted
    /// (`quic/`) endpoint with a zenoh config that names a user/password
    /// dictionary and a listen certificate.
    pub require_auth: bool,
}

impl Default for NetConfig {
    fn default() -> Self {
        Self {
            listen: "tcp/127.0.0.1:7447".into(),
            connect: "tcp/127.0.0.1:7447".into(),
            zenoh_config: None,
            require_auth: false,
        }
    }
}

/// zenoh's errors (boxed `dyn Error + Send + Sync`) as `anyhow` errors.
pub trait ZResultExt<T> {
    /// The error as an `anyhow::Error`.
    fn zerr(self) -> Result<T>;
}

impl<T> ZResultExt<T> for zenoh::Result<T> {
    fn zerr(self) -> Result<T> {
        self.map_err(|e| anyhow::anyhow!("{e}"))
    }
}

/// How a process joins the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The parameter server: a peer that listens.
    Listen,
    /// Workers and watchers: clients that connect.
    Connect,
}

/// Builds the zenoh config for `role` on `endpoint`.
pub fn config(net: &NetConfig, role: Role, endpoint: &str) -> Result<Config> {
    let mut c = match &net.zenoh_config {
        Some(path) => Config::from_file(path)
            .zerr()
            .with_context(|| format!("cannot read the zenoh config file {path}"))?,
        None => Config::default(),
    };
    let set = |c: &mut Config, key: &str, value: &str| -> Result<()> {
        c.insert_json5(key, value)
            .zerr()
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
fn require_auth(c: &Config, net: &NetConfig, endpoint: &str) -> Result<()> {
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

/// How long a connecting process waits for the server to come up.
pub const CONNECT_WAIT: std::time::Duration = std::time::Duration::from_secs(60);

/// Opens a session for `role` on `endpoint`. A connecting process retries
/// for up to [`CONNECT_WAIT`] while nothing listens there yet.
pub async fn open(net: &NetConfig, role: Role, endpoint: &str) -> Result<zenoh::Session> {
    let cfg = config(net, role, endpoint)?;
    let t0 = std::time::Instant::now();
    let mut said = false;
    loop {
        match zenoh::open(cfg.clone()).await {
            Ok(s) => return Ok(s),
            Err(e) if role == Role::Connect && t0.elapsed() < CONNECT_WAIT => {
                if !said {
                    eprintln!(
                        "waiting for a server at {endpoint}: nothing answers there yet (retrying for up to {} s)",
                        CONNECT_WAIT.as_secs()
                    );
                    said = true;
                }
                tracing::debug!("cannot reach {endpoint} yet: {e}");
                tokio::time::sleep(std::time::Duration::from_millis(200)).await;
            }
            Err(e) => {
                return Err::<zenoh::Session, _>(e).zerr().with_context(|| match role {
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

#[cfg(test)]
mod tests {
    use super::*;

    fn get(c: &Config, key: &str) -> String {
        c.get_json(key).unwrap()
    }

    #[test]
    fn a_listener_is_a_peer_and_a_connector_a_retrying_client_without_multicast() {
        let net = NetConfig::default();
        let l = config(&net, Role::Listen, "tcp/127.0.0.1:1").unwrap();
        assert_eq!(get(&l, "mode"), "\"peer\"");
        assert_eq!(get(&l, "listen/endpoints"), "[\"tcp/127.0.0.1:1\"]");
        assert_eq!(get(&l, "scouting/multicast/enabled"), "false");
        let c = config(&net, Role::Connect, "tcp/10.0.0.1:2").unwrap();
        assert_eq!(get(&c, "mode"), "\"client\"");
        assert_eq!(get(&c, "connect/endpoints"), "[\"tcp/10.0.0.1:2\"]");
        assert_eq!(get(&c, "connect/exit_on_failure"), "false");
        assert_eq!(get(&c, "scouting/multicast/enabled"), "false");
    }

    #[test]
    fn require_auth_refuses_plain_links_and_configs_without_credentials() {
        let net = NetConfig {
            require_auth: true,
            ..NetConfig::default()
        };
        let e = format!(
            "{:#}",
            config(&net, Role::Listen, "tcp/0.0.0.0:7447").unwrap_err()
        );
        assert!(e.contains("require_auth") && e.contains("quic/"), "{e}");
        let e = format!(
            "{:#}",
            config(&net, Role::Listen, "quic/0.0.0.0:7447").unwrap_err()
        );
        assert!(e.contains("dictionary_file"), "{e}");
        // connecting is not what require_auth guards
        config(&net, Role::Connect, "tcp/127.0.0.1:7447").unwrap();
    }

    #[test]
    fn a_missing_zenoh_config_file_is_named() {
        let net = NetConfig {
            zenoh_config: Some("/nonexistent/z.json5".into()),
            ..NetConfig::default()
        };
        let e = format!(
            "{:#}",
            config(&net, Role::Connect, "tcp/127.0.0.1:1").unwrap_err()
        );
        assert!(e.contains("/nonexistent/z.json5"), "{e}");
    }

    #[test]
    fn endpoints_are_quoted_for_json5() {
        assert_eq!(serde_quote(r#"a"b\c"#), r#""a\"b\\c""#);
    }
}
