//! The worker's state machine, free of zenoh (as the server's `core`):
//! the newest weights message handed from the subscriber to the walker
//! thread ([`Mailbox`]), which weights are held ([`HeldWeights`]), loading
//! them, seeding, and turning a segment into the gradient and episode
//! messages to send.

use std::collections::BTreeMap;
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

use agent::rollout::{self, Rollout};
use agent::Policy;
use proto::{Envelope, EpisodeReport, Gradient};
use runs::RunConfig;

use crate::WorkerSummary;

/// The walker's seed: FNV-1a of the worker id, mixed with the run seed, so
/// that every worker of a run explores differently and a restarted worker
/// (same id) the same way.
pub fn seed_of(run_seed: u64, id: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in id.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h ^ run_seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// The newest weights message, handed from the subscriber to the walker
/// thread; a newer message replaces one not yet taken.
#[derive(Debug, Default)]
pub struct Mailbox {
    bytes: Mutex<Option<Vec<u8>>>,
    arrived: Condvar,
}

impl Mailbox {
    /// Leaves `b`, replacing what was there.
    pub fn put(&self, b: Vec<u8>) {
        if let Ok(mut g) = self.bytes.lock() {
            *g = Some(b);
            self.arrived.notify_all();
        }
    }

    /// Takes the message, if any.
    pub fn take(&self) -> Option<Vec<u8>> {
        self.bytes.lock().ok().and_then(|mut g| g.take())
    }

    /// Waits up to `d` for a message, and takes it.
    pub fn wait_take(&self, d: Duration) -> Option<Vec<u8>> {
        let g = self.bytes.lock().ok()?;
        let (mut g, _) = self
            .arrived
            .wait_timeout_while(g, d, |b| b.is_none())
            .ok()?;
        g.take()
    }
}

/// The fastest a server can move its weights' version (gradients applied
/// per second): a weights message more than this many versions per second
/// ahead of the first one this worker took from that server cannot be the
/// server's. 100,000/s is twenty times the server's throughput goal.
pub const MAX_UPDATES_PER_S: f64 = 100_000.0;

/// At most this many live server incarnations are tracked.
pub const MAX_SERVERS: usize = 16;

/// The server incarnations whose liveliness tokens (`alive/server/<hex>`)
/// are up: a worker takes weights and control only from them.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct LiveServers {
    live: BTreeMap<u64, ()>,
}

impl LiveServers {
    /// A token appeared; false when the key names no incarnation or too
    /// many are tracked.
    pub fn up(&mut self, chunk: &str) -> bool {
        match proto::keys::parse_incarnation(chunk) {
            Some(i) if self.live.contains_key(&i) || self.live.len() < MAX_SERVERS => {
                self.live.insert(i, ());
                true
            }
            _ => false,
        }
    }

    /// A token went away.
    pub fn down(&mut self, chunk: &str) {
        if let Some(i) = proto::keys::parse_incarnation(chunk) {
            self.live.remove(&i);
        }
    }

    /// Whether `incarnation` is alive.
    pub fn contains(&self, incarnation: u64) -> bool {
        self.live.contains_key(&incarnation)
    }

    /// How many are alive.
    pub fn len(&self) -> usize {
        self.live.len()
    }

    /// Whether none is.
    pub fn is_empty(&self) -> bool {
        self.live.is_empty()
    }
}

/// Why a well-formed weights message was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Not newer than the weights held.
    NotNewer,
    /// From an incarnation with no live token.
    NotLive,
    /// A version the live server cannot have reached yet.
    TooFarAhead,
    /// Broadcast by an incarnation whose weights were not fetched (queried)
    /// first: the first weights of an incarnation come from its queryable.
    NotFetched,
}

/// Which weights the worker's policy holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HeldWeights {
    /// Their version.
    pub version: u64,
    /// The server incarnation that sent them.
    pub incarnation: u64,
    /// The last of this worker's gradients they include.
    pub ack: u64,
}

/// The first weights taken from an incarnation: the base of the version
/// bound.
#[derive(Debug, Clone, Copy, PartialEq)]
struct FirstSeen {
    incarnation: u64,
    version: u64,
    at: Instant,
}

/// One worker's walker, policy and counters.
#[derive(Debug)]
pub struct WorkerState {
    me: Envelope,
    /// The policy acting on the walker.
    pub policy: Policy,
    /// Its walkers (`train.walkers_per_worker`).
    rollouts: Vec<Rollout>,
    /// The weights held, once any have loaded.
    pub held: Option<HeldWeights>,
    /// Counters.
    pub summary: WorkerSummary,
    seq: u64,
    first: Option<FirstSeen>,
}

