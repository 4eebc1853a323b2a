//! `biped eval`: a model file, run deterministically (`lab::eval`).

use std::path::{Path, PathBuf};

use anyhow::Result;
use lab::eval::{Disturbance, EvalOpts};

/// Arguments of `biped eval`.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// A model.safetensors written by a run.
    #[arg(long)]
    pub model: PathBuf,
    /// Most steps to walk.
    #[arg(long, value_parser = crate::args::count, default_value_t = 5500)]
    pub steps: u64,
    /// Initial stance angular velocity θ̇₀ in rad/s, in [0, 10].
    #[arg(long = "theta-dot0", value_parser = crate::args::theta_dot0, default_value_t = 1.25)]
    pub theta_dot0: f64,
    /// Disturbances: none (the paper's), light, heavy or harsh (1.5 × heavy).
    #[arg(long, value_enum, default_value_t = Disturbance::None)]
    pub disturbance: Disturbance,
    /// Seed of the disturbances.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Directory for the step-time series and plot (default: beside the
    /// model, eval-<disturbance>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// One JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Evaluates and prints one line (or one JSON object).
pub fn run(a: EvalArgs) -> Result<()> {
    let out = a.out.clone().unwrap_or_else(|| {
        let name = format!("eval-{}", format!("{:?}", a.disturbance).to_lowercase());
        a.model.parent().unwrap_or(Path::new(".")).join(name)
    });
    let opts = EvalOpts {
        steps: a.steps,
        theta_dot0: a.theta_dot0,
        disturbance: a.disturbance,
        seed: a.seed,
        out: Some(out),
    };
    let r = lab::eval::run(&a.model, &opts)?;
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!(
            "{}: walked {} of {} steps{}; step time mean {:.3} s (min {:.3}, max {:.3}); {:.2} km/h",
            r.model,
            r.steps_walked,
            r.steps_asked,
            r.fell.map(|k| format!(", then fell {k}")).unwrap_or_default(),
            r.step_time_mean,
            r.step_time_min,
            r.step_time_max,
            r.speed_kmh
        );
        if let Some([csv, svg]) = &r.series {
            println!("step times: {csv}, plot: {svg}");
        }
    }
    Ok(())
}
