//! The one judging rule, used by the A3C core's server in the service and
//! in process alike: every `every` episodes the deterministic policy
//! (σ = 0) walks up to `steps` steps from `θ̇₀`; the best judged weights
//! (the latest among equals) become the model; the first episode count at
//! which a judged policy walked `steps` is `solved_at`; the first episode
//! whose reward reached the target is `first_at_target`.

use serde::{Deserialize, Serialize};
use walker::WalkerConfig;

use crate::error::AgentError;
use crate::policy::Policy;

/// When the deterministic policy is judged and what counts as solved (the
/// `judge_*` and `stop_when_solved` keys of `[train]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JudgeRule {
    /// Judge every this many episodes (0: never).
    pub every: u64,
    /// Steps a judged policy must walk to count as solved.
    pub steps: u64,
    /// `θ̇₀` of a judged run.
    pub theta_dot0: f64,
    /// End training as soon as a judged policy walks `steps`.
    pub stop_when_solved: bool,
}

impl Default for JudgeRule {
    /// Every 5 episodes, 5,500 steps from `θ̇₀ = 1.25`, stop once solved.
    fn default() -> Self {
        Self {
            every: 5,
            steps: 5500,
            theta_dot0: 1.25,
            stop_when_solved: true,
        }
    }
}

impl JudgeRule {
    /// The rule `[train]`'s `judge_*` and `stop_when_solved` keys describe.
    pub fn of(train: &run_config::TrainConfig) -> Self {
        Self {
            every: train.judge_every,
            steps: train.judge_steps,
            theta_dot0: train.judge_theta_dot0,
            stop_when_solved: train.stop_when_solved,
        }
    }
}

/// Judging by a [`JudgeRule`].
pub trait Evaluate {
    /// Judges `weights` (as made at `at`) with `judge`, a policy of the
    /// run's shape whose weights it overwrites: the deterministic policy
    /// walks up to `steps` steps from `θ̇₀`. Records nothing (see
    /// [`Record::note`]), so that it can run on another thread than the
    /// learner.
    fn evaluate(
        &self,
        judge: &Policy,
        walker: &WalkerConfig,
        weights: &[f32],
        at: JudgedAt,
    ) -> Result<Judgement, AgentError>;
}

/// Where in training judged weights were taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct JudgedAt {
    /// Their version.
    pub version: u64,
    /// Episodes counted.
    pub episodes: u64,
    /// Environment steps in the gradients applied to them (by this
    /// incarnation of the learner).
    pub env_steps: u64,
}

impl Evaluate for JudgeRule {
    fn evaluate(
        &self,
        judge: &Policy,
        walker: &WalkerConfig,
        weights: &[f32],
        at: JudgedAt,
    ) -> Result<Judgement, AgentError> {
        judge.net.set_weights(weights)?;
        let r = crate::eval::evaluate(judge, walker, self.theta_dot0, self.steps, 0, None)?;
        let start = walker::StepStart {
            theta: -walker.alpha / 2.0,
            theta_dot: self.theta_dot0,
        };
        let mean_action_at_reset = judge
            .act::<rand_chacha::ChaCha8Rng>(&judge.observe(start, judge.nominal_step_time), None)?
            .action;
        Ok(Judgement {
            episode: at.episodes,
            version: at.version,
            env_steps: at.env_steps,
            steps_walked: r.steps_walked,
            mean_action_at_reset,
        })
    }
}

/// One judgement of the deterministic policy during training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Judgement {
    /// Episodes counted when it was made.
    pub episode: u64,
    /// Weights version judged.
    pub version: u64,
    /// Environment steps in the gradients applied to the judged weights
    /// (this incarnation's).
    #[serde(default)]
    pub env_steps: u64,
    /// Steps the deterministic policy walked (capped at the rule's `steps`).
    pub steps_walked: u64,
    /// The physical mean action at the judged run's reset state.
    pub mean_action_at_reset: walker::Action,
}

/// What a run has learnt so far, by the rule: rewards, judgements, the best
/// judged weights.
#[derive(Debug, Clone)]
pub struct Record {
    /// The rule.
    pub rule: JudgeRule,
    /// The reward `first_at_target` waits for (`agent.target_reward`).
    pub target_reward: f64,
    /// Best episode reward.
    pub best_reward: f64,
    /// First episode whose reward reached the target.
    pub first_at_target: Option<u64>,
    /// Steps walked at the latest judgement.
    pub judged_steps: Option<u64>,
    /// Best judged weights (steps walked, weights); the latest among equals.
    pub best: Option<(u64, Vec<f32>)>,
    /// Episodes counted when a judged policy first walked `rule.steps`.
    pub solved_at: Option<u64>,
    /// Environment steps in the gradients applied to the weights of that
    /// judgement, when this incarnation made it (not checkpointed: a
    /// resumed run that was solved before has none).
    pub solved_env_steps: Option<u64>,
}

impl Record {
    /// Nothing learnt yet.
    pub fn new(rule: JudgeRule, target_reward: f64) -> Self {
        Self {
            rule,
            target_reward,
            best_reward: 0.0,
            first_at_target: None,
            judged_steps: None,
            best: None,
            solved_at: None,
            solved_env_steps: None,
        }
    }

    /// Its state, for a checkpoint.
    pub fn learnt(&self) -> crate::checkpoint::Learnt {
        crate::checkpoint::Learnt {
            best_reward: self.best_reward,
            first_at_target: self.first_at_target,
            judged_steps: self.judged_steps,
            best: self.best.clone(),
            solved_at: self.solved_at,
        }
    }

