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
use crate::optim::{Optimizer, UpdateStats};
use crate::policy::Policy;
use crate::rollout::{EpisodeSummary, Rollout};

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
    /// Judge the deterministic policy every this many episodes (0: never).
    pub eval_every: u64,
    /// How many steps the judged policy must walk to count as solved.
    pub eval_steps: u64,
    /// `θ̇₀` of the judged run.
    pub eval_theta_dot0: f64,
    /// Stop as soon as a judged policy walks `eval_steps`.
    pub stop_when_solved: bool,
}

impl InProcess {
    /// The in-process run a run config describes (`[train]` and the seed).
    pub fn of(cfg: &crate::config::RunConfig) -> Self {
        let t = &cfg.train;
        Self {
            workers: t.workers,
            episodes: t.episodes,
            seed: cfg.run.seed,
            eval_every: t.judge_every,
            eval_steps: t.judge_steps,
            eval_theta_dot0: t.judge_theta_dot0,
            stop_when_solved: t.stop_when_solved,
        }
    }

    /// `workers` threads for `episodes` episodes from `seed`, judging the
    /// policy every 5 episodes on 5,500 steps from `θ̇₀ = 1.25` and
    /// stopping once it walks them.
    pub fn new(workers: usize, episodes: u64, seed: u64) -> Self {
        Self {
            workers,
            episodes,
            seed,
            eval_every: 5,
            eval_steps: 5500,
            eval_theta_dot0: 1.25,
            stop_when_solved: true,
        }
    }
}

/// One judgement of the deterministic policy during training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Judgement {
    /// Episodes counted when it was made.
    pub episode: u64,
    /// Weights version judged.
    pub version: u64,
    /// Steps the deterministic policy walked (capped at `eval_steps`).
    pub steps_walked: u64,
    /// The physical mean action at the judged run's reset state.
    pub mean_action_at_reset: walker::Action,
}

/// One episode as the learner saw it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Global episode number, from 1.
    pub episode: u64,
    /// Which worker ran it.
    pub worker: usize,
    /// Weights version when it ended.
    pub version: u64,
    /// The worker's summary.
    pub summary: EpisodeSummary,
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
    /// Episodes counted when a judged policy first walked `eval_steps`.
    pub solved_at: Option<u64>,
    /// Every episode in the order the learner counted them.
    pub history: Vec<EpisodeRecord>,
    /// Gradients applied.
    pub updates: u64,
    /// Steps simulated.
    pub steps: u64,
}

impl TrainOutcome {
    /// The first global episode whose reward reached `target`.
    pub fn first_at_target(&self, target: f64) -> Option<u64> {
        self.history
            .iter()
            .find(|r| r.summary.reward >= target)
            .map(|r| r.episode)
    }
}

enum ToLearner {
    Segment {
        grad: Vec<f32>,
        steps: usize,
        episode: Option<EpisodeSummary>,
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
    let mut best: Option<(u64, Vec<f32>)> = None;
    let mut solved_at = None;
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
                        episode,
                    } => {
                        steps += n as u64;
                        if let Err(e) = learner.apply(&grad) {
                            result = Err(e);
                            break 'outer;
                        }
                        if let Some(summary) = episode {
                            counted += 1;
                            let rec = EpisodeRecord {
                                episode: counted,
                                worker: i,
                                version: learner.version,
                                summary,
                            };
                            on_episode(&rec);
                            history.push(rec);
                            if run.eval_every > 0 && counted.is_multiple_of(run.eval_every) {
                                let j = judge_now(&judge, walker, run, &learner, counted);
                                match j {
                                    Ok(j) => {
                                        if best.as_ref().is_none_or(|(s, _)| j.steps_walked >= *s) {
                                            best = Some((j.steps_walked, learner.weights.clone()));
                                        }
                                        let walked = j.steps_walked;
                                        judgements.push(j);
                                        if walked >= run.eval_steps {
                                            solved_at.get_or_insert(counted);
                                            if run.stop_when_solved {
                                                break 'outer;
                                            }
                                        }
                                    }
                                    Err(e) => {
                                        result = Err(e);
                                        break 'outer;
                                    }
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
    match &best {
        Some((_, w)) => policy.net.set_weights(w)?,
        None => policy.net.set_weights(&learner.weights)?,
    }
    Ok(TrainOutcome {
        policy,
        final_weights: learner.weights,
        judgements,
        solved_at,
        history,
        updates: learner.version,
        steps,
    })
}

fn judge_now(
    judge: &Policy,
    walker: &WalkerConfig,
    run: &InProcess,
    learner: &Learner,
    counted: u64,
) -> Result<Judgement, AgentError> {
    judge.net.set_weights(&learner.weights)?;
    let r = crate::eval::evaluate(judge, walker, run.eval_theta_dot0, run.eval_steps, 0, None)?;
    let start = walker::StepStart {
        theta: -walker.alpha / 2.0,
        theta_dot: run.eval_theta_dot0,
    };
    let mean_action_at_reset = judge
        .act::<rand_chacha::ChaCha8Rng>(&judge.observe(start, judge.nominal_step_time), None)?
        .action;
    Ok(Judgement {
        episode: counted,
        version: learner.version,
        steps_walked: r.steps_walked,
        mean_action_at_reset,
    })
}
