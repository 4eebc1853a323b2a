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
pub mod core;
pub mod inbox;
pub mod judging;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use net::ZResultExt;
use proto::{keys, Control, Envelope, Weights};
use runs::{JudgedLine, RunConfig, RunDir, Summary};
use tokio::sync::watch;
use zenoh::bytes::ZBytes;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::broadcast::Latest;
use crate::core::{GradOutcome, ServerState};
use crate::inbox::{Inbound, Inbox, Limits};

/// The share of a core the judge thread may keep busy. A third: with a
/// fifth the runs to a walking model took about a fifth longer in wall
/// time (the judgement that finds it waits longer for its turn), and a
/// third costs a few percent of env steps/s (docs/RESULTS.md, session 10).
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
}

/// Runs the parameter server until the training cycle completes or
/// `shutdown` turns true (then it writes a last checkpoint).
pub async fn run(
    session: Session,
    opts: ServerOptions,
    mut shutdown: watch::Receiver<bool>,
) -> Result<Summary> {
    let cfg = opts.config.clone();
    let run = cfg.run.name.clone();
    let dir = RunDir::new(&opts.run_dir);
    // one server per run directory (an OS lock, gone with the process)
    let _lock = dir.lock()?;
    // and one per run on the network this session reaches
    let others = session
        .liveliness()
        .get(keys::alive_all(&run, "server"))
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
    for p in dir.remove_stale_tmp() {
        tracing::info!("removed {}, left by an interrupted write", p.display());
    }
    let ck_dir = dir.checkpoints();
    let (resume, skipped) = checkpoints::load_newest(&ck_dir);
    for (p, why) in &skipped {
        tracing::warn!("skipping corrupt checkpoint {}: {why}", p.display());
    }
    let resumed_from = resume.as_ref().map(|(_, c)| (c.version, c.episodes));
    if let Some((p, c)) = &resume {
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
    }
    // episode numbers never repeat: lines past the checkpoint (or every
    // line, when there is none: a crash before the first one) belong to
    // weights that are gone
    let kept = resume.as_ref().map_or(0, |(_, c)| c.episodes);
    // a full disk is waited out here (never a crash loop under a restart
    // policy), logged once a minute
    let mut disk = Disk::default();
    loop {
        match dir.trim_metrics(kept).and_then(|()| dir.trim_judged(kept)) {
            Ok(()) => break,
            Err(e) => {
                disk.failed("the run's lines", &e);
                tokio::select! {
                    _ = tokio::time::sleep(disk.backoff) => {}
                    _ = process::wait_true(&mut shutdown) => anyhow::bail!("stopped while the disk refused writes: {e}"),
                }
            }
        }
    }
    disk.ok();
    let incarnation: u64 = rand::random();
    let mut core = ServerState::new(cfg.clone(), resume.map(|(_, c)| c), incarnation)?;
    let me = Envelope {
        run: run.clone(),
        sender: keys::server_sender(incarnation),
    };

    let n_weights = core.learner.weights.len();
    let inbox: Arc<Inbox<Wire>> = Arc::new(Inbox::new(Limits::for_gradients_of(
        proto::max_binary_len(n_weights),
        cfg.train.gradients_in_flight(),
    )));
    // weights are written once into shared memory when same-host peers can
    // map it (one copy for every subscriber; zenoh's implicit optimization
    // would copy per subscriber), else they are a plain buffer
    let first = encode_weights(&me, &core);
    let shm = net::ShmPool::new(&cfg.net, first.len(), 8, "the weights");
    // the encoded weights, shared by the publisher and the queryable
    // (ZBytes clones share the buffer)
    let current = Arc::new(Current::new(shm.wrap(&first)));

    // zenoh's callbacks only check the id and the size, copy, and queue:
    // nothing is parsed on zenoh's threads
    let on_message = |episode: bool| {
        let inbox = inbox.clone();
        move |s: zenoh::sample::Sample| {
            let id = keys::last(s.key_expr().as_str());
            if !inbox.admits(episode, s.payload().len()) {
                inbox.shed_oversized();
                return;
            }
            // zenoh's buffer itself (in shared memory when the sender is
            // on this host): read in place by the learner, never copied here
            let bytes = Wire(s.payload().clone());
            inbox.push(if episode {
                Inbound::Episode(id.to_string(), bytes)
            } else {
                Inbound::Grad(id.to_string(), bytes)
            });
        }
    };
    let _grad_sub = session
        .declare_subscriber(keys::grad_all(&run))
        .callback(on_message(false))
        .await
        .zerr()?;
    let _ep_sub = session
        .declare_subscriber(keys::episode_all(&run))
        .callback(on_message(true))
        .await
        .zerr()?;
    let inbox_m = inbox.clone();
    let _alive_sub = session
        .liveliness()
        .declare_subscriber(keys::alive_all(&run, "worker"))
        .history(true)
        .callback(move |s| {
            let id = keys::last(s.key_expr().as_str()).to_string();
            inbox_m.push(Inbound::Member(id, s.kind() == SampleKind::Put));
        })
        .await
        .zerr()?;
    let cur_q = current.clone();
    let replies = tokio::runtime::Handle::current();
    let wkey = keys::weights(&run);
    let wkey_q = wkey.clone();
    let _queryable = session
        .declare_queryable(&wkey)
        .callback(move |q| {
            // before the run starts (`train.wait_for_workers`) the query is
            // dropped unanswered: the querier learns at once that there are
            // no weights yet
            if let Some(bytes) = cur_q.get() {
                // replied from a task: a querier that stopped reading must
                // not hold up a zenoh thread
                let key = wkey_q.clone();
                replies.spawn(async move {
                    let _ = q.reply(&key, bytes).await;
                });
            }
        })
        .await
        .zerr()?;
    // Drop, not Block: a subscriber that stopped reading (a worker killed
    // behind a QUIC link, which no reset announces) must not hold a zenoh
    // queue lock while zenoh closes its transport (eclipse-zenoh/zenoh#1876,
    // #2709: with Block every new session then stalls); a worker that misses
    // a broadcast fetches the weights by query after its sync timeout
    let weights_pub = session
        .declare_publisher(wkey)
        .congestion_control(CongestionControl::Drop)
        .await
        .zerr()?;
    let progress_pub = session
        .declare_publisher(keys::progress(&run))
        .await
        .zerr()?;
    let control_pub = session
        .declare_publisher(keys::control(&run))
        .congestion_control(CongestionControl::Block)
        .await
        .zerr()?;
    let _token = session
        .liveliness()
        .declare_token(keys::alive(
            &run,
            "server",
            &keys::incarnation_id(incarnation),
        ))
        .await
        .zerr()?;

    // the weights go out from their own thread, newest only: a subscriber
    // that stops reading holds up the broadcaster, never the learner
    let (latest, broadcaster) = broadcast::spawn("param-server-broadcast", move |bytes: ZBytes| {
        weights_pub.put(bytes).wait().zerr()
    })
    .context("cannot start the broadcast thread")?;
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let inbox_c = inbox.clone();
    let latest_c = latest.clone();
    let (done_tx, done_rx) = tokio::sync::oneshot::channel();
    let thread = std::thread::Builder::new()
        .name("param-server-compute".into())
        .spawn(move || {
            let r = compute_loop(
                &mut core,
                &inbox_c,
                &dir,
                &me,
                &current,
                &shm,
                &stop2,
                resumed_from,
                &latest_c,
                |bytes| progress_pub.put(bytes).wait().zerr(),
                |bytes| control_pub.put(bytes).wait().zerr(),
            );
            let _ = done_tx.send(r.map(|completed| summary(&core, completed, resumed_from)));
        })
        .context("cannot start the compute thread")?;
    let mut done_rx = done_rx;
    let result = tokio::select! {
        r = &mut done_rx => r,
        _ = process::wait_true(&mut shutdown) => {
            stop.store(true, Ordering::SeqCst);
            (&mut done_rx).await
        }
    };
    let _ = tokio::task::spawn_blocking(move || thread.join()).await;
    inbox.close();
    latest.close();
    let _ = tokio::task::spawn_blocking(move || broadcaster.join()).await;
    result.map_err(|_| anyhow::anyhow!("the compute thread died"))?
}

