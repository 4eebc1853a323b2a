//! zenoh's shared memory within what this process may lock.
//!
//! zenoh-shm `mlock`s every segment a process creates or maps: its own
//! pools, its bookkeeping segment (the buffers' headers and watchdogs,
//! [`METADATA_BYTES`]), and the pools and bookkeeping segment of every
//! same-host peer whose buffers it has read, for as long as the process
//! lives. Past `RLIMIT_MEMLOCK` (8 MiB for an ordinary Linux user;
//! `CAP_IPC_LOCK` lifts it) each new mapping fails with ENOMEM, and zenoh
//! drops the message. [`Plan`] decides, before a session is opened, what
//! may go through shared memory so that the server (its weights pool, and
//! each worker's pool and bookkeeping it maps) and each worker (its pool,
//! and the server's it maps) stay under the limit, and says what it left
//! out, the figure it would need and the remedy. Every process of a run
//! computes the same plan from the run's config and its own limit.

use proto::Dtype;
use run_config::{RunConfig, Wire};

/// The bytes of zenoh-shm's bookkeeping segment (32,768 buffer headers
/// and their watchdogs, 40 bytes each), which every process that allocates
/// a shared buffer creates and every process that reads one maps. Held to
/// what a process really locks by the tests.
pub const METADATA_BYTES: u64 = 1_310_720;

/// The bytes of the segment each zenoh session with shared memory on
/// creates to prove it to its peers, and maps of each peer's (zenoh's
/// `ShmTransportMetadata`: three pages).
pub const AUTH_BYTES: u64 = 12_288;

/// Room per message beyond its vector: the header and body (a weights
/// message's acknowledgements for a few dozen workers).
const HEADER_ROOM: u64 = 4 << 10;

/// The allocator's room per message in a pool, and for its own
/// bookkeeping per pool.
const CHUNK_ROOM: u64 = 256;
const POOL_ROOM: u64 = 8 << 10;

const PAGE: u64 = 4096;

fn pages(bytes: u64) -> u64 {
    bytes.div_ceil(PAGE) * PAGE
}

/// How much memory this process may lock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lockable {
    /// No limit applies: `CAP_IPC_LOCK` (root, usually), or an unlimited
    /// `RLIMIT_MEMLOCK`.
    Unlimited,
    /// At most this many more bytes (`RLIMIT_MEMLOCK`'s soft limit less
    /// what the process has locked already).
    Bytes(u64),
}

impl Lockable {
    /// This process's: `CAP_IPC_LOCK` in its effective set, else its
    /// `RLIMIT_MEMLOCK` soft limit less `VmLck` (`/proc/self/status`).
    pub fn of_this_process() -> Self {
        let cap = rustix::thread::capabilities(None).is_ok_and(|c| {
            c.effective
                .contains(rustix::thread::CapabilitySet::IPC_LOCK)
        });
        if cap {
            return Self::Unlimited;
        }
        match rustix::process::getrlimit(rustix::process::Resource::Memlock).current {
            None => Self::Unlimited,
            Some(limit) => Self::Bytes(limit.saturating_sub(locked_now().unwrap_or(0))),
        }
    }

    fn fits(self, bytes: u64) -> bool {
        match self {
            Self::Unlimited => true,
            Self::Bytes(b) => bytes <= b,
        }
    }
}

/// The bytes this process has locked (`VmLck` of `/proc/self/status`).
pub fn locked_now() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmLck:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// What a run asks of shared memory: its networks' size, the workers the
/// server maps, and the gradients each worker keeps in flight.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Demand {
    /// `net.shared_memory`.
    pub enabled: bool,
    /// `net.wire`.
    pub wire: Wire,
    /// Floats in a weights or gradient vector.
    pub params: usize,
    /// Workers whose pools the server maps (`train.workers`).
    pub workers: usize,
    /// The most gradients a worker has in flight
    /// (`TrainConfig::gradients_in_flight`).
    pub in_flight: usize,
}

impl Demand {
    /// The demand of the run `cfg` describes.
    pub fn of(cfg: &RunConfig) -> Self {
        let a = &cfg.agent;
        Self {
            enabled: cfg.net.shared_memory,
            wire: cfg.net.wire,
            params: run_config::agent::param_count(
                a.variant.obs_dim(),
                a.variant.act_dim(),
                &a.hidden,
            ),
            workers: cfg.train.workers.max(1),
            in_flight: cfg.train.gradients_in_flight().max(1),
        }
    }

