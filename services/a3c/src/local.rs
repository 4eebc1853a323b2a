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
use runs::{JudgedLine, MetricLine, RunConfig, Summary};

use crate::worker::{LiveServers, Message, WorkerState};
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

/// Trains `cfg` in this process; `on` sees every event as it happens.
pub fn train_local(
    cfg: &RunConfig,
    mut on: impl FnMut(Event<'_>),
) -> Result<LocalOutcome, A3cError> {
    cfg.validate()?;
    let t = &cfg.train;
    if t.wait_for_workers > t.workers {
        return Err(A3cError::Config(runs::ConfigError {
            key: "train.wait_for_workers".into(),
            reason: format!(
                "is {} but an in-process run has {} workers (train.workers): it would never start",
                t.wait_for_workers, t.workers
            ),
        }));
    }
    let mut server = ServerState::new(cfg.clone(), None, LOCAL_INCARNATION)?;
    let me = Envelope {
        run: cfg.run.name.clone(),
        sender: proto::keys::server_sender(LOCAL_INCARNATION),
    };
    let ids: Vec<String> = (0..t.workers).map(proto::keys::worker_id).collect();
    for id in &ids {
        server.on_member(id, true);
    }
    let mut live = LiveServers::default();
    live.up(&proto::keys::incarnation_id(LOCAL_INCARNATION));
    let lag = t.max_policy_lag.max(1);
    let judge = Policy::new(&cfg.agent, &cfg.walker, cfg.run.seed)?;
    let mut judgements = Vec::new();
    std::thread::scope(|scope| -> Result<(), A3cError> {
        let mut to_workers = Vec::new();
        let mut from_workers = Vec::new();
        let first = server.encode_weights(&me);
        for id in &ids {
            let (wtx, wrx) = mpsc::channel::<Vec<u8>>();
            let (rtx, rrx) = mpsc::channel::<Result<Round, A3cError>>();
            let mut w = WorkerState::new(cfg, id)?;
            let live = live.clone();
            let who = id.clone();
            std::thread::Builder::new()
                .name(format!("local-{id}"))
                .spawn_scoped(scope, move || {
                    // the first weights, as a worker fetches them
                    let Ok(m) = wrx.recv() else { return };
                    w.load_fetched(&m, &live, Instant::now());
                    for round in 1u64.. {
                        if round > lag {
                            // the weights sent after its round `round − lag`
                            let Ok(m) = wrx.recv() else { return };
                            w.load(&m, &live, Instant::now());
                        }
                        let mut r = Round::default();
                        let sent = w.segment::<A3cError>(0, |m| {
                            match m {
                                Message::Episode(e) => r.episodes.push(e.to_vec()),
                                Message::Gradient(parts) => r.grads.push(parts.concat()),
                            }
                            Ok(())
                        });
                        let msg = match sent {
                            Ok(Some(_)) => Ok(r),
                            Ok(None) => {
                                Err(A3cError::Thread(format!("worker {who} holds no weights")))
                            }
                            Err(e) => Err(e),
                        };
                        let failed = msg.is_err();
                        if rtx.send(msg).is_err() || failed {
                            return;
                        }
                    }
                })
                .map_err(|e| A3cError::Thread(format!("cannot start a worker thread: {e}")))?;
            wtx.send(first.clone()).ok();
            to_workers.push(wtx);
            from_workers.push(rrx);
        }
        let progress_every = t.progress_every();
        let checkpoint_every = t.checkpoint_every();
        let (mut last_progress, mut last_ck) = (Instant::now(), Instant::now());
        let result = 'run: loop {
            for (i, id) in ids.iter().enumerate() {
                let round = match from_workers[i].recv() {
                    Ok(Ok(r)) => r,
                    Ok(Err(e)) => break 'run Err(e),
                    Err(_) => break 'run Err(A3cError::Thread(format!("worker {id} stopped"))),
                };
                let mut due = false;
                let mut finished = false;
                for e in &round.episodes {
                    if finished {
                        break;
                    }
                    if let Some(line) = server.on_episode(id, e) {
                        on(Event::Episode(&line));
                        due |= server.judge_due();
                        finished = server.finished();
                    }
                }
                for g in &round.grads {
                    if let crate::GradOutcome::Dropped(why) = server.on_gradient(id, g) {
                        tracing::debug!("dropped a gradient from `{id}`: {why}");
                    }
                }
                server.flush();
                if due {
                    let at = server.judged_at();
                    let j = server
                        .record
                        .judge(&judge, &cfg.walker, &server.learner.weights, at);
                    let j = match j {
                        Ok(j) => j,
                        Err(e) => break 'run Err(e.into()),
                    };
                    let line = JudgedLine {
                        episode: j.episode,
                        version: j.version,
                        steps: j.steps_walked,
                        env_steps: j.env_steps,
                        seconds: server.started.elapsed().as_secs_f64(),
                    };
                    on(Event::Judged(&line));
                    judgements.push(j);
                    finished |= server.finished();
                }
                if finished {
                    break 'run Ok(());
                }
                if last_progress.elapsed() >= progress_every {
                    last_progress = Instant::now();
                    on(Event::Progress(&server.progress(false)));
                }
                if last_ck.elapsed() >= checkpoint_every {
                    last_ck = Instant::now();
                    on(Event::Checkpoint(&server.checkpoint()));
                }
                server.dirty = false;
                if to_workers[i].send(server.encode_weights(&me)).is_err() {
                    break 'run Err(A3cError::Thread(format!("worker {id} stopped")));
                }
            }
        };
        // the workers stop at their next send or wait
        drop(to_workers);
        drop(from_workers);
        result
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
