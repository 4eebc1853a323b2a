//! `biped eval`: run a model file deterministically.

use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;

/// The JSON `biped eval --json` prints.
#[derive(Debug, Serialize)]
pub struct EvalReport {
    /// The model file.
    pub model: String,
    /// Variant of the model.
    pub variant: String,
    /// Completed steps before a fall (or the cap).
    pub steps_walked: u64,
    /// The cap.
    pub steps_asked: u64,
    /// How it fell, if it did.
    pub fell: Option<&'static str>,
    /// Mean step time (s).
    pub step_time_mean: f64,
    /// Shortest step (s).
    pub step_time_min: f64,
    /// Longest step (s).
    pub step_time_max: f64,
    /// Mean speed (km/h).
    pub speed_kmh: f64,
}

/// Loads and runs a model.
pub fn run(
    model: &Path,
    steps: u64,
    theta_dot0: f64,
    walker: &walker::WalkerConfig,
) -> Result<EvalReport> {
    let bytes = std::fs::read(model)
        .with_context(|| format!("cannot read the model file {}", model.display()))?;
    let (policy, meta) = agent::model::decode(&bytes)
        .with_context(|| format!("{} is not a usable model", model.display()))?;
    let mut w = walker.clone();
    w.vp = meta.ranges.vp;
    w.vk = meta.ranges.vk;
    w.sa = meta.ranges.sa;
    let r = agent::evaluate(&policy, &w, theta_dot0, steps, 0, None)?;
    let times = &r.step_times;
    let n = times.len().max(1) as f64;
    Ok(EvalReport {
        model: model.display().to_string(),
        variant: meta.variant.as_str().to_string(),
        steps_walked: r.steps_walked,
        steps_asked: steps,
        fell: r.fell.map(|k| k.as_str()),
        step_time_mean: times.iter().sum::<f64>() / n,
        step_time_min: if times.is_empty() {
            0.0
        } else {
            times.iter().copied().fold(f64::INFINITY, f64::min)
        },
        step_time_max: times.iter().copied().fold(0.0, f64::max),
        speed_kmh: r.speed_kmh(),
    })
}