    fn message(&self, dtype: Dtype) -> u64 {
        let per = match dtype {
            Dtype::F32 => 4,
            Dtype::Bf16 => 2,
        };
        self.params as u64 * per + HEADER_ROOM
    }

    fn pool(&self, dtype: Dtype, slots: usize) -> Pool {
        let message = self.message(dtype);
        Pool {
            dtype,
            slots,
            message_bytes: message as usize,
            bytes: pages((message + CHUNK_ROOM) * slots as u64 + POOL_ROOM),
        }
    }

    /// The formats a shared-memory pool may write (`net.wire`).
    fn shm_dtypes(&self) -> &'static [Dtype] {
        match self.wire {
            Wire::Auto => &[Dtype::F32, Dtype::Bf16],
            Wire::F32 => &[Dtype::F32],
            Wire::Bf16 => &[Dtype::Bf16],
        }
    }

    /// The format of what crosses a link (`auto`: bf16).
    pub fn link_dtype(&self) -> Dtype {
        match self.wire {
            Wire::F32 => Dtype::F32,
            Wire::Auto | Wire::Bf16 => Dtype::Bf16,
        }
    }
}

/// One shared-memory pool: its format, how many messages it holds, and
/// the bytes of its segment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pool {
    /// How its messages write their numbers.
    pub dtype: Dtype,
    /// Messages it holds at once.
    pub slots: usize,
    /// The bytes of one message, at most.
    pub message_bytes: usize,
    /// The segment's bytes.
    pub bytes: u64,
}

/// What goes through shared memory in a run, the same in every process
/// with the same limit: the server's weights pool and each worker's
/// gradient pool, or neither.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Plan {
    /// The server's pool of weights messages; `None`: the weights cross
    /// the link.
    pub weights: Option<Pool>,
    /// Each worker's pool of gradients; `None`: they cross the link.
    pub gradients: Option<Pool>,
    /// What was asked and what this process may lock.
    pub demand: Demand,
    /// This process's limit.
    pub lockable: Lockable,
}

/// Weights slots, then gradient slots beyond those in flight, from the
/// roomiest down.
const SLOTS: [(usize, usize); 3] = [(8, 2), (4, 1), (3, 1)];

/// When no gradient pool with room for a round fits: the most gradient
/// slots (fewer than in flight) beside these weights slots, in the most
/// exact format that fits. The server copies each gradient out as it
/// arrives, so a slot is free again a moment after its put; a gradient
/// that finds none free within the worker's patience crosses the link
/// ([`ShmPool::patient`]).
const FEW_WEIGHTS: [usize; 2] = [3, 2];

impl Plan {
    /// The plan for `demand` in a process that may lock `lockable`: both
    /// pools at the roomiest slots and the most exact format that fit the
    /// server (its pool, and each worker's pool and bookkeeping) and a
    /// worker (its pool, and the server's); else both with a gradient pool
    /// of fewer slots than a round sends ([`FEW_WEIGHTS`]); else the weights alone
    /// (one copy for every worker); else nothing.
    pub fn new(demand: Demand, lockable: Lockable) -> Self {
        let mut plan = Self {
            weights: None,
            gradients: None,
            demand,
            lockable,
        };
        if !demand.enabled {
            return plan;
        }
        let fits = |weights: Pool, gradients: Option<Pool>| {
            lockable.fits(server_locks(Some(weights), gradients, demand.workers))
                && lockable.fits(worker_locks(Some(weights), gradients))
        };
        let dtypes = demand.shm_dtypes();
        // both pools, with room for a round of gradients
        let round = dtypes.iter().flat_map(|&d| {
            SLOTS.map(|(w, g)| {
                (
                    demand.pool(d, w),
                    Some(demand.pool(d, demand.in_flight + g)),
                )
            })
        });
        // both pools, the gradients' with fewer slots than in flight
        let few = (1..=demand.in_flight).rev().flat_map(|g| {
            FEW_WEIGHTS.into_iter().flat_map(move |w| {
                dtypes
                    .iter()
                    .map(move |&d| (demand.pool(d, w), Some(demand.pool(d, g))))
            })
        });
        // the weights alone
        let alone = dtypes
            .iter()
            .flat_map(|&d| SLOTS.map(|(w, _)| (demand.pool(d, w), None)));
        if let Some((w, g)) = round.chain(few).chain(alone).find(|&(w, g)| fits(w, g)) {
            plan.weights = Some(w);
            plan.gradients = g;
        }
        plan
    }

