//! The A3C parameter server: the zenoh adapter of `a3c`'s server. It
//! applies each valid gradient with the configured optimizer, broadcasts
//! the weights, answers weight queries, tracks members by liveliness,
//! counts episodes to the training cycle, publishes progress, and at the
//! end tells the workers to stop; the run's files go through the one run
//! writer (`runs::RunWriter`).
//!
//! [`run`] is the whole service over a zenoh session, so that tests can
//! start it in-process; `main` is a thin shell around it. In order:
//!
//! - **Claim and resume.** One server per run directory (`RunDir::lock`)
//!   and per run on the network (a live `alive/server/*` token refuses the
//!   start); the newest checkpoint that decodes ([`checkpoints`]), corrupt
//!   ones named and skipped; lines past its episodes trimmed, so that
//!   episode numbers never repeat. The server never writes `config.toml`:
//!   its `cli` writes it when started with `--config` and reads it when
//!   started with `--run-dir`, as `biped train` starts it.
//! - **zenoh's threads** (the `declared` module) only check a message's id
//!   and size and queue it in `a3c::inbox::Inbox` (bounded per worker and in
//!   all, served one message per worker in turn; what does not fit is shed
//!   and counted). A gradient that came through shared memory is copied out
//!   there, so that its sender's slot is free at once, unless the sender's
//!   queue is full (a flood): then the learner copies it as it takes it
//!   (`Wire::private`), and what the inbox sheds is never copied. Every
//!   check sees the private copy: the sender can still write its segment.
//!   Weight queries are answered from a tokio task with a plain copy of the
//!   last broadcast (the query is how a worker recovers, so never a
//!   shared-memory buffer); before the run starts
//!   (`train.wait_for_workers`) with an error that says what it waits for.
//! - **The compute thread** (`Compute`, not a tokio or zenoh thread) takes
//!   up to [`BATCH`] messages a turn (waiting at most [`BATCH_WAIT`]),
//!   decodes each gradient from the fragments zenoh delivered into one
//!   buffer it keeps, applies it (`train.apply = "sum"`: one step with the
//!   turn's sum), then encodes the weights once (as `net.wire`, into the
//!   server's own shared-memory pool when the plan has one) when a
//!   gradient it acknowledged asked for them (`Gradient::wants_weights`: a
//!   worker's round's last one) or, the weights having changed, once
//!   [`BROADCAST_EVERY`] has passed. A current message whose buffer's
//!   watchdog fired is encoded afresh (`Progress.weights_dead`).
//! - **The broadcaster** ([`broadcast`]) publishes the newest weights
//!   offered from its own thread, with `CongestionControl::Drop`: a
//!   subscriber that stops reading holds up only it, never the learner.
//! - **The judge** (`a3c::judging::Judge`) has its own thread and a copy of
//!   the weights, paced to [`JUDGE_SHARE`] of a core by its CPU clock; a
//!   judgement due meanwhile waits (several become one), the last one of a
//!   run is never put off. A better model is written at once.
//! - **Trust.** Weights carry the server's random incarnation and the
//!   workers' acknowledged sequence numbers (`proto::MAX_ACKS` of them);
//!   gradients of another incarnation, or staler than `train.max_staleness`,
//!   are dropped as stale, one that claims a version above the current one
//!   as malformed (`a3c::ServerState`).
//! - **Files** go through `runs::RunWriter`: a full disk holds them back,
//!   never training; checkpoints every `train.checkpoint_every_s` once
//!   every line they count is on disk; at the end a last checkpoint, the
//!   model when the cycle completed, and `summary.json`.

pub mod broadcast;
pub mod checkpoints;
pub mod cli;
mod declared;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use net::ZResultExt;
use proto::{keys, Control, Envelope};
use run_config::RunConfig;
use runs::writer::Disk;
use runs::{Final, RunDir, RunWriter, Summary};
use tokio::sync::watch;
use zenoh::bytes::ZBytes;
use zenoh::{Session, Wait};

use a3c::inbox::{Inbound, Inbox, Limits};
use a3c::judging;
use a3c::{GradOutcome, ServerState};

use crate::broadcast::Latest;
use crate::declared::{Counts, Current, Declared, Wire};

