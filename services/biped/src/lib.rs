//! `biped`, the command line of biped-a3c, as a library: [`Cli`] parses,
//! [`run`] dispatches each subcommand to its module's `run(args)`, which
//! tests call without the binary. The science is in `lab`, the processes in
//! `cluster`, the services in `param_server` and `worker`, the harnesses in
//! `harness`; the watch client (`watch`, also `biped train`'s view) is here.

use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};

pub mod eval;
pub mod experiments;
pub mod health;
pub mod optimum;
pub mod render;
pub mod report;
pub mod router;
pub mod simulate;
pub mod train;
pub mod watch;

pub use harness::{args, bench, bench_train, flood, soak};

/// The command line.
#[derive(Debug, Parser)]
#[command(
    name = "biped",
    version,
    about = "Distributed A3C that teaches a 2D biped to walk"
)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train: one param-server and N worker processes on this host, with
    /// live progress (or --in-process: the same learning in one process).
    Train(train::TrainArgs),
    /// Watch a run's progress from any host.
    Watch(watch::WatchArgs),
    /// Run a model file deterministically and report the steps walked.
    Eval(eval::EvalArgs),
    /// The paper's late-training statistics and reward/steps plots of runs.
    Report(report::ReportArgs),
    /// Run one of the paper's experiment suites (Table 3: S1–S4; Table 4:
    /// A and B), K seeds each, and write a markdown table beside the
    /// paper's figures, with plots.
    Experiments(experiments::ExperimentsArgs),
    /// The optimal controller of the servo robot under a disturbance
    /// preset, by dynamic programming over θ̇, written as a table policy
    /// that `eval` walks, and checked by the simulator.
    Optimum(optimum::OptimumArgs),
    /// An animated SVG (a browser plays it) of the walker under a model.
    Render(render::RenderArgs),
    /// Measure the parameter server: gradients applied per second with N
    /// synthetic workers over shared memory and TCP, one gradient's round
    /// trip, beside a memcpy and a loopback TCP echo of the same bytes.
    BenchServer(bench::BenchArgs),
    /// Measure the whole system: env steps/s of `train` with N worker
    /// processes, or (--solve K) episodes and seconds to a solved model.
    BenchTrain(bench_train::BenchTrainArgs),
    /// Health check (for containers): exit 0 when the run's server, or the
    /// worker of this host, is alive.
    Health(health::HealthArgs),
    /// A long run under churn: N workers, one killed (SIGKILL) and restarted
    /// every K seconds, the param-server killed and restarted once; then
    /// checks episodes, checkpoints and the server's memory.
    Soak(soak::SoakArgs),
    /// The parameter server (what `biped train` starts).
    ParamServer(param_server::cli::Args),
    /// One worker (what `biped train` starts).
    Worker(worker::cli::Args),
    /// zenoh's router for the workers and watchers of one host: they
    /// connect to it, it connects to the param-server, so a broadcast
    /// crosses the link between hosts once per host.
    Router(router::RouterArgs),
    /// Walk N steps with a constant action from the reset (θ = −α/2) and
    /// print one line per step.
    Simulate(simulate::SimulateArgs),
}

/// Runs one parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Train(a) => train::run(a),
        Command::Watch(a) => watch::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Optimum(a) => optimum::run(a),
        Command::Report(a) => report::run(a),
        Command::Experiments(a) => experiments::run(a),
        Command::Render(a) => render::run(a),
        Command::BenchServer(a) => bench::run(a),
        Command::BenchTrain(a) => bench_train::run(a),
        Command::Health(a) => health::run(a),
        Command::Soak(a) => soak::run(a),
        Command::ParamServer(a) => param_server::cli::main_with(a),
        Command::Worker(a) => worker::cli::main_with(a),
        Command::Router(a) => router::run(a),
        Command::Simulate(a) => simulate::run(a),
    }
}

/// `main` of the binary: one compute thread, logging, parse, run, and an
/// error printed as `error: …` with its causes.
pub fn main() -> ExitCode {
    process::one_compute_thread();
    // parsing starts no thread, so the choice of zenoh's threads can wait
    // for the command
    let cli = Cli::parse();
    if !matches!(cli.command, Command::Router(_)) {
        net::few_zenoh_threads();
    }
    process::init_tracing();
    process::exit(run(cli))
}
