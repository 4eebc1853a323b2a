//! `biped render`: an animated SVG of the walker under a model
//! (`lab::render`).

use std::path::PathBuf;

use anyhow::Result;

/// Arguments of `biped render`.
#[derive(Debug, Clone, clap::Args)]
pub struct RenderArgs {
    /// A model.safetensors written by a run.
    #[arg(long)]
    pub model: PathBuf,
    /// Most steps to walk.
    #[arg(long, value_parser = crate::args::count, default_value_t = 20)]
    pub steps: u64,
    /// Initial stance angular velocity θ̇₀ in rad/s, in [0, 10].
    #[arg(long = "theta-dot0", value_parser = crate::args::theta_dot0, default_value_t = 1.25)]
    pub theta_dot0: f64,
    /// Frames per second of the animation, in [1, 240].
    #[arg(long, value_parser = crate::args::fps, default_value_t = 30.0)]
    pub fps: f64,
    /// The SVG file to write.
    #[arg(long, default_value = "gait.svg")]
    pub out: PathBuf,
}

/// Renders and prints what was drawn.
pub fn run(a: RenderArgs) -> Result<()> {
    let g = lab::render::run(&a.model, a.steps, a.theta_dot0, a.fps, &a.out)?;
    println!(
        "{}: {} frames, {} steps walked{}",
        a.out.display(),
        g.frames.len(),
        g.steps_walked,
        g.fell
            .map(|k| format!(", then a {k} fall"))
            .unwrap_or_default()
    );
    Ok(())
}
