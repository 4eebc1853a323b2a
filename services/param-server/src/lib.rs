//! The A3C parameter server: applies each valid gradient with the
//! configured optimizer, broadcasts the weights, answers weight queries,
//! tracks members by liveliness, counts episodes to the training cycle,
//! publishes progress, checkpoints, and at the end writes
//! `model.safetensors` and tells the workers to stop.
//!
//! [`run`] is the whole service over a zenoh session, so that tests can
//! start it in-process; `main` is a thin shell around it.

pub mod broadcast;
pub mod checkpoints;
pub mod cli;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use net::ZResultExt;
use proto::{keys, Control, Envelope};
use runs::{JudgedLine, RunConfig, RunDir, Summary};
use tokio::sync::watch;
use zenoh::bytes::ZBytes;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use a3c::inbox::{self, Inbound, Inbox, Limits};
use a3c::judging;
use a3c::{GradOutcome, ServerState};

use crate::broadcast::Latest;

/// The share of a core the judge thread may keep busy. A third: with a
/// fifth the runs to a walking model took about a fifth longer in wall
/// time (the judgement that finds it waits longer for its turn), and a
/// third costs a few percent of env steps/s (docs/RESULTS.md, "The judge's
/// share of a core").
const JUDGE_SHARE: f64 = 1.0 / 3.0;

/// Changed weights that no worker asked for (`Gradient::wants_weights`)
/// are broadcast once this long has passed since the last broadcast (at
/// the compute loop's next turn, which comes at least every 20 ms): fresh
/// enough for a worker that starts its round between other workers'
/// rounds, for watchers, and for gradients whose sender asked for nothing.
const BROADCAST_EVERY: Duration = Duration::from_millis(10);

/// What the server is started with.
#[derive(Debug, Clone)]
pub struct ServerOptions {
    /// The run's configuration.
    pub config: RunConfig,
    /// The run directory (`runs/<run>`): checkpoints, metrics, model. Its
    /// `config.toml` is the caller's to write (the server never rewrites it).
    pub run_dir: PathBuf,
    /// What goes through shared memory: `net::shm::Plan::for_run` of the
    /// config, computed before the session opened (its session's
    /// `net_config`).
    pub shm: net::shm::Plan,
}

/// Runs the parameter server until the training cycle completes or
/// `shutdown` turns true (then it writes a last checkpoint).
pub async fn run(
    session: Session,
    opts: ServerOptions,
    mut shutdown: watch::Receiver<bool>,
) -> Result<Summary> {
    let cfg = opts.config.clone();
    let dir = RunDir::new(&opts.run_dir);
    let _lock = claim(&session, &dir, &cfg.run.name).await?;
    let resume = resume(&dir, &cfg);
    let resumed_from = resume.as_ref().map(|c| (c.version, c.episodes));
    trim_lines(
        &dir,
        resume.as_ref().map_or(0, |c| c.episodes),
        &mut shutdown,
    )
    .await?;
    let incarnation: u64 = rand::random();
    let core = ServerState::new(cfg.clone(), resume, incarnation)?;
    let me = Envelope {
        run: cfg.run.name.clone(),
        sender: keys::server_sender(incarnation),
    };
    let inbox: Arc<Inbox<Wire>> = Arc::new(Inbox::new(Limits::for_gradients_of(
        proto::max_binary_len(core.learner.weights.len()),
        cfg.train.gradients_in_flight(),
    )));
    // weights are written once into shared memory when same-host peers can
    // map it (one copy for every subscriber), in a pool sized with the
    // workers' pools to the memlock limit (`net::shm::Plan`), else they
    // are a plain buffer
    let plan = opts.shm;
    plan.say();
    let shm = net::ShmPool::new(plan.weights, "the weights");
    let wire = plan.weights_dtype();
    let mut scratch = Vec::new();
    let first = weights_message(&me, &core, &shm, wire, &mut scratch);
    // the encoded weights, shared by the publisher and the queryable
    // (ZBytes clones share the buffer)
    let current = Arc::new(Current::new(first));
    let counts = Arc::new(Counts::default());
    let keys = Declared::on(
        &session,
        &cfg.run.name,
        incarnation,
        &inbox,
        &current,
        &counts,
    )
    .await?;
    // the weights go out from their own thread, newest only: a subscriber
    // that stops reading holds up the broadcaster, never the learner; a
    // message whose shared-memory buffer died while it waited goes out as
    // a plain copy
    let weights_pub = keys.weights;
    let counts_b = counts.clone();
    let (latest, broadcaster) = broadcast::spawn("param-server-broadcast", move |bytes: ZBytes| {
        let bytes = if net::shm::is_dead(&bytes) {
            counts_b.dead_weights.fetch_add(1, Ordering::Relaxed);
            net::shm::plain(&bytes)
        } else {
            bytes
        };
        weights_pub.put(bytes).wait().zerr()
    })
    .context("cannot start the broadcast thread")?;
    let stop = Arc::new(AtomicBool::new(false));
    let mut compute = Compute {
        core,
        inbox: inbox.clone(),
        dir,
        me,
        current,
        shm,
        wire,
        plan,
        counts,
        shm_log: process::ShmFailureLog::default(),
        stop: stop.clone(),
        resumed_from,
        weights: latest.clone(),
        progress: keys.progress,
        control: keys.control,
    };
    let result = process::compute_thread("param-server-compute", stop, &mut shutdown, move || {
        let completed = compute.run()?;
        Ok(compute.core.summary(completed, resumed_from))
    })
    .await;
    drop(keys.held);
    inbox.close();
    latest.close();
    let _ = tokio::task::spawn_blocking(move || broadcaster.join()).await;
    result
}