/// The messages one segment produced.
#[derive(Debug, Clone)]
pub struct Outgoing {
    /// The encoded gradient.
    pub gradient: Vec<u8>,
    /// The encoded episode reports of the episodes that ended (at most
    /// one per walker).
    pub episodes: Vec<Vec<u8>>,
    /// The gradient's sequence number.
    pub seq: u64,
    /// The incarnation whose weights it was computed on.
    pub incarnation: u64,
    /// The version it was computed on.
    pub base_version: u64,
}

impl WorkerState {
    /// Worker `id` of the run `cfg` describes, with the run's initial
    /// weights (replaced by the server's before any segment).
    pub fn new(cfg: &RunConfig, id: &str) -> Result<Self, agent::AgentError> {
        Ok(Self {
            me: Envelope {
                run: cfg.run.name.clone(),
                sender: id.to_string(),
            },
            policy: Policy::new(&cfg.agent, &cfg.walker, cfg.run.seed)?,
            rollouts: (0..cfg.train.walkers_per_worker.max(1))
                .map(|k| {
                    // walker 0 as a one-walker worker of this id; the others
                    // seeded from `<id>/<k>`
                    let seed = if k == 0 {
                        seed_of(cfg.run.seed, id)
                    } else {
                        seed_of(cfg.run.seed, &format!("{id}/{k}"))
                    };
                    Rollout::new(&cfg.agent, &cfg.walker, seed)
                })
                .collect::<Result<_, _>>()?,
            held: None,
            summary: WorkerSummary::default(),
            seq: 0,
            first: None,
        })
    }

    /// Forgets the weights held (the server went away: refetch).
    pub fn forget(&mut self) {
        self.held = None;
        self.first = None;
    }

    /// The incarnation whose weights were fetched, if any.
    pub fn fetched(&self) -> Option<u64> {
        self.first.map(|f| f.incarnation)
    }

    /// Loads a reply of the weights queryable (the first weights of an
    /// incarnation); as [`WorkerState::load`] otherwise.
    pub fn load_fetched(&mut self, bytes: &[u8], live: &LiveServers, now: Instant) -> bool {
        self.take(bytes, live, now, true)
    }

    /// Loads a broadcast weights message when it comes from a live server
    /// incarnation whose weights were fetched, is newer than what is held
    /// and within what that server can have reached ([`MAX_UPDATES_PER_S`]
    /// since the weights fetched from it); counts every refusal but "not
    /// newer" and "not fetched" (a broadcast that overtook the reply).
    /// Returns whether it loaded.
    pub fn load(&mut self, bytes: &[u8], live: &LiveServers, now: Instant) -> bool {
        self.take(bytes, live, now, false)
    }

    fn take(&mut self, bytes: &[u8], live: &LiveServers, now: Instant, fetched: bool) -> bool {
        let n = self.policy.net.len();
        let w = match proto::decode_weights(bytes, &self.me.run, Some(n)) {
            Ok((_, w)) => w,
            Err(e) => {
                self.summary.weights_rejected += 1;
                tracing::warn!("refused a weights message: {e}");
                return false;
            }
        };
        let admitted = match self.admit(w.incarnation, w.version, live, now) {
            Ok(()) if !fetched && self.fetched() != Some(w.incarnation) => Err(Refusal::NotFetched),
            r => r,
        };
        match admitted {
            Ok(()) => {}
            Err(Refusal::NotNewer | Refusal::NotFetched) => return false,
            Err(why) => {
                self.summary.weights_rejected += 1;
                tracing::warn!(
                    "refused weights version {} of incarnation {:016x}: {why:?}",
                    w.version,
                    w.incarnation
                );
                return false;
            }
        }
        if self.policy.net.set_weights_vec(w.weights).is_err() {
            self.summary.weights_rejected += 1;
            return false;
        }
        if fetched && self.first.is_none_or(|f| f.incarnation != w.incarnation) {
            self.first = Some(FirstSeen {
                incarnation: w.incarnation,
                version: w.version,
                at: now,
            });
        }
        self.held = Some(HeldWeights {
            version: w.version,
            incarnation: w.incarnation,
            ack: w.acks.get(&self.me.sender).copied().unwrap_or(0),
        });
        self.summary.weight_updates += 1;
        true
    }

    /// Whether weights (`incarnation`, `version`) may replace those held.
    pub fn admit(
        &self,
        incarnation: u64,
        version: u64,
        live: &LiveServers,
        now: Instant,
    ) -> Result<(), Refusal> {
        if !live.contains(incarnation) {
            return Err(Refusal::NotLive);
        }
        if let Some(h) = &self.held {
            if h.incarnation == incarnation && version <= h.version {
                return Err(Refusal::NotNewer);
            }
        }
        if let Some(f) = self.first.filter(|f| f.incarnation == incarnation) {
            let secs = now.saturating_duration_since(f.at).as_secs_f64() + 1.0;
            let bound = f.version as f64 + MAX_UPDATES_PER_S * secs;
            if version as f64 > bound {
                return Err(Refusal::TooFarAhead);
            }
        }
        Ok(())
    }

