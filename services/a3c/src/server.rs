//! The server's state machine, free of zenoh: decode, apply, count, judge.
//! `param-server` feeds it what zenoh delivers; [`crate::local`] feeds it
//! the workers' messages in a fixed order.

use std::collections::{BTreeMap, VecDeque};
use std::time::Instant;

use agent::checkpoint::Checkpoint;
use agent::{Judgement, Learner, Policy, Record};
use proto::{DecodeError, EpisodeReport, Progress, Rejections};
use run_config::RunConfig;
use runs::{JudgedLine, MetricLine};

use crate::inbox::Shed;
use crate::A3cError;

/// What the weights' broadcaster did (the service's publisher thread
/// counts it; the progress shows it).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BroadcastStats {
    /// Messages published.
    pub sent: u64,
    /// Messages replaced by a newer one before they were sent.
    pub superseded: u64,
    /// Publishes that took longer than the broadcaster's stall bound or
    /// failed.
    pub stalled: u64,
}

/// At most this many distinct worker ids are tracked (acks, periods,
/// liveliness), so that a peer inventing ids cannot grow the server's memory
/// or the weights message without bound.
pub const MAX_MEMBERS: usize = 1024;

fn bounded_insert<V>(map: &mut BTreeMap<String, V>, key: &str, value: V) {
    // a known worker (every message but its first) costs no allocation
    if let Some(v) = map.get_mut(key) {
        *v = value;
    } else if map.len() < MAX_MEMBERS {
        map.insert(key.to_string(), value);
    }
}

/// Keeps an occasional task (judging) to at most `share` of a core: after
/// a run that kept its thread busy for `d` (its CPU time, so that a core
/// shared with other threads does not stretch the pause), the next may
/// start `d / share - d` after it ended.
#[derive(Debug, Clone, Copy)]
pub struct Pace {
    share: f64,
    next: Option<Instant>,
}

impl Pace {
    /// A pace that allows `share` (0, 1] of the time.
    pub fn new(share: f64) -> Self {
        Self {
            share: share.clamp(1e-3, 1.0),
            next: None,
        }
    }

    /// Whether the task may run at `now`.
    pub fn allows(&self, now: Instant) -> bool {
        self.next.is_none_or(|t| now >= t)
    }

    /// The task ended at `end`, busy for `busy`.
    pub fn took(&mut self, end: Instant, busy: std::time::Duration) {
        let d = busy.as_secs_f64();
        self.next = Some(end + std::time::Duration::from_secs_f64(d / self.share - d));
    }
}

/// What the server knows: the zenoh-free state machine of the parameter
/// server.
#[derive(Debug)]
pub struct ServerState {
    /// Run configuration.
    cfg: RunConfig,
    /// Weights, version, optimizer.
    learner: Learner,
    /// For the final model and σ (judging has its own, on its thread).
    policy: Policy,
    /// This process's random id.
    incarnation: u64,
    /// Episodes counted.
    episodes: u64,
    /// Dropped messages.
    rejected: Rejections,
    /// Members alive.
    alive: BTreeMap<String, bool>,
    /// Latest segment length per worker.
    periods: BTreeMap<String, u32>,
    /// Gradients applied per worker (this incarnation).
    gradients: BTreeMap<String, u64>,
    /// Messages each worker has refused, as it last reported.
    worker_dropped: BTreeMap<String, u64>,
    /// Weights fetches of each worker that brought none, as it last
    /// reported.
    worker_fetches_failed: BTreeMap<String, u64>,
    /// Last gradient seq processed per worker.
    acks: BTreeMap<String, u64>,
    recent_rewards: VecDeque<f64>,
    /// Rewards and judgements by the one judging rule (`agent::judge`).
    record: Record,
    staleness: VecDeque<u64>,
    /// The buffer every gradient is decoded into.
    scratch: Vec<f32>,
    /// `train.apply = "sum"`: the sum of this round's gradients, and what
    /// to count for each once it is applied (worker, period, steps,
    /// staleness).
    sum: Vec<f32>,
    summed: Vec<(String, u32, u32, u64, proto::Losses)>,
    /// The applied gradients' loss terms since the last progress.
    losses: proto::LossesMean,
    rate: VecDeque<(Instant, u64, u64)>,
    steps_total: u64,
    /// Start of this incarnation.
    started: Instant,
    /// Weights (or acks) changed since the last broadcast (the drivers
    /// send the first weights themselves).
    dirty: bool,
    /// A counted episode made a judgement due and none has been taken since.
    judge_wanted: bool,
    /// A gradient whose sender wants the weights that include it
    /// (`Gradient::wants_weights`) was acknowledged since the last
    /// broadcast: broadcast now.
    wanted: bool,
    /// What the inbox shed (the service's, [`Self::observe`]).
    shed: Shed,
    /// What the weights broadcaster did (the service's, [`Self::observe`]).
    broadcast: BroadcastStats,
}

