//! An A3C worker: fetches the weights, runs segments of the eq. (5) length
//! on its own walker, publishes gradients and episode reports, takes new
//! weights as they arrive without blocking its walker, pauses while no
//! server is alive (and refetches when one is back), stops when told.

pub mod cli;

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use agent::rollout::Rollout;
use agent::{Policy, RunConfig};
use anyhow::{Context, Result};
use proto::{keys, Control, Envelope, EpisodeReport, Gradient};
use serde::{Deserialize, Serialize};
use tokio::sync::watch;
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
}

/// What a worker did.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WorkerSummary {
    /// Gradients published.
    pub gradients: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Weight messages loaded.
    pub weight_updates: u64,
    /// Weight messages refused.
    pub weights_rejected: u64,
    /// Whether the server told it to stop.
    pub told_to_stop: bool,
}

fn zerr(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

fn seed_of(run_seed: u64, id: &str) -> u64 {
    // FNV-1a of the id, mixed with the run seed
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in id.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h ^ run_seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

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
    let latest: Arc<Slot> = Arc::new(Slot::default());
    let stop = Arc::new(AtomicBool::new(false));
    let told = Arc::new(AtomicBool::new(false));
    let shared = Arc::new(Shared::default());

    let l2 = latest.clone();
    let (bad1, run1) = (shared.clone(), run.clone());
    let _wsub = session
        .declare_subscriber(keys::weights(&run))
        .callback(move |s| {
            let bytes = s.payload().to_bytes();
            // a message that is not even a weights frame of this run is
            // counted here and never reaches the slot (where a newer message
            // could replace it unseen)
            match proto::check_weights_frame(&bytes, &run1, None) {
                Ok(()) => l2.put(bytes.into_owned()),
                Err(e) => {
                    let n = bad1.bad_weights.fetch_add(1, Ordering::SeqCst) + 1;
                    if n.is_power_of_two() {
                        tracing::warn!("refused a weights message ({n} so far): {e}");
                    }
                }
            }
        })
        .await
        .map_err(zerr)?;
    let (stop2, told2, run2) = (stop.clone(), told.clone(), run.clone());
    let bad2 = shared.clone();
    let _csub = session
        .declare_subscriber(keys::control(&run))
        .callback(
            move |s| match proto::decode_json::<Control>(&s.payload().to_bytes(), &run2) {
                Ok((_, Control::Stop)) => {
                    told2.store(true, Ordering::SeqCst);
                    stop2.store(true, Ordering::SeqCst);
                }
                Err(e) => {
                    let n = bad2.bad_control.fetch_add(1, Ordering::SeqCst) + 1;
                    if n.is_power_of_two() {
                        tracing::warn!("refused a control message ({n} so far): {e}");
                    }
                }
            },
        )
        .await
        .map_err(zerr)?;
    let sv = shared.clone();
    let _ssub = session
        .liveliness()
        .declare_subscriber(keys::alive_all(&run, "server"))
        .history(true)
        .callback(move |s| {
            if s.kind() == SampleKind::Put {
                let n = sv.servers.fetch_add(1, Ordering::SeqCst) + 1;
                tracing::info!(
                    "server {} alive ({n} known)",
                    keys::last(s.key_expr().as_str())
                );
            } else {
                let _ = sv
                    .servers
                    .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| {
                        Some(n.saturating_sub(1))
                    });
                tracing::info!("server {} gone", keys::last(s.key_expr().as_str()));
            }
        })
        .await
        .map_err(zerr)?;
    let _token = session
        .liveliness()
        .declare_token(keys::alive(&run, "worker", &opts.id))
        .await
        .map_err(zerr)?;
    let grad_pub = session
        .declare_publisher(keys::grad(&run, &opts.id))
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(zerr)?;
    let ep_pub = session
        .declare_publisher(keys::episode(&run, &opts.id))
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(zerr)?;

    let stop3 = stop.clone();
    let s2 = session.clone();
    let (done_tx, done_rx) = tokio::sync::oneshot::channel();
    let thread = std::thread::Builder::new()
        .name(format!("worker-{}", opts.id))
        .spawn(move || {
            let r = compute_loop(&s2, &opts, &latest, &stop3, &shared, &grad_pub, &ep_pub);
            let _ = done_tx.send(r);
        })
        .context("cannot start the compute thread")?;
    let mut done_rx = done_rx;
    let result = tokio::select! {
        r = &mut done_rx => r,
        _ = param_server::wait_true(&mut shutdown) => {
            stop.store(true, Ordering::SeqCst);
            (&mut done_rx).await
        }
    };
    let _ = tokio::task::spawn_blocking(move || thread.join()).await;
    let mut s = result.map_err(|_| anyhow::anyhow!("the compute thread died"))??;
    s.told_to_stop = told.load(Ordering::SeqCst);
    Ok(s)
}

/// What the zenoh callbacks tell the walker thread.
#[derive(Debug, Default)]
struct Shared {
    /// Parameter servers alive (liveliness).
    servers: AtomicU32,
    /// Control messages refused.
    bad_control: AtomicU64,
    /// Weights messages refused by the frame check.
    bad_weights: AtomicU64,
}

/// The newest weights message, handed from the subscriber to the walker.
#[derive(Debug, Default)]
struct Slot {
    bytes: Mutex<Option<Vec<u8>>>,
    arrived: Condvar,
}

impl Slot {
    fn put(&self, b: Vec<u8>) {
        if let Ok(mut g) = self.bytes.lock() {
            *g = Some(b);
            self.arrived.notify_all();
        }
    }

