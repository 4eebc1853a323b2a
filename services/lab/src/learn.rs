//! In-process learning into a run directory: what `biped train
//! --in-process` and every run of `biped experiments` do.

use std::time::Instant;

use agent::{EpisodeRecord, TrainOutcome};
use anyhow::Result;
use runs::{JudgedLine, MetricLine, RunConfig, RunDir, Summary};

/// Learns `cfg` in this process (threads and channels) into `dir`: writes
/// `config.toml`, `metrics.jsonl` and `judged.jsonl` (the lines the
/// param-server writes), the best judged `model.safetensors` and
/// `summary.json`. `tick` sees every episode as it is counted.
pub fn learn(
    cfg: &RunConfig,
    dir: &RunDir,
    mut tick: impl FnMut(&EpisodeRecord),
) -> Result<TrainOutcome> {
    dir.write_config(cfg)?;
    let t0 = Instant::now();
    let mut metrics = Vec::new();
    let out = agent::train_in_process(&cfg.agent, &cfg.walker, &cfg.in_process(), |r| {
        tick(r);
        metrics.push(MetricLine::of(
            r.episode,
            &format!("w{}", r.worker),
            r.version,
            t0.elapsed().as_secs_f64(),
            &r.report,
        ));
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
