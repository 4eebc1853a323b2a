//! `biped simulate`: the simulator under a constant action
//! (`lab::simulate`).

use std::io::{BufWriter, Write};

use anyhow::Result;

/// `--hip` of `biped simulate`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum HipArg {
    /// The paper's robot: a position servo with a fixed strike angle.
    Servo,
    /// The paper's eqs. (1)–(2): a hip spring.
    Spring,
}

impl From<HipArg> for walker::Hip {
    fn from(h: HipArg) -> Self {
        match h {
            HipArg::Servo => walker::Hip::Servo,
            HipArg::Spring => walker::Hip::Spring,
        }
    }
}

/// Arguments of `biped simulate`.
#[derive(Debug, Clone, clap::Args)]
pub struct SimulateArgs {
    /// Push speed V_p in m/s, in [0, 0.6].
    #[arg(long, value_parser = crate::args::vp)]
    pub vp: f64,
    /// Hip drive V_k in rad/s, in [0, 7].
    #[arg(long, value_parser = crate::args::vk)]
    pub vk: f64,
    /// The hip model: servo (the paper's robot) or spring (its eqs. 1–2).
    #[arg(long, value_enum, default_value_t = HipArg::Servo)]
    pub hip: HipArg,
    /// Sa in rad: the servo's target inter-leg angle at the strike, in
    /// [π/12, π/3] (default α = π/6), or the spring's rest angle, in
    /// [0, π/3] (default 0).
    #[arg(long, value_parser = crate::args::sa)]
    pub sa: Option<f64>,
    /// Initial stance angular velocity θ̇₀ in rad/s, in [0, 10].
    #[arg(long = "theta-dot0", value_parser = crate::args::theta_dot0, default_value_t = 1.25)]
    pub theta_dot0: f64,
    /// Number of steps to walk.
    #[arg(long, value_parser = crate::args::count, default_value_t = 20)]
    pub steps: u64,
    /// Seed of the disturbance generator.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// One JSON object per line.
    #[arg(long)]
    pub json: bool,
}

/// Walks and prints one line per step on stdout.
pub fn run(a: SimulateArgs) -> Result<()> {
    let walker = walker::WalkerConfig {
        hip: a.hip.into(),
        ..walker::WalkerConfig::default()
    };
    let sa = a.sa.unwrap_or_else(|| walker.sa_absent());
    let opts = lab::simulate::SimulateOpts {
        walker,
        action: walker::Action {
            vp: a.vp,
            vk: a.vk,
            sa,
        },
        theta_dot0: a.theta_dot0,
        steps: a.steps,
        seed: a.seed,
        json: a.json,
    };
    let stdout = std::io::stdout();
    let mut out = BufWriter::new(stdout.lock());
    lab::simulate::run(&opts, &mut out)?;
    out.flush()?;
    Ok(())
}
