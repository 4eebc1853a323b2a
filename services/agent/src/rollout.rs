//! A worker's side of A3C: run a segment of the eq. (5) length on one
//! walker, turn it into returns and a gradient.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use walker::{FallKind, StepOutcome, Walker, WalkerConfig};

use crate::config::AgentConfig;
use crate::error::AgentError;
use crate::loss::{self, Batch, LossParts, LossWeights};
use crate::policy::{Choice, Policy};

pub use proto::{EpisodeEnd, EpisodeReport};

fn end_of(k: FallKind) -> EpisodeEnd {
    match k {
        FallKind::Backward => EpisodeEnd::Backward,
        FallKind::Forward => EpisodeEnd::Forward,
        FallKind::Stumble => EpisodeEnd::Stumble,
        FallKind::Liftoff => EpisodeEnd::Liftoff,
        FallKind::Timeout => EpisodeEnd::Timeout,
    }
}

/// A segment ready to send.
#[derive(Debug, Clone)]
pub struct Segment {
    /// The flat gradient.
    pub grad: Vec<f32>,
    /// Steps in the segment.
    pub steps: usize,
    /// The segment length eq. (5) asked for.
    pub period: usize,
    /// Loss terms.
    pub loss: LossParts,
    /// The episode that ended with this segment, if one did (`version` and
    /// `dropped` are the sender's to fill).
    pub episode: Option<EpisodeReport>,
}

/// One walker and its exploration state.
#[derive(Debug, Clone)]
pub struct Rollout {
    cfg: AgentConfig,
    walker: Walker,
    rng: ChaCha8Rng,
    episode: u64,
    in_episode: bool,
    reward: f64,
    steps: u64,
    last_step_time: f64,
    time_sum: f64,
    distance: f64,
}

impl Rollout {
    /// A worker's rollout state; `seed` drives resets and action noise.
    pub fn new(cfg: &AgentConfig, walker: &WalkerConfig, seed: u64) -> Result<Self, AgentError> {
        cfg.validate()?;
        Ok(Self {
            cfg: cfg.clone(),
            walker: Walker::new(walker.clone())?,
            rng: ChaCha8Rng::seed_from_u64(seed),
            episode: 0,
            in_episode: false,
            reward: 0.0,
            steps: 0,
            last_step_time: cfg.nominal_step_time,
            time_sum: 0.0,
            distance: 0.0,
        })
    }

    /// Reward so far in the current episode (`C_v`).
    pub fn episode_reward(&self) -> f64 {
        if self.in_episode {
            self.reward
        } else {
            0.0
        }
    }

    /// Episodes finished so far.
    pub fn episodes(&self) -> u64 {
        self.episode
    }

    /// The segment length eq. (5) gives now.
    pub fn period(&self) -> usize {
        crate::period::steps(
            &self.cfg.period,
            self.episode_reward(),
            self.cfg.target_reward,
        )
    }

    fn reset(&mut self) -> Result<(), AgentError> {
        let r = self.cfg.reset_theta_dot;
        let thd = if r.hi > r.lo {
            self.rng.random_range(r.lo..=r.hi)
        } else {
            r.lo
        };
        let seed = self.rng.random::<u64>();
        self.walker.reset(seed, thd)?;
        self.in_episode = true;
        self.reward = 0.0;
        self.steps = 0;
        self.last_step_time = self.cfg.nominal_step_time;
        self.time_sum = 0.0;
        self.distance = 0.0;
        Ok(())
    }

    /// Runs up to `period()` steps with `policy` (sampling), stopping early
    /// at the end of an episode, and returns the segment's gradient.
    pub fn segment(&mut self, policy: &Policy) -> Result<Segment, AgentError> {
        let c = self.collect(policy)?;
        let (grad, loss) = policy.gradient_fast(&c.batch, self.loss_weights())?;
        Ok(Segment {
            grad,
            steps: c.batch.len(),
            period: c.period,
            loss,
            episode: c.episode,
        })
    }