/// A judgement recorded: it, its line of `judged.jsonl`, and whether
/// its weights became the model's.
#[derive(Debug, Clone)]
pub struct Recorded {
    /// The judgement.
    pub judgement: Judgement,
    /// Its line.
    pub line: JudgedLine,
    /// Whether the model's weights are now its (it walked at least as far
    /// as any before: write the model).
    pub better_model: bool,
}

/// Why a gradient was not applied.
#[derive(Debug, Clone, PartialEq)]
pub enum GradOutcome {
    /// Applied; the staleness it had.
    Applied(u64),
    /// Dropped and counted.
    Dropped(String),
}

impl ServerState {
    /// A fresh or resumed state.
    pub fn new(
        cfg: RunConfig,
        resume: Option<Checkpoint>,
        incarnation: u64,
    ) -> Result<Self, A3cError> {
        let policy = Policy::new(&cfg.agent, &cfg.walker, cfg.run.seed)?;
        let mut learner = Learner::new(&cfg.agent, &policy)?;
        let mut episodes = 0;
        let mut record = Record::new(agent::JudgeRule::of(&cfg.train), cfg.agent.target_reward);
        if let Some(ck) = resume {
            if ck.weights.len() != learner.weights.len() {
                return Err(A3cError::Checkpoint(format!(
                    "the checkpoint has {} weights but the config's networks have {}: it belongs to another configuration",
                    ck.weights.len(),
                    learner.weights.len()
                )));
            }
            if ck.optimizer.config.kind != cfg.agent.optimizer.kind {
                return Err(A3cError::Checkpoint(format!(
                    "the checkpoint's optimizer is {:?} but the config's agent.optimizer.kind is {:?}: their moments do not carry over; resume with the checkpoint's kind, or start a new run (another run.name or run directory)",
                    ck.optimizer.config.kind,
                    cfg.agent.optimizer.kind
                )));
            }
            learner.weights = ck.weights;
            learner.version = ck.version;
            learner.optimizer = ck.optimizer;
            // the moments carry over; the settings are the config's
            learner.optimizer.config = cfg.agent.optimizer;
            episodes = ck.episodes;
            record.restore(ck.learnt);
        }
        let version0 = learner.version;
        Ok(Self {
            record,
            cfg,
            learner,
            policy,
            incarnation,
            episodes,
            rejected: Rejections::default(),
            alive: BTreeMap::new(),
            periods: BTreeMap::new(),
            gradients: BTreeMap::new(),
            worker_dropped: BTreeMap::new(),
            worker_fetches_failed: BTreeMap::new(),
            acks: BTreeMap::new(),
            recent_rewards: VecDeque::new(),
            staleness: VecDeque::new(),
            scratch: Vec::new(),
            sum: Vec::new(),
            summed: Vec::new(),
            losses: proto::LossesMean::default(),
            // the first progress's rates count from the start (an
            // in-process run may end before a second one)
            rate: VecDeque::from([(Instant::now(), version0, 0)]),
            steps_total: 0,
            started: Instant::now(),
            dirty: false,
            judge_wanted: false,
            wanted: false,
            shed: Shed::default(),
            broadcast: BroadcastStats::default(),
        })
    }

    fn count(&mut self, e: &DecodeError) {
        let r = &mut self.rejected;
        match e {
            DecodeError::Malformed(_) | DecodeError::BadMagic | DecodeError::WrongKind { .. } => {
                r.malformed += 1
            }
            DecodeError::Oversized(_) => r.oversized += 1,
            DecodeError::WrongVersion { .. } => r.wrong_version += 1,
            DecodeError::ForeignRun { .. } => r.foreign_run += 1,
            DecodeError::WrongLength { .. } => r.wrong_length += 1,
            DecodeError::NonFinite(_) => r.non_finite += 1,
        }
    }

    /// A gradient arrived on `grad/<worker>`.
    pub fn on_gradient(&mut self, worker: &str, bytes: &[u8]) -> GradOutcome {
        self.on_gradient_parts(worker, &[bytes])
    }

