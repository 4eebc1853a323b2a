//! An A3C worker: fetches the weights, runs segments of the eq. (5) length
//! on its own walker, publishes gradients and episode reports, takes new
//! weights as they arrive without blocking its walker, pauses while no
//! server is alive (and refetches when one is back), stops when told.

pub mod cli;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Result;
use net::ZResultExt;
use proto::{keys, Control};
use runs::RunConfig;
use tokio::sync::watch;

use a3c::worker::{LiveServers, Mailbox, Message, WorkerState};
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

    let l2 = latest.clone();
    let (bad1, run1) = (signals.clone(), run.clone());
    let _wsub = session
        .declare_subscriber(keys::weights(&run))
        .callback(move |s| {
            // a message that is not even a weights frame of this run is
            // counted here and never reaches the slot (where a newer message
            // could replace it unseen); one that is stays in zenoh's buffer
            // (shared memory, same host) until the walker thread takes it
            let parts: Vec<&[u8]> = s.payload().slices().collect();
            match proto::check_weights_frame_parts(&parts, &run1, None) {
                Ok(()) => l2.put(s.payload().clone()),
                Err(e) => {
                    let n = bad1.bad_weights.fetch_add(1, Ordering::SeqCst) + 1;
                    if n.is_power_of_two() {
                        tracing::warn!("refused a weights message ({n} so far): {e}");
                    }
                }
            }
        })
        .await
        .zerr()?;
    let (stop2, told2, run2) = (stop.clone(), told.clone(), run.clone());
    let bad2 = signals.clone();
    let live2 = signals.clone();
    let _csub = session
        .declare_subscriber(keys::control(&run))
        .callback(move |s| {
            // a control message is a few dozen bytes: anything over 4 KiB is
            // refused before it is copied or parsed
            let decoded = if s.payload().len() > MAX_CONTROL_BYTES {
                Err(proto::DecodeError::Oversized(s.payload().len()))
            } else {
                proto::decode_json::<Control>(&s.payload().to_bytes(), &run2)
            };
            match decoded {
                Ok((env, Control::Stop)) if live2.sent_by_live_server(&env.sender) => {
                    told2.store(true, Ordering::SeqCst);
                    stop2.store(true, Ordering::SeqCst);
                }
                Ok((env, Control::Stop)) => {
                    let n = bad2.bad_control.fetch_add(1, Ordering::SeqCst) + 1;
                    if n.is_power_of_two() {
                        tracing::warn!(
                            "refused a stop from `{}`, no live server ({n} refused so far)",
                            env.sender
                        );
                    }
                }
                Err(e) => {
                    let n = bad2.bad_control.fetch_add(1, Ordering::SeqCst) + 1;
                    if n.is_power_of_two() {
                        tracing::warn!("refused a control message ({n} so far): {e}");
                    }
                }
            }
        })
        .await
        .zerr()?;
    let sv = signals.clone();
    let _ssub = session
        .liveliness()
        .declare_subscriber(keys::alive_all(&run, "server"))
        .history(true)
        .callback(move |s| {
            let chunk = keys::last(s.key_expr().as_str());
            let Ok(mut live) = sv.servers.lock() else {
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
        .zerr()?;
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
        move || compute_loop(&s2, &opts, &latest, &stop3, &signals, &grad_pub, &ep_pub),
    )
    .await?;
    s.told_to_stop = told.load(Ordering::SeqCst);
    Ok(s)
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

fn compute_loop(
    session: &Session,
    opts: &WorkerOptions,
    latest: &Mailbox<ZBytes>,
    stop: &AtomicBool,
    signals: &Signals,
    grad_pub: &zenoh::pubsub::Publisher<'_>,
    ep_pub: &zenoh::pubsub::Publisher<'_>,
) -> Result<WorkerSummary> {
    let cfg = &opts.config;
    let run = &cfg.run.name;
    let mut w = WorkerState::new(cfg, &opts.id)?;
    let mut was_alive = false;
    let mut said_waiting = false;
    let sync = cfg.train.sync_timeout();
    let lag = cfg.train.max_policy_lag;
    // room for every gradient in flight and the one being written
    let message = proto::max_binary_len(w.policy.net.len());
    let pool = net::ShmPool::new(
        &cfg.net,
        message,
        cfg.train.gradients_in_flight() + 2,
        "this worker's gradients",
    );
    while !stop.load(Ordering::SeqCst) {
        let live = signals.live();
        let alive = !live.is_empty();
        if !alive {
            if was_alive {
                tracing::warn!("no parameter server alive: pausing");
            } else if !said_waiting {
                tracing::info!(
                    "waiting for a parameter server of run `{run}` at {}",
                    cfg.net.connect
                );
                said_waiting = true;
            }
            was_alive = false;
            std::thread::sleep(Duration::from_millis(50));
            continue;
        }
        if !was_alive || w.fetched().is_none_or(|i| !live.contains(i)) {
            // (re)joined, or the server we fetched from is gone: fetch the
            // current weights of the live one at once
            was_alive = true;
            w.forget();
            if let Ok(replies) = session
                .get(keys::weights(run))
                .timeout(Duration::from_secs(2))
                .wait()
            {
                while let Ok(reply) = replies.recv() {
                    if let Ok(sample) = reply.result() {
                        w.load_fetched(&sample.payload().to_bytes(), &live, Instant::now());
                    }
                }
            }
        }
        if let Some(bytes) = latest.take() {
            let parts: Vec<&[u8]> = bytes.slices().collect();
            w.load_parts(&parts, &live, Instant::now());
        }
        let dropped =
            signals.bad_weights.load(Ordering::SeqCst) + signals.bad_control.load(Ordering::SeqCst);
        // each gradient goes out as soon as it is computed, written once
        // into this worker's shared memory (same-host server) or sent
        // over the link
        // a round's episode reports go first (tiny, over the link)
        let send = |m: Message<'_>| -> Result<()> {
            match m {
                Message::Episode(e) => ep_pub.put(e.to_vec()).wait().zerr(),
                Message::Gradient(parts) => grad_pub.put(pool.wrap_parts(parts)).wait().zerr(),
            }
        };
        let Some(out) = w.segment::<anyhow::Error>(dropped, send)? else {
            std::thread::sleep(Duration::from_millis(20));
            was_alive = false;
            continue;
        };
        if w.summary.gradients.is_multiple_of(500) {
            tracing::info!(
                "{} gradients sent, {} episodes, weights version {}",
                w.summary.gradients,
                w.summary.episodes,
                out.base_version
            );
        }
        // the bounded policy lag: go on at once while fewer than
        // `max_policy_lag` of this worker's rounds are not wholly in the
        // weights held; at the bound, wait (up to the sync timeout) for the
        // weights that include the oldest
        if !sync.is_zero() && !w.within_lag(&out, lag) {
            let t0 = std::time::Instant::now();
            while !stop.load(Ordering::SeqCst) {
                let left = sync.saturating_sub(t0.elapsed());
                if left.is_zero() {
                    break;
                }
                if let Some(bytes) = latest.wait_take(left.min(Duration::from_millis(50))) {
                    let parts: Vec<&[u8]> = bytes.slices().collect();
                    w.load_parts(&parts, &signals.live(), Instant::now());
                }
                if w.within_lag(&out, lag) {
                    break;
                }
            }
        }
    }
    Ok(w.summary)
}