    /// Runs one segment on the weights held and encodes what to send
    /// (`dropped`: messages refused so far, for the episode report);
    /// `None` while no weights are held.
    pub fn segment(&mut self, dropped: u64) -> Result<Option<Outgoing>, agent::AgentError> {
        let Some(h) = self.held else {
            return Ok(None);
        };
        let seg = rollout::joint_segment(&mut self.rollouts, &self.policy)?;
        self.seq += 1;
        let g = Gradient {
            base_version: h.version,
            incarnation: h.incarnation,
            seq: self.seq,
            steps: seg.steps as u32,
            period: seg.period as u32,
            episode_reward: self
                .rollouts
                .iter()
                .map(Rollout::episode_reward)
                .fold(0.0, f64::max),
            losses: seg.loss.per_step(seg.steps),
            grad: seg.grad,
        };
        self.summary.gradients += 1;
        let mut episodes = Vec::with_capacity(seg.episodes.len());
        for ep in seg.episodes {
            // numbered per worker, over all its walkers
            let rep = EpisodeReport {
                index: self.summary.episodes,
                version: h.version,
                dropped: self.summary.weights_rejected + dropped,
                ..ep
            };
            self.summary.episodes += 1;
            episodes.push(proto::encode_json(&self.me, &rep));
        }
        Ok(Some(Outgoing {
            gradient: proto::encode_gradient(&self.me, &g),
            episodes,
            seq: self.seq,
            incarnation: h.incarnation,
            base_version: h.version,
        }))
    }

    /// Whether the weights held include the gradient `sent` (or come from
    /// another incarnation, so that waiting longer is pointless).
    pub fn synced(&self, sent: &Outgoing) -> bool {
        self.within_lag(sent, 1)
    }

