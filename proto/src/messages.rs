//! The messages.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// A worker's gradient for one segment (binary).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Gradient {
    /// Weights version the gradient was computed on.
    pub base_version: u64,
    /// Incarnation of the server whose weights those were.
    pub incarnation: u64,
    /// The worker's own gradient counter, acknowledged in [`Weights::acks`].
    pub seq: u64,
    /// Steps in the segment.
    pub steps: u32,
    /// Segment length eq. (5) asked for.
    pub period: u32,
    /// Reward so far in the worker's current episode (`C_v`).
    pub episode_reward: f64,
    /// The segment's loss terms, per step (for the curves).
    pub losses: Losses,
    /// The flat gradient (travels as raw bytes, not in the bincode body).
    #[serde(skip)]
    pub grad: Vec<f32>,
    /// Its sender wants the weights that include it (the last gradient of
    /// a worker's round, which the worker takes new weights after): the
    /// server broadcasts once it is applied. Travels as a flag of the
    /// message's kind byte, not in the bincode body.
    #[serde(skip)]
    pub wants_weights: bool,
}

/// A segment's A3C loss terms, each a mean per step (the server shows the
/// mean of recent gradients' in its progress and curves).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Losses {
    /// `−log π(a|s)·(R − V)`, `V` held fixed.
    pub policy: f32,
    /// `(R − V)²`.
    pub critic: f32,
    /// The policy's entropy `H[π(·|s)]`.
    pub entropy: f32,
}

impl Losses {
    /// Whether every term is a finite number.
    pub fn is_finite(&self) -> bool {
        self.policy.is_finite() && self.critic.is_finite() && self.entropy.is_finite()
    }
}

/// The mean of several [`Losses`], term by term, taken as they come.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LossesMean {
    sum: [f64; 3],
    n: u64,
}

impl LossesMean {
    /// Takes `l` in.
    pub fn add(&mut self, l: Losses) {
        for (s, v) in self.sum.iter_mut().zip([l.policy, l.critic, l.entropy]) {
            *s += f64::from(v);
        }
        self.n += 1;
    }

    /// The mean of what was taken in since the last `take` (none when
    /// nothing was), and a fresh start.
    pub fn take(&mut self) -> Option<Losses> {
        let Self { sum, n } = std::mem::take(self);
        (n > 0).then(|| {
            let k = n as f64;
            Losses {
                policy: (sum[0] / k) as f32,
                critic: (sum[1] / k) as f32,
                entropy: (sum[2] / k) as f32,
            }
        })
    }
}

/// The current weights (binary).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Weights {
    /// Version: gradients applied so far.
    pub version: u64,
    /// Random id of this server process: a restarted server may go back to
    /// an older version, and workers must take its weights all the same.
    pub incarnation: u64,
    /// Episodes counted.
    pub episodes: u64,
    /// The last gradient `seq` processed from each worker.
    pub acks: BTreeMap<String, u64>,
    /// The flat weights (raw bytes on the wire).
    #[serde(skip)]
    pub weights: Vec<f32>,
}

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EpisodeEnd {
    /// Reward reached the target.
    Target,
    /// Fell backward.
    Backward,
    /// Fell forward (spring).
    Forward,
    /// The body outran the swing leg (servo).
    Stumble,
    /// The stance foot would leave the ground (servo).
    Liftoff,
    /// A step timed out.
    Timeout,
}

/// One finished episode (JSON).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeReport {
    /// The worker's own episode counter, from 0.
    pub index: u64,
    /// Reward (completed steps).
    pub reward: f64,
    /// Steps attempted.
    pub steps: u64,
    /// How it ended.
    pub end: EpisodeEnd,
    /// Mean step time (s).
    pub mean_step_time: f64,
    /// Distance walked (m).
    pub distance: f64,
    /// Weights version the worker held at the end.
    pub version: u64,
    /// The worker's current segment length.
    pub period: u32,
    /// Messages this worker has refused so far (weights, control).
    #[serde(default)]
    pub dropped: u64,
    /// Weights fetches (queries) of this worker so far that brought no
    /// weights.
    #[serde(default)]
    pub fetches_failed: u64,
}

/// Messages dropped by the server, by reason.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Rejections {
    /// Not decodable: bad magic, truncated, bad body.
    pub malformed: u64,
    /// Another run id.
    pub foreign_run: u64,
    /// Another protocol version.
    pub wrong_version: u64,
    /// A vector of the wrong length.
    pub wrong_length: u64,
    /// A NaN or infinity.
    pub non_finite: u64,
    /// Older than the configured staleness bound.
    pub stale: u64,
    /// Larger than the size limit.
    pub oversized: u64,
    /// Shed by the server's bounded inbox: pushed out by a newer message of
    /// the same worker, or the inbox was full.
    pub shed: u64,
}