    /// This process's plan for the run `cfg` describes.
    pub fn for_run(cfg: &RunConfig) -> Self {
        Self::new(Demand::of(cfg), Lockable::of_this_process())
    }

    /// Whether the session turns zenoh's shared memory on: exactly when
    /// the weights go through it (a worker that could not map the
    /// server's pool must not announce that it can).
    pub fn session(&self) -> bool {
        self.weights.is_some()
    }

    /// The format of the server's weights messages.
    pub fn weights_dtype(&self) -> Dtype {
        self.weights.map_or(self.demand.link_dtype(), |p| p.dtype)
    }

    /// The format of a worker's gradients.
    pub fn gradients_dtype(&self) -> Dtype {
        self.gradients.map_or(self.demand.link_dtype(), |p| p.dtype)
    }

    /// The bytes the server locks under this plan with `workers` workers.
    pub fn server_locks(&self) -> u64 {
        server_locks(self.weights, self.gradients, self.demand.workers)
    }

    /// The bytes a worker locks under this plan.
    pub fn worker_locks(&self) -> u64 {
        worker_locks(self.weights, self.gradients)
    }

    /// Whether everything asked goes through shared memory at its
    /// roomiest and most exact (what a process without a limit gets).
    pub fn is_full(&self) -> bool {
        let full = Self::new(self.demand, Lockable::Unlimited);
        (self.weights, self.gradients) == (full.weights, full.gradients)
    }

    /// Says in this process's log what goes through shared memory: at
    /// info when everything does, at warn when the memlock limit cut it
    /// down (with the figure and the remedy).
    pub fn say(&self) {
        match self.shortfall() {
            Some(why) => tracing::warn!("{why}"),
            None => tracing::info!("shared memory: {}", self.describe()),
        }
    }

    /// One line of what goes where, for logs and the progress line.
    pub fn describe(&self) -> String {
        let dt = |d: Dtype| match d {
            Dtype::F32 => "f32",
            Dtype::Bf16 => "bf16",
        };
        if !self.demand.enabled {
            return "off (net.shared_memory = false)".into();
        }
        match (self.weights, self.gradients) {
            (Some(w), Some(g)) => format!(
                "weights ({} slots) and gradients ({} slots), {}",
                w.slots,
                g.slots,
                dt(w.dtype)
            ),
            (Some(w), None) => format!(
                "weights ({} slots, {}); gradients over the link ({})",
                w.slots,
                dt(w.dtype),
                dt(self.gradients_dtype())
            ),
            _ => format!(
                "off: the memlock limit ({}) holds no pool; everything over the link ({})",
                self.limit_text(),
                dt(self.demand.link_dtype())
            ),
        }
    }

    fn limit_text(&self) -> String {
        match self.lockable {
            Lockable::Unlimited => "unlimited".into(),
            Lockable::Bytes(b) => mib(b),
        }
    }

    /// When the limit cut the plan down: what was left out, the figure the
    /// whole plan needs, and the remedy. `None` when nothing was cut.
    pub fn shortfall(&self) -> Option<String> {
        if !self.demand.enabled || self.is_full() {
            return None;
        }
        let full = Self::new(self.demand, Lockable::Unlimited);
        let need = full.server_locks().max(full.worker_locks());
        Some(format!(
            "shared memory: this process may lock {} (RLIMIT_MEMLOCK less what it holds; `ulimit -l` shows it in KiB) and the whole plan needs {} (the server's weights, {} workers' gradients, {} of zenoh bookkeeping per process), so: {}. To put everything through shared memory raise the limit to at least {} KiB (`ulimit -l {}` before `biped train`; in Docker `--ulimit memlock=...`), or set net.shared_memory = false to use the network alone",
            self.limit_text(),
            mib(need),
            self.demand.workers,
            mib(METADATA_BYTES),
            self.describe(),
            need.div_ceil(1024),
            need.div_ceil(1024),
        ))
    }
}

