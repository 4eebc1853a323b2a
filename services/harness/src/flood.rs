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
            let version = Arc::new(AtomicU64::new(0));
            let incarnation = Arc::new(AtomicU64::new(0));
            let (v2, i2, r2) = (version.clone(), incarnation.clone(), run.clone());
            let _w = session
                .declare_subscriber(proto::keys::weights(&run))
                .callback(move |s| {
                    if let Ok((_, w)) = proto::decode_weights(&s.payload().to_bytes(), &r2, None) {
                        v2.store(w.version, Ordering::SeqCst);
                        i2.store(w.incarnation, Ordering::SeqCst);
                    }
                })
                .wait()
                .zerr()?;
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
                let g = proto::Gradient {
                    base_version: version.load(Ordering::SeqCst),
                    incarnation: incarnation.load(Ordering::SeqCst),
                    seq: sent.load(Ordering::SeqCst) + 1,
                    steps: 10,
                    period: 10,
                    episode_reward: 0.0,
                    losses: Default::default(),
                    grad: vec![1e-9; n_params],
                    wants_weights: false,
                };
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