impl Rejections {
    /// Total dropped.
    pub fn total(&self) -> u64 {
        self.malformed
            + self.foreign_run
            + self.wrong_version
            + self.wrong_length
            + self.non_finite
            + self.stale
            + self.oversized
            + self.shed
    }
}

/// The run's state, a few times a second (JSON).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Progress {
    /// Episodes counted.
    pub episodes: u64,
    /// The training cycle.
    pub total_episodes: u64,
    /// Weights version.
    pub version: u64,
    /// Seconds since the server started this incarnation.
    pub elapsed_s: f64,
    /// Gradients applied per second (recent).
    pub updates_per_s: f64,
    /// Simulated steps per second over all workers (recent).
    pub steps_per_s: f64,
    /// Mean reward of the last 20 episodes.
    pub mean_reward: f64,
    /// Best episode reward so far.
    pub best_reward: f64,
    /// First episode whose reward reached the target.
    pub first_at_target: Option<u64>,
    /// Workers alive (liveliness).
    pub workers_alive: u32,
    /// Bipeds each worker process simulates (`train.walkers_per_worker`;
    /// 0 from a server that predates the field).
    #[serde(default)]
    pub walkers_per_worker: u32,
    /// Mean staleness (versions) of recent gradients.
    pub staleness_mean: f64,
    /// Largest staleness seen recently.
    pub staleness_max: u64,
    /// Each worker's current segment length.
    pub periods: BTreeMap<String, u32>,
    /// Gradients applied per worker since this server incarnation started.
    #[serde(default)]
    pub gradients: BTreeMap<String, u64>,
    /// Messages each worker has refused (weights, control), as it last
    /// reported.
    #[serde(default)]
    pub worker_dropped: BTreeMap<String, u64>,
    /// Steps the deterministic policy walked at the last judgement.
    pub judged_steps: Option<u64>,
    /// Episodes counted when a judged policy first walked the goal.
    pub solved_at: Option<u64>,
    /// Dropped messages by reason.
    pub rejected: Rejections,
    /// Weights messages the broadcaster has published (each leaves the
    /// server once per directly connected peer that subscribes: a worker,
    /// or a router for all of its host's).
    #[serde(default)]
    pub weights_sent: u64,
    /// Weights messages replaced by newer ones before the broadcaster sent
    /// them.
    #[serde(default)]
    pub weights_superseded: u64,
    /// Weights broadcasts that took over a second (a subscriber not
    /// reading) or failed.
    #[serde(default)]
    pub weights_stalled: u64,
    /// Mean loss terms per step of the gradients applied since the last
    /// progress message (none when none were).
    #[serde(default)]
    pub losses: Option<Losses>,
    /// The policy's σ of each action (in `[−1, 1]` units) at the judge's
    /// start state.
    #[serde(default)]
    pub sigma: Vec<f64>,
    /// What goes through shared memory, as the server planned it for the
    /// memlock limit (`net::shm::Plan::describe`); empty from an older
    /// server.
    #[serde(default)]
    pub shared_memory: String,
    /// Whether the memlock limit cut that plan down from everything.
    #[serde(default)]
    pub shared_memory_cut: bool,
    /// Whether the plan puts the workers' gradients through shared memory.
    #[serde(default)]
    pub shm_gradients_planned: bool,
    /// Gradients that arrived through shared memory since this server
    /// incarnation started.
    #[serde(default)]
    pub shm_gradients: u64,
    /// Shared-memory messages to the server that zenoh could not read
    /// (and dropped).
    #[serde(default)]
    pub shm_read_failures: u64,
    /// Weights messages whose shared-memory buffer died before they went
    /// out (encoded afresh, or sent as a plain copy).
    #[serde(default)]
    pub weights_dead: u64,
    /// Weights fetches of all workers that brought no weights, as each
    /// last reported.
    #[serde(default)]
    pub weights_fetch_failed: u64,
    /// Whether training has finished.
    pub done: bool,
}

/// Orders from the server (JSON).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "command", rename_all = "lowercase")]
pub enum Control {
    /// Training is over: workers stop.
    Stop,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn losses_mean_is_term_by_term_and_starts_afresh_at_each_take() {
        let mut m = LossesMean::default();
        assert_eq!(m.take(), None);
        m.add(Losses {
            policy: 1.0,
            critic: 2.0,
            entropy: -1.0,
        });
        m.add(Losses {
            policy: 3.0,
            critic: 0.0,
            entropy: -2.0,
        });
        assert_eq!(
            m.take(),
            Some(Losses {
                policy: 2.0,
                critic: 1.0,
                entropy: -1.5
            })
        );
        assert_eq!(m.take(), None);
    }
}
