//! The in-process trainer: several walker threads and one learner, joined
//! by plain channels, on the same code paths as the zenoh services
//! ([`Rollout`] in the workers, [`Learner`] at the server).
//!
//! The learner serves the workers round-robin (it waits for worker `i`'s
//! gradient, applies it, sends the new weights back to `i`, then takes
//! `i + 1`), so a seeded run is reproducible while every gradient is still
//! computed on weights that other workers' updates have made stale, as in A3C.

use std::sync::mpsc;
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use walker::WalkerConfig;

use crate::config::AgentConfig;
use crate::error::AgentError;
use crate::judge::{JudgeRule, Judgement, Record};
use crate::loss::LossParts;
use crate::optim::{Optimizer, UpdateStats};
use crate::policy::Policy;
use crate::rollout::Rollout;
use proto::EpisodeReport;

/// The parameter server's state: the weights, their version, the optimizer.
#[derive(Debug, Clone)]
pub struct Learner {
    /// Current weights, flat.
    pub weights: Vec<f32>,
    /// Bumped by every applied gradient.
    pub version: u64,
    /// The optimizer and its moments.
    pub optimizer: Optimizer,
}

impl Learner {
    /// A learner starting from `policy`'s weights.
    pub fn new(cfg: &AgentConfig, policy: &Policy) -> Result<Self, AgentError> {
        let weights = policy.net.weights()?;
        let optimizer = Optimizer::new(cfg.optimizer, weights.len(), policy.net.actor_len());
        Ok(Self {
            weights,
            version: 0,
            optimizer,
        })
    }

    /// Applies one gradient and bumps the version.
    pub fn apply(&mut self, grad: &[f32]) -> Result<UpdateStats, AgentError> {
        let st = self.optimizer.apply(&mut self.weights, grad)?;
        self.version += 1;
        Ok(st)
    }
}

/// Settings of an in-process run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InProcess {
    /// Number of walker threads.
    pub workers: usize,
    /// The training cycle: episodes over all workers.
    pub episodes: u64,
    /// Seed of the initial weights and of every worker.
    pub seed: u64,
    /// When the deterministic policy is judged, and when training stops.
    pub judge: JudgeRule,
    /// `first_at_target` is the first episode at this reward.
    pub target_reward: f64,
}

impl InProcess {
    /// `workers` threads for `episodes` episodes from `seed`, judged by the
    /// default rule ([`JudgeRule::default`]), target reward 150.
    pub fn new(workers: usize, episodes: u64, seed: u64) -> Self {
        Self {
            workers,
            episodes,
            seed,
            judge: JudgeRule::default(),
            target_reward: 150.0,
        }
    }
}

/// One episode as the learner saw it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Global episode number, from 1.
    pub episode: u64,
    /// Which worker ran it.
    pub worker: usize,
    /// Weights version when it ended.
    pub version: u64,
    /// The worker's report (`version` and `dropped` are 0 in process).
    pub report: EpisodeReport,
    /// Steps simulated so far, over all workers.
    pub env_steps: u64,
    /// Mean loss terms per step of the segments applied since the previous
    /// record.
    pub losses: proto::Losses,
    /// σ of each action at the judge's start state, with the weights now.
    pub sigma: Vec<f64>,
    /// Steps walked at the last judgement before this episode, if any.
    pub judged_steps: Option<u64>,
}

/// The outcome of a run.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// The trained policy: the best judged one when judging is on (the
    /// latest among equals), else the final one.
    pub policy: Policy,
    /// The final weights.
    pub final_weights: Vec<f32>,
    /// Every judgement made.
    pub judgements: Vec<Judgement>,
    /// Episodes counted when a judged policy first walked the rule's steps.
    pub solved_at: Option<u64>,
    /// The first global episode whose reward reached the target.
    pub first_at_target: Option<u64>,
    /// Steps the model walked when judged.
    pub model_judged_steps: Option<u64>,
    /// Every episode in the order the learner counted them.
    pub history: Vec<EpisodeRecord>,
    /// Gradients applied.
    pub updates: u64,
    /// Steps simulated.
    pub steps: u64,
}

enum ToLearner {
    Segment {
        grad: Vec<f32>,
        steps: usize,
        loss: LossParts,
        episode: Option<EpisodeReport>,
    },
    Failed(AgentError),
}

