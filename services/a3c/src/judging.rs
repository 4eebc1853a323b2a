//! The judge on its own thread. A judgement walks the deterministic policy
//! up to `judge_steps` steps (about 80 ms for 5,500 of them); on the
//! learner's thread that held up every gradient queued meanwhile, and a
//! worker that waits for its round's weights (`max_policy_lag = 1`) with
//! it. The learner now hands the judge a copy of the weights and goes on;
//! the judgement comes back with the weights it judged, and the learner
//! records it ([`agent::Record::note`]). One judgement at a time, paced
//! ([`crate::server::Pace`]) by the judge thread's CPU time.

use std::sync::mpsc::{self, Receiver, SyncSender, TryRecvError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use agent::judge::Evaluate;
use agent::{AgentError, JudgeRule, JudgedAt, Judgement, Policy};
use walker::WalkerConfig;

use crate::server::Pace;
use crate::A3cError;

/// A judgement made on the judge thread.
#[derive(Debug)]
pub struct Done {
    /// What the rule found.
    pub judgement: Judgement,
    /// The weights judged (a copy taken when it was started).
    pub weights: Vec<f32>,
    /// When the judge thread ended it.
    pub ended: Instant,
    /// The judge thread's CPU time for it (its wall time where the
    /// platform gives no thread clock).
    pub busy: Duration,
}

/// This thread's CPU time, if the platform keeps it.
fn thread_cpu() -> Option<Duration> {
    #[cfg(unix)]
    {
        let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
        Some(Duration::new(
            u64::try_from(t.tv_sec).ok()?,
            u32::try_from(t.tv_nsec).ok()?,
        ))
    }
    #[cfg(not(unix))]
    {
        None
    }
}

fn died() -> A3cError {
    A3cError::Thread("the judge thread died".into())
}

struct Request {
    weights: Vec<f32>,
    at: JudgedAt,
}

/// The judge thread, the judgement in flight (if any) and the pace.
#[derive(Debug)]
pub struct Judge {
    tx: Option<SyncSender<Request>>,
    rx: Receiver<Result<Done, AgentError>>,
    busy: bool,
    pace: Pace,
    thread: Option<JoinHandle<()>>,
}

impl Judge {
    /// Starts the thread `name`, judging by `rule` with `policy` (a policy
    /// of the run's shape, whose weights each judgement overwrites), busy
    /// at most `share` of a core.
    pub fn spawn(
        name: &str,
        rule: JudgeRule,
        policy: Policy,
        walker: WalkerConfig,
        share: f64,
    ) -> std::io::Result<Self> {
        let (tx, requests) = mpsc::sync_channel::<Request>(1);
        let (results, rx) = mpsc::sync_channel(1);
        let thread = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || {
                for r in requests {
                    let (t0, cpu0) = (Instant::now(), thread_cpu());
                    let j = rule.evaluate(&policy, &walker, &r.weights, r.at);
                    let ended = Instant::now();
                    let busy = match (cpu0, thread_cpu()) {
                        (Some(a), Some(b)) => b.saturating_sub(a),
                        _ => ended - t0,
                    };
                    let done = j.map(|judgement| Done {
                        judgement,
                        weights: r.weights,
                        ended,
                        busy,
                    });
                    if results.send(done).is_err() {
                        break;
                    }
                }
            })?;
        Ok(Self {
            tx: Some(tx),
            rx,
            busy: false,
            pace: Pace::new(share),
            thread: Some(thread),
        })
    }

    /// Whether no judgement is in flight.
    pub fn idle(&self) -> bool {
        !self.busy
    }

    /// Whether a judgement may start at `now`: none in flight, and the
    /// last one's pause (the pace) is over.
    pub fn may_start(&self, now: Instant) -> bool {
        !self.busy && self.pace.allows(now)
    }

    /// Starts judging a copy of `weights` (as made at `at`). Only when
    /// [`Judge::idle`]; otherwise, or when the thread is gone, it refuses.
    pub fn start(&mut self, weights: &[f32], at: JudgedAt) -> Result<(), A3cError> {
        if self.busy {
            return Err(A3cError::Thread("a judgement is already in flight".into()));
        }
        let req = Request {
            weights: weights.to_vec(),
            at,
        };
        self.tx
            .as_ref()
            .and_then(|tx| tx.send(req).ok())
            .ok_or_else(died)?;
        self.busy = true;
        Ok(())
    }

    /// The judgement in flight, if it has finished.
    pub fn poll(&mut self) -> Result<Option<Done>, A3cError> {
        if !self.busy {
            return Ok(None);
        }
        match self.rx.try_recv() {
            Ok(r) => self.finished(r),
            Err(TryRecvError::Empty) => Ok(None),
            Err(TryRecvError::Disconnected) => Err(died()),
        }
    }

    /// The judgement in flight, waited for; `None` when there is none.
    pub fn wait(&mut self) -> Result<Option<Done>, A3cError> {
        if !self.busy {
            return Ok(None);
        }
        let r = self.rx.recv().map_err(|_| died())?;
        self.finished(r)
    }

    /// The judgement in flight came back: the pace counts it at once, so
    /// that no other can start before its pause is over.
    fn finished(&mut self, r: Result<Done, AgentError>) -> Result<Option<Done>, A3cError> {
        self.busy = false;
        let done = r?;
        self.pace.took(done.ended, done.busy);
        Ok(Some(done))
    }
}