/// What zenoh's threads count for the progress.
#[derive(Debug, Default)]
struct Counts {
    /// Gradients that arrived through shared memory.
    shm_gradients: std::sync::atomic::AtomicU64,
    /// Weights messages whose shared-memory buffer's watchdog had fired
    /// when they were to go out (re-encoded, or sent as a plain copy).
    dead_weights: std::sync::atomic::AtomicU64,
}

/// Takes the run: one server per run directory (an OS lock, gone with the
/// process), and one per run on the network this session reaches.
async fn claim(session: &Session, dir: &RunDir, run: &str) -> Result<runs::RunLock> {
    let lock = dir.lock()?;
    let others = session
        .liveliness()
        .get(keys::alive_all(run, "server"))
        .timeout(Duration::from_millis(500))
        .await
        .zerr()?;
    if let Ok(reply) = others.recv_async().await {
        if let Ok(token) = reply.result() {
            anyhow::bail!(
                "another param-server of run `{run}` is live ({}): stop it first, or use another run.name",
                token.key_expr()
            );
        }
    }
    Ok(lock)
}

/// The newest checkpoint that decodes (corrupt ones named and skipped),
/// after removing what interrupted writes left; a config that changed
/// since is named key by key.
fn resume(dir: &RunDir, cfg: &RunConfig) -> Option<agent::checkpoint::Checkpoint> {
    for p in dir.remove_stale_tmp() {
        tracing::info!("removed {}, left by an interrupted write", p.display());
    }
    let (resume, skipped) = checkpoints::load_newest(dir);
    for (p, why) in &skipped {
        tracing::warn!("skipping corrupt checkpoint {}: {why}", p.display());
    }
    let (p, c) = resume?;
    tracing::info!(
        "resuming from {} (version {}, {} episodes)",
        p.display(),
        c.version,
        c.episodes
    );
    if c.config_hash != cfg.hash() {
        // the config is honoured (the optimizer's moments carry over,
        // its settings are the config's); the differences are named
        let diffs = cfg.differences(&c.config);
        if c.config.is_empty() || diffs.is_empty() {
            tracing::warn!(
                "checkpoint {} was written under another config (hash {} vs {}); resuming under this one",
                p.display(),
                c.config_hash,
                cfg.hash()
            );
        } else {
            tracing::warn!(
                "checkpoint {} was written under another config; resuming under this one, which changes {}",
                p.display(),
                diffs.join(", ")
            );
        }
    }
    Some(c)
}

