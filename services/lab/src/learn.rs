//! In-process learning into a run directory: what `biped train
//! --in-process` and every run of `biped experiments` do. The A3C core's
//! in-process driver (`a3c::local`) learns; the one run writer
//! (`runs::RunWriter`, the param-server's too) writes what it reports.

use a3c::local::Event;
use a3c::LocalOutcome;
use anyhow::Result;
use run_config::RunConfig;
use runs::{Final, MetricLine, RunDir, RunWriter};

/// Learns `cfg` in this process into `dir`: writes `config.toml`, then
/// through a fresh [`RunWriter`] the lines the param-server writes (made
/// by the same `a3c::ServerState`), the TensorBoard curves, checkpoints
/// every `train.checkpoint_every_s`, and at the end the best judged model
/// and `summary.json`. `tick` sees every episode's line as it is counted.
pub fn learn(
    cfg: &RunConfig,
    dir: &RunDir,
    mut tick: impl FnMut(&MetricLine),
) -> Result<LocalOutcome> {
    dir.write_config(cfg)?;
    let mut w = RunWriter::fresh(dir.clone(), &cfg.train)?;
    let out = a3c::train_local(cfg, |e| match e {
        Event::Episode(line) => {
            tick(line);
            w.episode(line);
        }
        Event::Judged(line) => w.judged(line),
        Event::Progress(p) => w.tick(p),
        Event::Checkpoint(ck) => {
            w.checkpoint((ck.version, ck.episodes), || ck.encode());
        }
    })?;
    w.finish(&Final {
        checkpoint: None,
        model: Some(out.server.model_bytes()?),
        summary: out.summary.clone(),
    })?;
    Ok(out)
}