/// Trains with `run.workers` threads until `run.episodes` episodes have
/// ended. `on_episode` sees every episode as it is counted.
pub fn train_in_process(
    cfg: &AgentConfig,
    walker: &WalkerConfig,
    run: &InProcess,
    mut on_episode: impl FnMut(&EpisodeRecord),
) -> Result<TrainOutcome, AgentError> {
    cfg.validate()?;
    walker.validate()?;
    if run.workers == 0 {
        return Err(AgentError::Config {
            key: "train.workers".into(),
            reason: "must be at least 1".into(),
        });
    }
    let policy = Policy::new(cfg, walker, run.seed)?;
    let mut learner = Learner::new(cfg, &policy)?;
    let mut history = Vec::new();
    let mut steps = 0u64;
    let judge = policy.deep_clone()?;
    let mut judgements: Vec<Judgement> = Vec::new();
    let mut record = Record::new(run.judge, run.target_reward);
    std::thread::scope(|scope| -> Result<(), AgentError> {
        let mut to_workers = Vec::new();
        let mut from_workers = Vec::new();
        for i in 0..run.workers {
            let (wtx, wrx) = mpsc::channel::<Option<Arc<Vec<f32>>>>();
            let (ltx, lrx) = mpsc::channel::<ToLearner>();
            let local = policy.deep_clone()?;
            let worker_seed = run
                .seed
                .wrapping_add(1 + i as u64)
                .wrapping_mul(0x9E37_79B9_7F4A_7C15);
            let mut rollout = Rollout::new(cfg, walker, worker_seed)?;
            scope.spawn(move || {
                while let Ok(Some(weights)) = wrx.recv() {
                    let msg = match local
                        .net
                        .set_weights(&weights)
                        .and_then(|_| rollout.segment(&local))
                    {
                        Ok(seg) => ToLearner::Segment {
                            grad: seg.grad,
                            steps: seg.steps,
                            loss: seg.loss,
                            episode: seg.episode,
                        },
                        Err(e) => ToLearner::Failed(e),
                    };
                    if ltx.send(msg).is_err() {
                        break;
                    }
                }
            });
            let w = Arc::new(learner.weights.clone());
            wtx.send(Some(w)).ok();
            to_workers.push(wtx);
            from_workers.push(lrx);
        }
        let mut counted = 0u64;
        let mut result = Ok(());
        // loss sums and steps since the last record
        let (mut loss_sum, mut loss_steps) = ([0.0f64; 3], 0usize);
        'outer: while counted < run.episodes {
            for i in 0..run.workers {
                let msg = match from_workers[i].recv() {
                    Ok(m) => m,
                    Err(_) => {
                        result = Err(AgentError::Shape(format!("worker {i} stopped")));
                        break 'outer;
                    }
                };
                match msg {
                    ToLearner::Segment {
                        grad,
                        steps: n,
                        loss,
                        episode,
                    } => {
                        steps += n as u64;
                        for (s, l) in
                            loss_sum
                                .iter_mut()
                                .zip([loss.policy, loss.critic, loss.entropy])
                        {
                            *s += l;
                        }
                        loss_steps += n;
                        if let Err(e) = learner.apply(&grad) {
                            result = Err(e);
                            break 'outer;
                        }
                        if let Some(report) = episode {
                            counted += 1;
                            record.on_episode(counted, report.reward);
                            let losses = LossParts {
                                policy: loss_sum[0],
                                critic: loss_sum[1],
                                entropy: loss_sum[2],
                                mean_advantage: 0.0,
                            }
                            .per_step(loss_steps);
                            (loss_sum, loss_steps) = ([0.0; 3], 0);
                            let sigma =
                                match policy.sigma_at(&learner.weights, run.judge.theta_dot0) {
                                    Ok(s) => s,
                                    Err(e) => {
                                        result = Err(e);
                                        break 'outer;
                                    }
                                };
                            let rec = EpisodeRecord {
                                episode: counted,
                                worker: i,
                                version: learner.version,
                                report,
                                env_steps: steps,
                                losses,
                                sigma,
                                judged_steps: record.judged_steps,
                            };
                            on_episode(&rec);
                            history.push(rec);
                            if record.due(counted) {
                                match record.judge(
                                    &judge,
                                    walker,
                                    &learner.weights,
                                    learner.version,
                                    counted,
                                ) {
                                    Ok(j) => judgements.push(j),
                                    Err(e) => {
                                        result = Err(e);
                                        break 'outer;
                                    }
                                }
                                if record.finished(counted, run.episodes) {
                                    break 'outer;
                                }
                            }
                        }
                    }
                    ToLearner::Failed(e) => {
                        result = Err(e);
                        break 'outer;
                    }
                }
                if counted >= run.episodes {
                    break 'outer;
                }
                to_workers[i]
                    .send(Some(Arc::new(learner.weights.clone())))
                    .ok();
            }
        }
        for tx in &to_workers {
            tx.send(None).ok();
        }
        drop(to_workers);
        result
    })?;
    policy
        .net
        .set_weights(record.model_weights(&learner.weights))?;
    Ok(TrainOutcome {
        policy,
        final_weights: learner.weights,
        judgements,
        solved_at: record.solved_at,
        first_at_target: record.first_at_target,
        model_judged_steps: record.model_judged_steps(),
        history,
        updates: learner.version,
        steps,
    })
}