/// Episode numbers never repeat: lines past the checkpoint's `kept`
/// episodes (or every line, when there is none: a crash before the first
/// one) belong to weights that are gone. A full disk is waited out here
/// (never a crash loop under a restart policy), logged once a minute.
async fn trim_lines(dir: &RunDir, kept: u64, shutdown: &mut watch::Receiver<bool>) -> Result<()> {
    let mut disk = Disk::default();
    loop {
        match dir.trim_metrics(kept).and_then(|()| dir.trim_judged(kept)) {
            Ok(()) => break,
            Err(e) => {
                disk.failed("the run's lines", &e);
                tokio::select! {
                    _ = tokio::time::sleep(disk.backoff) => {}
                    _ = process::wait_true(shutdown) => anyhow::bail!("stopped while the disk refused writes: {e}"),
                }
            }
        }
    }
    disk.ok();
    Ok(())
}

/// What the server declares on zenoh: the publishers the compute and
/// broadcast threads use, and what only has to stay declared (`held`).
struct Declared {
    weights: zenoh::pubsub::Publisher<'static>,
    progress: zenoh::pubsub::Publisher<'static>,
    control: zenoh::pubsub::Publisher<'static>,
    held: Held,
}

/// The subscribers, the queryable and the liveliness token: undeclared
/// when dropped.
#[allow(dead_code)]
struct Held {
    grads: zenoh::pubsub::Subscriber<()>,
    episodes: zenoh::pubsub::Subscriber<()>,
    members: zenoh::pubsub::Subscriber<()>,
    queryable: zenoh::query::Queryable<()>,
    token: zenoh::liveliness::LivelinessToken,
}

impl Declared {
    async fn on(
        session: &Session,
        run: &str,
        incarnation: u64,
        inbox: &Arc<Inbox<Wire>>,
        current: &Arc<Current>,
        counts: &Arc<Counts>,
    ) -> Result<Self> {
        // zenoh's callbacks only check the id and the size, and queue:
        // nothing is parsed on zenoh's threads
        let on_message = |episode: bool| {
            let inbox = inbox.clone();
            let counts = counts.clone();
            move |s: zenoh::sample::Sample| {
                let id = keys::last(s.key_expr().as_str());
                if !inbox.admits(episode, s.payload().len()) {
                    inbox.shed_oversized();
                    return;
                }
                if !episode && net::shm::is_shared(s.payload()) {
                    counts.shm_gradients.fetch_add(1, Ordering::Relaxed);
                }
                // a payload in shared memory is copied out here, so that its
                // sender's slot is free again at once, unless the sender's
                // queue is full (a flood: the copy waits for the learner,
                // `Wire::private`, and what the inbox sheds is never copied)
                let bytes = Wire(if inbox.is_full(id, episode) {
                    s.payload().clone()
                } else {
                    net::shm::plain(s.payload())
                });
                inbox.push(if episode {
                    Inbound::Episode(id.to_string(), bytes)
                } else {
                    Inbound::Grad(id.to_string(), bytes)
                });
            }
        };
        let grads = session
            .declare_subscriber(keys::grad_all(run))
            .callback(on_message(false))
            .await
            .zerr()?;
        let episodes = session
            .declare_subscriber(keys::episode_all(run))
            .callback(on_message(true))
            .await
            .zerr()?;
        let inbox_m = inbox.clone();
        let members = session
            .liveliness()
            .declare_subscriber(keys::alive_all(run, "worker"))
            .history(true)
            .callback(move |s| {
                let id = keys::last(s.key_expr().as_str()).to_string();
                inbox_m.push(Inbound::Member(id, s.kind() == SampleKind::Put));
            })
            .await
            .zerr()?;
        let cur_q = current.clone();
        let replies = tokio::runtime::Handle::current();
        let wkey = keys::weights(run);
        let wkey_q = wkey.clone();
        let queryable = session
            .declare_queryable(&wkey)
            .callback(move |q| {
                // replied from a task: a querier that stopped reading must
                // not hold up a zenoh thread. Before the run starts
                // (`train.wait_for_workers`) the reply is an error that says
                // so. A reply is always a plain copy: the query is how a
                // worker recovers from a broadcast it missed, so it never
                // depends on a shared-memory buffer staying valid
                let key = wkey_q.clone();
                match cur_q.get() {
                    Ok(bytes) => {
                        let bytes = net::shm::plain(&bytes);
                        replies.spawn(async move {
                            let _ = q.reply(&key, bytes).await;
                        });
                    }
                    Err(why) => {
                        replies.spawn(async move {
                            let _ = q.reply_err(why).await;
                        });
                    }
                }
            })
            .await
            .zerr()?;
        // Drop, not Block: a subscriber that stopped reading (a worker killed
        // behind a QUIC link, which no reset announces) must not hold a zenoh
        // queue lock while zenoh closes its transport (eclipse-zenoh/zenoh#1876,
        // #2709: with Block every new session then stalls); a worker that misses
        // a broadcast fetches the weights by query after its sync timeout
        let weights = session
            .declare_publisher(wkey)
            .congestion_control(CongestionControl::Drop)
            .await
            .zerr()?;
        let progress = session
            .declare_publisher(keys::progress(run))
            .await
            .zerr()?;
        let control = session
            .declare_publisher(keys::control(run))
            .congestion_control(CongestionControl::Block)
            .await
            .zerr()?;
        let token = session
            .liveliness()
            .declare_token(keys::alive(
                run,
                "server",
                &keys::incarnation_id(incarnation),
            ))
            .await
            .zerr()?;
        Ok(Self {
            weights,
            progress,
            control,
            held: Held {
                grads,
                episodes,
                members,
                queryable,
                token,
            },
        })
    }
}