    /// The loss terms' weights of this rollout's config.
    pub fn loss_weights(&self) -> LossWeights {
        LossWeights {
            policy: 1.0,
            entropy: self.cfg.entropy_beta,
            critic: self.cfg.critic_weight,
            mu_penalty: self.cfg.mu_penalty,
            mu_bound: self.cfg.mu_bound,
        }
    }

    /// Runs up to `period()` steps with `policy` (sampling), stopping early
    /// at the end of an episode: the segment's batch (observations, raw
    /// actions, n-step returns), without its gradient.
    pub fn collect(&mut self, policy: &Policy) -> Result<Collected, AgentError> {
        let mut seg = self.begin()?;
        while !seg.done() {
            let o = self.observation(policy);
            let choice = policy.act(&o, Some(&mut self.rng))?;
            self.advance(&mut seg, &o, choice)?;
        }
        let bootstrap = if seg.fell() {
            None
        } else {
            Some(policy.value_fast(&self.observation(policy))?)
        };
        Ok(self.finish(seg, bootstrap))
    }

    /// Starts a segment: resets the walker first when no episode runs.
    fn begin(&mut self) -> Result<Open, AgentError> {
        if !self.in_episode {
            self.reset()?;
        }
        let period = self.period();
        Ok(Open {
            period,
            obs: Vec::with_capacity(period * self.cfg.variant.obs_dim()),
            actions: Vec::new(),
            rewards: Vec::with_capacity(period),
            end: None,
        })
    }

    /// The policy's observation of the walker now.
    fn observation(&self, policy: &Policy) -> Vec<f64> {
        policy.observe(self.walker.state(), self.last_step_time)
    }

    /// Takes one step of the segment with `choice`, drawn at observation `o`.
    fn advance(&mut self, seg: &mut Open, o: &[f64], choice: Choice) -> Result<(), AgentError> {
        seg.obs.extend_from_slice(o);
        seg.actions.extend_from_slice(&choice.raw);
        self.steps += 1;
        match self.walker.step(choice.action)? {
            StepOutcome::Walked(r) => {
                seg.rewards.push(1.0);
                self.reward += 1.0;
                self.last_step_time = r.step_time;
                self.time_sum += r.step_time;
                self.distance += r.step_length;
                if self.reward >= self.cfg.target_reward {
                    seg.end = Some(EpisodeEnd::Target);
                }
            }
            StepOutcome::Fell { kind, .. } => {
                seg.rewards.push(0.0);
                seg.end = Some(end_of(kind));
            }
        }
        Ok(())
    }

    /// Ends the segment: returns with V's `bootstrap` (none after a fall),
    /// and the episode's report when it ended.
    fn finish(&mut self, seg: Open, bootstrap: Option<f64>) -> Collected {
        let scaled: Vec<f64> = seg
            .rewards
            .iter()
            .map(|r| r * self.cfg.return_scale)
            .collect();
        let returns = loss::n_step_returns(&scaled, bootstrap, self.cfg.gamma);
        let batch = Batch {
            obs: seg.obs,
            actions: seg.actions,
            returns,
        };
        let period = seg.period;
        let episode = seg.end.map(|end| {
            let completed = self.reward;
            let summary = EpisodeReport {
                index: self.episode,
                reward: completed,
                steps: self.steps,
                end,
                mean_step_time: if completed > 0.0 {
                    self.time_sum / completed
                } else {
                    0.0
                },
                distance: self.distance,
                version: 0,
                period: period as u32,
                dropped: 0,
                fetches_failed: 0,
            };
            self.episode += 1;
            self.in_episode = false;
            summary
        });
        Collected {
            batch,
            period,
            episode,
        }
    }
}

/// A segment under way.
#[derive(Debug)]
struct Open {
    period: usize,
    obs: Vec<f64>,
    actions: Vec<f64>,
    rewards: Vec<f64>,
    end: Option<EpisodeEnd>,
}

impl Open {
    fn done(&self) -> bool {
        self.end.is_some() || self.rewards.len() >= self.period
    }

