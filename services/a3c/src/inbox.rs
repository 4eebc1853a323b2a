//! The server's inbound queue, free of zenoh: bounded in bytes and per
//! worker, and served round-robin over the workers, so that a worker that
//! sends 20× the others' rate cannot take more than its share of the
//! compute thread, nor grow the server's memory.
//!
//! zenoh's callbacks [`Inbox::push`] (cheap and non-blocking: a size check,
//! an id check and a queue insert); the compute thread [`Inbox::pop_batch`]es.
//! What does not fit is shed and counted in [`Shed`], never queued.

use std::collections::{HashMap, VecDeque};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::Duration;

use serde::{Deserialize, Serialize};

/// The bounds of an [`Inbox`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Gradients queued per worker; a newer one pushes out its oldest.
    pub grads_per_worker: usize,
    /// Episode reports queued per worker; a newer one pushes out its oldest.
    pub episodes_per_worker: usize,
    /// The largest gradient message taken (bytes): the exact size of one
    /// for this run's networks plus the header's bound.
    pub max_grad_bytes: usize,
    /// The largest episode report taken (bytes).
    pub max_episode_bytes: usize,
    /// All queued payloads together (bytes).
    pub total_bytes: usize,
    /// Liveliness changes queued.
    pub members: usize,
}

impl Limits {
    /// The defaults for a run whose gradient messages are at most
    /// `max_grad_bytes` long and whose workers keep up to `in_flight`
    /// gradients in flight (`TrainConfig::gradients_in_flight`; a worker's
    /// queue holds 4 more than that, so one that keeps to its bound is never
    /// shed).
    pub fn for_gradients_of(max_grad_bytes: usize, in_flight: usize) -> Self {
        Self {
            grads_per_worker: in_flight + 4,
            episodes_per_worker: 64,
            max_grad_bytes,
            max_episode_bytes: 64 << 10,
            // room for 32 workers' full gradient queues, and never under
            // 64 MiB (one largest message)
            total_bytes: (32 * 4 * max_grad_bytes).max(64 << 20),
            members: 4096,
        }
    }
}

/// Messages shed by the inbox, by reason (shown in the progress).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Shed {
    /// Larger than the message kind allows, dropped unread.
    pub oversized: u64,
    /// The key's worker id is not a valid id.
    pub bad_id: u64,
    /// Pushed out of a worker's full queue by a newer message of its own.
    pub overflow: u64,
    /// Dropped because the whole inbox was full.
    pub full: u64,
}

impl Shed {
    /// Total shed.
    pub fn total(&self) -> u64 {
        self.oversized + self.bad_id + self.overflow + self.full
    }
}

/// A message's bytes as the inbox holds them: a `Vec<u8>`, or (in the
/// service) zenoh's buffer itself, so that a payload in shared memory is
/// read in place rather than copied on zenoh's thread.
pub trait Payload: Send {
    /// Its length in bytes (what the limits count).
    fn len(&self) -> usize;

    /// Whether it is empty.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl Payload for Vec<u8> {
    fn len(&self) -> usize {
        Vec::len(self)
    }
}

/// One inbound message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Inbound<P = Vec<u8>> {
    /// A gradient on `grad/<worker>`.
    Grad(String, P),
    /// An episode report on `episode/<worker>`.
    Episode(String, P),
    /// A worker's liveliness token appeared (`true`) or went.
    Member(String, bool),
}

#[derive(Debug)]
struct PeerQueue<P> {
    grads: VecDeque<P>,
    episodes: VecDeque<P>,
}

impl<P> Default for PeerQueue<P> {
    fn default() -> Self {
        Self {
            grads: VecDeque::new(),
            episodes: VecDeque::new(),
        }
    }
}

#[derive(Debug)]
struct State<P> {
    peers: HashMap<String, PeerQueue<P>>,
    // ids with something queued, in service order
    order: VecDeque<String>,
    members: VecDeque<(String, bool)>,
    bytes: usize,
    shed: Shed,
    closed: bool,
}

impl<P> Default for State<P> {
    fn default() -> Self {
        Self {
            peers: HashMap::new(),
            order: VecDeque::new(),
            members: VecDeque::new(),
            bytes: 0,
            shed: Shed::default(),
            closed: false,
        }
    }
}

/// A bounded, fair, multi-producer queue of [`Inbound`] messages.
#[derive(Debug)]
pub struct Inbox<P = Vec<u8>> {
    limits: Limits,
    state: Mutex<State<P>>,
    ready: Condvar,
}

