//! In-process learning into a run directory: what `biped train
//! --in-process` and every run of `biped experiments` do.

use std::time::{Duration, Instant};

use agent::{EpisodeRecord, TrainOutcome};
use anyhow::Result;
use runs::tensorboard::{Curves, Tick};
use runs::{JudgedLine, MetricLine, RunConfig, RunDir, Summary};

/// The progress ticks of the curves: rates since the last tick, the mean
/// losses of the episodes since it.
#[derive(Debug)]
struct Ticker {
    every: Duration,
    last: Instant,
    last_version: u64,
    last_steps: u64,
    losses: proto::LossesMean,
    rewards: std::collections::VecDeque<f64>,
}

impl Ticker {
    fn new(every: Duration) -> Self {
        Self {
            every,
            last: Instant::now(),
            last_version: 0,
            last_steps: 0,
            losses: proto::LossesMean::default(),
            rewards: Default::default(),
        }
    }

    /// Takes an episode in; a tick when one is due.
    fn on(&mut self, r: &EpisodeRecord) -> Option<Tick> {
        self.losses.add(r.losses);
        self.rewards.push_back(r.report.reward);
        if self.rewards.len() > 20 {
            self.rewards.pop_front();
        }
        if self.last.elapsed() < self.every {
            return None;
        }
        self.take(r)
    }

    /// A tick of the episodes taken in since the last one, `r` the latest
    /// (none when there were none).
    fn take(&mut self, r: &EpisodeRecord) -> Option<Tick> {
        let losses = self.losses.take()?;
        let secs = self.last.elapsed().as_secs_f64().max(1e-9);
        let t = Tick {
            updates_per_s: (r.version - self.last_version) as f64 / secs,
            env_steps_per_s: (r.env_steps - self.last_steps) as f64 / secs,
            // in process a gradient's staleness is not tracked
            staleness_mean: None,
            judged_steps: r.judged_steps,
            sigma: r.sigma.clone(),
            losses: Some(losses),
            mean_reward: self.rewards.iter().sum::<f64>() / self.rewards.len() as f64,
        };
        (self.last, self.last_version, self.last_steps) = (Instant::now(), r.version, r.env_steps);
        Some(t)
    }
}

/// Runs `write` on the curves while they are writable; the first error
/// is logged and ends them.
fn write_curves(
    curves: &mut Option<Curves>,
    write: impl FnOnce(&mut Curves) -> Result<(), runs::RunError>,
) {
    if let Some(Err(e)) = curves.as_mut().map(write) {
        tracing::warn!("the TensorBoard curves of this run stop here: {e}");
        *curves = None;
    }
}

/// Learns `cfg` in this process (threads and channels) into `dir`: writes
/// `config.toml`, `metrics.jsonl` and `judged.jsonl` (the lines the
/// param-server writes), the best judged `model.safetensors`,
/// `summary.json`, and TensorBoard curves (`events.out.tfevents.*`: every
/// episode, a tick every `1 / train.progress_hz` seconds, the judgements at the
/// end). `tick` sees every episode as it is counted.
pub fn learn(
    cfg: &RunConfig,
    dir: &RunDir,
    mut tick: impl FnMut(&EpisodeRecord),
) -> Result<TrainOutcome> {
    dir.write_config(cfg)?;
    let t0 = Instant::now();
    let mut metrics = Vec::new();
    // the curves are a view of the lines: a disk that refuses them costs
    // the curves (with a warning), not the run
    let mut curves = Curves::create(dir.path())
        .map_err(|e| tracing::warn!("no TensorBoard curves for this run: {e}"))
        .ok();
    let mut ticker = Ticker::new(cfg.train.progress_every());
    let out = agent::train_in_process(&cfg.agent, &cfg.walker, &cfg.in_process(), |r| {
        tick(r);
        let line = MetricLine::of(
            r.episode,
            &format!("w{}", r.worker),
            r.version,
            t0.elapsed().as_secs_f64(),
            &r.report,
        );
        let tick = ticker.on(r);
        write_curves(&mut curves, |c| {
            c.episode(&line)?;
            match &tick {
                Some(t) => c.tick(r.episode, t),
                None => Ok(()),
            }
        });
        metrics.push(line);
    })?;
    let judged: Vec<JudgedLine> = out
        .judgements
        .iter()
        .map(|j| JudgedLine {
            episode: j.episode,
            version: j.version,
            steps: j.steps_walked,
            seconds: 0.0,
        })
        .collect();
    dir.write_lines(&metrics, &judged)?;
    let last = out.history.last().and_then(|r| ticker.take(r));
    write_curves(&mut curves, |c| {
        if let Some(t) = &last {
            c.tick(out.history.len() as u64, t)?;
        }
        for j in &judged {
            c.judged(j)?;
        }
        c.flush()
    });
    dir.write_model(&agent::model::encode(&out.policy, &cfg.hash())?)?;
    dir.write_summary(&Summary {
        run: cfg.run.name.clone(),
        in_process: true,
        episodes: out.history.len() as u64,
        version: out.updates,
        steps: out.steps,
        solved_at: out.solved_at,
        first_at_target: out.first_at_target,
        model_judged_steps: out.model_judged_steps,
        completed: true,
        resumed_from: None,
        rejected: Default::default(),
        worker_dropped: Default::default(),
        wall_s: t0.elapsed().as_secs_f64(),
    })?;
    Ok(out)
}