impl Plan {
    /// The run's `[net]` table for a server's or worker's session under
    /// this plan: zenoh's shared memory on exactly when the weights go
    /// through it ([`Plan::session`]). A process computes its plan once,
    /// before it opens the session: what the session maps is locked, and
    /// a plan computed after it would see less room than its peers'.
    pub fn net_config(&self, cfg: &RunConfig) -> run_config::NetConfig {
        run_config::NetConfig {
            shared_memory: self.session(),
            ..cfg.net.clone()
        }
    }
}

/// What the server locks: with its weights in shared memory, its session's
/// proof and each worker's it maps, its bookkeeping and its pool; with the
/// gradients too, each worker's bookkeeping and pool.
fn server_locks(weights: Option<Pool>, gradients: Option<Pool>, workers: usize) -> u64 {
    let own = weights.map_or(0, |w| {
        AUTH_BYTES * (1 + workers as u64) + METADATA_BYTES + w.bytes
    });
    let mapped = gradients.map_or(0, |g| workers as u64 * (METADATA_BYTES + g.bytes));
    own + mapped
}

/// What a worker locks: with the weights in shared memory, its session's
/// proof and the server's, and the server's bookkeeping and pool; with
/// its gradients too, its own bookkeeping and pool.
fn worker_locks(weights: Option<Pool>, gradients: Option<Pool>) -> u64 {
    let mapped = weights.map_or(0, |w| 2 * AUTH_BYTES + METADATA_BYTES + w.bytes);
    let own = gradients.map_or(0, |g| METADATA_BYTES + g.bytes);
    own + mapped
}

fn mib(bytes: u64) -> String {
    format!("{:.1} MiB", bytes as f64 / (1 << 20) as f64)
}

/// A shared-memory pool that large payloads are written into once (room
/// for a bounded number of messages), or none. A payload already in
/// shared memory is passed as a reference to same-host peers and copied
/// only for a peer on the network; zenoh's implicit optimization (which
/// would copy every plain payload into a 16-MiB pool of its own) is off.
#[derive(Debug)]
pub struct ShmPool {
    provider: Option<zenoh::shm::ShmProvider<zenoh::shm::PosixShmProviderBackend>>,
    /// How long a message waits for a free slot ([`ShmPool::patient`]).
    patience: std::time::Duration,
    /// What the messages are, for the warning.
    what: String,
    /// Set at the first allocation that failed for another reason than a
    /// full pool (zenoh's bookkeeping segment could not be made: a full
    /// `/dev/shm`, the memlock limit): said once, and from then on every
    /// message is a plain buffer.
    broken: std::sync::atomic::AtomicBool,
    /// Messages in a row that waited out the patience: from
    /// [`STARVED_AFTER`] on, the next ones take a free slot or a plain
    /// buffer at once, until one finds a slot free (a slot a peer never
    /// released, as a buffer lost with a broken link, must not cost every
    /// later message the wait).
    timed_out: std::sync::atomic::AtomicU32,
}

/// Messages in a row whose wait for a slot ran out before a pool stops
/// waiting ([`ShmPool::patient`]).
const STARVED_AFTER: u32 = 3;

/// How long [`ShmPool::wrap`] waits at most between tries for a free slot.
const SLOT_POLL: std::time::Duration = std::time::Duration::from_micros(100);

impl ShmPool {
    fn made(
        provider: Option<zenoh::shm::ShmProvider<zenoh::shm::PosixShmProviderBackend>>,
        what: &str,
    ) -> Self {
        Self {
            provider,
            patience: std::time::Duration::ZERO,
            what: what.to_string(),
            broken: std::sync::atomic::AtomicBool::new(false),
            timed_out: std::sync::atomic::AtomicU32::new(0),
        }
    }

    /// The pool of `plan` (none for `None`); `what` names its messages in
    /// the warning when the segment cannot be made.
    pub fn new(plan: Option<Pool>, what: &str) -> Self {
        use zenoh::Wait;
        let Some(pool) = plan else {
            return Self::none();
        };
        match zenoh::shm::ShmProviderBuilder::default_backend(pool.bytes as usize).wait() {
            Ok(p) => Self::made(Some(p), what),
            Err(e) => {
                tracing::warn!("no shared memory for {what} ({e}): they go over the link");
                Self::none()
            }
        }
    }