    /// A gradient arrived on `grad/<worker>` in parts (the fragments zenoh
    /// delivered, decoded without being joined).
    pub fn on_gradient_parts(&mut self, worker: &str, parts: &[&[u8]]) -> GradOutcome {
        if !proto::keys::valid_id(worker) {
            self.rejected.malformed += 1;
            return GradOutcome::Dropped("the key's worker id is not a valid id".into());
        }
        let n = self.learner.weights.len();
        let mut grad = std::mem::take(&mut self.scratch);
        let outcome = self.gradient_in(worker, parts, n, &mut grad);
        self.scratch = grad;
        outcome
    }

    fn gradient_in(
        &mut self,
        worker: &str,
        parts: &[&[u8]],
        n: usize,
        grad: &mut Vec<f32>,
    ) -> GradOutcome {
        let g = match proto::decode_gradient_into(parts, &self.cfg.run.name, Some(n), grad) {
            Ok((_, g)) => g,
            Err(e) => {
                self.count(&e);
                return GradOutcome::Dropped(e.to_string());
            }
        };
        self.ack(worker, g.seq);
        self.dirty = true;
        self.wanted |= g.wants_weights;
        if g.incarnation != self.incarnation {
            self.rejected.stale += 1;
            return GradOutcome::Dropped("computed on another server incarnation's weights".into());
        }
        if g.base_version > self.learner.version {
            // no weights of that version were ever sent: a forged claim of
            // staleness 0
            self.rejected.malformed += 1;
            return GradOutcome::Dropped(format!(
                "computed on version {} but the weights are at {}",
                g.base_version, self.learner.version
            ));
        }
        let staleness = self.learner.version - g.base_version;
        let bound = self.cfg.train.max_staleness;
        if bound > 0 && staleness > bound {
            self.rejected.stale += 1;
            return GradOutcome::Dropped(format!("staleness {staleness} over {bound}"));
        }
        if self.cfg.train.apply == run_config::ApplyMode::Sum {
            // summed now, applied as one step by `flush` at the end of the
            // round; counted once that step is taken
            if self.sum.len() != grad.len() {
                self.sum = vec![0.0; grad.len()];
            }
            for (s, g) in self.sum.iter_mut().zip(grad.iter()) {
                *s += g;
            }
            self.summed
                .push((worker.to_string(), g.period, g.steps, staleness, g.losses));
            return GradOutcome::Applied(staleness);
        }
        if let Err(e) = self.learner.apply(grad) {
            self.rejected.non_finite += 1;
            return GradOutcome::Dropped(e.to_string());
        }
        self.dirty = true;
        self.count_applied(worker, g.period, g.steps, staleness, g.losses);
        GradOutcome::Applied(staleness)
    }

    /// `train.apply = "sum"`: one optimizer step with the sum of the
    /// gradients taken since the last flush (a no-op otherwise, or when
    /// none were); a sum the optimizer refuses drops them all, counted.
    pub fn flush(&mut self) {
        if self.summed.is_empty() {
            return;
        }
        let summed = std::mem::take(&mut self.summed);
        let r = self.learner.apply(&self.sum);
        self.sum.fill(0.0);
        match r {
            Ok(_) => {
                self.dirty = true;
                for (w, period, steps, staleness, losses) in summed {
                    self.count_applied(&w, period, steps, staleness, losses);
                }
            }
            Err(e) => {
                self.rejected.non_finite += summed.len() as u64;
                tracing::debug!("dropped a sum of {} gradients: {e}", summed.len());
            }
        }
    }

    fn count_applied(
        &mut self,
        worker: &str,
        period: u32,
        steps: u32,
        staleness: u64,
        losses: proto::Losses,
    ) {
        self.losses.add(losses);
        bounded_insert(&mut self.periods, worker, period);
        let n = self.gradients.get(worker).copied().unwrap_or(0) + 1;
        bounded_insert(&mut self.gradients, worker, n);
        self.steps_total += steps as u64;
        self.staleness.push_back(staleness);
        if self.staleness.len() > 100 {
            self.staleness.pop_front();
        }
    }

    /// Records the last gradient `seq` of `worker` for the weights' acks,
    /// which hold at most [`proto::MAX_ACKS`] ids (so that the weights
    /// header fits by design). When full, a live worker takes the place of
    /// an id with no liveliness token; an id without one gets no ack.
    fn ack(&mut self, worker: &str, seq: u64) {
        if let Some(v) = self.acks.get_mut(worker) {
            *v = seq;
            return;
        }
        if self.acks.len() >= proto::MAX_ACKS {
            if !self.alive.contains_key(worker) {
                return;
            }
            let Some(k) = self
                .acks
                .keys()
                .find(|k| !self.alive.contains_key(*k))
                .cloned()
            else {
                return;
            };
            self.acks.remove(&k);
        }
        self.acks.insert(worker.to_string(), seq);
    }