    /// Whether it ended in a fall (no bootstrap from V).
    fn fell(&self) -> bool {
        matches!(
            self.end,
            Some(
                EpisodeEnd::Backward
                    | EpisodeEnd::Forward
                    | EpisodeEnd::Stumble
                    | EpisodeEnd::Liftoff
                    | EpisodeEnd::Timeout
            )
        )
    }
}

/// One segment of each walker in `rollouts`, stepped in lockstep: at each
/// step the walkers whose segment goes on act through one batched forward
/// pass (`Policy::act_batch`), and the bootstrap values come from one
/// batched critic pass. Each walker draws from its own generator in its own
/// order and the kernel computes a row of a batch as it computes it alone,
/// so the segments are exactly those of [`Rollout::collect`] on each walker
/// in turn; they cost fewer weight loads.
pub fn collect_lockstep(
    rollouts: &mut [Rollout],
    policy: &Policy,
) -> Result<Vec<Collected>, AgentError> {
    let mut open = rollouts
        .iter_mut()
        .map(Rollout::begin)
        .collect::<Result<Vec<_>, _>>()?;
    let mut obs = Vec::new();
    loop {
        let active: Vec<usize> = (0..open.len()).filter(|&i| !open[i].done()).collect();
        if active.is_empty() {
            break;
        }
        obs.clear();
        for &i in &active {
            obs.extend(rollouts[i].observation(policy));
        }
        let choices = {
            let mut rngs: Vec<&mut ChaCha8Rng> = rollouts
                .iter_mut()
                .enumerate()
                .filter(|(i, _)| !open[*i].done())
                .map(|(_, r)| &mut r.rng)
                .collect();
            policy.act_batch(&obs, &mut rngs)?
        };
        let d = obs.len() / active.len();
        for ((k, &i), choice) in active.iter().enumerate().zip(choices) {
            rollouts[i].advance(&mut open[i], &obs[k * d..(k + 1) * d], choice)?;
        }
    }
    // the bootstrap values of the segments that did not end in a fall
    let go_on: Vec<usize> = (0..open.len()).filter(|&i| !open[i].fell()).collect();
    let mut values = vec![None; open.len()];
    if !go_on.is_empty() {
        obs.clear();
        for &i in &go_on {
            obs.extend(rollouts[i].observation(policy));
        }
        for (&i, v) in go_on.iter().zip(policy.values_fast(&obs, go_on.len())?) {
            values[i] = Some(v);
        }
    }
    Ok(rollouts
        .iter_mut()
        .zip(open)
        .zip(values)
        .map(|((r, seg), v)| r.finish(seg, v))
        .collect())
}

/// One walker's part of a joint segment, before the gradient.
#[derive(Debug, Clone)]
pub struct Collected {
    /// Observations, raw actions and returns.
    pub batch: Batch,
    /// The segment length eq. (5) asked for.
    pub period: usize,
    /// The episode that ended with it, if one did.
    pub episode: Option<EpisodeReport>,
}

/// Every walker's segment joined, before the gradient.
#[derive(Debug, Clone)]
pub struct JointCollected {
    /// The walkers' rows, walker after walker.
    pub batch: Batch,
    /// The longest segment eq. (5) asked for.
    pub period: usize,
    /// The episodes that ended (at most one per walker).
    pub episodes: Vec<EpisodeReport>,
}