impl Drop for Judge {
    fn drop(&mut self) {
        // closing the channel ends the thread; one in the middle of a
        // judgement (up to `judge_steps` = 10^6 steps: seconds) is left to
        // finish on its own, so that a stopping server never waits for it
        self.tx = None;
        if let Some(t) = self.thread.take() {
            if !self.busy {
                let _ = t.join();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_judgement_on_the_thread_equals_the_rules_own_and_carries_its_weights() {
        let agent_cfg = agent::AgentConfig::default();
        let walker_cfg = WalkerConfig::default();
        let policy = Policy::new(&agent_cfg, &walker_cfg, 3).unwrap();
        let weights = policy.net.weights().unwrap();
        let rule = JudgeRule {
            steps: 50,
            ..JudgeRule::default()
        };
        let other = Policy::new(&agent_cfg, &walker_cfg, 4).unwrap();
        let mut j = Judge::spawn("test-judge", rule, other, walker_cfg.clone(), 0.2).unwrap();
        assert!(j.idle());
        assert!(j.poll().unwrap().is_none() && j.wait().unwrap().is_none());
        let at = |version, episodes, env_steps| JudgedAt {
            version,
            episodes,
            env_steps,
        };
        let sent = Instant::now();
        j.start(&weights, at(7, 40, 321)).unwrap();
        assert!(!j.idle());
        assert!(j.start(&weights, at(8, 45, 400)).is_err(), "one at a time");
        let done = j.wait().unwrap().expect("a judgement");
        assert!(j.idle());
        // a judgement of 50 steps keeps the thread busy, for less than the
        // wall time since it was started
        assert!(
            done.busy > Duration::ZERO && done.busy <= sent.elapsed(),
            "{:?}",
            done.busy
        );
        // paced from the moment it came back: a fifth of a core, so the
        // next may start 4 × its CPU time after it ended, not before
        assert!(!j.may_start(done.ended));
        assert!(!j.may_start(done.ended + done.busy * 3));
        assert!(j.may_start(done.ended + done.busy * 5));
        let own = rule
            .evaluate(&policy, &walker_cfg, &weights, at(7, 40, 321))
            .unwrap();
        assert_eq!(done.judgement, own);
        let jd = &done.judgement;
        assert_eq!((jd.version, jd.episode, jd.env_steps), (7, 40, 321));
        assert_eq!(done.weights, weights);
    }

    #[test]
    fn an_error_comes_back_as_the_judgements_result() {
        let agent_cfg = agent::AgentConfig::default();
        let walker_cfg = WalkerConfig::default();
        let policy = Policy::new(&agent_cfg, &walker_cfg, 3).unwrap();
        let mut j =
            Judge::spawn("test-judge", JudgeRule::default(), policy, walker_cfg, 0.2).unwrap();
        // weights of the wrong length: the policy refuses them
        let at = JudgedAt {
            version: 1,
            episodes: 5,
            env_steps: 0,
        };
        j.start(&[0.0; 3], at).unwrap();
        let e = j.wait().unwrap_err();
        assert!(format!("{e:#}").contains("has 3 numbers"), "{e:#}");
        assert!(j.idle(), "the thread goes on after an error");
        let w = vec![0.0; 3];
        j.start(&w, at).unwrap();
        assert!(j.wait().is_err());
    }
}