/// The current weights message, shared by the broadcaster's source (the
/// compute loop) and the queryable (`ZBytes` clones share the buffer);
/// withheld until the run starts (`train.wait_for_workers`), with the
/// reason a query is then told.
#[derive(Debug)]
pub struct Current {
    bytes: Mutex<ZBytes>,
    open: AtomicBool,
    waiting: Mutex<String>,
}

impl Current {
    fn new(bytes: ZBytes) -> Self {
        Self {
            bytes: Mutex::new(bytes),
            open: AtomicBool::new(false),
            waiting: Mutex::new("the server has not started the run yet".into()),
        }
    }

    /// The message once the run has started, else why not.
    fn get(&self) -> Result<ZBytes, String> {
        if !self.is_open() {
            return Err(self
                .waiting
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .clone());
        }
        Ok(self.message())
    }

    /// The message, open or not.
    fn message(&self) -> ZBytes {
        self.bytes.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    fn set(&self, bytes: ZBytes) {
        *self.bytes.lock().unwrap_or_else(|p| p.into_inner()) = bytes;
    }

    fn set_waiting(&self, why: String) {
        *self.waiting.lock().unwrap_or_else(|p| p.into_inner()) = why;
    }

    fn open(&self) {
        self.open.store(true, Ordering::SeqCst);
    }

    fn is_open(&self) -> bool {
        self.open.load(Ordering::SeqCst)
    }
}

/// A payload as zenoh delivered it (one contiguous buffer, or fragments
/// that `to_bytes` joins), or a private copy of one that came through
/// shared memory; a reference into its sender's segment when the sender's
/// queue was full (it may be shed uncopied). Held by the inbox until the
/// learner takes it.
#[derive(Debug, Clone)]
pub struct Wire(pub ZBytes);

impl Wire {
    /// The payload where only this process can write it, taken before
    /// anything reads it: a sender can still write its shared-memory
    /// segment, so every check and the step must see one private copy.
    /// Its slot in the sender's pool is free once this returns.
    fn private(self) -> ZBytes {
        net::shm::plain(&self.0)
    }
}

impl inbox::Payload for Wire {
    fn len(&self) -> usize {
        self.0.len()
    }
}

/// The current weights message written once, straight into `shm` (or a
/// plain buffer): the header, then the vector's bytes (as `dtype`: the
/// plan's; bf16 roundings go through `scratch`, kept by the caller).
fn weights_message(
    me: &Envelope,
    core: &ServerState,
    shm: &net::ShmPool,
    dtype: proto::Dtype,
    scratch: &mut Vec<u8>,
) -> ZBytes {
    let w = &core.learner.weights;
    let header = proto::weights_header(me, &core.weights_meta(), w.len(), dtype);
    shm.wrap_parts(&[&header, proto::vector_bytes(w, dtype, scratch)])
}

/// `model.safetensors`: the best judged weights, else the current ones,
/// written atomically.
fn write_model(dir: &RunDir, core: &ServerState) -> Result<()> {
    let weights = core.record.model_weights(&core.learner.weights);
    core.policy.net.set_weights(weights)?;
    dir.write_model(&agent::model::encode(&core.policy, &core.cfg.hash())?)?;
    Ok(())
}

/// Writes the disk refused (a full disk): the server keeps training, keeps
/// what it could not write, retries with a backoff (0.1 s doubling to
/// 30 s) and logs it at most once a minute.
#[derive(Debug, Default)]
struct Disk {
    failures: u64,
    last_log: Option<Instant>,
    next_try: Option<Instant>,
    backoff: Duration,
}

impl Disk {
    fn failed(&mut self, what: &str, e: &dyn std::fmt::Display) {
        self.failures += 1;
        if self
            .last_log
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(60))
        {
            self.last_log = Some(Instant::now());
            tracing::warn!(
                "cannot write {what}: {e}; training goes on, what was not written is kept and retried ({} failed writes so far; logged at most once a minute)",
                self.failures
            );
        }
        self.backoff =
            (self.backoff * 2).clamp(Duration::from_millis(100), Duration::from_secs(30));
        self.next_try = Some(Instant::now() + self.backoff);
    }