    /// A pool of `messages` payloads of `message_bytes`, whatever the
    /// memlock limit (the benchmarks' own sizing; none when `enabled` is
    /// false).
    pub fn with_room(enabled: bool, message_bytes: usize, messages: usize, what: &str) -> Self {
        if !enabled {
            return Self::none();
        }
        let bytes = pages((message_bytes as u64 + CHUNK_ROOM) * messages.max(1) as u64 + POOL_ROOM);
        Self::new(
            Some(Pool {
                dtype: Dtype::F32,
                slots: messages,
                message_bytes,
                bytes,
            }),
            what,
        )
    }

    /// No pool: everything is a plain buffer.
    pub fn none() -> Self {
        Self::made(None, "")
    }

    /// This pool, waiting up to `patience` for a slot to come free before
    /// a message goes into a plain buffer: a same-host reader frees its
    /// slot a moment after it reads it, and a wait costs the sender no
    /// CPU, where a copy over the link costs both ends some. After
    /// [`STARVED_AFTER`] waits in a row ran out, messages wait no more
    /// until one finds a slot free.
    pub fn patient(self, patience: std::time::Duration) -> Self {
        Self { patience, ..self }
    }

    /// Whether a segment was made (and no allocation broke it).
    pub fn is_some(&self) -> bool {
        self.provider.is_some() && !self.broken.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// `bytes` in a shared-memory buffer when one is free (old buffers are
    /// reclaimed once no peer holds them), else in a plain one.
    pub fn wrap(&self, bytes: &[u8]) -> zenoh::bytes::ZBytes {
        self.wrap_parts(&[bytes])
    }

    /// The concatenation of `parts`, written once, as [`ShmPool::wrap`].
    pub fn wrap_parts(&self, parts: &[&[u8]]) -> zenoh::bytes::ZBytes {
        let len: usize = parts.iter().map(|p| p.len()).sum();
        if let Some(mut buf) = self.alloc(len) {
            let out: &mut [u8] = &mut buf;
            let mut at = 0;
            for part in parts {
                out[at..at + part.len()].copy_from_slice(part);
                at += part.len();
            }
            return zenoh::bytes::ZBytes::from(buf);
        }
        zenoh::bytes::ZBytes::from(parts.concat())
    }

    /// A buffer of `len` bytes: at once, or within the patience while the
    /// pool is full; `None` past it, or when the pool cannot allocate at
    /// all (said once).
    fn alloc(&self, len: usize) -> Option<zenoh::shm::ZShmMut> {
        use std::sync::atomic::Ordering;
        use zenoh::shm::{GarbageCollect, ZAllocError, ZLayoutAllocError};
        use zenoh::Wait;
        let p = self.provider.as_ref()?;
        if self.broken.load(Ordering::Relaxed) {
            return None;
        }
        let t0 = std::time::Instant::now();
        let patience = if self.timed_out.load(Ordering::Relaxed) >= STARVED_AFTER {
            std::time::Duration::ZERO
        } else {
            self.patience
        };
        loop {
            match p.alloc(len).with_policy::<GarbageCollect>().wait() {
                Ok(buf) => {
                    self.timed_out.store(0, Ordering::Relaxed);
                    return Some(buf);
                }
                Err(ZLayoutAllocError::Alloc(
                    ZAllocError::OutOfMemory | ZAllocError::NeedDefragment,
                )) => {
                    let left = patience.saturating_sub(t0.elapsed());
                    if left.is_zero() {
                        if !patience.is_zero() {
                            self.timed_out.fetch_add(1, Ordering::Relaxed);
                        }
                        return None;
                    }
                    std::thread::sleep(left.min(SLOT_POLL));
                }
                Err(e) => {
                    if !self.broken.swap(true, Ordering::Relaxed) {
                        tracing::warn!(
                            "shared memory for {} failed ({e}; zenoh's bookkeeping segment could not be made: a full /dev/shm, or the memlock limit): they go over the link from now on",
                            self.what
                        );
                    }
                    return None;
                }
            }
        }
    }
}

/// Whether `bytes` is a shared-memory buffer whose watchdog has fired: no
/// peer can read it any more (a holder's confirmations stopped for longer
/// than zenoh-shm's validation period, e.g. a starved thread).
pub fn is_dead(bytes: &zenoh::bytes::ZBytes) -> bool {
    use zenoh::shm::ShmBuf;
    bytes.as_shm().is_some_and(|b| !b.is_valid())
}

/// Whether `bytes` is in shared memory.
pub fn is_shared(bytes: &zenoh::bytes::ZBytes) -> bool {
    bytes.as_shm().is_some()
}

/// `bytes` as a plain buffer (a copy when they are in shared memory).
pub fn plain(bytes: &zenoh::bytes::ZBytes) -> zenoh::bytes::ZBytes {
    if is_shared(bytes) {
        zenoh::bytes::ZBytes::from(bytes.to_bytes().into_owned())
    } else {
        bytes.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MIB: u64 = 1 << 20;

    fn demand(workers: usize, in_flight: usize) -> Demand {
        Demand {
            enabled: true,
            wire: Wire::Auto,
            params: 123_805,
            workers,
            in_flight,
        }
    }

    #[test]
    fn without_a_limit_everything_goes_through_shared_memory_in_f32() {
        let p = Plan::new(demand(8, 8), Lockable::Unlimited);
        let (w, g) = (p.weights.unwrap(), p.gradients.unwrap());
        assert_eq!((w.slots, w.dtype), (8, Dtype::F32));
        assert_eq!((g.slots, g.dtype), (10, Dtype::F32));
        assert!(p.is_full() && p.shortfall().is_none());
        assert!(p.session());
    }

    #[test]
    fn a_limit_that_holds_everything_is_no_shortfall() {
        let p = Plan::new(demand(1, 1), Lockable::Bytes(64 * MIB));
        assert!(p.is_full() && p.shortfall().is_none(), "{p:?}");
        assert!(!Plan::new(demand(8, 8), Lockable::Bytes(8 * MIB)).is_full());
    }

    #[test]
    fn every_plan_fits_the_limit_in_the_server_and_in_a_worker() {
        for limit in [0, 256 << 10, 2 * MIB, 4 * MIB, 8 * MIB, 16 * MIB, 64 * MIB] {
            for workers in 1..=12 {
                for in_flight in [1, 2, 8, 16] {
                    let p = Plan::new(demand(workers, in_flight), Lockable::Bytes(limit));
                    assert!(p.server_locks() <= limit, "{p:?}");
                    assert!(p.worker_locks() <= limit, "{p:?}");
                    // gradients only beside the weights
                    assert!(p.gradients.is_none() || p.weights.is_some(), "{p:?}");
                    assert_eq!(p.session(), p.weights.is_some());
                }
            }
        }
    }

    #[test]
    fn an_8_mib_user_keeps_the_weights_and_as_many_gradients_as_fit() {
        let user = Lockable::Bytes(8 * MIB);
        // 3 workers of one walker: both pools, in bf16
        let p = Plan::new(demand(3, 1), user);
        assert_eq!(p.weights.unwrap().dtype, Dtype::Bf16, "{p:?}");
        assert!(p.gradients.is_some(), "{p:?}");
        // 4 workers of 8 walkers: both pools, the gradients' with fewer
        // slots than a round sends
        let p = Plan::new(demand(4, 8), user);
        let g = p.gradients.unwrap();
        assert!(g.slots < 8 && p.weights.is_some(), "{p:?}");
        let why = p.shortfall().unwrap();
        for part in ["8.0 MiB", "ulimit -l", "net.shared_memory = false"] {
            assert!(why.contains(part), "{why}");
        }
        // 8 workers of 8 walkers: the weights alone, and the gradients over
        // the link in bf16
        let p = Plan::new(demand(8, 8), user);
        assert!(p.weights.is_some() && p.gradients.is_none(), "{p:?}");
        assert_eq!(p.gradients_dtype(), Dtype::Bf16);
        assert!(p.shortfall().unwrap().contains("gradients over the link"));
    }

    #[test]
    fn a_gradient_pool_smaller_than_a_round_comes_only_when_no_roomier_one_fits() {
        for limit in [4 * MIB, 8 * MIB, 12 * MIB, 16 * MIB, 32 * MIB] {
            for workers in 1..=8 {
                for in_flight in [1, 2, 8, 16] {
                    let d = demand(workers, in_flight);
                    let p = Plan::new(d, Lockable::Bytes(limit));
                    let Some(g) = p.gradients else { continue };
                    if g.slots > in_flight {
                        continue;
                    }
                    // no pool with room for a round fits, in any format
                    for &dtype in d.shm_dtypes() {
                        for (w, extra) in SLOTS {
                            let (wp, gp) = (d.pool(dtype, w), d.pool(dtype, in_flight + extra));
                            assert!(
                                server_locks(Some(wp), Some(gp), workers) > limit
                                    || worker_locks(Some(wp), Some(gp)) > limit,
                                "{p:?}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn a_limit_that_holds_no_pool_turns_the_session_off() {
        let p = Plan::new(demand(3, 1), Lockable::Bytes(256 << 10));
        assert!(p.weights.is_none() && p.gradients.is_none() && !p.session());
        assert_eq!(p.weights_dtype(), Dtype::Bf16);
        assert!(p.describe().contains("256.0 KiB") || p.describe().contains("0.2 MiB"));
        assert!(p.shortfall().unwrap().contains("net.shared_memory = false"));
    }

    #[test]
    fn off_by_config_is_not_a_shortfall_and_the_wire_is_kept() {
        let mut d = demand(3, 1);
        d.enabled = false;
        let p = Plan::new(d, Lockable::Bytes(0));
        assert!(!p.session() && p.shortfall().is_none());
        d.wire = Wire::F32;
        assert_eq!(
            Plan::new(d, Lockable::Unlimited).gradients_dtype(),
            Dtype::F32
        );
        // an explicit f32 wire never rounds to fit
        let mut d = demand(3, 1);
        d.wire = Wire::F32;
        let p = Plan::new(d, Lockable::Bytes(8 * MIB));
        assert!(p
            .weights
            .iter()
            .chain(&p.gradients)
            .all(|q| q.dtype == Dtype::F32));
    }

    /// The one test of this binary that makes shared memory, so that the
    /// first allocation's bookkeeping segment is this process's first.
    #[test]
    fn a_pool_locks_its_segment_and_the_first_buffer_the_bookkeeping_and_it_holds_its_slots() {
        let d = demand(1, 1);
        let pool = d.pool(Dtype::F32, 2);
        let before = locked_now().unwrap();
        let shm = ShmPool::new(Some(pool), "the test's messages");
        let made = locked_now().unwrap();
        assert_eq!(made - before, pool.bytes, "the pool's segment");
        let first = shm.wrap(&[1; 100]);
        assert!(is_shared(&first));
        assert_eq!(
            locked_now().unwrap() - made,
            METADATA_BYTES,
            "the bookkeeping segment"
        );
        drop((first, shm));
        for dtype in [Dtype::F32, Dtype::Bf16] {
            let pool = d.pool(dtype, 4);
            let shm = ShmPool::new(Some(pool), "the test's messages");
            assert!(shm.is_some());
            let message = vec![7u8; pool.message_bytes];
            let held: Vec<_> = (0..pool.slots).map(|_| shm.wrap(&message)).collect();
            assert!(held.iter().all(is_shared), "{pool:?}");
            assert!(held.iter().all(|b| !is_dead(b)));
            assert!(!is_shared(&plain(&held[0])));
            assert_eq!(plain(&held[0]).to_bytes(), &message[..]);
        }
        // a patient pool stops waiting for a slot that never comes free,
        // and waits again once one does
        let pool = d.pool(Dtype::F32, 1);
        let shm = ShmPool::new(Some(pool), "the test's messages")
            .patient(std::time::Duration::from_millis(500));
        let message = vec![7u8; pool.message_bytes];
        let held = shm.wrap(&message);
        assert!(is_shared(&held));
        for _ in 0..STARVED_AFTER {
            let t0 = std::time::Instant::now();
            assert!(!is_shared(&shm.wrap(&message)));
            assert!(t0.elapsed() >= std::time::Duration::from_millis(500));
        }
        assert_eq!(
            shm.timed_out.load(std::sync::atomic::Ordering::Relaxed),
            STARVED_AFTER
        );
        let t0 = std::time::Instant::now();
        assert!(!is_shared(&shm.wrap(&message)));
        assert!(
            t0.elapsed() < std::time::Duration::from_millis(500),
            "{:?}",
            t0.elapsed()
        );
        drop(held);
        assert!(is_shared(&shm.wrap(&message)));
        assert_eq!(shm.timed_out.load(std::sync::atomic::Ordering::Relaxed), 0);
    }
}
