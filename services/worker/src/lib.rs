//! An A3C worker: the zenoh adapter of `a3c`'s worker. It fetches the
//! weights, runs rounds of eq. (5) segments on its walkers, publishes
//! gradients and episode reports, takes new weights as they arrive without
//! blocking its walkers, pauses while no server is alive (and refetches
//! when one is back), stops when told.
//!
//! - **What it trusts.** zenoh's callbacks check a weights message's frame
//!   (magic, version, kind, run, lengths) and put the newest that passes in
//!   the `Mailbox` (zenoh's buffer: one superseded before the walker thread
//!   takes it is never copied). `a3c::WorkerState` loads it only from a
//!   live incarnation (`LiveServers`) whose weights it first fetched by
//!   query, at most `a3c::worker::MAX_UPDATES_PER_S` versions a second
//!   ahead; a stop counts only from a live server. Refused messages are
//!   counted and reported in its episode reports.
//! - **A round** (the walker thread, `Walking`): its episode reports go
//!   first, so that the server counts them at the version before the
//!   round's gradients whatever the timing; then each gradient as soon as
//!   it is computed, written once into this worker's shared-memory pool
//!   when the plan has one (waiting up to [`SLOT_PATIENCE`] for a free
//!   slot, not at all after a few waits in a row ran out), else over the
//!   link.
//! - **The policy lag** (`a3c::worker::PolicyLag`, the one rule of both
//!   drivers): the next round starts at once while fewer than
//!   `train.max_policy_lag` rounds are not wholly in the weights held, and
//!   waits up to `train.sync_timeout_ms` at the bound; a wait that times out
//!   refetches the weights by query.
//! - **Shared memory that does not work.** A rejoin renews the gradient
//!   pool (a server that died holding a buffer never gives its slot back).
//!   A gradient sent through it that no weights acknowledge within
//!   [`SHM_UNACKED`] while the weights move on (or [`SHM_UNACKED_ANYWAY`])
//!   sets the pool aside for [`SHM_RETRY`], the gradients crossing the link
//!   meanwhile; gradients to another incarnation, or while the server does
//!   not answer a fetch, do not count.
//! - **No weights.** A worker beside a live server that holds none for
//!   [`NO_WEIGHTS_WARN`] says so, with its empty fetches and the server's
//!   last answer, then every [`NO_WEIGHTS_AGAIN`].

pub mod cli;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Result;
use net::ZResultExt;
use proto::{keys, Control};
use run_config::RunConfig;
use tokio::sync::watch;

use a3c::worker::{HeldWeights, LiveServers, Mailbox, Message, WorkerState};
pub use a3c::WorkerSummary;
use zenoh::bytes::ZBytes;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

/// What a worker is started with.
#[derive(Debug, Clone)]
pub struct WorkerOptions {
    /// The run's configuration.
    pub config: RunConfig,
    /// This worker's id (a key chunk).
    pub id: String,
    /// What goes through shared memory: `net::shm::Plan::for_run` of the
    /// config, computed before the session opened (its session's
    /// `net_config`).
    pub shm: net::shm::Plan,
}

/// The largest control message a worker parses.
pub const MAX_CONTROL_BYTES: usize = 4096;