/// The current weights message, shared by the broadcaster's source (the
/// compute loop) and the queryable (`ZBytes` clones share the buffer);
/// withheld until the run starts (`train.wait_for_workers`).
#[derive(Debug)]
pub struct Current {
    bytes: Mutex<ZBytes>,
    open: AtomicBool,
}

impl Current {
    fn new(bytes: ZBytes) -> Self {
        Self {
            bytes: Mutex::new(bytes),
            open: AtomicBool::new(false),
        }
    }

    /// The message, once the run has started.
    fn get(&self) -> Option<ZBytes> {
        if !self.is_open() {
            return None;
        }
        Some(self.bytes.lock().unwrap_or_else(|p| p.into_inner()).clone())
    }

    fn set(&self, bytes: ZBytes) {
        *self.bytes.lock().unwrap_or_else(|p| p.into_inner()) = bytes;
    }

    fn open(&self) {
        self.open.store(true, Ordering::SeqCst);
    }

    fn is_open(&self) -> bool {
        self.open.load(Ordering::SeqCst)
    }
}

/// A payload as zenoh delivered it (one contiguous buffer, or fragments
/// that `to_bytes` joins), held by the inbox until the learner reads it.
#[derive(Debug, Clone)]
pub struct Wire(pub ZBytes);

impl inbox::Payload for Wire {
    fn len(&self) -> usize {
        self.0.len()
    }
}