/// The share of a core the judge thread may keep busy. A third: with a
/// fifth the runs to a walking model took about a fifth longer in wall
/// time (the judgement that finds it waits longer for its turn), and a
/// third costs a few percent of env steps/s (docs/RESULTS.md, "The judge's
/// share of a core").
const JUDGE_SHARE: f64 = 1.0 / 3.0;

/// Changed weights that no worker asked for (`Gradient::wants_weights`)
/// are broadcast once this long has passed since the last broadcast (at
/// the compute loop's next turn, which comes at least every
/// [`BATCH_WAIT`]): fresh enough for a worker that starts its round
/// between other workers' rounds, for watchers, and for gradients whose
/// sender asked for nothing.
const BROADCAST_EVERY: Duration = Duration::from_millis(10);

/// The most queued messages one turn of the compute loop takes (one per
/// worker in turn).
const BATCH: usize = 256;
/// How long a turn waits for its first message: the loop's longest sleep.
const BATCH_WAIT: Duration = Duration::from_millis(20);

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
    let resume = checkpoints::resume(&dir, &cfg);
    let resumed_from = resume.as_ref().map(|c| (c.version, c.episodes));
    let kept = resume.as_ref().map_or(0, |c| c.episodes);
    trim_lines(&dir, kept, &mut shutdown).await?;
    let incarnation: u64 = rand::random();
    let core = ServerState::new(cfg.clone(), resume, incarnation)?;
    let files = RunWriter::open(dir, &cfg.train, core.at())?;
    let me = Envelope {
        run: cfg.run.name.clone(),
        sender: keys::server_sender(incarnation),
    };
    let inbox: Arc<Inbox<Wire>> = Arc::new(Inbox::new(Limits::for_gradients_of(
        proto::max_binary_len(core.weights().len()),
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
    let (latest, broadcaster) = spawn_broadcaster(keys.weights, counts.clone())?;
    let judge = spawn_judge(&core)?;
    let stop = Arc::new(AtomicBool::new(false));
    let mut compute = Compute {
        core,
        files,
        judge,
        last_steps: u64::MAX,
        inbox: inbox.clone(),
        me,
        current,
        shm,
        wire,
        scratch,
        plan,
        counts,
        shm_log: process::ShmFailureLog::default(),
        stop: stop.clone(),
        resumed_from,
        weights: latest.clone(),
        progress: keys.progress,
        control: keys.control,
        last_progress: Instant::now() - cfg.train.progress_every(),
        last_broadcast: Instant::now(),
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

/// The weights go out from their own thread, newest only: a subscriber
/// that stops reading holds up the broadcaster, never the learner; a
/// message whose shared-memory buffer died while it waited goes out as a
/// plain copy.
fn spawn_broadcaster(
    publisher: zenoh::pubsub::Publisher<'static>,
    counts: Arc<Counts>,
) -> Result<(Arc<Latest<ZBytes>>, std::thread::JoinHandle<()>)> {
    broadcast::spawn("param-server-broadcast", move |bytes: ZBytes| {
        let bytes = if net::shm::is_dead(&bytes) {
            counts.dead_weights.fetch_add(1, Ordering::Relaxed);
            net::shm::plain(&bytes)
        } else {
            bytes
        };
        publisher.put(bytes).wait().zerr()
    })
    .context("cannot start the broadcast thread")
}

/// The judge thread, at most [`JUDGE_SHARE`] of a core.
fn spawn_judge(core: &ServerState) -> Result<judging::Judge> {
    let cfg = core.config();
    judging::Judge::spawn(
        "param-server-judge",
        core.record().rule,
        agent::Policy::new(&cfg.agent, &cfg.walker, cfg.run.seed)?,
        cfg.walker.clone(),
        JUDGE_SHARE,
    )
    .context("cannot start the judge thread")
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
                    _ = tokio::time::sleep(disk.backoff()) => {}
                    _ = process::wait_true(shutdown) => anyhow::bail!("stopped while the disk refused writes: {e}"),
                }
            }
        }
    }
    disk.ok();
    Ok(())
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
    let w = core.weights();
    let header = proto::weights_header(me, &core.weights_meta(), w.len(), dtype);
    shm.wrap_parts(&[&header, proto::vector_bytes(w, dtype, scratch)])
}