/// One segment of every walker in `rollouts` on `policy` (in lockstep,
/// [`collect_lockstep`]), joined: the rows of one gradient of their summed
/// loss, which is the sum of the walkers' segment gradients (a worker with
/// `train.walker_gradients = "sum"`).
pub fn joint_collect(
    rollouts: &mut [Rollout],
    policy: &Policy,
) -> Result<JointCollected, AgentError> {
    if rollouts.is_empty() {
        return Err(AgentError::Shape("no walkers".into()));
    }
    let mut all = Batch {
        obs: Vec::new(),
        actions: Vec::new(),
        returns: Vec::new(),
    };
    let (mut period, mut episodes) = (0, Vec::new());
    for c in collect_lockstep(rollouts, policy)? {
        all.obs.extend_from_slice(&c.batch.obs);
        all.actions.extend_from_slice(&c.batch.actions);
        all.returns.extend_from_slice(&c.batch.returns);
        period = period.max(c.period);
        episodes.extend(c.episode);
    }
    Ok(JointCollected {
        batch: all,
        period,
        episodes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lockstep_segments_are_exactly_each_walkers_own() {
        // odd widths and 7 walkers: the kernel's 4-row blocks, its single
        // rows, and its 2-output tail all take part
        // and segments of 2 steps, so that some are cut before a fall
        let mut cfg = AgentConfig {
            hidden: vec![20, 9],
            ..AgentConfig::default()
        };
        cfg.period.base = 2;
        let w = WalkerConfig::default();
        let policy = Policy::new(&cfg, &w, 5).unwrap();
        let mut walkers: Vec<Rollout> = (0..7)
            .map(|k| Rollout::new(&cfg, &w, 40 + k).unwrap())
            .collect();
        let mut alone = walkers.clone();
        let (mut ended, mut fell, mut bootstrapped) = (0, 0, 0);
        for round in 0..60 {
            let together = collect_lockstep(&mut walkers, &policy).unwrap();
            for (k, (r, t)) in alone.iter_mut().zip(&together).enumerate() {
                let own = r.collect(&policy).unwrap();
                assert_eq!(own.batch.obs, t.batch.obs, "round {round}, walker {k}");
                assert_eq!(own.batch.actions, t.batch.actions);
                assert_eq!(own.batch.returns, t.batch.returns);
                assert_eq!(own.period, t.period);
                assert_eq!(own.episode, t.episode);
                if let Some(e) = &t.episode {
                    ended += 1;
                    fell += usize::from(e.end != EpisodeEnd::Target);
                }
                // a segment cut by its period bootstraps from V: its last
                // return is not its last reward
                bootstrapped += usize::from(t.episode.is_none());
            }
        }
        // the walkers were not all in one state: episodes ended (falls
        // among them) while other segments went on and bootstrapped
        assert!(
            ended > 10 && fell > 0 && bootstrapped > 10,
            "{ended} {fell} {bootstrapped}"
        );
        assert!(collect_lockstep(&mut [], &policy).unwrap().is_empty());
    }

    #[test]
    fn the_joint_gradient_is_the_sum_of_its_walkers_segments() {
        let cfg = AgentConfig {
            hidden: vec![16, 12],
            ..AgentConfig::default()
        };
        let w = WalkerConfig::default();
        let policy = Policy::new(&cfg, &w, 3).unwrap();
        let mut walkers: Vec<Rollout> = (0..3)
            .map(|k| Rollout::new(&cfg, &w, 100 + k).unwrap())
            .collect();
        for _ in 0..5 {
            // the same walkers, each alone: the same draws, the same rows
            let mut alone = walkers.clone();
            let parts: Vec<Segment> = alone
                .iter_mut()
                .map(|r| r.segment(&policy).unwrap())
                .collect();
            let weights = walkers[0].loss_weights();
            let joint = joint_collect(&mut walkers, &policy).unwrap();
            let (grad, loss) = policy.gradient_fast(&joint.batch, weights).unwrap();
            assert_eq!(
                joint.batch.len(),
                parts.iter().map(|p| p.steps).sum::<usize>()
            );
            assert_eq!(joint.period, parts.iter().map(|p| p.period).max().unwrap());
            assert_eq!(
                joint.episodes.len(),
                parts.iter().filter(|p| p.episode.is_some()).count()
            );
            let scale = grad.iter().fold(0.0f32, |m, x| m.max(x.abs())).max(1.0);
            for (i, g) in grad.iter().enumerate() {
                let sum: f32 = parts.iter().map(|p| p.grad[i]).sum();
                assert!(
                    (g - sum).abs() <= 1e-5 * scale,
                    "parameter {i}: {g} vs {sum}"
                );
            }
            let policy_sum: f64 = parts.iter().map(|p| p.loss.policy).sum();
            assert!((loss.policy - policy_sum).abs() <= 1e-9 * (1.0 + policy_sum.abs()));
        }
        assert!(joint_collect(&mut [], &policy).is_err());
    }
}
