//! What the server declares on zenoh and what zenoh's threads touch: the
//! subscribers (their callbacks only check the id and the size, and
//! queue), the weights' queryable and publisher, the progress and control
//! publishers, the liveliness token, the current weights message they
//! share, and the counters they keep.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use anyhow::Result;
use net::ZResultExt;
use proto::keys;
use zenoh::bytes::ZBytes;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::Session;

use a3c::inbox::{self, Inbound, Inbox};

/// What zenoh's threads count for the progress.
#[derive(Debug, Default)]
pub struct Counts {
    /// Gradients that arrived through shared memory.
    pub shm_gradients: AtomicU64,
    /// Weights messages whose shared-memory buffer's watchdog had fired
    /// when they were to go out (re-encoded, or sent as a plain copy).
    pub dead_weights: AtomicU64,
}

/// What the server declares on zenoh: the publishers the compute and
/// broadcast threads use, and what only has to stay declared (`held`).
pub struct Declared {
    /// The weights' publisher (the broadcast thread's).
    pub weights: zenoh::pubsub::Publisher<'static>,
    /// The progress publisher.
    pub progress: zenoh::pubsub::Publisher<'static>,
    /// The control publisher (the stop at the end).
    pub control: zenoh::pubsub::Publisher<'static>,
    /// What only has to stay declared.
    pub held: Held,
}

/// The subscribers, the queryable and the liveliness token: undeclared
/// when dropped.
#[allow(dead_code)]
pub struct Held {
    grads: zenoh::pubsub::Subscriber<()>,
    episodes: zenoh::pubsub::Subscriber<()>,
    members: zenoh::pubsub::Subscriber<()>,
    queryable: zenoh::query::Queryable<()>,
    token: zenoh::liveliness::LivelinessToken,
}

impl Declared {
    /// Declares everything on `session` for run `run`.
    pub async fn on(
        session: &Session,
        run: &str,
        incarnation: u64,
        inbox: &Arc<Inbox<Wire>>,
        current: &Arc<Current>,
        counts: &Arc<Counts>,
    ) -> Result<Self> {
        let grads = session
            .declare_subscriber(keys::grad_all(run))
            .callback(on_message(inbox, counts, false))
            .await
            .zerr()?;
        let episodes = session
            .declare_subscriber(keys::episode_all(run))
            .callback(on_message(inbox, counts, true))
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
        let queryable = weights_queryable(session, run, current).await?;
        // Drop, not Block: a subscriber that stopped reading (a worker killed
        // behind a QUIC link, which no reset announces) must not hold a zenoh
        // queue lock while zenoh closes its transport (eclipse-zenoh/zenoh#1876,
        // #2709: with Block every new session then stalls); a worker that misses
        // a broadcast fetches the weights by query after its sync timeout
        let weights = session
            .declare_publisher(keys::weights(run))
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

/// The callback of the gradients' (or, `episode`, the episode reports')
/// subscriber: it only checks the id and the size, and queues; nothing is
/// parsed on zenoh's threads.
fn on_message(
    inbox: &Arc<Inbox<Wire>>,
    counts: &Arc<Counts>,
    episode: bool,
) -> impl Fn(zenoh::sample::Sample) + Send + Sync + 'static {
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
}

/// The weights' queryable. It replies from a task: a querier that stopped
/// reading must not hold up a zenoh thread. Before the run starts
/// (`train.wait_for_workers`) the reply is an error that says so. A reply
/// is always a plain copy: the query is how a worker recovers from a
/// broadcast it missed, so it never depends on a shared-memory buffer
/// staying valid.
async fn weights_queryable(
    session: &Session,
    run: &str,
    current: &Arc<Current>,
) -> Result<zenoh::query::Queryable<()>> {
    let current = current.clone();
    let replies = tokio::runtime::Handle::current();
    let key = keys::weights(run);
    let reply_key = key.clone();
    session
        .declare_queryable(&key)
        .callback(move |q| {
            let key = reply_key.clone();
            match current.get() {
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
        .zerr()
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
    /// Withheld `bytes`.
    pub fn new(bytes: ZBytes) -> Self {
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
    pub fn message(&self) -> ZBytes {
        self.bytes.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Replaces the message.
    pub fn set(&self, bytes: ZBytes) {
        *self.bytes.lock().unwrap_or_else(|p| p.into_inner()) = bytes;
    }

    /// Why a query is refused until the run starts.
    pub fn set_waiting(&self, why: String) {
        *self.waiting.lock().unwrap_or_else(|p| p.into_inner()) = why;
    }

    /// Lets queries have the message.
    pub fn open(&self) {
        self.open.store(true, Ordering::SeqCst);
    }

    /// Whether the run has started.
    pub fn is_open(&self) -> bool {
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
    pub fn private(self) -> ZBytes {
        net::shm::plain(&self.0)
    }
}

impl inbox::Payload for Wire {
    fn len(&self) -> usize {
        self.0.len()
    }
}