    fn ok(&mut self) {
        if self.failures > 0 {
            tracing::info!(
                "the run directory takes writes again (after {} failed writes)",
                self.failures
            );
        }
        *self = Self::default();
    }

    fn due(&self) -> bool {
        self.next_try.is_none_or(|t| Instant::now() >= t)
    }

    fn troubled(&self) -> bool {
        self.failures > 0
    }
}

/// The compute thread: the server's state and everything it feeds and
/// is fed by, served in named steps (as mini-redis's `Handler`).
struct Compute {
    core: ServerState,
    inbox: Arc<Inbox<Wire>>,
    dir: RunDir,
    me: Envelope,
    current: Arc<Current>,
    shm: net::ShmPool,
    /// How the weights write their numbers (the plan's).
    wire: proto::Dtype,
    plan: net::shm::Plan,
    counts: Arc<Counts>,
    shm_log: process::ShmFailureLog,
    stop: Arc<AtomicBool>,
    resumed_from: Option<(u64, u64)>,
    weights: Arc<Latest<ZBytes>>,
    progress: zenoh::pubsub::Publisher<'static>,
    control: zenoh::pubsub::Publisher<'static>,
}

/// The run directory's writers: one line per counted episode, one per
/// judgement, the TensorBoard curves (a view of those lines and of the
/// progress: a disk that refuses them costs the curves, not the run), and
/// what the disk refused.
struct Files {
    metrics: runs::dir::Appender,
    judged: runs::dir::Appender,
    curves: Option<runs::tensorboard::Curves>,
    disk: Disk,
    model_pending: bool,
    started: Instant,
}

impl Files {
    fn open(dir: &RunDir) -> Result<Self> {
        let (metrics, judged) = dir.appenders()?;
        let curves = match runs::tensorboard::Curves::create(dir.path()) {
            Ok(c) => Some(c),
            Err(e) => {
                tracing::warn!("no TensorBoard curves for this run: {e}");
                None
            }
        };
        Ok(Self {
            metrics,
            judged,
            curves,
            disk: Disk::default(),
            model_pending: false,
            started: Instant::now(),
        })
    }

    /// Writes to the curves; a refusal is the disk's.
    fn curves(
        &mut self,
        write: impl FnOnce(&mut runs::tensorboard::Curves) -> Result<(), runs::RunError>,
    ) {
        if let Some(Err(e)) = self.curves.as_mut().map(write) {
            self.disk.failed("the TensorBoard event file", &e);
        }
    }
}

/// The judge thread, whether a judgement is due, and the steps the last
/// one walked (for the log).
struct Judging {
    judge: judging::Judge,
    pending: bool,
    last_steps: u64,
}

/// When the periodic steps last ran.
struct Clocks {
    progress: Instant,
    checkpoint: Instant,
    broadcast: Instant,
    /// The version and episodes of the last checkpoint.
    checkpointed: (u64, u64),
}