    /// Every message dropped: by this state and by the inbox before it.
    pub fn rejections(&self) -> Rejections {
        let mut r = self.rejected.clone();
        r.oversized += self.shed.oversized;
        r.malformed += self.shed.bad_id;
        r.shed += self.shed.overflow + self.shed.full;
        r
    }

    /// An episode report arrived; returns the metrics line if it counted.
    /// Once the cycle is finished none counts (a round's episodes after
    /// the cycle's last one); a counted episode that makes a judgement due
    /// leaves it wanted until one is taken ([`Self::take_judgement`]).
    pub fn on_episode(&mut self, worker: &str, bytes: &[u8]) -> Option<MetricLine> {
        if self.finished() {
            return None;
        }
        if !proto::keys::valid_id(worker) {
            self.rejected.malformed += 1;
            return None;
        }
        let rep: EpisodeReport = match proto::decode_json(bytes, &self.cfg.run.name) {
            Ok((_, r)) => r,
            Err(e) => {
                self.count(&e);
                return None;
            }
        };
        if !(rep.reward.is_finite() && rep.mean_step_time.is_finite() && rep.distance.is_finite()) {
            self.rejected.non_finite += 1;
            return None;
        }
        self.episodes += 1;
        bounded_insert(&mut self.worker_dropped, worker, rep.dropped);
        bounded_insert(&mut self.worker_fetches_failed, worker, rep.fetches_failed);
        self.recent_rewards.push_back(rep.reward);
        if self.recent_rewards.len() > 20 {
            self.recent_rewards.pop_front();
        }
        self.record.on_episode(self.episodes, rep.reward);
        self.judge_wanted |= self.record.due(self.episodes);
        Some(MetricLine::of(
            self.episodes,
            worker,
            self.learner.version,
            self.seconds(),
            &rep,
        ))
    }

    /// The judgement wanted, if one is: where the current weights stand
    /// (several due since the last one become this one).
    pub fn take_judgement(&mut self) -> Option<agent::JudgedAt> {
        std::mem::take(&mut self.judge_wanted).then(|| self.judged_at())
    }

    /// Judges the current weights here, if a judgement is wanted, with
    /// `judge` (a policy of the run's shape, whose weights it overwrites),
    /// and records it ([`Record::judge`]).
    pub fn judge_wanted_now(&mut self, judge: &Policy) -> Result<Option<Recorded>, A3cError> {
        let Some(at) = self.take_judgement() else {
            return Ok(None);
        };
        let before = self.record.model_judged_steps();
        let j = self
            .record
            .judge(judge, &self.cfg.walker, &self.learner.weights, at)?;
        Ok(Some(self.recorded(j, before)))
    }

    /// Records a judgement of `weights` made elsewhere (the judge thread):
    /// the best ones become the model's ([`Record::note`]).
    pub fn record_judgement(&mut self, judgement: Judgement, weights: &[f32]) -> Recorded {
        let before = self.record.model_judged_steps();
        self.record.note(&judgement, weights);
        self.recorded(judgement, before)
    }

    /// A judgement just noted, with its line of `judged.jsonl`; `before`
    /// is the model's judged steps before it.
    fn recorded(&self, judgement: Judgement, before: Option<u64>) -> Recorded {
        let line = JudgedLine {
            episode: judgement.episode,
            version: judgement.version,
            steps: judgement.steps_walked,
            env_steps: judgement.env_steps,
            seconds: self.seconds(),
        };
        Recorded {
            better_model: self.record.model_judged_steps() > before,
            judgement,
            line,
        }
    }

