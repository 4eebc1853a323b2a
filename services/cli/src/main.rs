//! `biped`: the command line of biped-a3c.

use std::io::{BufWriter, Write};

use anyhow::Result;
use clap::{Parser, Subcommand};

mod args;
mod simulate;

#[derive(Debug, Parser)]
#[command(
    name = "biped",
    version,
    about = "Distributed A3C that teaches a 2D biped to walk"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Walk N steps with a constant action from the reset (θ = −α/2) and
    /// print one line per step.
    Simulate {
        /// Push speed V_p in m/s, in [0, 0.6].
        #[arg(long, value_parser = args::vp)]
        vp: f64,
        /// Hip drive V_k in rad/s, in [0, 7].
        #[arg(long, value_parser = args::vk)]
        vk: f64,
        /// Target hip angle Sa in rad, in [0, π/3].
        #[arg(long, value_parser = args::sa, default_value_t = 0.0)]
        sa: f64,
        /// Initial stance angular velocity θ̇₀ in rad/s, in [0, 10].
        #[arg(long = "theta-dot0", value_parser = args::theta_dot0, default_value_t = 1.25)]
        theta_dot0: f64,
        /// Number of steps to walk.
        #[arg(long, value_parser = args::count, default_value_t = 20)]
        steps: u64,
        /// Seed of the disturbance generator.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// One JSON object per line.
        #[arg(long)]
        json: bool,
    },
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Simulate {
            vp,
            vk,
            sa,
            theta_dot0,
            steps,
            seed,
            json,
        } => {
            let opts = simulate::SimulateOpts {
                walker: walker::WalkerConfig::default(),
                action: walker::Action { vp, vk, sa },
                theta_dot0,
                steps,
                seed,
                json,
            };
            let stdout = std::io::stdout();
            let mut out = BufWriter::new(stdout.lock());
            simulate::run(&opts, &mut out)?;
            out.flush()?;
        }
    }
    Ok(())
}