    fn take(&self) -> Option<Vec<u8>> {
        self.bytes.lock().ok().and_then(|mut g| g.take())
    }

    /// Waits up to `d` for a message, and takes it.
    fn wait_take(&self, d: Duration) -> Option<Vec<u8>> {
        let g = self.bytes.lock().ok()?;
        let (mut g, _) = self
            .arrived
            .wait_timeout_while(g, d, |b| b.is_none())
            .ok()?;
        g.take()
    }
}

struct Held {
    version: u64,
    incarnation: u64,
    ack: u64,
}

fn load(
    policy: &Policy,
    bytes: &[u8],
    run: &str,
    held: &mut Option<Held>,
    summary: &mut WorkerSummary,
    me: &str,
) -> bool {
    let n = policy.net.len();
    match proto::decode_weights(bytes, run, Some(n)) {
        Ok((_, w)) => {
            let newer = match held {
                Some(h) => w.incarnation != h.incarnation || w.version > h.version,
                None => true,
            };
            if newer && policy.net.set_weights(&w.weights).is_ok() {
                *held = Some(Held {
                    version: w.version,
                    incarnation: w.incarnation,
                    ack: w.acks.get(me).copied().unwrap_or(0),
                });
                summary.weight_updates += 1;
                return true;
            }
            false
        }
        Err(e) => {
            summary.weights_rejected += 1;
            tracing::warn!("refused a weights message: {e}");
            false
        }
    }
}

fn compute_loop(
    session: &Session,
    opts: &WorkerOptions,
    latest: &Slot,
    stop: &AtomicBool,
    shared: &Shared,
    grad_pub: &zenoh::pubsub::Publisher<'_>,
    ep_pub: &zenoh::pubsub::Publisher<'_>,
) -> Result<WorkerSummary> {
    let cfg = &opts.config;
    let run = &cfg.run.name;
    let me = Envelope {
        run: run.clone(),
        sender: opts.id.clone(),
    };
    let policy = Policy::new(&cfg.agent, &cfg.walker, cfg.run.seed)?;
    let mut rollout = Rollout::new(&cfg.agent, &cfg.walker, seed_of(cfg.run.seed, &opts.id))?;
    let mut held: Option<Held> = None;
    let mut summary = WorkerSummary::default();
    let mut was_alive = false;
    let mut seq = 0u64;
    let sync = Duration::from_millis(cfg.train.sync_timeout_ms);
    while !stop.load(Ordering::SeqCst) {
        let alive = shared.servers.load(Ordering::SeqCst) > 0;
        if !alive {
            if was_alive {
                tracing::warn!("no parameter server alive: pausing");
            }
            was_alive = false;
            std::thread::sleep(Duration::from_millis(50));
            continue;
        }
        if !was_alive {
            // (re)joined: fetch the current weights at once
            was_alive = true;
            held = None;
            if let Ok(replies) = session
                .get(keys::weights(run))
                .timeout(Duration::from_secs(2))
                .wait()
            {
                while let Ok(reply) = replies.recv() {
                    if let Ok(sample) = reply.result() {
                        load(
                            &policy,
                            &sample.payload().to_bytes(),
                            run,
                            &mut held,
                            &mut summary,
                            &opts.id,
                        );
                    }
                }
            }
        }
        if let Some(bytes) = latest.take() {
            load(&policy, &bytes, run, &mut held, &mut summary, &opts.id);
        }
        let Some(h) = &held else {
            std::thread::sleep(Duration::from_millis(20));
            was_alive = false;
            continue;
        };
        let (base_version, incarnation) = (h.version, h.incarnation);
        let seg = rollout.segment(&policy)?;
        seq += 1;
        let g = Gradient {
            base_version,
            incarnation,
            seq,
            steps: seg.steps as u32,
            period: seg.period as u32,
            episode_reward: rollout.episode_reward(),
            grad: seg.grad,
        };
        grad_pub
            .put(proto::encode_gradient(&me, &g))
            .wait()
            .map_err(zerr)?;
        summary.gradients += 1;
        if summary.gradients.is_multiple_of(500) {
            tracing::info!(
                "{} gradients sent, {} episodes, weights version {base_version}",
                summary.gradients,
                summary.episodes
            );
        }
        if let Some(ep) = seg.episode {
            let rep = EpisodeReport {
                index: ep.index,
                reward: ep.reward,
                steps: ep.steps,
                end: ep.end,
                mean_step_time: ep.mean_step_time,
                distance: ep.distance,
                version: base_version,
                period: seg.period as u32,
                dropped: summary.weights_rejected
                    + shared.bad_weights.load(Ordering::SeqCst)
                    + shared.bad_control.load(Ordering::SeqCst),
            };
            ep_pub
                .put(proto::encode_json(&me, &rep))
                .wait()
                .map_err(zerr)?;
            summary.episodes += 1;
        }
        // wait (bounded) for the weights that include this gradient
        if !sync.is_zero() {
            let t0 = std::time::Instant::now();
            while !stop.load(Ordering::SeqCst) {
                let left = sync.saturating_sub(t0.elapsed());
                if left.is_zero() {
                    break;
                }
                if let Some(bytes) = latest.wait_take(left.min(Duration::from_millis(50))) {
                    load(&policy, &bytes, run, &mut held, &mut summary, &opts.id);
                }
                match &held {
                    Some(h) if h.incarnation != incarnation || h.ack >= seq => break,
                    _ => {}
                }
            }
        }
    }
    Ok(summary)
}