/// Runs the worker until the server says stop or `shutdown` turns true.
pub async fn run(
    session: Session,
    opts: WorkerOptions,
    mut shutdown: watch::Receiver<bool>,
) -> Result<WorkerSummary> {
    let cfg = opts.config.clone();
    if !keys::valid_id(&opts.id) {
        anyhow::bail!(
            "worker id `{}` must be 1–64 characters of [A-Za-z0-9_.-]",
            opts.id
        );
    }
    let run = cfg.run.name.clone();
    let latest: Arc<Mailbox<ZBytes>> = Arc::new(Mailbox::default());
    let stop = Arc::new(AtomicBool::new(false));
    let told = Arc::new(AtomicBool::new(false));
    let signals = Arc::new(Signals::default());

    let _wsub = weights_subscriber(&session, &run, latest.clone(), signals.clone()).await?;
    let _csub = control_subscriber(&session, &run, &stop, &told, signals.clone()).await?;
    let _ssub = servers_subscriber(&session, &run, signals.clone()).await?;
    let _token = session
        .liveliness()
        .declare_token(keys::alive(&run, "worker", &opts.id))
        .await
        .zerr()?;
    let grad_pub = session
        .declare_publisher(keys::grad(&run, &opts.id))
        .congestion_control(CongestionControl::Block)
        .await
        .zerr()?;
    let ep_pub = session
        .declare_publisher(keys::episode(&run, &opts.id))
        .congestion_control(CongestionControl::Block)
        .await
        .zerr()?;

    let stop3 = stop.clone();
    let s2 = session.clone();
    let mut s = process::compute_thread(
        &format!("worker-{}", opts.id),
        stop.clone(),
        &mut shutdown,
        move || {
            let links = Links {
                session: &s2,
                latest: &latest,
                stop: &stop3,
                signals: &signals,
                grad_pub: &grad_pub,
                ep_pub: &ep_pub,
            };
            compute_loop(&opts, links)
        },
    )
    .await?;
    s.told_to_stop = told.load(Ordering::SeqCst);
    Ok(s)
}

/// The weights' subscriber: a message that is not even a weights frame of
/// this run is counted here and never reaches the slot (where a newer
/// message could replace it unseen); one that is stays in zenoh's buffer
/// (shared memory, same host) until the walker thread takes it.
async fn weights_subscriber(
    session: &Session,
    run: &str,
    latest: Arc<Mailbox<ZBytes>>,
    signals: Arc<Signals>,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let run1 = run.to_string();
    session
        .declare_subscriber(keys::weights(run))
        .callback(move |s| {
            let parts: Vec<&[u8]> = s.payload().slices().collect();
            match proto::check_weights_frame_parts(&parts, &run1, None) {
                Ok(()) => latest.put(s.payload().clone()),
                Err(e) => {
                    let n = signals.bad_weights.fetch_add(1, Ordering::SeqCst) + 1;
                    if n.is_power_of_two() {
                        tracing::warn!("refused a weights message ({n} so far): {e}");
                    }
                }
            }
        })
        .await
        .zerr()
}

/// The control subscriber: a stop from a live server sets `told` and
/// `stop`; anything else is counted and refused.
async fn control_subscriber(
    session: &Session,
    run: &str,
    stop: &Arc<AtomicBool>,
    told: &Arc<AtomicBool>,
    signals: Arc<Signals>,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let (stop, told, run2) = (stop.clone(), told.clone(), run.to_string());
    session
        .declare_subscriber(keys::control(run))
        .callback(move |s| {
            // a control message is a few dozen bytes: anything over 4 KiB is
            // refused before it is copied or parsed
            let decoded = if s.payload().len() > MAX_CONTROL_BYTES {
                Err(proto::DecodeError::Oversized(s.payload().len()))
            } else {
                proto::decode_json::<Control>(&s.payload().to_bytes(), &run2)
            };
            let refused = match decoded {
                Ok((env, Control::Stop)) if signals.sent_by_live_server(&env.sender) => {
                    told.store(true, Ordering::SeqCst);
                    stop.store(true, Ordering::SeqCst);
                    return;
                }
                Ok((env, Control::Stop)) => {
                    format!("a stop from `{}`, no live server", env.sender)
                }
                Err(e) => format!("a control message: {e}"),
            };
            let n = signals.bad_control.fetch_add(1, Ordering::SeqCst) + 1;
            if n.is_power_of_two() {
                tracing::warn!("refused {refused} ({n} refused so far)");
            }
        })
        .await
        .zerr()
}

