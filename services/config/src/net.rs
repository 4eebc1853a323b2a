//! The `[net]` table: where the server listens and the others connect,
//! the zenoh config file, the security switches, shared memory and the
//! wire format. The `net` crate turns it into a zenoh config; this crate
//! only holds and checks it, so that reading a run's config builds no
//! zenoh.

use serde::{Deserialize, Serialize};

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
    /// Let the param-server listen beyond loopback without authentication
    /// (`--insecure`): anyone who reaches the port can then join the run.
    pub insecure: bool,
    /// Peers on one host move large messages (the weights, and the
    /// gradients where they fit) through zenoh's shared memory, in pools
    /// the `net` crate sizes to each process's memlock limit, and fall back
    /// to the link between hosts (or when either side has it off).
    pub shared_memory: bool,
    /// How gradients and weights write their numbers on the wire
    /// ([`NetConfig::dtype`]). Each sender uses its own setting; every
    /// receiver reads both.
    pub wire: Wire,
}

/// `net.wire`: how a sender writes the numbers of its gradients and
/// weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Wire {
    /// bf16 when `shared_memory` is off (everything then crosses a link),
    /// f32 when it is on (same-host peers map the message and a rounding
    /// would save no bytes on a link). The services refine it per
    /// message kind: f32 in shared memory, unless only bf16 fits the
    /// memlock limit, and bf16 over a link (`net::shm::Plan`).
    #[default]
    Auto,
    /// Exact.
    F32,
    /// Half the bytes: the server keeps f32 master weights and f32
    /// optimizer state, and only what crosses the wire is rounded.
    Bf16,
}

impl NetConfig {
    /// The format this sender writes its vectors in (`wire`, with `auto`
    /// resolved).
    pub fn dtype(&self) -> proto::Dtype {
        match self.wire {
            Wire::Auto if self.shared_memory => proto::Dtype::F32,
            Wire::Auto | Wire::Bf16 => proto::Dtype::Bf16,
            Wire::F32 => proto::Dtype::F32,
        }
    }
}

impl Default for NetConfig {
    fn default() -> Self {
        Self {
            listen: "tcp/127.0.0.1:7447".into(),
            connect: "tcp/127.0.0.1:7447".into(),
            zenoh_config: None,
            require_auth: false,
            insecure: false,
            shared_memory: true,
            wire: Wire::Auto,
        }
    }
}
