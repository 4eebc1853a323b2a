//! `biped`: the command line of biped-a3c.

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::{Parser, Subcommand};

mod args;
mod bench;
mod eval;
mod experiments;
mod health;
mod plot;
mod render;
mod report;
mod simulate;
mod soak;
mod stats;
mod train;
mod watch;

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
    /// Train: one param-server and N worker processes on this host, with
    /// live progress (or --in-process: the same learning in one process).
    Train {
        /// The run's TOML config.
        #[arg(long, default_value = DEFAULT_CONFIG)]
        config: PathBuf,
        /// Worker processes (overrides train.workers).
        #[arg(long, value_parser = args::count)]
        workers: Option<u64>,
        /// Run id (overrides run.name).
        #[arg(long)]
        run: Option<String>,
        /// Endpoint the server listens on (overrides net.listen and net.connect).
        #[arg(long)]
        listen: Option<String>,
        /// Learn in this process (threads and channels), no zenoh.
        #[arg(long)]
        in_process: bool,
        /// Print progress as JSON lines instead of a bar.
        #[arg(long)]
        json: bool,
    },
    /// Watch a run's progress from any host.
    Watch {
        /// Endpoint of the param-server.
        #[arg(long, default_value = "tcp/127.0.0.1:7447")]
        connect: String,
        /// Run id.
        #[arg(long, default_value = "default")]
        run: String,
        /// Print progress as JSON lines instead of a bar.
        #[arg(long)]
        json: bool,
        /// Give up after this many seconds without a progress message, in
        /// (0, 86400].
        #[arg(long, value_parser = args::seconds)]
        idle_timeout: Option<f64>,
        /// A zenoh config file (JSON5) for TLS or authentication.
        #[arg(long)]
        zenoh_config: Option<String>,
    },
    /// Run a model file deterministically and report the steps walked.
    Eval {
        /// A model.safetensors written by a run.
        #[arg(long)]
        model: PathBuf,
        /// Most steps to walk.
        #[arg(long, value_parser = args::count, default_value_t = 5500)]
        steps: u64,
        /// Initial stance angular velocity θ̇₀ in rad/s, in [0, 10].
        #[arg(long = "theta-dot0", value_parser = args::theta_dot0, default_value_t = 1.25)]
        theta_dot0: f64,
        /// Disturbances: none (the paper's), light or heavy.
        #[arg(long, value_enum, default_value_t = eval::Disturbance::None)]
        disturbance: eval::Disturbance,
        /// Seed of the disturbances.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Directory for the step-time series and plot (default: beside the
        /// model, eval-<disturbance>/).
        #[arg(long)]
        out: Option<PathBuf>,
        /// One JSON object.
        #[arg(long)]
        json: bool,
    },
    /// The paper's late-training statistics and reward/steps plots of runs.
    Report {
        /// Run directories (runs/<run>), one or more.
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// JSON instead of a markdown table.
        #[arg(long)]
        json: bool,
    },
    /// Run one of the paper's experiment suites (Table 3: S1–S4; Table 4:
    /// A and B), K seeds each, and write a markdown table beside the
    /// paper's figures, with plots.
    Experiments {
        /// table3, table4, or robust (A trained under `heavy` disturbances).
        #[arg(value_enum)]
        table: experiments::Table,
        /// Seeds per experiment.
        #[arg(long, value_parser = args::count, default_value_t = 5)]
        seeds: u64,
        /// Directory of the experiment configs (s1.toml … b.toml).
        #[arg(long, default_value = "configs")]
        configs: PathBuf,
        /// Parent directory of the runs and tables.
        #[arg(long, default_value = "runs/experiments")]
        out: PathBuf,
        /// Disturbance seeds of each best model's first-passage times.
        #[arg(long = "passage-seeds", value_parser = args::count, default_value_t = experiments::PASSAGE_SEEDS)]
        passage_seeds: u64,
        /// Cap of a first-passage time (steps).
        #[arg(long = "passage-cap", value_parser = args::count, default_value_t = experiments::PASSAGE_CAP)]
        passage_cap: u64,
        /// Print the results as JSON instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// An animated SVG (a browser plays it) of the walker under a model.
    Render {
        /// A model.safetensors written by a run.
        #[arg(long)]
        model: PathBuf,
        /// Most steps to walk.
        #[arg(long, value_parser = args::count, default_value_t = 20)]
        steps: u64,
        /// Initial stance angular velocity θ̇₀ in rad/s, in [0, 10].
        #[arg(long = "theta-dot0", value_parser = args::theta_dot0, default_value_t = 1.25)]
        theta_dot0: f64,
        /// Frames per second of the animation, in [1, 240].
        #[arg(long, value_parser = args::fps, default_value_t = 30.0)]
        fps: f64,
        /// The SVG file to write.
        #[arg(long, default_value = "gait.svg")]
        out: PathBuf,
    },
    /// Measure the parameter server: gradients applied per second with N
    /// synthetic workers, and one gradient's round trip.
    BenchServer {
        /// Synthetic workers, e.g. --workers 1,2,4.
        #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
        workers: Vec<usize>,
        /// Seconds of publishing per measurement, in (0, 86400].
        #[arg(long, value_parser = args::seconds, default_value_t = 3.0)]
        seconds: f64,
        /// Loopback port to use.
        #[arg(long, default_value_t = 17999)]
        port: u16,
    },
    /// Health check (for containers): exit 0 when the run's server, or the
    /// worker of this host, is alive.
    Health {
        /// Endpoint of the param-server.
        #[arg(long, default_value = "tcp/127.0.0.1:7447")]
        connect: String,
        /// Run id.
        #[arg(long, default_value = "default")]
        run: String,
        /// server or worker.
        #[arg(long, value_enum, default_value_t = health::Role::Server)]
        role: health::Role,
        /// Seconds to wait for an answer, in (0, 86400].
        #[arg(long, value_parser = args::seconds, default_value_t = 5.0)]
        timeout: f64,
        /// A zenoh config file (JSON5) for TLS or authentication.
        #[arg(long)]
        zenoh_config: Option<String>,
    },
    /// A long run under churn: N workers, one killed (SIGKILL) and restarted
    /// every K seconds, the param-server killed and restarted once; then
    /// checks episodes, checkpoints and the server's memory.
    Soak {
        /// The run's TOML config (its [net] gets a free loopback port).
        #[arg(long, default_value = DEFAULT_CONFIG)]
        config: PathBuf,
        /// Run id (a fresh run directory is required).
        #[arg(long, default_value = "soak")]
        run: String,
        /// Minutes to run, in (0, 1440].
        #[arg(long, default_value_t = 10.0)]
        minutes: f64,
        /// Worker processes.
        #[arg(long, value_parser = args::count, default_value_t = 4)]
        workers: u64,
        /// Seconds between worker kills, in [1, 3600].
        #[arg(long, default_value_t = 30.0)]
        kill_every: f64,
        /// Seconds after each server start excluded from the memory check.
        #[arg(long, default_value_t = 60.0)]
        warmup: f64,
        /// Largest allowed growth of the server's memory after warm-up.
        #[arg(long, default_value_t = 0.10)]
        max_growth: f64,
    },
    /// The parameter server (what `biped train` starts).
    ParamServer(param_server::cli::Args),
    /// One worker (what `biped train` starts).
    Worker(worker::cli::Args),
    /// Walk N steps with a constant action from the reset (θ = −α/2) and
    /// print one line per step.
    Simulate {
        /// Push speed V_p in m/s, in [0, 0.6].
        #[arg(long, value_parser = args::vp)]
        vp: f64,
        /// Hip drive V_k in rad/s, in [0, 7].
        #[arg(long, value_parser = args::vk)]
        vk: f64,
        /// The hip model: servo (the paper's robot) or spring (its eqs. 1–2).
        #[arg(long, value_enum, default_value_t = HipArg::Servo)]
        hip: HipArg,
        /// Sa in rad: the servo's target inter-leg angle at the strike, in
        /// [π/12, π/3] (default α = π/6), or the spring's rest angle, in
        /// [0, π/3] (default 0).
        #[arg(long, value_parser = args::sa)]
        sa: Option<f64>,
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

/// `--hip` of `biped simulate`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum HipArg {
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

const DEFAULT_CONFIG: &str = "configs/default.toml";

fn load_config(path: &Path) -> Result<agent::RunConfig> {
    if path == Path::new(DEFAULT_CONFIG) && !path.exists() {
        eprintln!("note: {DEFAULT_CONFIG} not found here; using the built-in defaults");
        return Ok(agent::RunConfig::default());
    }
    param_server::cli::load_config(path)
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    param_server::cli::init_tracing();
    match cli.command {
        Command::Train {
            config,
            workers,
            run,
            listen,
            in_process,
            json,
        } => {
            let mut cfg = load_config(&config)?;
            if let Some(w) = workers {
                cfg.train.workers = w as usize;
            }
            if let Some(r) = run {
                cfg.run.name = r;
            }
            if let Some(l) = listen {
                cfg.net.listen = l.clone();
                cfg.net.connect = l;
            }
            cfg.validate()?;
            train::run(train::TrainOpts {
                config: cfg,
                in_process,
                view: if json {
                    watch::View::Json
                } else {
                    watch::View::Bar
                },
            })?;
        }
        Command::Watch {
            connect,
            run,
            json,
            idle_timeout,
            zenoh_config,
        } => {
            let net = agent::NetConfig {
                connect: connect.clone(),
                zenoh_config,
                ..agent::NetConfig::default()
            };
            let rt = net::runtime()?;
            rt.block_on(async {
                let session = net::open(&net, net::Role::Connect, &connect).await?;
                let view = if json {
                    watch::View::Json
                } else {
                    watch::View::Bar
                };
                let idle = idle_timeout.map(std::time::Duration::from_secs_f64);
                let last = watch::follow(
                    &session,
                    &run,
                    view,
                    idle,
                    param_server::cli::shutdown_signal(),
                )
                .await?;
                let _ = session.close().await;
                match last {
                    Some(p) if p.done => eprintln!(
                        "run `{run}` finished: {} episodes, version {}",
                        p.episodes, p.version
                    ),
                    Some(p) => eprintln!(
                        "left run `{run}` at {} episodes, version {}",
                        p.episodes, p.version
                    ),
                    None => {
                        anyhow::bail!("no progress from run `{run}` at {connect}: is it running?")
                    }
                }
                anyhow::Ok(())
            })?;
        }
        Command::Eval {
            model,
            steps,
            theta_dot0,
            disturbance,
            seed,
            out,
            json,
        } => {
            let out = out.unwrap_or_else(|| {
                let name = format!("eval-{}", format!("{disturbance:?}").to_lowercase());
                model.parent().unwrap_or(Path::new(".")).join(name)
            });
            let opts = eval::EvalOpts {
                steps,
                theta_dot0,
                disturbance,
                seed,
                out: Some(out),
            };
            let r = eval::run(&model, &opts)?;
            if json {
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
        }
        Command::Report { runs, json } => {
            let mut all = Vec::new();
            for r in &runs {
                all.push(report::one(r)?);
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&all)?);
            } else {
                print!("{}", report::table(&all));
                for r in &all {
                    println!("plot: {}", r.plot);
                }
            }
        }
        Command::Experiments {
            table,
            seeds,
            configs,
            out,
            passage_seeds,
            passage_cap,
            json,
        } => {
            let opts = experiments::ExperimentOpts {
                table,
                seeds,
                configs,
                out,
                passage_seeds,
                passage_cap,
            };
            let rs = experiments::run(&opts)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&rs)?);
            } else {
                print!("{}", experiments::markdown(table, &rs));
                let root = opts.out.join(format!("{table:?}").to_lowercase());
                println!(
                    "table: {}, plot: {}",
                    root.join("table.md").display(),
                    root.join("curves.svg").display()
                );
            }
        }
        Command::Render {
            model,
            steps,
            theta_dot0,
            fps,
            out,
        } => {
            let g = render::run(&model, steps, theta_dot0, fps, &out)?;
            println!(
                "{}: {} frames, {} steps walked{}",
                out.display(),
                g.frames.len(),
                g.steps_walked,
                g.fell
                    .map(|k| format!(", then a {k} fall"))
                    .unwrap_or_default()
            );
        }
        Command::BenchServer {
            workers,
            seconds,
            port,
        } => {
            for w in workers {
                let r = bench::run(w, seconds, port)?;
                println!("{}", serde_json::to_string(&r)?);
            }
        }
        Command::Health {
            connect,
            run,
            role,
            timeout,
            zenoh_config,
        } => {
            let k = health::run(
                &connect,
                &run,
                role,
                zenoh_config,
                std::time::Duration::from_secs_f64(timeout),
            )?;
            println!("alive: {k}");
        }
        Command::Soak {
            config,
            run,
            minutes,
            workers,
            kill_every,
            warmup,
            max_growth,
        } => {
            let secs = |name: &str, v: f64, lo: f64, hi: f64| -> Result<std::time::Duration> {
                if !(v.is_finite() && v >= lo && v <= hi) {
                    anyhow::bail!("--{name} must be in [{lo}, {hi}], got {v}");
                }
                Ok(std::time::Duration::from_secs_f64(v))
            };
            if minutes <= 0.0 {
                anyhow::bail!("--minutes must be above 0, got {minutes}");
            }
            let duration = secs("minutes", minutes * 60.0, 1.0, 86_400.0)?;
            let kill_every = secs("kill-every", kill_every, 1.0, 3600.0)?;
            let warmup = secs("warmup", warmup, 0.0, 86_400.0)?;
            if !(max_growth.is_finite() && max_growth >= 0.0) {
                anyhow::bail!("--max-growth must be a fraction >= 0, got {max_growth}");
            }
            let mut cfg = load_config(&config)?;
            cfg.run.name = run;
            cfg.validate()?;
            let r = soak::run(&soak::SoakOpts {
                config: cfg,
                duration,
                workers: workers as usize,
                kill_every,
                warmup,
                max_growth,
            })?;
            println!("{}", serde_json::to_string_pretty(&r)?);
            if !r.passed {
                anyhow::bail!("the soak failed a check (see above)");
            }
        }
        Command::ParamServer(a) => param_server::cli::main_with(a)?,
        Command::Worker(a) => worker::cli::main_with(a)?,
        Command::Simulate {
            vp,
            vk,
            hip,
            sa,
            theta_dot0,
            steps,
            seed,
            json,
        } => {
            let walker = walker::WalkerConfig {
                hip: hip.into(),
                ..walker::WalkerConfig::default()
            };
            let sa = sa.unwrap_or_else(|| walker.sa_absent());
            let opts = simulate::SimulateOpts {
                walker,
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