/// The servers' liveliness, with history: which incarnations are alive.
async fn servers_subscriber(
    session: &Session,
    run: &str,
    signals: Arc<Signals>,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    session
        .liveliness()
        .declare_subscriber(keys::alive_all(run, "server"))
        .history(true)
        .callback(move |s| {
            let chunk = keys::last(s.key_expr().as_str());
            let Ok(mut live) = signals.servers.lock() else {
                return;
            };
            if s.kind() == SampleKind::Put {
                if live.up(chunk) {
                    tracing::info!("server {chunk} alive ({} known)", live.len());
                } else {
                    tracing::warn!(
                        "ignored a server token `{chunk}`: not an incarnation, or too many"
                    );
                }
            } else {
                live.down(chunk);
                tracing::info!("server {chunk} gone");
            }
        })
        .await
        .zerr()
}

/// What the zenoh callbacks tell the walker thread.
#[derive(Debug, Default)]
struct Signals {
    /// Parameter server incarnations alive (liveliness).
    servers: Mutex<LiveServers>,
    /// Control messages refused.
    bad_control: AtomicU64,
    /// Weights messages refused by the frame check.
    bad_weights: AtomicU64,
}

impl Signals {
    fn live(&self) -> LiveServers {
        self.servers.lock().map(|l| l.clone()).unwrap_or_default()
    }

    /// Whether an envelope's sender (`server-<incarnation>`) is a live server.
    fn sent_by_live_server(&self, sender: &str) -> bool {
        proto::keys::parse_server_sender(sender).is_some_and(|i| self.live().contains(i))
    }
}

/// A worker alive beside a live server that has held no weights this long
/// says so (and again every [`NO_WEIGHTS_AGAIN`]).
pub const NO_WEIGHTS_WARN: Duration = Duration::from_secs(5);
/// How often the "no weights" warning repeats while it lasts.
pub const NO_WEIGHTS_AGAIN: Duration = Duration::from_secs(30);
/// A gradient sent through shared memory that no weights acknowledge
/// after this long, while the weights move on without it (and the weights
/// fetched then do not acknowledge it either), sends this worker's
/// gradients over the link for [`SHM_RETRY`]: the server could not read
/// them (its memlock limit, or a buffer whose watchdog fired).
pub const SHM_UNACKED: Duration = Duration::from_secs(3);
/// ... and after this long even when the weights have not moved on (a
/// server that applies nothing else: its only worker's gradients are
/// unreadable, or it is held up, as while another worker's link is cut).
pub const SHM_UNACKED_ANYWAY: Duration = Duration::from_secs(15);
/// How long a worker's gradients go over the link once the server could
/// not read them through shared memory, before it tries again.
pub const SHM_RETRY: Duration = Duration::from_secs(30);

/// How long a gradient waits for a free slot of this worker's pool before
/// it goes over the link instead: the server frees a slot as soon as it
/// has copied the gradient out, which a busy host delays by a scheduling
/// quantum or two, and a gradient over the link costs both ends about
/// three times the CPU of one through shared memory (docs/RESULTS.md).
pub const SLOT_PATIENCE: Duration = Duration::from_millis(5);

/// The weights fetches of one worker: what came back, and when it last
/// held weights, for the warnings.
#[derive(Debug, Default)]
struct Fetcher {
    /// Since when this worker has wanted weights and held none.
    empty_since: Option<Instant>,
    warned: Option<Instant>,
    /// The empty fetches of the current wait.
    empty: u64,
    /// The server's last answer that was not weights.
    why: String,
}

impl Fetcher {
    /// Queries the weights of the live server and loads them; counts a
    /// fetch that brings none, and keeps the server's reason.
    /// Returns whether the server answered (weights or an error).
    fn fetch(
        &mut self,
        session: &Session,
        run: &str,
        w: &mut WorkerState,
        live: &LiveServers,
    ) -> bool {
        let mut answered = false;
        let mut loaded = false;
        let mut why = None;
        // a server that has not started the run yet says so: not a failure
        let mut waiting = false;
        match session
            .get(keys::weights(run))
            .timeout(Duration::from_secs(2))
            .wait()
        {
            Ok(replies) => {
                while let Ok(reply) = replies.recv() {
                    answered = true;
                    match reply.result() {
                        Ok(sample) => {
                            loaded |=
                                w.load_fetched(&sample.payload().to_bytes(), live, Instant::now());
                        }
                        Err(e) => {
                            // at most a line of text from the server
                            let text = e.payload().to_bytes();
                            let text = String::from_utf8_lossy(&text[..text.len().min(512)]);
                            waiting |= text.starts_with("waiting for");
                            why = Some(format!("the server says: {text}"));
                        }
                    }
                }
            }
            Err(e) => why = Some(format!("the query failed: {e}")),
        }
        if !loaded && w.held.is_none() {
            if !waiting {
                w.summary.fetches_failed += 1;
            }
            self.empty += 1;
            self.why = why.unwrap_or_else(|| "no reply".into());
        }
        answered
    }

