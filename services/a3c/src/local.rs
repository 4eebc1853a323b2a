//! The in-process driver: `train.workers` [`WorkerState`]s, each on its own
//! thread, and one [`ServerState`], joined by channels that carry the very
//! messages the services send over zenoh (encoded by `proto`, in the run's
//! `net.wire` format).
//!
//! The server serves the workers in a fixed order: it waits for worker
//! `i`'s round, counts its episode reports, applies its gradients, judges
//! when a judgement is due, sends `i` the weights, then takes `i + 1`. So
//! a seed gives the same run twice, while every gradient is still computed
//! on weights that the other workers' updates have made stale, as in A3C.
//!
//! How `[train]` maps here (docs/MODEL.md has the table):
//! - `max_policy_lag = L`: a worker starts its round `r` on the weights the
//!   server sent right after applying its round `r − L` (its first `L`
//!   rounds on the initial weights): every worker runs at the bound that
//!   the service's workers reach when the weights are slow. `L = 1` is the
//!   service's lock step exactly.
//! - `sync_timeout_ms`: the weights a worker waits for are always sent, so
//!   the wait it bounds never times out; the key has no effect here.
//! - `wait_for_workers`: every worker starts at once; more than
//!   `train.workers` is refused, as a run that would never start.
//! - `apply = "sum"`: one optimizer step per worker's round (the service
//!   sums what one turn of its compute loop took in).
//! - judging: synchronous, after the round that made it due (the service
//!   judges on its own thread, paced, at most a third of a core).
//! - `checkpoint_every_s`, `keep_checkpoints`: [`Event::Checkpoint`] on
//!   that schedule; the caller writes them.
//! - `max_staleness`, `walkers_per_worker`, `walker_gradients`,
//!   `progress_hz`, `episodes`, the judge's keys: as in the service, by the
//!   same code.

use std::sync::mpsc;
use std::time::Instant;

use agent::checkpoint::Checkpoint;
use agent::{Judgement, Policy};
use proto::{Envelope, Progress};
use run_config::RunConfig;
use runs::{JudgedLine, MetricLine, Summary};

use crate::worker::{LiveServers, Message, PolicyLag, WorkerState};
use crate::{A3cError, ServerState};

/// The incarnation of an in-process server: fixed, so that its messages
/// are the same every run.
pub const LOCAL_INCARNATION: u64 = 0x0123_4567_89ab_cdef;