impl Compute {
    /// The loop: take a batch, apply it, judge, broadcast, publish the
    /// progress, retry what the disk refused, checkpoint; returns whether
    /// the training cycle completed (false: stopped).
    fn run(&mut self) -> Result<bool> {
        let t = self.core.cfg.train.clone();
        let mut files = Files::open(&self.dir)?;
        let mut judging = Judging {
            judge: judging::Judge::spawn(
                "param-server-judge",
                self.core.record.rule,
                agent::Policy::new(
                    &self.core.cfg.agent,
                    &self.core.cfg.walker,
                    self.core.cfg.run.seed,
                )?,
                self.core.cfg.walker.clone(),
                JUDGE_SHARE,
            )
            .context("cannot start the judge thread")?,
            pending: false,
            last_steps: u64::MAX,
        };
        let mut clocks = Clocks {
            progress: Instant::now() - t.progress_every(),
            checkpoint: Instant::now(),
            broadcast: Instant::now(),
            checkpointed: (self.core.learner.version, self.core.episodes),
        };
        // a fresh run may wait for its workers (`train.wait_for_workers`); a
        // resumed one starts at once
        let wait_for = if self.resumed_from.is_some() {
            0
        } else {
            t.wait_for_workers
        };
        let mut said_waiting = false;
        let mut wire_scratch = Vec::new();
        self.core.dirty = false;
        let completed = loop {
            if self.stop.load(Ordering::SeqCst) {
                break false;
            }
            self.open_when_ready(wait_for, &mut said_waiting);
            let mut finished = self.take_batch(&mut files, &mut judging);
            // `train.apply = "sum"`: the round's gradients as one step
            self.core.flush();
            finished |= self.judge(&mut files, &mut judging, finished)?;
            self.broadcast_if_due(&mut clocks, &mut wire_scratch);
            if finished {
                break true;
            }
            self.progress_if_due(&mut files, &mut clocks, t.progress_every())?;
            self.retry_refused(&mut files);
            self.checkpoint_if_due(&mut files, &mut clocks, &t);
        };
        self.finish(&mut files, completed, &t)?;
        Ok(completed)
    }

    /// Opens the weights to workers once `wait_for` of them are alive.
    fn open_when_ready(&mut self, wait_for: usize, said_waiting: &mut bool) {
        if self.current.is_open() {
            return;
        }
        if self.core.workers_alive() >= wait_for {
            // publish the starting weights, for workers already waiting
            // (`run` encoded them into `current` for the queryable)
            self.current.open();
            self.weights.offer(self.current.message());
            if *said_waiting {
                tracing::info!("{wait_for} workers alive: training starts");
            }
        } else {
            let why = format!(
                "waiting for {wait_for} workers (train.wait_for_workers) before the first weights; {} alive",
                self.core.workers_alive()
            );
            if !*said_waiting {
                *said_waiting = true;
                tracing::info!("{why}");
            }
            self.current.set_waiting(why);
        }
    }

    /// Coalesces: applies up to 256 queued messages, one per worker in
    /// turn; returns whether the cycle is finished (the episodes after
    /// the last one are not counted).
    fn take_batch(&mut self, files: &mut Files, judging: &mut Judging) -> bool {
        let batch = self.inbox.pop_batch(256, Duration::from_millis(20));
        let mut finished = false;
        for m in batch {
            match m {
                Inbound::Grad(w, wire) => {
                    let bytes = wire.private();
                    let parts: Vec<&[u8]> = bytes.slices().collect();
                    if let GradOutcome::Dropped(why) = self.core.on_gradient_parts(&w, &parts) {
                        tracing::debug!("dropped a gradient from `{w}`: {why}");
                    }
                }
                Inbound::Episode(w, wire) => {
                    if finished {
                        continue;
                    }
                    if let Some(line) = self.core.on_episode(&w, &wire.private().to_bytes()) {
                        // kept in memory while the disk refuses it
                        if let Err(e) = files.metrics.push(&line) {
                            files.disk.failed("metrics.jsonl", &e);
                        }
                        files.curves(|c| c.episode(&line));
                        judging.pending |= self.core.judge_due();
                        finished |= self.core.finished();
                    }
                }
                Inbound::Member(id, up) => self.core.on_member(&id, up),
            }
        }
        finished
    }