    /// Warns when this worker has been alive beside a live server for
    /// [`NO_WEIGHTS_WARN`] without weights, and every
    /// [`NO_WEIGHTS_AGAIN`] while that lasts.
    fn check(&mut self, w: &WorkerState, run: &str) {
        if w.held.is_some() {
            if self.warned.is_some() {
                tracing::info!("weights received: training");
            }
            *self = Self::default();
            return;
        }
        let since = *self.empty_since.get_or_insert_with(Instant::now);
        let due = match self.warned {
            None => since.elapsed() >= NO_WEIGHTS_WARN,
            Some(t) => t.elapsed() >= NO_WEIGHTS_AGAIN,
        };
        if due {
            self.warned = Some(Instant::now());
            tracing::warn!(
                "no weights from the live server of run `{run}` for {:.0} s ({} fetches brought none; last: {}); see the server's log",
                since.elapsed().as_secs_f64(),
                self.empty,
                if self.why.is_empty() { "nothing yet" } else { &self.why }
            );
        }
    }
}

/// Whether the server takes this worker's gradients through shared
/// memory: the oldest gradient sent that way that no weights have
/// acknowledged yet.
#[derive(Debug, Default)]
struct ShmWatch {
    oldest_unacked: Option<Unacked>,
}

/// A gradient sent through shared memory that no weights held acknowledge
/// yet.
#[derive(Debug, Clone, Copy)]
struct Unacked {
    seq: u64,
    at: Instant,
    /// The weights it was computed on.
    incarnation: u64,
    version: u64,
}

impl ShmWatch {
    /// A gradient `seq`, computed on `held`, went out through shared
    /// memory.
    fn sent(&mut self, seq: u64, held: Option<HeldWeights>, now: Instant) {
        self.oldest_unacked.get_or_insert(Unacked {
            seq,
            at: now,
            incarnation: held.map_or(0, |h| h.incarnation),
            version: held.map_or(0, |h| h.version),
        });
    }

    /// The weights held acknowledge up to their `ack` (none held:
    /// nothing). Weights of another incarnation clear the watch: what went
    /// to a server that is gone says nothing of shared memory.
    fn acked(&mut self, held: Option<HeldWeights>) {
        if let (Some(u), Some(h)) = (self.oldest_unacked, held) {
            if h.ack >= u.seq || h.incarnation != u.incarnation {
                self.oldest_unacked = None;
            }
        }
    }

    /// How long the oldest unacknowledged gradient has waited.
    fn waited(&self, now: Instant) -> Duration {
        self.oldest_unacked
            .map_or(Duration::ZERO, |u| now.saturating_duration_since(u.at))
    }

    /// Whether the server cannot read this worker's gradients: one has
    /// waited [`SHM_UNACKED`] while the weights held moved on without it
    /// (the server applies others' gradients), or [`SHM_UNACKED_ANYWAY`]
    /// whatever they did.
    fn overdue(&self, held: Option<HeldWeights>, now: Instant) -> bool {
        self.oldest_unacked.is_some_and(|u| {
            let waited = now.saturating_duration_since(u.at);
            let moved_on = held.is_some_and(|h| h.version > u.version);
            (waited >= SHM_UNACKED && moved_on) || waited >= SHM_UNACKED_ANYWAY
        })
    }
}

