//! zenoh set-up shared by the services and `biped`: the run's `[net]` table
//! ([`NetConfig`]), a zenoh config from it (and an optional zenoh config
//! file) with multicast scouting off, opening a session, and turning zenoh's
//! errors into `anyhow` ones ([`ZResultExt`]); and how many threads zenoh
//! runs on ([`few_zenoh_threads`]).

use anyhow::{Context, Result};

use zenoh::Config;

pub mod shm;
pub use shm::ShmPool;

/// Runs zenoh's receive, accept, network and application runtimes on one
/// thread (its application runtime's), and its transmit runtime on its own,
/// unless `ZENOH_RUNTIME` says otherwise ([`ZENOH_RUNTIME`] is the value).
/// A message then passes fewer sleeping threads on its way: on this
/// project's 2-core machine the median of a gradient's round trip at 4
/// synthetic workers fell from 0.46 to 0.39 ms (`biped bench-server`, 10
/// interleaved pairs, docs/RESULTS.md). Transmission keeps a
/// thread of its own: with all runtimes on one thread, forwarded 0.5-MB
/// puts with `CongestionControl::Block` over QUIC stalled a link
/// (`tests/cluster.rs`), most likely because forwarding waits on the
/// receiving thread for room in a transmit queue that only the transmitting
/// thread makes. Call it first in `main`, before any thread starts (an
/// unreadable value makes zenoh panic at its first use, in every test that
/// starts a process).
pub fn few_zenoh_threads() {
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        // called from `main` before any other thread exists
        std::env::set_var("ZENOH_RUNTIME", ZENOH_RUNTIME);
    }
}

/// The `ZENOH_RUNTIME` that [`few_zenoh_threads`] sets (zenoh-runtime's
/// RON syntax).
pub const ZENOH_RUNTIME: &str =
    "(rx: (handover: app), acc: (handover: app), net: (handover: app), app: (worker_threads: 1))";

/// The `[net]` table and its wire format live with the run's other
/// sections, in `runs`, which builds no zenoh.
pub use run_config::{NetConfig, Wire};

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

/// Sets one zenoh config key, naming it on error.
fn set(c: &mut Config, key: &str, value: &str) -> Result<()> {
    c.insert_json5(key, value)
        .zerr()
        .with_context(|| format!("cannot set zenoh `{key}` to {value}"))
}

/// The user's zenoh config file, or zenoh's defaults.
fn base(net: &NetConfig) -> Result<Config> {
    match &net.zenoh_config {
        Some(path) => Config::from_file(path)
            .zerr()
            .with_context(|| format!("cannot read the zenoh config file {path}")),
        None => Ok(Config::default()),
    }
}

/// Connects to `endpoints` and keeps retrying, also while nothing listens
/// there yet and after the other side restarts. `timeout_ms` is zenoh's
/// wait for the first connection at open (0: try once, -1: for ever).
fn connect_to(c: &mut Config, endpoints: &str, timeout_ms: &str) -> Result<()> {
    set(c, "connect/endpoints", endpoints)?;
    set(c, "connect/exit_on_failure", "false")?;
    set(c, "connect/timeout_ms", timeout_ms)?;
    set(
        c,
        "connect/retry",
        r#"{"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2}"#,
    )
}

/// Builds the zenoh config for `role` on `endpoint`.
pub fn config(net: &NetConfig, role: Role, endpoint: &str) -> Result<Config> {
    let mut c = base(net)?;
    let ep = serde_quote(endpoint);
    match role {
        Role::Listen => {
            set(&mut c, "mode", "\"peer\"")?;
            set(&mut c, "listen/endpoints", &format!("[{ep}]"))?;
        }
        Role::Connect => {
            set(&mut c, "mode", "\"client\"")?;
            // `open` retries itself, for up to CONNECT_WAIT
            connect_to(&mut c, &format!("[{ep}]"), "0")?;
        }
    }
    transport(&mut c, net)?;
    if role == Role::Listen {
        check_listener(&c, net, endpoint, "param-server")?;
    }
    Ok(c)
}