    /// Judging runs on its own thread, at most a third of a core whatever
    /// the rate of episode reports: a judgement due meanwhile waits
    /// (several become one), none is skipped; the last one is never put
    /// off, and the run ends only once it is recorded. Returns whether the
    /// cycle is finished (`stop_when_solved`).
    fn judge(&mut self, files: &mut Files, judging: &mut Judging, finished: bool) -> Result<bool> {
        let judge = &mut judging.judge;
        let mut results = Vec::new();
        results.extend(if finished {
            judge.wait()?
        } else {
            judge.poll()?
        });
        let may_start = if finished {
            judge.idle()
        } else {
            judge.may_start(Instant::now())
        };
        if judging.pending && may_start {
            judging.pending = false;
            judge.start(&self.core.learner.weights, self.core.judged_at())?;
            if finished {
                results.extend(judge.wait()?);
            }
        }
        let mut done = false;
        for r in results {
            self.record(files, judging, &r);
            done |= self.core.finished();
        }
        Ok(done)
    }

    /// Records one judgement: a better model goes to disk at once (so that
    /// a run that never ends still yields one), its line to `judged.jsonl`
    /// and the curves.
    fn record(&mut self, files: &mut Files, judging: &mut Judging, done: &judging::Done) {
        let j = &done.judgement;
        let steps = j.steps_walked;
        let best_before = self.core.record.model_judged_steps();
        self.core.record.note(j, &done.weights);
        if self.core.record.model_judged_steps() > best_before {
            files.model_pending = match write_model(&self.dir, &self.core) {
                Ok(()) => false,
                Err(e) => {
                    files.disk.failed("model.safetensors", &e);
                    true
                }
            };
        }
        let line = JudgedLine {
            episode: j.episode,
            version: j.version,
            steps,
            env_steps: j.env_steps,
            seconds: files.started.elapsed().as_secs_f64(),
        };
        if let Err(e) = files.judged.push(&line) {
            files.disk.failed("judged.jsonl", &e);
        }
        files.curves(|c| c.judged(&line));
        // every 100 episodes, and whenever it changes, at info
        if steps != judging.last_steps || j.episode.is_multiple_of(100) {
            tracing::info!(
                "episode {}: the deterministic policy walks {steps} steps",
                j.episode
            );
        } else {
            tracing::debug!(
                "episode {}: the deterministic policy walks {steps} steps",
                j.episode
            );
        }
        judging.last_steps = steps;
    }

    /// Broadcasts when a worker wants the weights (the last gradient of its
    /// round is in them), and otherwise at most every BROADCAST_EVERY: a
    /// gradient in the middle of a round is no worker's cue, and each
    /// broadcast goes to every worker.
    /// A `current` whose shared-memory buffer died (its watchdog fired:
    /// this process's confirmations stopped for a while, e.g. a starved
    /// thread) is encoded afresh at once: no peer can read the old one.
    fn broadcast_if_due(&mut self, clocks: &mut Clocks, scratch: &mut Vec<u8>) {
        let dead = net::shm::is_dead(&self.current.message());
        if dead {
            let n = self.counts.dead_weights.fetch_add(1, Ordering::Relaxed) + 1;
            if n.is_power_of_two() {
                tracing::warn!(
                    "the weights' shared-memory buffer died (its watchdog fired: this process was starved of CPU); encoded afresh ({n} so far)"
                );
            }
        }
        if !dead
            && !(self.core.dirty
                && (self.core.wanted || clocks.broadcast.elapsed() >= BROADCAST_EVERY))
        {
            return;
        }
        clocks.broadcast = Instant::now();
        self.core.wanted = false;
        let w = weights_message(&self.me, &self.core, &self.shm, self.wire, scratch);
        self.current.set(w.clone());
        if self.current.is_open() {
            self.weights.offer(w);
        }
        self.core.dirty = false;
    }

    /// The progress message, every `1 / progress_hz`.
    fn progress_if_due(
        &mut self,
        files: &mut Files,
        clocks: &mut Clocks,
        every: Duration,
    ) -> Result<()> {
        if clocks.progress.elapsed() < every {
            return Ok(());
        }
        clocks.progress = Instant::now();
        self.core.shed = self.inbox.shed();
        self.core.broadcast = self.weights.stats();
        let p = self.progress(false);
        files.curves(|c| c.tick(p.episodes, &(&p).into()));
        self.progress
            .put(proto::encode_json(&self.me, &p))
            .wait()
            .zerr()
    }

