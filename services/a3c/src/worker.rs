//! The worker's state machine, free of zenoh (as the server's, in
//! [`crate::server`]):
//! the newest weights message handed from the subscriber to the walker
//! thread ([`Mailbox`]), which weights are held ([`HeldWeights`]), loading
//! them, seeding, and turning a segment into the gradient and episode
//! messages to send.

use std::collections::BTreeMap;
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

use agent::loss::LossParts;
use agent::rollout::{self, Rollout};
use agent::Policy;
use proto::{Envelope, EpisodeReport, Gradient};
use run_config::RunConfig;
use serde::{Deserialize, Serialize};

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
    /// Weights fetches (queries) that brought no weights.
    #[serde(default)]
    pub fetches_failed: u64,
    /// Whether the server told it to stop.
    pub told_to_stop: bool,
}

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
/// thread; a newer message replaces one not yet taken. `T` is the payload
/// as it arrived (zenoh's buffer in the worker: a message superseded before
/// it is taken is never copied).
#[derive(Debug)]
pub struct Mailbox<T = Vec<u8>> {
    bytes: Mutex<Option<T>>,
    arrived: Condvar,
}

impl<T> Default for Mailbox<T> {
    fn default() -> Self {
        Self {
            bytes: Mutex::new(None),
            arrived: Condvar::new(),
        }
    }
}

impl<T> Mailbox<T> {
    /// Leaves `b`, replacing what was there.
    pub fn put(&self, b: T) {
        if let Ok(mut g) = self.bytes.lock() {
            *g = Some(b);
            self.arrived.notify_all();
        }
    }

    /// Takes the message, if any.
    pub fn take(&self) -> Option<T> {
        self.bytes.lock().ok().and_then(|mut g| g.take())
    }

    /// Waits up to `d` for a message, and takes it.
    pub fn wait_take(&self, d: Duration) -> Option<T> {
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
    /// Gradients one round sends (`TrainConfig::gradients_per_round`).
    per_round: u64,
    /// The buffer each gradient is computed into.
    grad: Vec<f32>,
    /// How gradients write their numbers (`net.wire`).
    wire: proto::Dtype,
    /// The buffer a gradient's bf16 roundings are written into.
    wire_scratch: Vec<u8>,
}

/// A message of a round, handed to the sender in the order to send it.
#[derive(Debug, Clone, Copy)]
pub enum Message<'a> {
    /// An encoded episode report.
    Episode(&'a [u8]),
    /// An encoded gradient, in parts to be sent one after the other.
    Gradient(&'a [&'a [u8]]),
}

/// The gradient message's fields but its vector.
fn gradient_meta(
    h: HeldWeights,
    seq: u64,
    (steps, period): (usize, usize),
    reward: f64,
    loss: LossParts,
    wants_weights: bool,
) -> Gradient {
    Gradient {
        base_version: h.version,
        incarnation: h.incarnation,
        seq,
        steps: steps as u32,
        period: period as u32,
        episode_reward: reward,
        losses: loss.per_step(steps),
        grad: Vec::new(),
        wants_weights,
    }
}

/// The bounded policy lag, `train.max_policy_lag` (0 reads as 1): the one
/// rule of both drivers. A worker starts its round `r` on weights that
/// hold its rounds up to `r − L` (its first `L` on the first weights):
/// the service's worker waits while more are missing
/// ([`WorkerState::within_lag`]), the in-process driver sends each worker
/// the weights right after its round `r − L` ([`PolicyLag::waits_before`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PolicyLag(u64);

impl PolicyLag {
    /// Lag 1: every round on weights that hold the previous one.
    pub const LOCK_STEP: Self = Self(1);

    /// The run's lag.
    pub fn of(train: &run_config::TrainConfig) -> Self {
        Self(train.max_policy_lag.max(1))
    }

    /// `L`, in rounds.
    pub fn rounds(self) -> u64 {
        self.0
    }

    /// Gradients that may be unacknowledged once a round's last one is
    /// sent, for rounds of `per_round` gradients: `(L − 1) · per_round`.
    pub fn unacked(self, per_round: u64) -> u64 {
        (self.0 - 1).saturating_mul(per_round)
    }

    /// Whether round `round` (from 1) waits for the weights that hold the
    /// worker's round `round − L` (the first `L` rounds do not).
    pub fn waits_before(self, round: u64) -> bool {
        round > self.0
    }
}