/// This worker's gradient pool under `plan` (none when the plan has none
/// or its segment cannot be made), with the worker's wire set to what the
/// gradients will then be written as: the plan's format through the pool,
/// the link's without one.
fn gradient_pool(plan: &net::shm::Plan, w: &mut WorkerState) -> net::ShmPool {
    let pool = net::ShmPool::new(plan.gradients, "this worker's gradients").patient(SLOT_PATIENCE);
    w.set_wire(if pool.is_some() {
        plan.gradients_dtype()
    } else {
        plan.demand.link_dtype()
    });
    pool
}

/// What the walker thread is fed by and sends through: zenoh's side.
struct Links<'a> {
    session: &'a Session,
    latest: &'a Mailbox<ZBytes>,
    stop: &'a AtomicBool,
    signals: &'a Signals,
    grad_pub: &'a zenoh::pubsub::Publisher<'a>,
    ep_pub: &'a zenoh::pubsub::Publisher<'a>,
}

/// The walker thread: the worker's state and what it keeps of the
/// server and of shared memory, served in named steps.
struct Walking<'a> {
    links: Links<'a>,
    cfg: &'a RunConfig,
    w: WorkerState,
    plan: net::shm::Plan,
    pool: net::ShmPool,
    fetcher: Fetcher,
    watch: ShmWatch,
    /// The pool set aside while the server cannot read it, and since when.
    parked: Option<(net::ShmPool, Instant)>,
    /// Whether this worker has joined a server before (a rejoin renews
    /// its pool).
    joined: bool,
    was_alive: bool,
    said_waiting: bool,
    /// A broadcast never came within the sync timeout: fetch the weights.
    refetch: bool,
    shm_log: process::ShmFailureLog,
}

fn compute_loop(opts: &WorkerOptions, links: Links<'_>) -> Result<WorkerSummary> {
    let cfg = &opts.config;
    let mut w = WorkerState::new(cfg, &opts.id)?;
    // room for every gradient in flight and the one being written, when
    // the memlock limit holds it beside the server's pool (and the server
    // the pools of the run's workers): the plan every process of the run
    // computes alike (before its session opened)
    let plan = opts.shm;
    plan.say();
    let pool = gradient_pool(&plan, &mut w);
    Walking {
        links,
        cfg,
        w,
        plan,
        pool,
        fetcher: Fetcher::default(),
        watch: ShmWatch::default(),
        parked: None,
        joined: false,
        was_alive: false,
        said_waiting: false,
        refetch: false,
        shm_log: process::ShmFailureLog::default(),
    }
    .run()
}