    /// The core's progress, with what only the zenoh adapter knows: the
    /// shared-memory plan and what went through it, and zenoh's failed
    /// reads in this process (said at warn, at a bounded rate).
    fn progress(&mut self, done: bool) -> proto::Progress {
        let mut p = self.core.progress(done);
        p.shared_memory = self.plan.describe();
        p.shared_memory_cut = self.plan.shortfall().is_some();
        p.shm_gradients_planned = self.plan.gradients.is_some();
        p.shm_gradients = self.counts.shm_gradients.load(Ordering::Relaxed);
        p.weights_dead = self.counts.dead_weights.load(Ordering::Relaxed);
        p.shm_read_failures = self.shm_log.poll();
        p
    }

    /// Retries what the disk refused, with its backoff.
    fn retry_refused(&mut self, files: &mut Files) {
        if !(files.disk.troubled() && files.disk.due()) {
            return;
        }
        let r = files
            .metrics
            .retry()
            .and_then(|()| files.judged.retry())
            .map_err(anyhow::Error::from)
            .and_then(|()| {
                if files.model_pending {
                    write_model(&self.dir, &self.core)
                } else {
                    Ok(())
                }
            });
        match r {
            Ok(()) => {
                files.model_pending = false;
                files.disk.ok();
            }
            Err(e) => files.disk.failed("the run directory", &e),
        }
    }

    /// A checkpoint every `checkpoint_every_s`, only once every episode it
    /// counts is on disk (fsynced), so that a resume never leaves a gap in
    /// the numbering.
    fn checkpoint_if_due(&mut self, files: &mut Files, clocks: &mut Clocks, t: &runs::TrainConfig) {
        let now = (self.core.learner.version, self.core.episodes);
        if clocks.checkpoint.elapsed() < t.checkpoint_every()
            || now == clocks.checkpointed
            || files.metrics.pending() != 0
        {
            return;
        }
        clocks.checkpoint = Instant::now();
        let r = files
            .metrics
            .sync()
            .and_then(|()| files.judged.sync())
            .map_err(anyhow::Error::from)
            .and_then(|()| {
                checkpoints::save(&self.dir, &self.core.checkpoint(), t.keep_checkpoints)
                    .map(|_| ())
            });
        match r {
            Ok(()) => clocks.checkpointed = now,
            Err(e) => files.disk.failed("a checkpoint", &e),
        }
    }

    /// The last writes (a few tries before giving up with the error), the
    /// stop to the workers when the cycle completed, and the last progress.
    fn finish(&mut self, files: &mut Files, completed: bool, t: &runs::TrainConfig) -> Result<()> {
        self.weights.close();
        self.core.shed = self.inbox.shed();
        self.core.broadcast = self.weights.stats();
        let mut tries = 0;
        loop {
            let r = files
                .metrics
                .retry()
                .and_then(|()| files.judged.retry())
                .and_then(|()| files.metrics.sync())
                .and_then(|()| files.judged.sync())
                .map_err(anyhow::Error::from)
                .and_then(|()| {
                    checkpoints::save(&self.dir, &self.core.checkpoint(), t.keep_checkpoints)
                        .map(|_| ())
                })
                .and_then(|()| {
                    if completed || files.model_pending {
                        write_model(&self.dir, &self.core)
                    } else {
                        Ok(())
                    }
                })
                .and_then(|()| {
                    Ok(self
                        .dir
                        .write_summary(&self.core.summary(completed, self.resumed_from))?)
                });
            match r {
                Ok(()) => break,
                Err(e) if tries < 5 => {
                    tries += 1;
                    files.disk.failed("the run's last files", &e);
                    std::thread::sleep(Duration::from_secs(1));
                }
                Err(e) => return Err(e.context("cannot write the run's last files")),
            }
        }
        if completed {
            self.control
                .put(proto::encode_json(&self.me, &Control::Stop))
                .wait()
                .zerr()?;
        }
        let last = self.progress(completed);
        if let Some(Err(e)) = files
            .curves
            .as_mut()
            .map(|c| c.tick(last.episodes, &(&last).into()))
        {
            tracing::warn!("the last TensorBoard tick was not written: {e}");
        }
        // the last progress, a few times so that every watcher sees it
        let last = proto::encode_json(&self.me, &last);
        for _ in 0..3 {
            self.progress.put(last.clone()).wait().zerr()?;
            std::thread::sleep(Duration::from_millis(50));
        }
        Ok(())
    }
}