/// The zenoh config of a router (`biped router`): zenoh's own router, in
/// router mode, listening on `listen` for the workers and watchers of its
/// host and connected to the param-server (or another router) at
/// `connect`, with the same transport settings as every other session.
/// `login`, when given, is the router's own `user:password` toward the
/// server (zenoh's usrpwd, the `router` role of deploy/zenoh/server.json5);
/// the zenoh config file gives its dictionary and access control for its
/// own clients. A router that listens beyond loopback needs passwords and
/// access control (or `require_auth`'s encryption) as the server does.
pub fn router_config(
    net: &NetConfig,
    listen: &str,
    connect: &str,
    login: Option<(&str, &str)>,
) -> Result<Config> {
    let mut c = base(net)?;
    set(&mut c, "mode", "\"router\"")?;
    set(
        &mut c,
        "listen/endpoints",
        &format!("[{}]", serde_quote(listen)),
    )?;
    // a router outlives the server's restarts and may start first: it
    // retries its connection for ever (zenoh's 0 would try once: a client
    // session gets its retries from `open`)
    connect_to(&mut c, &format!("[{}]", serde_quote(connect)), "-1")?;
    // explicit endpoints only: no gossip of other routers' addresses
    set(&mut c, "scouting/gossip/enabled", "false")?;
    if let Some((user, password)) = login {
        set(&mut c, "transport/auth/usrpwd/user", &serde_quote(user))?;
        set(
            &mut c,
            "transport/auth/usrpwd/password",
            &serde_quote(password),
        )?;
    }
    transport(&mut c, net)?;
    check_listener(&c, net, listen, "router")?;
    Ok(c)
}

/// What every session sets, whatever its role: scouting off, shared memory
/// as `net.shared_memory`, the transmit queue, the largest message taken.
fn transport(c: &mut Config, net: &NetConfig) -> Result<()> {
    set(c, "scouting/multicast/enabled", "false")?;
    set(
        c,
        "transport/shared_memory/enabled",
        if net.shared_memory { "true" } else { "false" },
    )?;
    // no implicit copies into a 16-MiB pool of zenoh's own: what goes
    // through shared memory is written into the pools `shm::Plan` sized to
    // the memlock limit, and everything else crosses the link
    set(
        c,
        "transport/shared_memory/transport_optimization/enabled",
        "false",
    )?;
    // a gradient or weights message is 4 (bf16) to 8 (f32) batches of
    // 64 KiB: zenoh's default queue of 2 batches per priority makes the
    // publishing thread wait for the transmitting one several times per
    // message (a wake-up each). 16 batches (1 MiB per link, allocated as
    // used) hold a whole message: a gradient's round trip over tcp/ fell
    // from 0.84-1.32 to 0.57-0.58 ms (`biped bench-server --transport tcp`
    // at 4 and 16 workers, docs/RESULTS.md). A zenoh config file that sets
    // another size than zenoh's default keeps it.
    if c.get_json(DATA_QUEUE).ok().as_deref() == Some("2") {
        set(c, DATA_QUEUE, &DATA_QUEUE_BATCHES.to_string())?;
    }
    // zenoh reassembles messages up to 1 GiB by default: nothing larger
    // than the protocol's limit is ever sent, so nothing larger is taken
    set(
        c,
        "transport/link/rx/max_message_size",
        &proto::MAX_MESSAGE_BYTES.to_string(),
    )?;
    Ok(())
}

/// A listener beyond loopback needs passwords and access control (or, with
/// `net.require_auth`, encryption and client certificates too), unless
/// `net.insecure`.
fn check_listener(c: &Config, net: &NetConfig, endpoint: &str, who: &str) -> Result<()> {
    if net.require_auth {
        return require_auth(c, net, endpoint);
    }
    if net.insecure || is_loopback(endpoint) {
        return Ok(());
    }
    if passwords_and_acl(c) {
        // authenticated and authorised, not encrypted: zenoh's encrypted
        // links are unusable in 1.10 for a cluster (tls/ corrupts memory,
        // zenoh#2557; a quic/ listener stops taking new sessions while one
        // handshake hangs, zenoh#2719)
        if !endpoint.starts_with("quic/") {
            tracing::warn!(
                "listening on `{endpoint}` with passwords and access control but without encryption: the traffic can be read on the network it crosses"
            );
        }
        return Ok(());
    }
    let example = if who == "router" {
        "deploy/zenoh/router.json5"
    } else {
        "deploy/zenoh/server.json5"
    };
    anyhow::bail!(
        "the {who} would listen on `{endpoint}`, beyond this host, without authentication: anyone who reaches it could stop or steer the run. Set up passwords and roles (deploy/zenoh/make-certs, then --zenoh-config {example}; with a quic/ endpoint and require_auth = true in [net] also mTLS; see deploy/zenoh/README.md), listen on 127.0.0.1, or pass --insecure to accept the risk"
    )
}