    /// Takes up the state of a checkpoint.
    pub fn restore(&mut self, l: crate::checkpoint::Learnt) {
        self.best_reward = l.best_reward;
        self.first_at_target = l.first_at_target;
        self.judged_steps = l.judged_steps;
        self.best = l.best;
        self.solved_at = l.solved_at;
    }

    /// Episode number `episode` (from 1) ended with `reward`.
    pub fn on_episode(&mut self, episode: u64, reward: f64) {
        self.best_reward = self.best_reward.max(reward);
        if reward >= self.target_reward && self.first_at_target.is_none() {
            self.first_at_target = Some(episode);
        }
    }

    /// Whether a judgement is due once `episodes` episodes are counted.
    pub fn due(&self, episodes: u64) -> bool {
        let k = self.rule.every;
        k > 0 && episodes > 0 && episodes.is_multiple_of(k)
    }

    /// Judges `weights` (as made at `at`) with `judge`, a policy of the
    /// run's shape whose weights it overwrites, and records the judgement
    /// ([`JudgeRule::evaluate`], then [`Record::note`]).
    pub fn judge(
        &mut self,
        judge: &Policy,
        walker: &WalkerConfig,
        weights: &[f32],
        at: JudgedAt,
    ) -> Result<Judgement, AgentError> {
        let j = self.rule.evaluate(judge, walker, weights, at)?;
        self.note(&j, weights);
        Ok(j)
    }

    /// Records a judgement of `weights` made by [`JudgeRule::evaluate`]:
    /// the steps walked, the best weights (the latest among equals) and the
    /// episode count at which the rule was first met.
    pub fn note(&mut self, j: &Judgement, weights: &[f32]) {
        self.judged_steps = Some(j.steps_walked);
        if self.best.as_ref().is_none_or(|(s, _)| j.steps_walked >= *s) {
            self.best = Some((j.steps_walked, weights.to_vec()));
        }
        if j.steps_walked >= self.rule.steps && self.solved_at.is_none() {
            self.solved_at = Some(j.episode);
            self.solved_env_steps = Some(j.env_steps);
        }
    }

    /// Whether training is over after `episodes` of a cycle of `total`.
    pub fn finished(&self, episodes: u64, total: u64) -> bool {
        episodes >= total || (self.rule.stop_when_solved && self.solved_at.is_some())
    }

    /// The model's weights: the best judged ones, else `latest`.
    pub fn model_weights<'a>(&'a self, latest: &'a [f32]) -> &'a [f32] {
        self.best
            .as_ref()
            .map(|(_, w)| w.as_slice())
            .unwrap_or(latest)
    }

    /// Steps the model walked when judged.
    pub fn model_judged_steps(&self) -> Option<u64> {
        self.best.as_ref().map(|(s, _)| *s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rule_counts_targets_judgements_and_the_end() {
        let rule = JudgeRule {
            every: 5,
            steps: 10,
            theta_dot0: 1.25,
            stop_when_solved: true,
        };
        let mut r = Record::new(rule, 150.0);
        assert!(!r.due(0) && !r.due(4) && r.due(5) && r.due(10));
        r.on_episode(1, 149.0);
        r.on_episode(2, 150.0);
        r.on_episode(3, 200.0);
        assert_eq!((r.first_at_target, r.best_reward), (Some(2), 200.0));
        assert!(!r.finished(4, 100));
        assert!(r.finished(100, 100));
        r.solved_at = Some(4);
        assert!(r.finished(4, 100));
        r.rule.stop_when_solved = false;
        assert!(!r.finished(4, 100));
        assert!(!Record::new(JudgeRule { every: 0, ..rule }, 1.0).due(5));
    }

    #[test]
    fn judging_keeps_the_latest_best_and_the_first_solve() {
        let agent = crate::AgentConfig {
            hidden: vec![8, 6],
            ..Default::default()
        };
        let w = WalkerConfig::default();
        let p = Policy::new(&agent, &w, 1).unwrap();
        let w0 = p.net.weights().unwrap();
        let mut r = Record::new(
            JudgeRule {
                steps: 3,
                ..JudgeRule::default()
            },
            150.0,
        );
        let at = |version, episodes, env_steps| JudgedAt {
            version,
            episodes,
            env_steps,
        };
        let j = r.judge(&p, &w, &w0, at(7, 5, 100)).unwrap();
        assert_eq!((j.episode, j.version, j.env_steps), (5, 7, 100));
        assert_eq!(r.judged_steps, Some(j.steps_walked));
        assert_eq!(r.model_judged_steps(), Some(j.steps_walked));
        // a better earlier judgement is kept; an equal or worse one replaced
        r.best = Some((u64::MAX, vec![9.0]));
        r.judge(&p, &w, &w0, at(8, 10, 200)).unwrap();
        assert_eq!(r.model_weights(&[]), &[9.0]);
        r.best = Some((j.steps_walked, vec![9.0]));
        r.judge(&p, &w, &w0, at(9, 15, 300)).unwrap();
        assert_eq!(r.model_weights(&[]), w0.as_slice());
        r.best = None;
        assert_eq!(r.model_weights(&[1.0]), &[1.0]);
        // solved at the first judgement that walked the goal, never moved
        let first = (j.steps_walked >= 3).then_some(5);
        assert_eq!(r.solved_at, first);
        // with the env steps of that judgement's weights
        assert_eq!(r.solved_env_steps, first.map(|_| 100));
    }
}