/// What a round sent, for the policy lag.
#[derive(Debug, Clone)]
pub struct Outgoing {
    /// The last gradient's sequence number.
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
            per_round: cfg.train.gradients_per_round() as u64,
            grad: Vec::new(),
            wire: cfg.net.dtype(),
            wire_scratch: Vec::new(),
        })
    }

    /// Writes its gradients as `dtype` from now on (the service's
    /// shared-memory plan decides; `net.wire` at first).
    pub fn set_wire(&mut self, dtype: proto::Dtype) {
        self.wire = dtype;
    }

    /// The seq of the last gradient sent.
    pub fn last_seq(&self) -> u64 {
        self.seq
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
        self.take(&[bytes], live, now, true)
    }

    /// Loads a broadcast weights message when it comes from a live server
    /// incarnation whose weights were fetched, is newer than what is held
    /// and within what that server can have reached ([`MAX_UPDATES_PER_S`]
    /// since the weights fetched from it); counts every refusal but "not
    /// newer" and "not fetched" (a broadcast that overtook the reply).
    /// Returns whether it loaded.
    pub fn load(&mut self, bytes: &[u8], live: &LiveServers, now: Instant) -> bool {
        self.load_parts(&[bytes], live, now)
    }

    /// [`WorkerState::load`] of a message in parts (the fragments zenoh
    /// delivered, decoded without being joined).
    pub fn load_parts(&mut self, parts: &[&[u8]], live: &LiveServers, now: Instant) -> bool {
        self.take(parts, live, now, false)
    }

    fn take(&mut self, parts: &[&[u8]], live: &LiveServers, now: Instant, fetched: bool) -> bool {
        let n = self.policy.net.len();
        let w = match proto::decode_weights_parts(parts, &self.me.run, Some(n)) {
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

    /// Runs one round (a segment of each walker) on the weights held,
    /// handing its messages to `send` in the order they are to be sent:
    /// first the reports of the episodes that ended (at most one per
    /// walker; `dropped`: messages refused so far), then each gradient as
    /// soon as it is computed (`train.walker_gradients = "each"`: one per
    /// walker, in walker order; `"sum"`: one of their summed loss), as
    /// parts to be sent one after the other (the header, then the vector's
    /// bytes, so that the vector is copied once, into the outgoing
    /// buffer). A round's reports go first so that the server counts them
    /// at the version before the round's gradients, whatever the timing.
    /// `None` while no weights are held. Each gradient is computed into a
    /// buffer kept from round to round.
    pub fn segment<E: From<agent::AgentError>>(
        &mut self,
        dropped: u64,
        mut send: impl FnMut(Message<'_>) -> Result<(), E>,
    ) -> Result<Option<Outgoing>, E> {
        let Some(h) = self.held else {
            return Ok(None);
        };
        let first_seq = self.seq;
        let dtype = self.wire;
        if self.per_round > 1 {
            // `walker_gradients = "each"`: each walker's segment its own
            // gradient, in walker order (one walker: the joint segment
            // below is its segment)
            let segments = rollout::collect_lockstep(&mut self.rollouts, &self.policy)?;
            let ended: Vec<EpisodeReport> =
                segments.iter().filter_map(|c| c.episode.clone()).collect();
            let episodes = self.reports(ended, h.version, dropped);
            for e in &episodes {
                send(Message::Episode(e))?;
            }
            let last = segments.len().saturating_sub(1);
            for (k, (r, c)) in self.rollouts.iter().zip(segments).enumerate() {
                let loss =
                    self.policy
                        .gradient_fast_into(&c.batch, r.loss_weights(), &mut self.grad)?;
                self.seq += 1;
                let g = gradient_meta(
                    h,
                    self.seq,
                    (c.batch.len(), c.period),
                    r.episode_reward(),
                    loss,
                    k == last,
                );
                let header = proto::gradient_header(&self.me, &g, self.grad.len(), dtype);
                // the round's last asks for the weights that include it
                send(Message::Gradient(&[
                    &header,
                    proto::vector_bytes(&self.grad, dtype, &mut self.wire_scratch),
                ]))?;
            }
        } else {
            let terms = self.rollouts[0].loss_weights();
            let joint = rollout::joint_collect(&mut self.rollouts, &self.policy)?;
            let episodes = self.reports(joint.episodes, h.version, dropped);
            for e in &episodes {
                send(Message::Episode(e))?;
            }
            let loss = self
                .policy
                .gradient_fast_into(&joint.batch, terms, &mut self.grad)?;
            let reward = self
                .rollouts
                .iter()
                .map(Rollout::episode_reward)
                .fold(0.0, f64::max);
            self.seq += 1;
            let g = gradient_meta(
                h,
                self.seq,
                (joint.batch.len(), joint.period),
                reward,
                loss,
                true,
            );
            let header = proto::gradient_header(&self.me, &g, self.grad.len(), dtype);
            send(Message::Gradient(&[
                &header,
                proto::vector_bytes(&self.grad, dtype, &mut self.wire_scratch),
            ]))?;
        }
        self.summary.gradients += self.seq - first_seq;
        Ok(Some(Outgoing {
            seq: self.seq,
            incarnation: h.incarnation,
            base_version: h.version,
        }))
    }

    /// The encoded reports of the episodes that ended, numbered per worker
    /// over all its walkers.
    fn reports(&mut self, ended: Vec<EpisodeReport>, version: u64, dropped: u64) -> Vec<Vec<u8>> {
        let mut episodes = Vec::with_capacity(ended.len());
        for ep in ended {
            let rep = EpisodeReport {
                index: self.summary.episodes,
                version,
                dropped: self.summary.weights_rejected + dropped,
                fetches_failed: self.summary.fetches_failed,
                ..ep
            };
            self.summary.episodes += 1;
            episodes.push(proto::encode_json(&self.me, &rep));
        }
        episodes
    }

    /// This worker's id.
    pub fn id(&self) -> &str {
        &self.me.sender
    }

    /// Whether the weights held include the gradient `sent` (or come from
    /// another incarnation, so that waiting longer is pointless).
    pub fn synced(&self, sent: &Outgoing) -> bool {
        self.within_lag(sent, PolicyLag::LOCK_STEP)
    }

    /// Whether fewer than `lag` of this worker's rounds up to the one that
    /// sent `sent` are not wholly in the weights held (or those weights
    /// come from another incarnation): then the next round may start (the
    /// bounded policy lag; lag 1 is [`WorkerState::synced`]).
    pub fn within_lag(&self, sent: &Outgoing, lag: PolicyLag) -> bool {
        let allowed = lag.unacked(self.per_round);
        self.held.is_some_and(|h| {
            h.incarnation != sent.incarnation || sent.seq.saturating_sub(h.ack) <= allowed
        })
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;

    /// What a round sent: its lag record, its gradients, its episode
    /// reports.
    type Sent = (Outgoing, Vec<Vec<u8>>, Vec<Vec<u8>>);

    /// One round, the gradient messages it sent, and its episode reports
    /// (which came before every gradient).
    fn round(s: &mut WorkerState, dropped: u64) -> Option<Sent> {
        let (mut sent, mut episodes) = (Vec::new(), Vec::new());
        let out = s
            .segment::<agent::AgentError>(dropped, |m| {
                match m {
                    Message::Episode(e) => {
                        assert!(sent.is_empty(), "a report after a gradient");
                        episodes.push(e.to_vec());
                    }
                    Message::Gradient(parts) => sent.push(parts.concat()),
                }
                Ok(())
            })
            .unwrap()?;
        Some((out, sent, episodes))
    }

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
        assert!(round(&mut s, 0).is_none());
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
    fn each_walker_sends_its_own_segments_gradient_and_the_lag_counts_rounds() {
        let mut c = cfg();
        c.train.walkers_per_worker = 3;
        assert_eq!(c.train.walker_gradients, run_config::WalkerGradients::Each);
        let mut s = WorkerState::new(&c, "w0").unwrap();
        // the same walkers alone, seeded as the worker seeds them
        let mut alone: Vec<Rollout> = (0..3)
            .map(|k| {
                let id = if k == 0 {
                    "w0".to_string()
                } else {
                    format!("w0/{k}")
                };
                Rollout::new(&c.agent, &c.walker, seed_of(c.run.seed, &id)).unwrap()
            })
            .collect();
        let (l, t) = (live(&[42]), Instant::now());
        assert!(s.load_fetched(&weights(&s, 7, 42, 0, 0.01), &l, t));
        let n = s.policy.net.len();
        for r in 0..4u64 {
            let (out, sent, _) = round(&mut s, 0).unwrap();
            assert_eq!((sent.len(), out.seq), (3, 3 * r + 3));
            for (k, bytes) in sent.iter().enumerate() {
                let (_, g) = proto::decode_gradient(bytes, "r", Some(n)).unwrap();
                let mine = alone[k].segment(&s.policy).unwrap();
                assert_eq!((g.seq, g.base_version), (3 * r + k as u64 + 1, 7));
                assert_eq!(
                    (g.steps as usize, g.period as usize),
                    (mine.steps, mine.period)
                );
                assert_eq!(g.grad, mine.grad, "round {r}, walker {k}");
            }
        }
        assert_eq!(s.summary.gradients, 12);
        // lag 2 rounds: with gradients up to 12 sent, go on while at most
        // the last round's 3 are unacknowledged
        let out = Outgoing {
            seq: 12,
            incarnation: 42,
            base_version: 7,
        };
        assert!(s.load(&weights(&s, 8, 42, 8, 0.01), &l, t));
        assert!(!s.within_lag(&out, PolicyLag(2)), "4 unacknowledged");
        assert!(s.load(&weights(&s, 9, 42, 9, 0.01), &l, t));
        assert!(s.within_lag(&out, PolicyLag(2)) && !s.synced(&out));
        assert!(s.load(&weights(&s, 10, 42, 12, 0.01), &l, t));
        assert!(s.synced(&out));
    }

    #[test]
    fn a_segment_is_a_gradient_on_the_held_weights_and_sync_waits_for_its_ack() {
        let mut c = cfg();
        c.train.walker_gradients = run_config::WalkerGradients::Sum;
        let mut s = WorkerState::new(&c, "w0").unwrap();
        let (l, t) = (live(&[42]), Instant::now());
        assert!(s.load_fetched(&weights(&s, 7, 42, 0, 0.01), &l, t));
        let mut twin = s.rollouts.clone();
        let (out, sent, first) = round(&mut s, 0).unwrap();
        assert_eq!(sent.len(), 1, "one gradient of the summed loss");
        let n = s.policy.net.len();
        let (env, g) = proto::decode_gradient(&sent[0], "r", Some(n)).unwrap();
        let terms = twin[0].loss_weights();
        let joint = rollout::joint_collect(&mut twin, &s.policy).unwrap();
        let (grad, _) = s.policy.gradient_fast(&joint.batch, terms).unwrap();
        assert_eq!((g.grad, g.steps as usize), (grad, joint.batch.len()));
        assert_eq!(env.sender, "w0");
        assert_eq!((g.base_version, g.incarnation, g.seq), (7, 42, 1));
        assert!(!s.synced(&out));
        assert!(
            s.within_lag(&out, PolicyLag(2)),
            "one gradient in flight, lag 2"
        );
        assert!(s.load(&weights(&s, 8, 42, 1, 0.01), &l, t));
        assert!(s.synced(&out));
        // episodes end sooner or later; their reports carry the version held
        let mut reports = first.len() as u64;
        for _ in 0..2000 {
            let (_, _, episodes) = round(&mut s, 3).unwrap();
            for e in episodes {
                let (_, rep): (_, EpisodeReport) = proto::decode_json(&e, "r").unwrap();
                assert_eq!((rep.version, rep.dropped), (8, 3));
                reports += 1;
            }
        }
        assert!(reports > 0);
        assert_eq!(s.summary.episodes, reports);
        assert_eq!(s.summary.gradients, 2001);
    }

    #[test]
    fn with_a_bf16_wire_a_gradient_goes_out_rounded_and_bf16_weights_load() {
        let mut c = cfg();
        c.train.walker_gradients = run_config::WalkerGradients::Sum;
        let (l, t) = (live(&[42]), Instant::now());
        let mut exact = WorkerState::new(&c, "w0").unwrap();
        c.net.wire = run_config::Wire::Bf16;
        let mut s = WorkerState::new(&c, "w0").unwrap();
        // weights sent as bf16 load as their roundings
        let n = s.policy.net.len();
        let env = Envelope {
            run: "r".into(),
            sender: "server".into(),
        };
        let w: Vec<f32> = (0..n).map(|i| 0.01 + i as f32 * 1e-4).collect();
        let meta = proto::Weights {
            version: 7,
            incarnation: 42,
            episodes: 0,
            acks: BTreeMap::new(),
            weights: Vec::new(),
        };
        let bf = proto::encode_weights_from(&env, &meta, &w, proto::Dtype::Bf16);
        assert!(s.load_fetched(&bf, &l, t));
        let rounded: Vec<f32> = w
            .iter()
            .map(|&x| proto::bf16_value(proto::bf16_bits(x)))
            .collect();
        assert_ne!(rounded, w);
        assert_eq!(s.policy.net.weights().unwrap(), rounded);
        // the same rounded weights as f32 at a twin worker: the same
        // gradient, which the bf16 worker sends rounded, in half the bytes
        let f = proto::encode_weights_from(&env, &meta, &rounded, proto::Dtype::F32);
        assert!(exact.load_fetched(&f, &l, t));
        let (_, sent, _) = round(&mut s, 0).unwrap();
        let (_, twin, _) = round(&mut exact, 0).unwrap();
        assert_eq!(twin[0].len() - sent[0].len(), 2 * n);
        let (_, g) = proto::decode_gradient(&sent[0], "r", Some(n)).unwrap();
        let (_, g32) = proto::decode_gradient(&twin[0], "r", Some(n)).unwrap();
        let expected: Vec<f32> = g32
            .grad
            .iter()
            .map(|&x| proto::bf16_value(proto::bf16_bits(x)))
            .collect();
        assert_eq!(g.grad, expected);
    }
}