/// The zenoh key of the data priority's transmit queue (batches).
const DATA_QUEUE: &str = "transport/link/tx/queue/size/data";

/// Batches in the data priority's transmit queue, unless a zenoh config
/// file sets another size than zenoh's default (2).
pub const DATA_QUEUE_BATCHES: usize = 16;

/// Whether a zenoh endpoint (`proto/host:port`, with optional `?…` or
/// `#…` parts) names a loopback address (`127.0.0.0/8`, `::1`,
/// `localhost`). `0.0.0.0` and `[::]` are every interface, not loopback.
pub fn is_loopback(endpoint: &str) -> bool {
    let addr = endpoint.split_once('/').map_or(endpoint, |(_, a)| a);
    let addr = addr.split(['?', '#']).next().unwrap_or("");
    let host = match addr.rsplit_once(':') {
        Some((h, port)) if port.chars().all(|c| c.is_ascii_digit()) => h,
        _ => addr,
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host.eq_ignore_ascii_case("localhost")
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// Whether a zenoh config names a user/password dictionary and enables
/// access control: every peer must then log in, and may do only what its
/// role's policy allows.
fn passwords_and_acl(c: &Config) -> bool {
    configured(c, "transport/auth/usrpwd/dictionary_file")
        && configured(c, "access_control/enabled")
}

/// Whether a zenoh config key has a value (not unset, null or `false`).
fn configured(c: &Config, key: &str) -> bool {
    c.get_json(key)
        .is_ok_and(|v| !v.is_empty() && v != "null" && v != "false")
}

/// `net.require_auth`: a `quic/` endpoint, and a zenoh config with a
/// user/password dictionary, a server certificate and key, a CA and client
/// certificates required (mTLS), so that every peer must present a
/// certificate of that CA and a user and password over an encrypted link.
/// `tls/` endpoints are refused: zenoh 1.10's TLS links corrupt memory under
/// two-way traffic (eclipse-zenoh/zenoh#2557).
fn require_auth(c: &Config, net: &NetConfig, endpoint: &str) -> Result<()> {
    if endpoint.starts_with("tls/") {
        anyhow::bail!(
            "net.require_auth is set but the server would listen on `{endpoint}`: zenoh's tls/ links corrupt memory under two-way traffic (eclipse-zenoh/zenoh#2557); listen on quic/ instead (e.g. --listen quic/0.0.0.0:7447), which takes the same certificates"
        );
    }
    if !endpoint.starts_with("quic/") {
        anyhow::bail!(
            "net.require_auth is set but the server would listen on `{endpoint}`: listen on an encrypted endpoint (e.g. --listen quic/0.0.0.0:7447)"
        );
    }
    let file = net.zenoh_config.as_deref().unwrap_or("(none)");
    if !configured(c, "transport/auth/usrpwd/dictionary_file") {
        anyhow::bail!(
            "net.require_auth is set but the zenoh config {file} names no transport.auth.usrpwd.dictionary_file: add one (see deploy/zenoh/README.md)"
        );
    }
    for key in [
        "listen_certificate",
        "listen_private_key",
        "root_ca_certificate",
    ] {
        if !configured(c, &format!("transport/link/tls/{key}")) {
            anyhow::bail!(
                "net.require_auth is set but the zenoh config {file} has no transport.link.tls.{key} (see deploy/zenoh/server.json5)"
            );
        }
    }
    let mtls = c
        .get_json("transport/link/tls/enable_mtls")
        .unwrap_or_default();
    if mtls != "true" {
        anyhow::bail!(
            "net.require_auth is set but the zenoh config {file} does not require client certificates: set transport.link.tls.enable_mtls to true (see deploy/zenoh/server.json5)"
        );
    }
    Ok(())
}

/// How long a connecting process waits for the server to come up.
pub const CONNECT_WAIT: std::time::Duration = std::time::Duration::from_secs(60);

/// Opens a session for `role` on `endpoint`. A connecting process retries
/// for up to [`CONNECT_WAIT`] while nothing listens there yet.
pub async fn open(net: &NetConfig, role: Role, endpoint: &str) -> Result<zenoh::Session> {
    let mut cfg = config(net, role, endpoint)?;
    let t0 = std::time::Instant::now();
    let mut said = false;
    let mut shm = net.shared_memory;
    loop {
        match zenoh::open(cfg.clone()).await {
            Ok(s) => return Ok(s),
            // zenoh makes a segment for each session with shared memory on
            // (its proof to peers): with /dev/shm full, or no room under
            // the memlock limit, the session goes over the link instead
            Err(e) if shm && e.to_string().contains("shm segment") => {
                tracing::warn!(
                    "this session cannot make its shared-memory segment ({e}: /dev/shm is full, or the memlock limit is reached): everything it sends and receives goes over the link"
                );
                shm = false;
                cfg = config(
                    &NetConfig {
                        shared_memory: false,
                        ..net.clone()
                    },
                    role,
                    endpoint,
                )?;
            }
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
        // a whole message fits the transmit queue
        for cfg in [&l, &c] {
            assert_eq!(get(cfg, DATA_QUEUE), DATA_QUEUE_BATCHES.to_string());
        }
    }

    #[test]
    fn auto_wire_is_bf16_exactly_when_shared_memory_is_off() {
        let with = |wire, shared_memory| {
            NetConfig {
                wire,
                shared_memory,
                ..NetConfig::default()
            }
            .dtype()
        };
        assert_eq!(NetConfig::default().wire, Wire::Auto);
        assert_eq!(with(Wire::Auto, true), proto::Dtype::F32);
        assert_eq!(with(Wire::Auto, false), proto::Dtype::Bf16);
        for shm in [true, false] {
            assert_eq!(with(Wire::F32, shm), proto::Dtype::F32);
            assert_eq!(with(Wire::Bf16, shm), proto::Dtype::Bf16);
        }
    }

    #[test]
    fn a_zenoh_config_files_own_queue_size_is_kept() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("z.json5");
        std::fs::write(
            &p,
            r#"{ transport: { link: { tx: { queue: { size: { control: 2, real_time: 2, interactive_high: 2, interactive_low: 2, data_high: 2, data: 5, data_low: 2, background: 2 } } } } } }"#,
        )
        .unwrap();
        let net = NetConfig {
            zenoh_config: Some(p.display().to_string()),
            ..NetConfig::default()
        };
        let c = config(&net, Role::Connect, "tcp/127.0.0.1:1").unwrap();
        assert_eq!(get(&c, DATA_QUEUE), "5");
    }

    #[test]
    fn beyond_loopback_a_listener_needs_passwords_and_access_control_or_insecure() {
        let dir = tempfile::tempdir().unwrap();
        // a NetConfig whose zenoh config file holds `text`
        let with = |name: &str, text: &str| {
            let p = dir.path().join(name);
            std::fs::write(&p, text).unwrap();
            NetConfig {
                zenoh_config: Some(p.display().to_string()),
                ..NetConfig::default()
            }
        };
        let plain = NetConfig::default();
        let e = format!(
            "{:#}",
            config(&plain, Role::Listen, "tcp/0.0.0.0:7447").unwrap_err()
        );
        assert!(
            e.contains("without authentication") && e.contains("--insecure"),
            "{e}"
        );
        // passwords alone are not enough: any logged-in peer could do anything
        let pw = with(
            "pw.json5",
            r#"{ transport: { auth: { usrpwd: { dictionary_file: "users.txt" } } } }"#,
        );
        assert!(config(&pw, Role::Listen, "tcp/0.0.0.0:7447").is_err());
        let acl = with(
            "acl.json5",
            r#"{ transport: { auth: { usrpwd: { dictionary_file: "users.txt" } } },
                     access_control: { enabled: true, default_permission: "deny" } }"#,
        );
        assert!(config(&acl, Role::Listen, "tcp/0.0.0.0:7447").is_ok());
        let off = with(
            "off.json5",
            r#"{ transport: { auth: { usrpwd: { dictionary_file: "users.txt" } } },
                     access_control: { enabled: false } }"#,
        );
        assert!(config(&off, Role::Listen, "tcp/0.0.0.0:7447").is_err());
        let insecure = NetConfig {
            insecure: true,
            ..NetConfig::default()
        };
        assert!(config(&insecure, Role::Listen, "tcp/0.0.0.0:7447").is_ok());
    }

    #[test]
    fn a_router_routes_retries_for_ever_logs_in_and_is_held_to_the_listeners_rule() {
        let net = NetConfig::default();
        let r = router_config(
            &net,
            "tcp/127.0.0.1:7448",
            "quic/10.0.0.1:7447",
            Some(("router", "s3cret")),
        )
        .unwrap();
        assert_eq!(get(&r, "mode"), "\"router\"");
        assert_eq!(get(&r, "listen/endpoints"), "[\"tcp/127.0.0.1:7448\"]");
        assert_eq!(get(&r, "connect/endpoints"), "[\"quic/10.0.0.1:7447\"]");
        assert_eq!(get(&r, "connect/timeout_ms"), "-1");
        assert_eq!(get(&r, "connect/exit_on_failure"), "false");
        assert_eq!(get(&r, "scouting/multicast/enabled"), "false");
        assert_eq!(get(&r, "scouting/gossip/enabled"), "false");
        assert_eq!(get(&r, "transport/auth/usrpwd/user"), "\"router\"");
        assert_eq!(get(&r, "transport/auth/usrpwd/password"), "\"s3cret\"");
        assert_eq!(get(&r, DATA_QUEUE), DATA_QUEUE_BATCHES.to_string());
        // beyond loopback without passwords and access control: refused,
        // pointing at the router's example config
        let e = format!(
            "{:#}",
            router_config(&net, "tcp/0.0.0.0:7448", "tcp/127.0.0.1:7447", None).unwrap_err()
        );
        assert!(
            e.contains("the router would listen") && e.contains("router.json5"),
            "{e}"
        );
        let insecure = NetConfig {
            insecure: true,
            ..NetConfig::default()
        };
        assert!(router_config(&insecure, "tcp/0.0.0.0:7448", "tcp/127.0.0.1:7447", None).is_ok());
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
        let e = format!(
            "{:#}",
            config(&net, Role::Listen, "tls/0.0.0.0:7447").unwrap_err()
        );
        assert!(e.contains("2557") && e.contains("quic/"), "{e}");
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

    fn with_tls(dir: &std::path::Path, mtls: bool, ca: bool) -> NetConfig {
        let ca_line = if ca {
            r#"root_ca_certificate: "ca.pem","#
        } else {
            ""
        };
        let text = format!(
            r#"{{ transport: {{ link: {{ tls: {{ {ca_line} listen_certificate: "s.pem", listen_private_key: "s.key", enable_mtls: {mtls} }} }}, auth: {{ usrpwd: {{ dictionary_file: "users.txt" }} }} }} }}"#
        );
        let path = dir.join(format!("z-{mtls}-{ca}.json5"));
        std::fs::write(&path, text).unwrap();
        NetConfig {
            require_auth: true,
            zenoh_config: Some(path.display().to_string()),
            ..NetConfig::default()
        }
    }

    #[test]
    fn require_auth_wants_client_certificates_and_a_ca() {
        let tmp = std::env::temp_dir().join(format!("net-test-{}", std::process::id()));
        std::fs::create_dir_all(&tmp).unwrap();
        let ep = "quic/0.0.0.0:7447";
        config(&with_tls(&tmp, true, true), Role::Listen, ep).unwrap();
        let e = format!(
            "{:#}",
            config(&with_tls(&tmp, false, true), Role::Listen, ep).unwrap_err()
        );
        assert!(e.contains("enable_mtls"), "{e}");
        let e = format!(
            "{:#}",
            config(&with_tls(&tmp, true, false), Role::Listen, ep).unwrap_err()
        );
        assert!(e.contains("root_ca_certificate"), "{e}");
        let _ = std::fs::remove_dir_all(&tmp);
    }

    #[test]
    fn beyond_loopback_without_authentication_needs_insecure() {
        for ep in ["tcp/127.0.0.1:7447", "tcp/localhost:7447", "tcp/[::1]:7447"] {
            assert!(is_loopback(ep), "{ep}");
            config(&NetConfig::default(), Role::Listen, ep).unwrap();
        }
        assert!(is_loopback("tcp/127.0.0.2:1?iface=lo#x"));
        for ep in [
            "tcp/0.0.0.0:7447",
            "tcp/[::]:7447",
            "quic/10.1.2.3:7447",
            "tcp/example.org:7447",
        ] {
            assert!(!is_loopback(ep), "{ep}");
            let e = format!(
                "{:#}",
                config(&NetConfig::default(), Role::Listen, ep).unwrap_err()
            );
            assert!(e.contains("--insecure") && e.contains("make-certs"), "{e}");
            let open = NetConfig {
                insecure: true,
                ..NetConfig::default()
            };
            config(&open, Role::Listen, ep).unwrap();
        }
        // a client may connect anywhere
        config(&NetConfig::default(), Role::Connect, "tcp/10.1.2.3:7447").unwrap();
    }
}