    /// Whether fewer than `lag` of this worker's gradients up to `sent` are
    /// missing from the weights held (or those weights come from another
    /// incarnation): then the next segment may start (the bounded policy
    /// lag; `lag` 1 is [`WorkerState::synced`]).
    pub fn within_lag(&self, sent: &Outgoing, lag: u64) -> bool {
        self.held.is_some_and(|h| {
            h.incarnation != sent.incarnation || sent.seq.saturating_sub(h.ack) < lag
        })
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;

    fn cfg() -> RunConfig {
        let mut c = RunConfig::default();
        c.agent.hidden = vec![8, 6];
        c.run.name = "r".into();
        c
    }

    fn weights(s: &WorkerState, version: u64, incarnation: u64, ack: u64, x: f32) -> Vec<u8> {
        let env = Envelope {
            run: "r".into(),
            sender: "server".into(),
        };
        let n = s.policy.net.len();
        proto::encode_weights(
            &env,
            &proto::Weights {
                version,
                incarnation,
                episodes: 0,
                acks: BTreeMap::from([("w0".to_string(), ack)]),
                weights: vec![x; n],
            },
        )
    }

    #[test]
    fn seeds_differ_by_id_and_run_and_repeat() {
        assert_eq!(seed_of(1, "w0"), seed_of(1, "w0"));
        assert_ne!(seed_of(1, "w0"), seed_of(1, "w1"));
        assert_ne!(seed_of(1, "w0"), seed_of(2, "w0"));
    }

    fn live(incarnations: &[u64]) -> LiveServers {
        let mut l = LiveServers::default();
        for i in incarnations {
            assert!(l.up(&proto::keys::incarnation_id(*i)));
        }
        l
    }

    #[test]
    fn only_newer_weights_load_and_nothing_is_sent_before_any() {
        let mut s = WorkerState::new(&cfg(), "w0").unwrap();
        let (l, t) = (live(&[1, 2]), Instant::now());
        assert!(s.segment(0).unwrap().is_none());
        assert!(!s.load(&weights(&s, 5, 1, 0, 0.01), &l, t), "not fetched");
        assert_eq!(
            s.summary.weights_rejected, 0,
            "a broadcast before the reply"
        );
        assert!(s.load_fetched(&weights(&s, 5, 1, 0, 0.01), &l, t));
        assert!(!s.load(&weights(&s, 5, 1, 0, 0.02), &l, t), "same version");
        assert!(!s.load(&weights(&s, 4, 1, 0, 0.02), &l, t), "older version");
        assert!(s.load(&weights(&s, 6, 1, 3, 0.02), &l, t));
        assert_eq!(s.policy.net.weights().unwrap()[0], 0.02);
        // another incarnation (a restarted server) resets the version, once
        // its weights are fetched
        assert!(!s.load(&weights(&s, 1, 2, 0, 0.03), &l, t));
        assert!(s.load_fetched(&weights(&s, 1, 2, 0, 0.03), &l, t));
        assert_eq!(
            s.held,
            Some(HeldWeights {
                version: 1,
                incarnation: 2,
                ack: 0
            })
        );
        // garbage, a foreign run, a wrong length: refused and counted
        assert!(!s.load(b"junk", &l, t));
        let foreign = WorkerState::new(&RunConfig::default(), "w0").unwrap();
        assert!(!s.load(&weights(&foreign, 9, 2, 0, 0.0), &l, t));
        assert_eq!(s.summary.weights_rejected, 2);
        assert_eq!(s.summary.weight_updates, 3);
    }

    #[test]
    fn weights_come_only_from_a_live_server_and_never_too_far_ahead() {
        let mut s = WorkerState::new(&cfg(), "w0").unwrap();
        let t = Instant::now();
        let mut l = live(&[7]);
        // an incarnation with no token: refused and counted
        assert!(!s.load_fetched(&weights(&s, 1, 8, 0, 0.01), &l, t));
        assert_eq!((s.summary.weights_rejected, s.held), (1, None));
        assert!(s.load_fetched(&weights(&s, 1000, 7, 0, 0.01), &l, t));
        // the pinning attack: the live incarnation with a huge version
        assert!(!s.load(&weights(&s, u64::MAX, 7, 0, 0.5), &l, t));
        let bound = 1000 + MAX_UPDATES_PER_S as u64;
        assert!(!s.load(&weights(&s, bound + 2, 7, 0, 0.5), &l, t));
        assert_eq!(s.summary.weights_rejected, 3);
        assert_eq!(s.held.unwrap().version, 1000, "still the server's weights");
        // the bound grows with time: a second later, twice as far
        assert!(s.load(
            &weights(&s, bound + 2, 7, 0, 0.02),
            &l,
            t + Duration::from_secs(1)
        ));
        // once the token is gone, its weights are not taken either
        l.down(&proto::keys::incarnation_id(7));
        assert!(!s.load(&weights(&s, bound + 3, 7, 0, 0.02), &l, t));
        assert_eq!(s.summary.weights_rejected, 4);
    }

    #[test]
    fn live_servers_parse_tokens_and_stay_bounded() {
        let mut l = LiveServers::default();
        assert!(!l.up("server-x"), "not an incarnation");
        assert!(!l.up("12"), "not 16 hex digits");
        for i in 0..(MAX_SERVERS as u64 + 5) {
            l.up(&proto::keys::incarnation_id(i));
        }
        assert_eq!(l.len(), MAX_SERVERS);
        assert!(l.up(&proto::keys::incarnation_id(3)), "a known one again");
        l.down(&proto::keys::incarnation_id(3));
        assert!(!l.contains(3) && l.contains(4));
    }

    #[test]
    fn a_segment_is_a_gradient_on_the_held_weights_and_sync_waits_for_its_ack() {
        let mut s = WorkerState::new(&cfg(), "w0").unwrap();
        let (l, t) = (live(&[42]), Instant::now());
        assert!(s.load_fetched(&weights(&s, 7, 42, 0, 0.01), &l, t));
        let out = s.segment(0).unwrap().unwrap();
        let n = s.policy.net.len();
        let (env, g) = proto::decode_gradient(&out.gradient, "r", Some(n)).unwrap();
        assert_eq!(env.sender, "w0");
        assert_eq!((g.base_version, g.incarnation, g.seq), (7, 42, 1));
        assert!(g.grad.iter().all(|x| x.is_finite()));
        assert!(!s.synced(&out));
        assert!(s.within_lag(&out, 2), "one gradient in flight, lag 2");
        assert!(s.load(&weights(&s, 8, 42, 1, 0.01), &l, t));
        assert!(s.synced(&out));
        // episodes end sooner or later; their reports carry the version held
        let mut reports = out.episodes.len() as u64;
        for _ in 0..2000 {
            let o = s.segment(3).unwrap().unwrap();
            for e in o.episodes {
                let (_, rep): (_, EpisodeReport) = proto::decode_json(&e, "r").unwrap();
                assert_eq!((rep.version, rep.dropped), (8, 3));
                reports += 1;
            }
        }
        assert!(reports > 0);
        assert_eq!(s.summary.episodes, reports);
        assert_eq!(s.summary.gradients, 2001);
    }
}