impl Walking<'_> {
    /// Rounds until told to stop: wait for a live server, (re)join it,
    /// take the newest weights, look after shared memory, run a round,
    /// then keep within the policy lag.
    fn run(mut self) -> Result<WorkerSummary> {
        let lag = a3c::worker::PolicyLag::of(&self.cfg.train);
        while !self.links.stop.load(Ordering::SeqCst) {
            self.shm_log.poll();
            let live = self.links.signals.live();
            if !self.server_alive(&live) {
                std::thread::sleep(Duration::from_millis(50));
                continue;
            }
            self.join(&live);
            if let Some(bytes) = self.links.latest.take() {
                let parts: Vec<&[u8]> = bytes.slices().collect();
                self.w.load_parts(&parts, &live, Instant::now());
            }
            self.fetcher.check(&self.w, &self.cfg.run.name);
            self.unpark_if_due();
            self.park_if_unread(&live);
            let Some(out) = self.round()? else {
                std::thread::sleep(Duration::from_millis(50));
                self.was_alive = false;
                continue;
            };
            self.keep_within(lag, &out);
        }
        Ok(self.w.summary)
    }

    /// Whether a server is alive; says when none is (once per wait).
    fn server_alive(&mut self, live: &LiveServers) -> bool {
        if !live.is_empty() {
            return true;
        }
        if self.was_alive {
            tracing::warn!("no parameter server alive: pausing");
        } else if !self.said_waiting {
            tracing::info!(
                "waiting for a parameter server of run `{}` at {}",
                self.cfg.run.name,
                self.cfg.net.connect
            );
            self.said_waiting = true;
        }
        self.was_alive = false;
        false
    }

    /// (Re)joined, or the server fetched from is gone: the current weights
    /// of the live one, fetched at once (and a fresh gradient pool at a
    /// rejoin); or a broadcast that never came: fetched as a plain copy.
    fn join(&mut self, live: &LiveServers) {
        let run = &self.cfg.run.name;
        if !self.was_alive || self.w.fetched().is_none_or(|i| !live.contains(i)) {
            self.was_alive = true;
            self.w.forget();
            self.watch = ShmWatch::default();
            if self.joined && self.plan.gradients.is_some() {
                // a fresh pool: a server that died holding one of its
                // buffers (or a link that broke with one in flight) never
                // gives that slot back. The old segment goes first, so the
                // new one fits the same memlock limit
                self.parked = None;
                drop(std::mem::replace(&mut self.pool, net::ShmPool::none()));
                self.pool = gradient_pool(&self.plan, &mut self.w);
            }
            self.joined = true;
            self.fetcher
                .fetch(self.links.session, run, &mut self.w, live);
        } else if self.refetch {
            // a broadcast that never came (dropped, or a shared-memory
            // buffer that died): the weights by query, as a plain copy
            self.fetcher
                .fetch(self.links.session, run, &mut self.w, live);
        }
        self.refetch = false;
    }

    /// A pool parked for [`SHM_RETRY`] is tried again: a server that could
    /// not read it may by now (it restarted, or whatever held it up is
    /// over).
    fn unpark_if_due(&mut self) {
        let Some((p, _)) = self.parked.take_if(|(_, at)| at.elapsed() >= SHM_RETRY) else {
            return;
        };
        tracing::info!("trying shared memory for this worker's gradients again");
        self.pool = p;
        self.w.set_wire(self.plan.gradients_dtype());
        self.watch = ShmWatch::default();
    }

    /// Parks the pool when the server has acknowledged none of the
    /// gradients sent through it for too long ([`ShmWatch::overdue`]),
    /// after confirming with the server's current acknowledgements; a
    /// server that does not answer is cut off, link and all: what was sent
    /// meanwhile is lost, and says nothing of shared memory.
    fn park_if_unread(&mut self, live: &LiveServers) {
        self.watch.acked(self.w.held);
        if !(self.watch.overdue(self.w.held, Instant::now()) && self.pool.is_some()) {
            return;
        }
        if !self
            .fetcher
            .fetch(self.links.session, &self.cfg.run.name, &mut self.w, live)
        {
            self.watch = ShmWatch::default();
        }
        self.watch.acked(self.w.held);
        if self.watch.overdue(self.w.held, Instant::now()) {
            tracing::warn!(
                "the server has acknowledged none of this worker's gradients sent through shared memory for {:.0} s: it cannot read them (its memlock limit, or buffers whose watchdog fired; see its log). Sending them over the link for {} s, then trying shared memory again",
                self.watch.waited(Instant::now()).as_secs_f64(),
                SHM_RETRY.as_secs()
            );
            self.parked = Some((
                std::mem::replace(&mut self.pool, net::ShmPool::none()),
                Instant::now(),
            ));
            self.w.set_wire(self.plan.demand.link_dtype());
            self.watch = ShmWatch::default();
        }
    }

    /// One round, its episode reports first (tiny, over the link), then
    /// each gradient as soon as it is computed, written once into this
    /// worker's shared memory (same-host server) or sent over the link;
    /// `None` when no weights are held.
    fn round(&mut self) -> Result<Option<a3c::worker::Outgoing>> {
        let signals = self.links.signals;
        let dropped =
            signals.bad_weights.load(Ordering::SeqCst) + signals.bad_control.load(Ordering::SeqCst);
        let mut shm_sent = false;
        let (pool, ep_pub, grad_pub) = (&self.pool, self.links.ep_pub, self.links.grad_pub);
        let send = |m: Message<'_>| -> Result<()> {
            match m {
                Message::Episode(e) => ep_pub.put(e.to_vec()).wait().zerr(),
                Message::Gradient(parts) => {
                    let bytes = pool.wrap_parts(parts);
                    shm_sent |= net::shm::is_shared(&bytes);
                    grad_pub.put(bytes).wait().zerr()
                }
            }
        };
        let Some(out) = self.w.segment::<anyhow::Error>(dropped, send)? else {
            return Ok(None);
        };
        if shm_sent {
            // the round went out through shared memory, up to its last seq
            self.watch
                .sent(self.w.last_seq(), self.w.held, Instant::now());
        }
        let s = &self.w.summary;
        if s.gradients.is_multiple_of(500) {
            tracing::info!(
                "{} gradients sent, {} episodes, weights version {}",
                s.gradients,
                s.episodes,
                out.base_version
            );
        }
        Ok(Some(out))
    }

    /// The bounded policy lag: go on at once while fewer than
    /// `max_policy_lag` of this worker's rounds are not wholly in the
    /// weights held; at the bound, wait (up to the sync timeout) for the
    /// weights that include the oldest, else fetch them at the next turn.
    fn keep_within(&mut self, lag: a3c::worker::PolicyLag, out: &a3c::worker::Outgoing) {
        let sync = self.cfg.train.sync_timeout();
        if sync.is_zero() || self.w.within_lag(out, lag) {
            return;
        }
        let t0 = Instant::now();
        while !self.links.stop.load(Ordering::SeqCst) {
            let left = sync.saturating_sub(t0.elapsed());
            if left.is_zero() {
                self.refetch = true;
                return;
            }
            if let Some(bytes) = self
                .links
                .latest
                .wait_take(left.min(Duration::from_millis(50)))
            {
                let parts: Vec<&[u8]> = bytes.slices().collect();
                self.w
                    .load_parts(&parts, &self.links.signals.live(), Instant::now());
            }
            if self.w.within_lag(out, lag) {
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn held(incarnation: u64, version: u64, ack: u64) -> Option<HeldWeights> {
        Some(HeldWeights {
            version,
            incarnation,
            ack,
        })
    }

    const S: Duration = Duration::from_secs(1);

    #[test]
    fn an_unacknowledged_gradient_is_overdue_only_once_the_weights_move_on_without_it() {
        let t0 = Instant::now();
        let mut w = ShmWatch::default();
        w.sent(5, held(1, 100, 4), t0);
        // the weights have not moved: a server held up, not one that
        // cannot read this worker
        assert!(!w.overdue(held(1, 100, 4), t0 + 10 * S));
        // they moved on without seq 5: before SHM_UNACKED no, after yes
        assert!(!w.overdue(held(1, 130, 4), t0 + SHM_UNACKED - S));
        assert!(w.overdue(held(1, 130, 4), t0 + SHM_UNACKED));
        // and after SHM_UNACKED_ANYWAY whatever the weights did
        assert!(w.overdue(held(1, 100, 4), t0 + SHM_UNACKED_ANYWAY));
        assert_eq!(w.waited(t0 + 4 * S), 4 * S);
    }

    #[test]
    fn an_acknowledgement_or_another_incarnation_clears_the_watch() {
        let t0 = Instant::now();
        let mut w = ShmWatch::default();
        w.sent(5, held(1, 100, 4), t0);
        w.sent(6, held(1, 101, 4), t0 + S); // the oldest is kept
        w.acked(held(1, 120, 4));
        assert!(w.overdue(held(1, 120, 4), t0 + SHM_UNACKED));
        w.acked(held(1, 121, 5));
        assert!(!w.overdue(held(1, 130, 5), t0 + SHM_UNACKED_ANYWAY));
        // sent to incarnation 1, which is gone: weights of 2 clear it
        w.sent(7, held(1, 130, 5), t0);
        w.acked(held(2, 1, 0));
        assert!(!w.overdue(held(2, 50, 0), t0 + SHM_UNACKED_ANYWAY));
        // no weights held: nothing is cleared
        w.sent(8, held(2, 50, 0), t0);
        w.acked(None);
        assert!(w.overdue(None, t0 + SHM_UNACKED_ANYWAY));
    }
}