    /// Seconds since this incarnation started.
    pub fn seconds(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    /// Whether to send the weights now: always when `force`, else when
    /// they (or the acks) changed since the last broadcast and a worker
    /// asked for them (`Gradient::wants_weights`) or `overdue`. A yes
    /// clears the cue.
    pub fn take_broadcast(&mut self, force: bool, overdue: bool) -> bool {
        let due = force || (self.dirty && (self.wanted || overdue));
        if due {
            self.dirty = false;
            self.wanted = false;
        }
        due
    }

    /// What only the service's threads count, for the progress and the
    /// summary: what its inbox shed and what its broadcaster did.
    pub fn observe(&mut self, shed: Shed, broadcast: BroadcastStats) {
        self.shed = shed;
        self.broadcast = broadcast;
    }

    /// `model.safetensors`: the best judged weights, else the current ones.
    pub fn model_bytes(&self) -> Result<Vec<u8>, A3cError> {
        let weights = self.record.model_weights(&self.learner.weights);
        self.policy.net.set_weights(weights)?;
        Ok(agent::model::encode(&self.policy, &self.cfg.hash())?)
    }

    /// The run's configuration.
    pub fn config(&self) -> &RunConfig {
        &self.cfg
    }

    /// The current weights.
    pub fn weights(&self) -> &[f32] {
        &self.learner.weights
    }

    /// The current weights' version and the episodes counted: where a
    /// checkpoint would stand.
    pub fn at(&self) -> (u64, u64) {
        (self.learner.version, self.episodes)
    }

    /// Rewards and judgements.
    pub fn record(&self) -> &Record {
        &self.record
    }

    /// Gradients applied per worker (this incarnation).
    pub fn applied(&self) -> &BTreeMap<String, u64> {
        &self.gradients
    }

    /// A liveliness change of a worker.
    /// A worker that goes is forgotten (its entry, ack and period), so
    /// that departed ids never fill the per-worker maps.
    pub fn on_member(&mut self, id: &str, alive: bool) {
        if !proto::keys::valid_id(id) {
            self.rejected.malformed += 1;
        } else if alive {
            bounded_insert(&mut self.alive, id, true);
        } else {
            self.alive.remove(id);
            self.acks.remove(id);
            self.periods.remove(id);
        }
    }

    /// Workers with a liveliness token.
    pub fn workers_alive(&self) -> usize {
        self.alive.values().filter(|&&a| a).count()
    }

    /// Whether training is over.
    pub fn finished(&self) -> bool {
        self.record.finished(self.episodes, self.cfg.train.episodes)
    }

    /// Environment steps in the gradients applied by this incarnation.
    pub fn steps(&self) -> u64 {
        self.steps_total
    }

    /// Where the current weights stand, for a judgement of them.
    pub fn judged_at(&self) -> agent::JudgedAt {
        agent::JudgedAt {
            version: self.learner.version,
            episodes: self.episodes,
            env_steps: self.steps_total,
        }
    }

    /// The checkpoint of the current state.
    pub fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            version: self.learner.version,
            episodes: self.episodes,
            shape: self.policy.net.shape().clone(),
            weights: self.learner.weights.clone(),
            optimizer: self.learner.optimizer.clone(),
            rng_state: self.incarnation.to_le_bytes().to_vec(),
            config_hash: self.cfg.hash(),
            learnt: self.record.learnt(),
            config: self.cfg.to_toml(),
        }
    }

    /// The run's summary (`summary.json`) now: `completed` when the cycle
    /// ended, `resumed_from` the checkpoint's version and episodes.
    pub fn summary(&self, completed: bool, resumed_from: Option<(u64, u64)>) -> runs::Summary {
        runs::Summary {
            run: self.cfg.run.name.clone(),
            in_process: false,
            episodes: self.episodes,
            version: self.learner.version,
            steps: self.steps(),
            solved_at: self.record.solved_at,
            solved_env_steps: self.record.solved_env_steps,
            first_at_target: self.record.first_at_target,
            model_judged_steps: self.record.model_judged_steps(),
            completed,
            resumed_from,
            rejected: self.rejections(),
            worker_dropped: self.worker_dropped.clone(),
            wall_s: self.seconds(),
        }
    }

    /// The current weights message's header (its vector is the learner's
    /// weights).
    pub fn weights_meta(&self) -> proto::Weights {
        proto::Weights {
            version: self.learner.version,
            incarnation: self.incarnation,
            episodes: self.episodes,
            acks: self.acks.clone(),
            weights: Vec::new(),
        }
    }

    /// The current weights message, as bytes (`net.wire`), sent as
    /// `sender`.
    pub fn encode_weights(&self, sender: &proto::Envelope) -> Vec<u8> {
        proto::encode_weights_from(
            sender,
            &self.weights_meta(),
            &self.learner.weights,
            self.cfg.net.dtype(),
        )
    }

    /// The progress message now.
    pub fn progress(&mut self, done: bool) -> Progress {
        let now = Instant::now();
        self.rate
            .push_back((now, self.learner.version, self.steps_total));
        while self.rate.len() > 2 && now.duration_since(self.rate[0].0).as_secs_f64() > 3.0 {
            self.rate.pop_front();
        }
        let (t0, v0, s0) = self.rate[0];
        let dt = now.duration_since(t0).as_secs_f64();
        let (ups, sps) = if dt > 0.0 {
            (
                (self.learner.version - v0) as f64 / dt,
                (self.steps_total - s0) as f64 / dt,
            )
        } else {
            (0.0, 0.0)
        };
        let n = self.recent_rewards.len().max(1) as f64;
        let stale_n = self.staleness.len().max(1) as f64;
        // a shape the kernel refuses cannot happen (the learner's weights
        // are the policy's); no σ rather than no progress if it did
        let sigma = self
            .policy
            .sigma_at(&self.learner.weights, self.record.rule.theta_dot0)
            .unwrap_or_default();
        Progress {
            episodes: self.episodes,
            total_episodes: self.cfg.train.episodes,
            version: self.learner.version,
            elapsed_s: self.started.elapsed().as_secs_f64(),
            updates_per_s: ups,
            steps_per_s: sps,
            mean_reward: self.recent_rewards.iter().sum::<f64>() / n,
            best_reward: self.record.best_reward,
            first_at_target: self.record.first_at_target,
            workers_alive: self.workers_alive() as u32,
            walkers_per_worker: self.cfg.train.walkers_per_worker as u32,
            staleness_mean: self.staleness.iter().sum::<u64>() as f64 / stale_n,
            staleness_max: self.staleness.iter().copied().max().unwrap_or(0),
            periods: self.periods.clone(),
            gradients: self.gradients.clone(),
            worker_dropped: self.worker_dropped.clone(),
            judged_steps: self.record.judged_steps,
            solved_at: self.record.solved_at,
            rejected: self.rejections(),
            weights_sent: self.broadcast.sent,
            weights_superseded: self.broadcast.superseded,
            weights_stalled: self.broadcast.stalled,
            losses: self.losses.take(),
            sigma,
            weights_fetch_failed: self.worker_fetches_failed.values().sum(),
            // the zenoh adapter's to fill in
            shared_memory: String::new(),
            shared_memory_cut: false,
            shm_gradients_planned: false,
            shm_gradients: 0,
            shm_read_failures: 0,
            weights_dead: 0,
            done,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn core() -> ServerState {
        let mut cfg = RunConfig::default();
        cfg.agent.hidden = vec![8, 6];
        cfg.run.name = "r".into();
        ServerState::new(cfg, None, 42).unwrap()
    }

    fn grad(c: &ServerState, seq: u64, base: u64, incarnation: u64, value: f32) -> Vec<u8> {
        let env = proto::Envelope {
            run: "r".into(),
            sender: "w".into(),
        };
        proto::encode_gradient(
            &env,
            &proto::Gradient {
                base_version: base,
                incarnation,
                seq,
                steps: 3,
                period: 10,
                episode_reward: 0.0,
                losses: Default::default(),
                grad: vec![value; c.learner.weights.len()],
                wants_weights: false,
            },
        )
    }

    #[test]
    fn a_gradient_whose_sender_wants_the_weights_asks_for_a_broadcast() {
        let mut c = core();
        let env = proto::Envelope {
            run: "r".into(),
            sender: "w".into(),
        };
        let with = |c: &ServerState, seq, wants_weights| {
            let mut parts = grad(c, seq, 0, 42, 0.1);
            let (_, mut g) = proto::decode_gradient(&parts, "r", None).unwrap();
            g.wants_weights = wants_weights;
            parts = proto::encode_gradient(&env, &g);
            parts
        };
        c.dirty = false;
        let m = with(&c, 1, false);
        assert!(matches!(c.on_gradient("w", &m), GradOutcome::Applied(_)));
        assert!(c.dirty && !c.wanted, "mid-round: no cue");
        let m = with(&c, 2, true);
        assert!(matches!(c.on_gradient("w", &m), GradOutcome::Applied(_)));
        assert!(c.wanted, "the round's last");
        // a wanted gradient that is dropped still asks: its sender waits
        // for the ack
        c.wanted = false;
        let mut m = with(&c, 3, true);
        let (_, mut g) = proto::decode_gradient(&m, "r", None).unwrap();
        g.incarnation = 7;
        m = proto::encode_gradient(&env, &g);
        assert!(matches!(c.on_gradient("w", &m), GradOutcome::Dropped(_)));
        assert!(c.wanted);
    }

    #[test]
    fn apply_sum_takes_one_step_with_the_rounds_sum_and_counts_every_gradient() {
        let mut each = core();
        let mut sum = core();
        sum.cfg.train.apply = run_config::ApplyMode::Sum;
        let mut once = core();
        for (seq, v) in [(1, 0.1f32), (2, -0.3), (3, 0.05)] {
            assert_eq!(
                each.on_gradient("w", &grad(&each, seq, 0, 42, v)),
                GradOutcome::Applied(seq - 1)
            );
            assert_eq!(
                sum.on_gradient("w", &grad(&sum, seq, 0, 42, v)),
                GradOutcome::Applied(0)
            );
        }
        assert_eq!(each.learner.version, 3);
        // nothing moves before the round ends
        assert_eq!((sum.learner.version, sum.gradients.get("w")), (0, None));
        sum.flush();
        assert_eq!(sum.learner.version, 1);
        assert_eq!((sum.gradients["w"], sum.steps()), (3, 9));
        assert_eq!(sum.acks["w"], 3);
        // the step is the optimizer's step on the sum
        once.on_gradient("w", &grad(&once, 1, 0, 42, 0.1 - 0.3 + 0.05));
        for (a, b) in sum.learner.weights.iter().zip(&once.learner.weights) {
            assert!((a - b).abs() <= 1e-6, "{a} vs {b}");
        }
        assert_ne!(sum.learner.weights, each.learner.weights);
        // a flush with nothing summed changes nothing
        sum.flush();
        assert_eq!(sum.learner.version, 1);
        // a NaN is refused at decode, before it reaches the sum
        assert!(matches!(
            sum.on_gradient("w", &grad(&sum, 4, 1, 42, f32::NAN)),
            GradOutcome::Dropped(_)
        ));
        sum.flush();
        assert_eq!((sum.learner.version, sum.rejected.non_finite), (1, 1));
    }

    #[test]
    fn gradients_are_applied_acked_and_staleness_is_bounded() {
        let mut c = core();
        let w0 = c.learner.weights.clone();
        assert_eq!(
            c.on_gradient("w", &grad(&c, 1, 0, 42, 0.1)),
            GradOutcome::Applied(0)
        );
        assert_eq!(c.learner.version, 1);
        assert_ne!(c.learner.weights, w0);
        assert_eq!(c.acks["w"], 1);
        // another incarnation's gradient: dropped as stale, still acknowledged
        assert!(matches!(
            c.on_gradient("w", &grad(&c, 2, 0, 7, 0.1)),
            GradOutcome::Dropped(_)
        ));
        assert_eq!(c.rejected.stale, 1);
        assert_eq!(c.acks["w"], 2);
        // a staleness bound
        c.cfg.train.max_staleness = 2;
        for i in 0..3 {
            c.on_gradient("w", &grad(&c, 3 + i, c.learner.version, 42, 0.1));
        }
        assert!(matches!(
            c.on_gradient("w", &grad(&c, 9, 0, 42, 0.1)),
            GradOutcome::Dropped(_)
        ));
        assert_eq!(c.rejected.stale, 2);
        assert_eq!(
            c.on_gradient("w", &grad(&c, 10, c.learner.version - 2, 42, 0.1)),
            GradOutcome::Applied(2)
        );
        // NaN and garbage
        let v = c.learner.version;
        assert!(matches!(
            c.on_gradient("w", &grad(&c, 11, v, 42, f32::NAN)),
            GradOutcome::Dropped(_)
        ));
        assert!(matches!(
            c.on_gradient("w", b"junk"),
            GradOutcome::Dropped(_)
        ));
        assert_eq!((c.rejected.non_finite, c.rejected.malformed), (1, 1));
        // a base version from the future is a forged staleness of 0
        assert!(matches!(
            c.on_gradient("w", &grad(&c, 12, v + 1, 42, 0.1)),
            GradOutcome::Dropped(_)
        ));
        assert_eq!(c.rejected.malformed, 2);
        assert_eq!(c.learner.version, v);
        // only applied gradients are counted per worker, and shown
        assert_eq!(c.gradients["w"], v);
        assert_eq!(c.progress(false).gradients["w"], v);
    }

    #[test]
    fn invented_worker_ids_cannot_grow_the_server_without_bound() {
        let mut c = core();
        for i in 0..(MAX_MEMBERS + 500) {
            let id = format!("x{i}");
            let g = grad(&c, 1, c.learner.version, 42, 0.0);
            c.on_gradient(&id, &g);
            c.on_member(&id, true);
        }
        assert_eq!(c.acks.len(), proto::MAX_ACKS);
        assert_eq!(c.periods.len(), MAX_MEMBERS);
        assert_eq!(c.gradients.len(), MAX_MEMBERS);
        assert_eq!(c.alive.len(), MAX_MEMBERS);
    }

    #[test]
    fn a_resumed_server_remembers_what_was_learnt() {
        let mut c = core();
        c.record.on_episode(1, 77.0);
        c.record.best = Some((300, vec![0.5; c.learner.weights.len()]));
        c.record.judged_steps = Some(300);
        c.episodes = 1;
        let ck = c.checkpoint();
        let back = agent::checkpoint::Checkpoint::decode(&ck.encode().unwrap()).unwrap();
        let mut r = ServerState::new(c.cfg.clone(), Some(back), 43).unwrap();
        assert_eq!(r.record.best_reward, 77.0);
        assert_eq!(r.record.best, c.record.best);
        assert_eq!(r.record.model_judged_steps(), Some(300));
        assert_eq!(r.progress(false).best_reward, 77.0);
    }

    #[test]
    fn a_resume_honours_the_configs_optimizer_settings_and_refuses_another_kind() {
        let c = core();
        let ck = c.checkpoint();
        let mut cfg = c.cfg.clone();
        cfg.agent.optimizer.actor_lr *= 0.5;
        let r = ServerState::new(cfg.clone(), Some(ck.clone()), 1).unwrap();
        assert_eq!(r.learner.optimizer.config, cfg.agent.optimizer);
        assert_eq!(
            r.learner.optimizer.v, ck.optimizer.v,
            "the moments carry over"
        );
        cfg.agent.optimizer.kind = match cfg.agent.optimizer.kind {
            agent::optim::OptimizerKind::Adam => agent::optim::OptimizerKind::Rmsprop,
            agent::optim::OptimizerKind::Rmsprop => agent::optim::OptimizerKind::Adam,
        };
        let e = ServerState::new(cfg, Some(ck), 1).unwrap_err().to_string();
        assert!(e.contains("agent.optimizer.kind"), "{e}");
    }

    #[test]
    fn the_pace_keeps_a_task_to_its_share_of_the_time() {
        use std::time::Duration;
        let t0 = Instant::now();
        let mut p = Pace::new(0.2);
        assert!(p.allows(t0));
        // a run of 100 ms: the next waits 400 ms after it ends
        p.took(t0 + Duration::from_millis(100), Duration::from_millis(100));
        assert!(!p.allows(t0 + Duration::from_millis(499)));
        assert!(p.allows(t0 + Duration::from_millis(500)));
        // so that however often it is asked, it runs at most a fifth of the time
        let (mut now, mut busy) = (t0, Duration::ZERO);
        let end = t0 + Duration::from_secs(100);
        while now < end {
            if p.allows(now) {
                let d = Duration::from_millis(37);
                p.took(now + d, d);
                busy += d;
                now += d;
            } else {
                now += Duration::from_millis(1);
            }
        }
        let share = busy.as_secs_f64() / 100.0;
        assert!((0.19..=0.201).contains(&share), "{share}");
    }

    #[test]
    fn when_the_acks_are_full_a_live_worker_replaces_an_id_without_a_token() {
        let mut c = core();
        for i in 0..proto::MAX_ACKS {
            let g = grad(&c, 1, c.learner.version, 42, 0.0);
            c.on_gradient(&format!("fake{i}"), &g);
        }
        assert_eq!(c.acks.len(), proto::MAX_ACKS);
        let g = grad(&c, 5, c.learner.version, 42, 0.0);
        c.on_gradient("nobody", &g);
        assert!(!c.acks.contains_key("nobody"), "no token, no room");
        c.on_member("real", true);
        c.on_gradient("real", &g);
        assert_eq!(c.acks.get("real"), Some(&5));
        assert_eq!(c.acks.len(), proto::MAX_ACKS);
        // the weights message still decodes with every ack in it
        let me = proto::Envelope {
            run: "r".into(),
            sender: "server".into(),
        };
        let bytes = c.encode_weights(&me);
        let (_, w) = proto::decode_weights(&bytes, "r", Some(c.learner.weights.len())).unwrap();
        assert_eq!(w.acks, c.acks);
    }

    #[test]
    fn ids_are_checked_on_every_key_and_departed_workers_forgotten() {
        let mut c = core();
        let long = "x".repeat(40_000);
        let g = grad(&c, 1, 0, 42, 0.1);
        assert!(matches!(c.on_gradient(&long, &g), GradOutcome::Dropped(_)));
        assert!(c.on_episode("a/b", b"{}").is_none());
        c.on_member(&long, true);
        assert_eq!(c.rejected.malformed, 3);
        assert!(c.acks.is_empty() && c.alive.is_empty());
        assert_eq!(c.learner.version, 0);
        // a worker that goes takes its ack and period with it
        c.on_member("w", true);
        assert_eq!(c.on_gradient("w", &g), GradOutcome::Applied(0));
        assert!(c.acks.contains_key("w") && c.periods.contains_key("w"));
        c.on_member("w", false);
        assert!(!c.acks.contains_key("w") && !c.periods.contains_key("w"));
        assert!(!c.alive.contains_key("w"));
        assert_eq!(c.gradients["w"], 1, "its count stays in the progress");
    }
}