fn summary(core: &ServerState, completed: bool, resumed_from: Option<(u64, u64)>) -> Summary {
    Summary {
        run: core.cfg.run.name.clone(),
        in_process: false,
        episodes: core.episodes,
        version: core.learner.version,
        steps: core.steps(),
        solved_at: core.record.solved_at,
        first_at_target: core.record.first_at_target,
        model_judged_steps: core.record.model_judged_steps(),
        completed,
        resumed_from,
        rejected: core.rejections(),
        worker_dropped: core.worker_dropped.clone(),
        wall_s: core.started.elapsed().as_secs_f64(),
    }
}

/// The current weights message, as bytes.
fn encode_weights(me: &Envelope, core: &ServerState) -> Vec<u8> {
    proto::encode_weights_from(
        me,
        &weights_meta(core),
        &core.learner.weights,
        core.cfg.net.dtype(),
    )
}

/// The current weights message's header (its vector is the learner's
/// weights).
fn weights_meta(core: &ServerState) -> Weights {
    Weights {
        version: core.learner.version,
        incarnation: core.incarnation,
        episodes: core.episodes,
        acks: core.acks.clone(),
        weights: Vec::new(),
    }
}

/// The current weights message written once, straight into `shm` (or a
/// plain buffer): the header, then the vector's bytes (`net.wire`; bf16
/// roundings go through `scratch`, kept by the caller).
fn weights_message(
    me: &Envelope,
    core: &ServerState,
    shm: &net::ShmPool,
    scratch: &mut Vec<u8>,
) -> ZBytes {
    let w = &core.learner.weights;
    let dtype = core.cfg.net.dtype();
    let header = proto::weights_header(me, &weights_meta(core), w.len(), dtype);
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

#[allow(clippy::too_many_arguments)]
fn compute_loop(
    core: &mut ServerState,
    inbox: &Inbox<Wire>,
    dir: &RunDir,
    me: &Envelope,
    current: &Current,
    shm: &net::ShmPool,
    stop: &AtomicBool,
    resumed_from: Option<(u64, u64)>,
    weights: &Latest<ZBytes>,
    publish_progress: impl Fn(Vec<u8>) -> Result<()>,
    publish_control: impl Fn(Vec<u8>) -> Result<()>,
) -> Result<bool> {
    let t = core.cfg.train.clone();
    // one line per counted episode, one per judgement
    let (mut metrics, mut judged) = dir.appenders()?;
    // the TensorBoard curves: a view of those lines and of the progress;
    // a disk that refuses them costs the curves, not the run
    let mut curves = match runs::tensorboard::Curves::create(dir.path()) {
        Ok(c) => Some(c),
        Err(e) => {
            tracing::warn!("no TensorBoard curves for this run: {e}");
            None
        }
    };
    let started = Instant::now();
    let ck_dir = dir.checkpoints();
    let progress_every = t.progress_every();
    let ck_every = t.checkpoint_every();
    let mut last_progress = Instant::now() - progress_every;
    let mut last_ck = Instant::now();
    let mut ck_version = core.learner.version;
    let mut ck_episodes = core.episodes;
    let mut last_judged = u64::MAX;
    let mut judge_pending = false;
    let mut judge = judging::Judge::spawn(
        "param-server-judge",
        core.record.rule,
        agent::Policy::new(&core.cfg.agent, &core.cfg.walker, core.cfg.run.seed)?,
        core.cfg.walker.clone(),
        JUDGE_SHARE,
    )
    .context("cannot start the judge thread")?;
    let mut disk = Disk::default();
    let mut model_pending = false;
    // a fresh run may wait for its workers (`train.wait_for_workers`); a
    // resumed one starts at once
    let wait_for = if resumed_from.is_some() {
        0
    } else {
        t.wait_for_workers
    };
    let mut said_waiting = false;
    let mut wire_scratch = Vec::new();
    let mut last_broadcast = Instant::now();
    core.dirty = false;
    let completed = loop {
        if stop.load(Ordering::SeqCst) {
            break false;
        }
        if !current.is_open() {
            if core.workers_alive() >= wait_for {
                // publish the starting weights, for workers already waiting
                // (`run` encoded them into `current` for the queryable)
                current.open();
                if let Some(w) = current.get() {
                    weights.offer(w);
                }
                if said_waiting {
                    tracing::info!("{wait_for} workers alive: training starts");
                }
            } else if !said_waiting {
                said_waiting = true;
                tracing::info!(
                    "waiting for {wait_for} workers (train.wait_for_workers) before the first weights; {} alive",
                    core.workers_alive()
                );
            }
        }
        // coalesce: apply up to 256 queued messages, one per worker in
        // turn, then broadcast once
        let batch = inbox.pop_batch(256, Duration::from_millis(20));
        let mut finished = false;
        for m in batch {
            match m {
                Inbound::Grad(w, bytes) => {
                    let parts: Vec<&[u8]> = bytes.0.slices().collect();
                    if let GradOutcome::Dropped(why) = core.on_gradient_parts(&w, &parts) {
                        tracing::debug!("dropped a gradient from `{w}`: {why}");
                    }
                }
                Inbound::Episode(w, bytes) => {
                    if finished {
                        continue;
                    }
                    if let Some(line) = core.on_episode(&w, &bytes.0.to_bytes()) {
                        // kept in memory while the disk refuses it
                        if let Err(e) = metrics.push(&line) {
                            disk.failed("metrics.jsonl", &e);
                        }
                        if let Some(Err(e)) = curves.as_mut().map(|c| c.episode(&line)) {
                            disk.failed("the TensorBoard event file", &e);
                        }
                        judge_pending |= core.judge_due();
                        if core.finished() {
                            finished = true;
                        }
                    }
                }
                Inbound::Member(id, up) => core.on_member(&id, up),
            }
        }
        // `train.apply = "sum"`: the round's gradients as one step
        core.flush();
        // judging runs on its own thread, at most a third of a core
        // whatever the rate of episode reports: a judgement due meanwhile
        // waits (several become one), none is skipped; the last one is
        // never put off, and the run ends only once it is recorded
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
        if judge_pending && may_start {
            judge_pending = false;
            judge.start(&core.learner.weights, core.learner.version, core.episodes)?;
            if finished {
                results.extend(judge.wait()?);
            }
        }
        for done in results {
            let j = &done.judgement;
            let steps = j.steps_walked;
            let best_before = core.record.model_judged_steps();
            core.record.note(j, &done.weights);
            if core.record.model_judged_steps() > best_before {
                // a better model: on disk at once, so that a run that never
                // ends still yields one
                model_pending = match write_model(dir, core) {
                    Ok(()) => false,
                    Err(e) => {
                        disk.failed("model.safetensors", &e);
                        true
                    }
                };
            }
            let line = JudgedLine {
                episode: j.episode,
                version: j.version,
                steps,
                seconds: started.elapsed().as_secs_f64(),
            };
            if let Err(e) = judged.push(&line) {
                disk.failed("judged.jsonl", &e);
            }
            if let Some(Err(e)) = curves.as_mut().map(|c| c.judged(&line)) {
                disk.failed("the TensorBoard event file", &e);
            }
            // every 100 episodes, and whenever it changes, at info
            if steps != last_judged || j.episode.is_multiple_of(100) {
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
            last_judged = steps;
            if core.finished() {
                finished = true;
            }
        }
        // broadcast when a worker wants the weights (the last gradient of
        // its round is in them), and otherwise at most every
        // BROADCAST_EVERY: a gradient in the middle of a round is no
        // worker's cue, and each broadcast goes to every worker
        if core.dirty && (core.wanted || last_broadcast.elapsed() >= BROADCAST_EVERY) {
            last_broadcast = Instant::now();
            core.wanted = false;
            let w = weights_message(me, core, shm, &mut wire_scratch);
            current.set(w.clone());
            if current.is_open() {
                weights.offer(w);
            }
            core.dirty = false;
        }
        if finished {
            break true;
        }
        if last_progress.elapsed() >= progress_every {
            last_progress = Instant::now();
            core.shed = inbox.shed();
            core.broadcast = weights.stats();
            let p = core.progress(false);
            if let Some(Err(e)) = curves.as_mut().map(|c| c.tick(p.episodes, &(&p).into())) {
                disk.failed("the TensorBoard event file", &e);
            }
            publish_progress(proto::encode_json(me, &p))?;
        }
        if disk.troubled() && disk.due() {
            let r = metrics
                .retry()
                .and_then(|()| judged.retry())
                .map_err(anyhow::Error::from)
                .and_then(|()| {
                    if model_pending {
                        write_model(dir, core)
                    } else {
                        Ok(())
                    }
                });
            match r {
                Ok(()) => {
                    model_pending = false;
                    disk.ok();
                }
                Err(e) => disk.failed("the run directory", &e),
            }
        }
        // a checkpoint only once every episode it counts is on disk
        // (fsynced), so that a resume never leaves a gap in the numbering
        if last_ck.elapsed() >= ck_every
            && (core.learner.version != ck_version || core.episodes != ck_episodes)
            && metrics.pending() == 0
        {
            last_ck = Instant::now();
            let r = metrics
                .sync()
                .and_then(|()| judged.sync())
                .map_err(anyhow::Error::from)
                .and_then(|()| {
                    checkpoints::save(&ck_dir, &core.checkpoint(), t.keep_checkpoints).map(|_| ())
                });
            match r {
                Ok(()) => {
                    ck_version = core.learner.version;
                    ck_episodes = core.episodes;
                }
                Err(e) => disk.failed("a checkpoint", &e),
            }
        }
    };
    weights.close();
    core.shed = inbox.shed();
    core.broadcast = weights.stats();
    // the last writes: a few tries before giving up with the error
    let mut tries = 0;
    loop {
        let r = metrics
            .retry()
            .and_then(|()| judged.retry())
            .and_then(|()| metrics.sync())
            .and_then(|()| judged.sync())
            .map_err(anyhow::Error::from)
            .and_then(|()| {
                checkpoints::save(&ck_dir, &core.checkpoint(), t.keep_checkpoints).map(|_| ())
            })
            .and_then(|()| {
                if completed || model_pending {
                    write_model(dir, core)
                } else {
                    Ok(())
                }
            })
            .and_then(|()| Ok(dir.write_summary(&summary(core, completed, resumed_from))?));
        match r {
            Ok(()) => break,
            Err(e) if tries < 5 => {
                tries += 1;
                disk.failed("the run's last files", &e);
                std::thread::sleep(Duration::from_secs(1));
            }
            Err(e) => return Err(e.context("cannot write the run's last files")),
        }
    }
    if completed {
        publish_control(proto::encode_json(me, &Control::Stop))?;
    }
    let last = core.progress(completed);
    if let Some(Err(e)) = curves
        .as_mut()
        .map(|c| c.tick(last.episodes, &(&last).into()))
    {
        tracing::warn!("the last TensorBoard tick was not written: {e}");
    }
    // the last progress, a few times so that every watcher sees it
    let last = proto::encode_json(me, &last);
    for _ in 0..3 {
        publish_progress(last.clone())?;
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(completed)
}