/// What the driver reports as it goes.
#[derive(Debug)]
pub enum Event<'a> {
    /// An episode was counted: the line the service writes to
    /// `metrics.jsonl`.
    Episode(&'a MetricLine),
    /// A judgement was recorded: the line of `judged.jsonl`.
    Judged(&'a JudgedLine),
    /// The progress message, every `1 / progress_hz` seconds and at the end
    /// (`done`).
    Progress(&'a Progress),
    /// A checkpoint is due (`checkpoint_every_s`).
    Checkpoint(&'a Checkpoint),
}

/// What an in-process run ends with.
#[derive(Debug)]
pub struct LocalOutcome {
    /// The server's state at the end: weights, record, counters.
    pub server: ServerState,
    /// Every judgement made, in order.
    pub judgements: Vec<Judgement>,
    /// The run's summary (`summary.json`).
    pub summary: Summary,
}

/// One round of a worker: its messages as it would send them.
#[derive(Debug, Default)]
struct Round {
    episodes: Vec<Vec<u8>>,
    grads: Vec<Vec<u8>>,
}

/// The channels to and from one worker thread: the weights it is sent,
/// the rounds it sends back.
struct Link {
    id: String,
    weights: mpsc::Sender<Vec<u8>>,
    rounds: mpsc::Receiver<Result<Round, A3cError>>,
}

impl Link {
    fn stopped(&self) -> A3cError {
        A3cError::Thread(format!("worker {} stopped", self.id))
    }
}

/// Trains `cfg` in this process; `on` sees every event as it happens.
pub fn train_local(
    cfg: &RunConfig,
    mut on: impl FnMut(Event<'_>),
) -> Result<LocalOutcome, A3cError> {
    check(cfg)?;
    let mut server = ServerState::new(cfg.clone(), None, LOCAL_INCARNATION)?;
    let me = Envelope {
        run: cfg.run.name.clone(),
        sender: proto::keys::server_sender(LOCAL_INCARNATION),
    };
    let ids: Vec<String> = (0..cfg.train.workers).map(proto::keys::worker_id).collect();
    for id in &ids {
        server.on_member(id, true);
    }
    let judge = Policy::new(&cfg.agent, &cfg.walker, cfg.run.seed)?;
    let mut judgements = Vec::new();
    std::thread::scope(|scope| -> Result<(), A3cError> {
        let first = server.encode_weights(&me);
        let mut links = Vec::with_capacity(ids.len());
        for id in &ids {
            links.push(spawn_worker(scope, cfg, id, &first)?);
        }
        let mut serving = Serving {
            server: &mut server,
            judge: &judge,
            me: &me,
            judgements: &mut judgements,
            last_progress: Instant::now(),
            last_checkpoint: Instant::now(),
        };
        // the workers stop at their next send or wait once `links` drops
        serving.serve(&links, &mut on)
    })?;
    on(Event::Progress(&server.progress(true)));
    let mut summary = server.summary(true, None);
    summary.in_process = true;
    Ok(LocalOutcome {
        server,
        judgements,
        summary,
    })
}

/// The config, validated, and a run that can start here.
fn check(cfg: &RunConfig) -> Result<(), A3cError> {
    cfg.validate()?;
    let t = &cfg.train;
    if t.wait_for_workers > t.workers {
        return Err(A3cError::Config(run_config::ConfigError {
            key: "train.wait_for_workers".into(),
            reason: format!(
                "is {} but an in-process run has {} workers (train.workers): it would never start",
                t.wait_for_workers, t.workers
            ),
        }));
    }
    Ok(())
}

/// Starts worker `id` on its own thread: it takes the first weights
/// (`first`, sent here), then sends each round and waits for the weights
/// the policy lag says it starts the next one on.
fn spawn_worker<'s>(
    scope: &'s std::thread::Scope<'s, '_>,
    cfg: &RunConfig,
    id: &str,
    first: &[u8],
) -> Result<Link, A3cError> {
    let (wtx, wrx) = mpsc::channel::<Vec<u8>>();
    let (rtx, rrx) = mpsc::channel::<Result<Round, A3cError>>();
    let w = WorkerState::new(cfg, id)?;
    let lag = PolicyLag::of(&cfg.train);
    std::thread::Builder::new()
        .name(format!("local-{id}"))
        .spawn_scoped(scope, move || work(w, lag, &wrx, &rtx))
        .map_err(|e| A3cError::Thread(format!("cannot start a worker thread: {e}")))?;
    wtx.send(first.to_vec()).ok();
    Ok(Link {
        id: id.to_string(),
        weights: wtx,
        rounds: rrx,
    })
}

/// A worker thread's life: until a channel closes or a round fails.
fn work(
    mut w: WorkerState,
    lag: PolicyLag,
    weights: &mpsc::Receiver<Vec<u8>>,
    rounds: &mpsc::Sender<Result<Round, A3cError>>,
) {
    let mut live = LiveServers::default();
    live.up(&proto::keys::incarnation_id(LOCAL_INCARNATION));
    // the first weights, as a worker fetches them
    let Ok(m) = weights.recv() else { return };
    w.load_fetched(&m, &live, Instant::now());
    for round in 1u64.. {
        if lag.waits_before(round) {
            // the weights sent after its round `round − lag`
            let Ok(m) = weights.recv() else { return };
            w.load(&m, &live, Instant::now());
        }
        let msg = one_round(&mut w);
        let failed = msg.is_err();
        if rounds.send(msg).is_err() || failed {
            return;
        }
    }
}

/// One round of `w`: its messages as it would send them.
fn one_round(w: &mut WorkerState) -> Result<Round, A3cError> {
    let mut r = Round::default();
    let sent = w.segment::<A3cError>(0, |m| {
        match m {
            Message::Episode(e) => r.episodes.push(e.to_vec()),
            Message::Gradient(parts) => r.grads.push(parts.concat()),
        }
        Ok(())
    })?;
    match sent {
        Some(_) => Ok(r),
        None => Err(A3cError::Thread(format!(
            "worker {} holds no weights",
            w.id()
        ))),
    }
}

/// The server's side of an in-process run, turn by turn.
struct Serving<'a> {
    server: &'a mut ServerState,
    judge: &'a Policy,
    me: &'a Envelope,
    judgements: &'a mut Vec<Judgement>,
    last_progress: Instant,
    last_checkpoint: Instant,
}

impl Serving<'_> {
    /// Serves the workers in turn until the cycle is finished.
    fn serve(&mut self, links: &[Link], on: &mut impl FnMut(Event<'_>)) -> Result<(), A3cError> {
        loop {
            for link in links {
                let round = link.rounds.recv().map_err(|_| link.stopped())??;
                if self.turn(&link.id, &round, on)? {
                    return Ok(());
                }
                let weights = self.server.encode_weights(self.me);
                link.weights.send(weights).map_err(|_| link.stopped())?;
            }
        }
    }

    /// Worker `id`'s round: its episodes counted, its gradients applied,
    /// a judgement if one is due, the progress and the checkpoint on their
    /// schedules; returns whether the cycle is finished.
    fn turn(
        &mut self,
        id: &str,
        round: &Round,
        on: &mut impl FnMut(Event<'_>),
    ) -> Result<bool, A3cError> {
        let s = &mut *self.server;
        for e in &round.episodes {
            if let Some(line) = s.on_episode(id, e) {
                on(Event::Episode(&line));
            }
        }
        for g in &round.grads {
            if let crate::GradOutcome::Dropped(why) = s.on_gradient(id, g) {
                tracing::debug!("dropped a gradient from `{id}`: {why}");
            }
        }
        s.flush();
        if let Some(r) = s.judge_wanted_now(self.judge)? {
            on(Event::Judged(&r.line));
            self.judgements.push(r.judgement);
        }
        if s.finished() {
            return Ok(true);
        }
        let t = &s.config().train;
        if self.last_progress.elapsed() >= t.progress_every() {
            self.last_progress = Instant::now();
            on(Event::Progress(&s.progress(false)));
        }
        if self.last_checkpoint.elapsed() >= s.config().train.checkpoint_every() {
            self.last_checkpoint = Instant::now();
            on(Event::Checkpoint(&s.checkpoint()));
        }
        // every turn ends with the weights sent
        s.take_broadcast(true, true);
        Ok(false)
    }
}