impl<P: Payload> Inbox<P> {
    /// An empty inbox.
    pub fn new(limits: Limits) -> Self {
        Self {
            limits,
            state: Mutex::new(State::default()),
            ready: Condvar::new(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, State<P>> {
        // a panic while holding the lock leaves consistent state behind
        // (every update is a few field writes): keep serving
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Whether a message of `len` bytes of this kind would be taken at all:
    /// lets a caller skip copying a payload that would be shed.
    pub fn admits(&self, episode: bool, len: usize) -> bool {
        len <= if episode {
            self.limits.max_episode_bytes
        } else {
            self.limits.max_grad_bytes
        }
    }

    /// Whether `id`'s queue of this kind is full, so that a message of it
    /// pushed now would push out its oldest: lets a caller put off copying
    /// a payload that may well be shed (a flood).
    pub fn is_full(&self, id: &str, episode: bool) -> bool {
        let s = self.lock();
        s.peers.get(id).is_some_and(|q| {
            if episode {
                q.episodes.len() >= self.limits.episodes_per_worker
            } else {
                q.grads.len() >= self.limits.grads_per_worker
            }
        })
    }

    /// Counts a message refused before it was copied (see [`Self::admits`]).
    pub fn shed_oversized(&self) {
        self.lock().shed.oversized += 1;
    }

    /// Queues a message; never blocks beyond the lock.
    pub fn push(&self, m: Inbound<P>) {
        let mut s = self.lock();
        if s.closed {
            return;
        }
        let (id, payload, episode) = match m {
            Inbound::Member(id, up) => {
                if !proto::keys::valid_id(&id) {
                    s.shed.bad_id += 1;
                } else if s.members.len() >= self.limits.members {
                    s.shed.full += 1;
                } else {
                    s.members.push_back((id, up));
                    self.ready.notify_one();
                }
                return;
            }
            Inbound::Grad(id, p) => (id, p, false),
            Inbound::Episode(id, p) => (id, p, true),
        };
        if !proto::keys::valid_id(&id) {
            s.shed.bad_id += 1;
            return;
        }
        if !self.admits(episode, payload.len()) {
            s.shed.oversized += 1;
            return;
        }
        let cap = if episode {
            self.limits.episodes_per_worker
        } else {
            self.limits.grads_per_worker
        };
        let st = &mut *s;
        // the oldest of this worker's own messages makes room, else the
        // whole inbox must have room
        let mut freed = 0;
        if let Some(q) = st.peers.get_mut(&id) {
            let mine = if episode {
                &mut q.episodes
            } else {
                &mut q.grads
            };
            if mine.len() >= cap {
                freed = mine.pop_front().map_or(0, |o| o.len());
                st.shed.overflow += 1;
            }
        }
        st.bytes -= freed;
        if st.bytes + payload.len() > self.limits.total_bytes {
            st.shed.full += 1;
            return;
        }
        st.bytes += payload.len();
        let q = match st.peers.get_mut(&id) {
            Some(q) => q,
            None => {
                st.order.push_back(id.clone());
                st.peers.entry(id).or_default()
            }
        };
        if episode {
            q.episodes.push_back(payload);
        } else {
            q.grads.push_back(payload);
        }
        self.ready.notify_one();
    }

    /// Up to `max` messages: every queued liveliness change first, then one
    /// message per worker in turn (its episode reports before its
    /// gradients). Waits up to `timeout` for the first; empty on timeout or
    /// once [`Self::close`]d and drained.
    pub fn pop_batch(&self, max: usize, timeout: Duration) -> Vec<Inbound<P>> {
        let deadline = std::time::Instant::now() + timeout;
        let mut s = self.lock();
        while s.members.is_empty() && s.order.is_empty() && !s.closed {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                break;
            }
            s = self
                .ready
                .wait_timeout(s, left)
                .map(|(g, _)| g)
                .unwrap_or_else(|p| p.into_inner().0);
        }
        let mut out = Vec::new();
        while out.len() < max {
            if let Some((id, up)) = s.members.pop_front() {
                out.push(Inbound::Member(id, up));
                continue;
            }
            let Some(id) = s.order.pop_front() else {
                break;
            };
            let st = &mut *s;
            let Some(q) = st.peers.get_mut(&id) else {
                continue;
            };
            let m = if let Some(e) = q.episodes.pop_front() {
                st.bytes -= e.len();
                Inbound::Episode(id.clone(), e)
            } else if let Some(g) = q.grads.pop_front() {
                st.bytes -= g.len();
                Inbound::Grad(id.clone(), g)
            } else {
                st.peers.remove(&id);
                continue;
            };
            if q.episodes.is_empty() && q.grads.is_empty() {
                // nothing left: the id costs nothing until it sends again
                st.peers.remove(&id);
            } else {
                st.order.push_back(id);
            }
            out.push(m);
        }
        out
    }

    /// No more messages will be pushed (they are refused); wakes the
    /// consumer.
    pub fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_all();
    }

    /// What has been shed so far.
    pub fn shed(&self) -> Shed {
        self.lock().shed
    }

    /// Bytes queued now.
    pub fn queued_bytes(&self) -> usize {
        self.lock().bytes
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits {
            grads_per_worker: 3,
            episodes_per_worker: 2,
            max_grad_bytes: 100,
            max_episode_bytes: 10,
            total_bytes: 1000,
            members: 4,
        }
    }

    fn ids(batch: &[Inbound]) -> Vec<String> {
        batch
            .iter()
            .map(|m| match m {
                Inbound::Grad(id, _) => format!("g:{id}"),
                Inbound::Episode(id, _) => format!("e:{id}"),
                Inbound::Member(id, up) => format!("m:{id}:{up}"),
            })
            .collect()
    }

    #[test]
    fn a_flooder_gets_one_turn_per_round_and_only_its_newest_messages() {
        let inbox = Inbox::new(limits());
        for i in 0..20u8 {
            inbox.push(Inbound::Grad("flood".into(), vec![i; 50]));
        }
        inbox.push(Inbound::Grad("a".into(), vec![0; 50]));
        inbox.push(Inbound::Grad("b".into(), vec![0; 50]));
        let b = inbox.pop_batch(4, Duration::ZERO);
        assert_eq!(ids(&b), ["g:flood", "g:a", "g:b", "g:flood"]);
        // the flooder kept only its 3 newest, the others were pushed out
        assert_eq!(b[0], Inbound::Grad("flood".into(), vec![17; 50]));
        assert_eq!(b[3], Inbound::Grad("flood".into(), vec![18; 50]));
        assert_eq!(inbox.shed().overflow, 17);
        assert_eq!(inbox.queued_bytes(), 50);
        let b = inbox.pop_batch(10, Duration::ZERO);
        assert_eq!(ids(&b), ["g:flood"]);
        assert_eq!(inbox.queued_bytes(), 0);
        assert!(inbox.pop_batch(10, Duration::from_millis(1)).is_empty());
    }

    #[test]
    fn memory_is_bounded_in_total_and_per_message() {
        let inbox = Inbox::new(limits());
        // 1000 bytes in all: 10 workers of one 100-byte gradient, then full
        for i in 0..15 {
            inbox.push(Inbound::Grad(format!("w{i}"), vec![0; 100]));
        }
        assert_eq!(inbox.queued_bytes(), 1000);
        assert_eq!(inbox.shed().full, 5);
        // oversized and badly named messages are never queued
        inbox.push(Inbound::Grad("w0".into(), vec![0; 101]));
        inbox.push(Inbound::Episode("w0".into(), vec![0; 11]));
        inbox.push(Inbound::Grad("x".repeat(40_000), vec![0; 10]));
        inbox.push(Inbound::Member("a/b".into(), true));
        let s = inbox.shed();
        assert_eq!((s.oversized, s.bad_id), (2, 2));
        assert!(!inbox.admits(false, 101) && inbox.admits(true, 10));
        // a worker's own overflow frees its room first: w0 replaces its
        // gradient although the inbox is full
        inbox.push(Inbound::Grad("w0".into(), vec![1; 100]));
        inbox.push(Inbound::Grad("w0".into(), vec![2; 100]));
        assert_eq!(inbox.shed().full, 5 + 2);
        for _ in 0..3 {
            inbox.push(Inbound::Member("m".into(), true));
        }
        for _ in 0..3 {
            inbox.push(Inbound::Member("m".into(), false));
        }
        assert_eq!(inbox.shed().full, 7 + 2, "4 liveliness changes queue");
        let b = inbox.pop_batch(100, Duration::ZERO);
        assert_eq!(b.len(), 4 + 10);
        assert_eq!(inbox.queued_bytes(), 0);
    }

    #[test]
    fn liveliness_first_then_a_workers_episodes_before_its_gradients() {
        let inbox = Inbox::new(limits());
        inbox.push(Inbound::Grad("a".into(), vec![0; 5]));
        inbox.push(Inbound::Episode("a".into(), vec![0; 5]));
        inbox.push(Inbound::Episode("b".into(), vec![0; 5]));
        inbox.push(Inbound::Member("c".into(), true));
        for i in 0..3 {
            inbox.push(Inbound::Episode("b".into(), vec![i; 5]));
        }
        assert_eq!(inbox.shed().overflow, 2, "b keeps its 2 newest reports");
        let b = inbox.pop_batch(100, Duration::ZERO);
        assert_eq!(ids(&b), ["m:c:true", "e:a", "e:b", "g:a", "e:b"]);
        assert_eq!(b[4], Inbound::Episode("b".into(), vec![2; 5]));
    }

    #[test]
    fn a_waiting_consumer_is_woken_by_a_push_and_by_close() {
        let inbox = std::sync::Arc::new(Inbox::new(limits()));
        let i2 = inbox.clone();
        let t = std::thread::spawn(move || i2.pop_batch(10, Duration::from_secs(600)));
        inbox.push(Inbound::Grad("a".into(), vec![0; 5]));
        assert_eq!(ids(&t.join().unwrap()), ["g:a"]);
        let i2 = inbox.clone();
        let t = std::thread::spawn(move || i2.pop_batch(10, Duration::from_secs(600)));
        inbox.close();
        assert!(t.join().unwrap().is_empty());
    }
}
