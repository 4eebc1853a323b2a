//! A flooding client for `soak --flood`: valid gradients as fast as the
//! link takes them, with the live server's incarnation and version (read
//! from the weights it broadcasts), so that each would be applied. It shows
//! what the server's bounded, fair inbox does under a peer that sends far
//! more than its share.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use anyhow::Result;
use net::ZResultExt;
use zenoh::Wait;

/// What the flooder saw.
#[derive(Debug, Clone, Default)]
pub struct FloodStats {
    /// The last progress it saw (for the per-worker applied counts).
    pub last_progress: Option<proto::Progress>,
}

/// The flooder's worker id.
pub const FLOOD_ID: &str = "flood";

/// The live server's incarnation and version, as the weights it
/// broadcasts say (each decoded whole; 0 until the first arrives): what a client
/// needs for gradients the server would apply.
#[derive(Debug, Default)]
pub struct Live {
    version: AtomicU64,
    incarnation: AtomicU64,
}

impl Live {
    /// Follows `run`'s weights on `session` for as long as the returned
    /// subscriber lives.
    pub fn follow(
        session: &zenoh::Session,
        run: &str,
    ) -> Result<(Arc<Self>, zenoh::pubsub::Subscriber<()>)> {
        let live = Arc::new(Self::default());
        let (l2, r2) = (live.clone(), run.to_string());
        let sub = session
            .declare_subscriber(proto::keys::weights(run))
            .callback(move |s| {
                if let Ok((_, w)) = proto::decode_weights(&s.payload().to_bytes(), &r2, None) {
                    l2.version.store(w.version, Ordering::SeqCst);
                    l2.incarnation.store(w.incarnation, Ordering::SeqCst);
                }
            })
            .wait()
            .zerr()?;
        Ok((live, sub))
    }

    /// Whether a weights message has arrived.
    pub fn heard(&self) -> bool {
        self.incarnation.load(Ordering::SeqCst) != 0
    }

    /// Gradient `seq` of `n` entries, each `value`, on the live version and
    /// incarnation: one the server would apply.
    pub fn gradient(&self, seq: u64, n: usize, value: f32) -> proto::Gradient {
        proto::Gradient {
            base_version: self.version.load(Ordering::SeqCst),
            incarnation: self.incarnation.load(Ordering::SeqCst),
            seq,
            steps: 10,
            period: 10,
            episode_reward: 0.0,
            losses: Default::default(),
            grad: vec![value; n],
            wants_weights: false,
        }
    }
}

/// Starts the flooder on its own thread (and runtime) until `stop`,
/// connecting to `net.connect`; it counts the gradients it sends in `sent`.
pub fn spawn(
    net: &net::NetConfig,
    run: &str,
    n_params: usize,
    stop: Arc<AtomicBool>,
    sent: Arc<AtomicU64>,
) -> Result<JoinHandle<Result<FloodStats>>> {
    let (net, run) = (net.clone(), run.to_string());
    Ok(std::thread::Builder::new()
        .name("flood".into())
        .spawn(move || -> Result<FloodStats> {
            let rt = process::runtime()?;
            let session = rt.block_on(net::open(&net, net::Role::Connect, &net.connect.clone()))?;
            let (live, _w) = Live::follow(&session, &run)?;
            let progress = session
                .declare_subscriber(proto::keys::progress(&run))
                .wait()
                .zerr()?;
            let key = proto::keys::grad(&run, FLOOD_ID);
            let me = proto::Envelope {
                run: run.clone(),
                sender: FLOOD_ID.into(),
            };
            // written into shared memory, where the server can map it: the
            // fastest a same-host peer can send
            let pool = net::ShmPool::with_room(
                net.shared_memory,
                proto::max_binary_len(n_params),
                16,
                "the flood's gradients",
            );
            let mut stats = FloodStats::default();
            while !stop.load(Ordering::SeqCst) {
                let g = live.gradient(sent.load(Ordering::SeqCst) + 1, n_params, 1e-9);
                session
                    .put(&key, pool.wrap(&proto::encode_gradient(&me, &g)))
                    .congestion_control(zenoh::qos::CongestionControl::Block)
                    .wait()
                    .zerr()?;
                sent.fetch_add(1, Ordering::SeqCst);
                while let Ok(Some(s)) = progress.try_recv() {
                    if let Ok((_, p)) = proto::decode_json(&s.payload().to_bytes(), &run) {
                        stats.last_progress = Some(p);
                    }
                }
            }
            let _ = session.close().wait();
            Ok(stats)
        })?)
}