/// The compute thread: the server's state, the run's files, and
/// everything it feeds and is fed by, served in named steps (as
/// mini-redis's `Handler`).
struct Compute {
    core: ServerState,
    files: RunWriter,
    judge: judging::Judge,
    /// The steps the last judgement walked (for the log).
    last_steps: u64,
    inbox: Arc<Inbox<Wire>>,
    me: Envelope,
    current: Arc<Current>,
    shm: net::ShmPool,
    /// How the weights write their numbers (the plan's).
    wire: proto::Dtype,
    /// bf16 roundings of the weights.
    scratch: Vec<u8>,
    plan: net::shm::Plan,
    counts: Arc<Counts>,
    shm_log: process::ShmFailureLog,
    stop: Arc<AtomicBool>,
    resumed_from: Option<(u64, u64)>,
    weights: Arc<Latest<ZBytes>>,
    progress: zenoh::pubsub::Publisher<'static>,
    control: zenoh::pubsub::Publisher<'static>,
    last_progress: Instant,
    last_broadcast: Instant,
}

impl Compute {
    /// The loop: take a batch, apply it, judge, broadcast, publish the
    /// progress, retry what the disk refused, checkpoint; returns whether
    /// the training cycle completed (false: stopped).
    fn run(&mut self) -> Result<bool> {
        // a fresh run may wait for its workers (`train.wait_for_workers`); a
        // resumed one starts at once
        let wait_for = if self.resumed_from.is_some() {
            0
        } else {
            self.core.config().train.wait_for_workers
        };
        let mut said_waiting = false;
        let completed = loop {
            if self.stop.load(Ordering::SeqCst) {
                break false;
            }
            self.open_when_ready(wait_for, &mut said_waiting);
            let mut finished = self.take_batch();
            // `train.apply = "sum"`: the round's gradients as one step
            self.core.flush();
            finished |= self.judge(finished)?;
            self.broadcast_if_due();
            if finished {
                break true;
            }
            self.progress_if_due()?;
            self.files.retry_if_due();
            let at = self.core.at();
            if self.files.checkpoint_due(at) {
                self.files
                    .checkpoint(at, || self.core.checkpoint().encode());
            }
        };
        self.finish(completed)?;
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

    /// Coalesces: applies up to [`BATCH`] queued messages, one per worker
    /// in turn; returns whether the cycle is finished (the episodes after
    /// the last one are not counted).
    fn take_batch(&mut self) -> bool {
        for m in self.inbox.pop_batch(BATCH, BATCH_WAIT) {
            match m {
                Inbound::Grad(w, wire) => {
                    let bytes = wire.private();
                    let parts: Vec<&[u8]> = bytes.slices().collect();
                    if let GradOutcome::Dropped(why) = self.core.on_gradient_parts(&w, &parts) {
                        tracing::debug!("dropped a gradient from `{w}`: {why}");
                    }
                }
                Inbound::Episode(w, wire) => {
                    if let Some(line) = self.core.on_episode(&w, &wire.private().to_bytes()) {
                        self.files.episode(&line);
                    }
                }
                Inbound::Member(id, up) => self.core.on_member(&id, up),
            }
        }
        self.core.finished()
    }

    /// Judging runs on its own thread, at most a third of a core whatever
    /// the rate of episode reports: a judgement due meanwhile waits
    /// (several become one), none is skipped; the last one is never put
    /// off, and the run ends only once it is recorded. Returns whether the
    /// cycle is finished (`stop_when_solved`).
    fn judge(&mut self, finished: bool) -> Result<bool> {
        let mut results = Vec::new();
        results.extend(if finished {
            self.judge.wait()?
        } else {
            self.judge.poll()?
        });
        let may_start = if finished {
            self.judge.idle()
        } else {
            self.judge.may_start(Instant::now())
        };
        if may_start {
            if let Some(at) = self.core.take_judgement() {
                self.judge.start(self.core.weights(), at)?;
                if finished {
                    results.extend(self.judge.wait()?);
                }
            }
        }
        let mut done = false;
        for r in results {
            self.record(r);
            done |= self.core.finished();
        }
        Ok(done)
    }

    /// Records one judgement: a better model goes to disk at once (so that
    /// a run that never ends still yields one), its line to `judged.jsonl`
    /// and the curves.
    fn record(&mut self, done: judging::Done) {
        let r = self.core.record_judgement(done.judgement, &done.weights);
        if r.better_model {
            self.files.model(self.core.model_bytes());
        }
        self.files.judged(&r.line);
        // every 100 episodes, and whenever it changes, at info
        let (episode, steps) = (r.line.episode, r.line.steps);
        if steps != self.last_steps || episode.is_multiple_of(100) {
            tracing::info!("episode {episode}: the deterministic policy walks {steps} steps");
        } else {
            tracing::debug!("episode {episode}: the deterministic policy walks {steps} steps");
        }
        self.last_steps = steps;
    }

    /// Broadcasts when a worker wants the weights (the last gradient of its
    /// round is in them), and otherwise at most every [`BROADCAST_EVERY`]:
    /// a gradient in the middle of a round is no worker's cue, and each
    /// broadcast goes to every worker.
    /// A `current` whose shared-memory buffer died (its watchdog fired:
    /// this process's confirmations stopped for a while, e.g. a starved
    /// thread) is encoded afresh at once: no peer can read the old one.
    fn broadcast_if_due(&mut self) {
        let dead = net::shm::is_dead(&self.current.message());
        if dead {
            let n = self.counts.dead_weights.fetch_add(1, Ordering::Relaxed) + 1;
            if n.is_power_of_two() {
                tracing::warn!(
                    "the weights' shared-memory buffer died (its watchdog fired: this process was starved of CPU); encoded afresh ({n} so far)"
                );
            }
        }
        let overdue = self.last_broadcast.elapsed() >= BROADCAST_EVERY;
        if !self.core.take_broadcast(dead, overdue) {
            return;
        }
        self.last_broadcast = Instant::now();
        let w = weights_message(
            &self.me,
            &self.core,
            &self.shm,
            self.wire,
            &mut self.scratch,
        );
        self.current.set(w.clone());
        if self.current.is_open() {
            self.weights.offer(w);
        }
    }

    /// The progress message, every `1 / progress_hz`.
    fn progress_if_due(&mut self) -> Result<()> {
        if self.last_progress.elapsed() < self.core.config().train.progress_every() {
            return Ok(());
        }
        self.last_progress = Instant::now();
        let p = self.progress(false);
        self.files.tick(&p);
        self.progress
            .put(proto::encode_json(&self.me, &p))
            .wait()
            .zerr()
    }

    /// The core's progress, with what only the zenoh adapter knows: what
    /// its inbox shed and its broadcaster did, the shared-memory plan and
    /// what went through it, and zenoh's failed reads in this process
    /// (said at warn, at a bounded rate).
    fn progress(&mut self, done: bool) -> proto::Progress {
        self.core.observe(self.inbox.shed(), self.weights.stats());
        let mut p = self.core.progress(done);
        p.shared_memory = self.plan.describe();
        p.shared_memory_cut = self.plan.shortfall().is_some();
        p.shm_gradients_planned = self.plan.gradients.is_some();
        p.shm_gradients = self.counts.shm_gradients.load(Ordering::Relaxed);
        p.weights_dead = self.counts.dead_weights.load(Ordering::Relaxed);
        p.shm_read_failures = self.shm_log.poll();
        p
    }

    /// The last files (the lines, a checkpoint, the model when the cycle
    /// completed, the summary), the stop to the workers when the cycle
    /// completed, and the last progress.
    fn finish(&mut self, completed: bool) -> Result<()> {
        self.weights.close();
        self.core.observe(self.inbox.shed(), self.weights.stats());
        let last = Final {
            checkpoint: Some((self.core.at().0, self.core.checkpoint().encode()?)),
            model: completed.then(|| self.core.model_bytes()).transpose()?,
            summary: self.core.summary(completed, self.resumed_from),
        };
        self.files
            .finish(&last)
            .context("cannot write the run's last files")?;
        if completed {
            self.control
                .put(proto::encode_json(&self.me, &Control::Stop))
                .wait()
                .zerr()?;
        }
        let last = self.progress(completed);
        self.files.tick(&last);
        // the last progress, a few times so that every watcher sees it
        let last = proto::encode_json(&self.me, &last);
        for _ in 0..3 {
            self.progress.put(last.clone()).wait().zerr()?;
            std::thread::sleep(Duration::from_millis(50));
        }
        Ok(())
    }
}
