//! In-process learning into a run directory: what `biped train
//! --in-process` and every run of `biped experiments` do, over the A3C
//! core's in-process driver (`a3c::local`).

use a3c::local::Event;
use a3c::LocalOutcome;
use anyhow::Result;
use runs::tensorboard::Curves;
use runs::{JudgedLine, MetricLine, RunConfig, RunDir};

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

/// Learns `cfg` in this process into `dir`: writes `config.toml`,
/// `metrics.jsonl` and `judged.jsonl` (the lines the param-server writes,
/// made by the same `a3c::ServerState`), the best judged
/// `model.safetensors`, checkpoints every `train.checkpoint_every_s`, `summary.json`, and
/// TensorBoard curves (`events.out.tfevents.*`: every episode, the
/// progress every `1 / train.progress_hz` seconds, every judgement). `tick`
/// sees every episode's line as it is counted.
pub fn learn(
    cfg: &RunConfig,
    dir: &RunDir,
    mut tick: impl FnMut(&MetricLine),
) -> Result<LocalOutcome> {
    dir.write_config(cfg)?;
    let mut metrics = Vec::new();
    let mut judged: Vec<JudgedLine> = Vec::new();
    // the curves are a view of the lines: a disk that refuses them costs
    // the curves (with a warning), not the run
    let mut curves = Curves::create(dir.path())
        .map_err(|e| tracing::warn!("no TensorBoard curves for this run: {e}"))
        .ok();
    let mut failed: Option<anyhow::Error> = None;
    let hash = cfg.hash();
    let out = a3c::train_local(cfg, |e| match e {
        Event::Episode(line) => {
            tick(line);
            write_curves(&mut curves, |c| c.episode(line));
            metrics.push(line.clone());
        }
        Event::Judged(line) => {
            write_curves(&mut curves, |c| c.judged(line));
            judged.push(line.clone());
        }
        Event::Progress(p) => {
            write_curves(&mut curves, |c| c.tick(p.episodes, &p.into()));
        }
        Event::Checkpoint(ck) => {
            let r = ck.encode().map_err(anyhow::Error::from).and_then(|b| {
                Ok(dir.save_checkpoint(ck.version, &b, cfg.train.keep_checkpoints)?)
            });
            if let Err(e) = r {
                failed.get_or_insert(e.context("cannot write a checkpoint"));
            }
        }
    })?;
    if let Some(e) = failed {
        return Err(e);
    }
    dir.write_lines(&metrics, &judged)?;
    write_curves(&mut curves, |c| c.flush());
    let s = &out.server;
    s.policy
        .net
        .set_weights(s.record.model_weights(&s.learner.weights))?;
    dir.write_model(&agent::model::encode(&s.policy, &hash)?)?;
    dir.write_summary(&out.summary)?;
    Ok(out)
}
