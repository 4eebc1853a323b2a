//! `biped bench-train`: the whole system's throughput and learning speed,
//! as `biped train` runs it (a param-server and N worker processes on this
//! host, on a free loopback port, in a temporary run directory).
//!
//! Throughput: for each worker count, training with `stop_when_solved` off
//! for `--seconds`; the env steps/s and updates/s are the medians of the
//! server's progress messages after a warm-up, with the staleness and the
//! CPU the server and the workers used (from /proc). Learning (`--solve
//! K`): K runs of the config as it is, each from fresh weights of its own
//! seed, to the first judged policy that walks `judge_steps`; the episodes
//! and wall seconds, with their medians.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use cluster::Supervisor;
use net::ZResultExt;
use proto::{keys, Progress};

use crate::bench::median;
use run_config::RunConfig;
use runs::RunDir;

/// Arguments of `biped bench-train`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchTrainArgs {
    /// The run's TOML config (its [train] and [agent] tables are used).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Worker processes, e.g. --workers 1,2,4,8.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8")]
    pub workers: Vec<usize>,
    /// Bipeds per worker process (overrides train.walkers_per_worker).
    #[arg(long, value_parser = crate::args::count)]
    pub walkers: Option<u64>,
    /// Seconds of training measured per worker count (after a warm-up of
    /// 3 s), in (0, 86400].
    #[arg(long, value_parser = crate::args::seconds, default_value_t = 15.0)]
    pub seconds: f64,
    /// Instead of throughput: K runs to a policy that walks judge_steps,
    /// each with its own seed (run.seed + k).
    #[arg(long)]
    pub solve: Option<u32>,
    /// Print one JSON object per line.
    #[arg(long)]
    pub json: bool,
    /// Also draw env steps/s against workers as an SVG at this path.
    #[arg(long)]
    pub svg: Option<PathBuf>,
}

/// Throughput of one worker count.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Throughput {
    /// Worker processes.
    pub workers: usize,
    /// Bipeds each worker process simulates.
    pub walkers_per_worker: usize,
    /// Median env steps/s in the progress messages.
    pub steps_per_s: f64,
    /// Median gradients applied per second.
    pub updates_per_s: f64,
    /// Median of the mean staleness (versions: the policy lag).
    pub staleness_mean: f64,
    /// Largest staleness seen.
    pub staleness_max: u64,
    /// CPU of the param-server process (cores).
    pub server_cpu: f64,
    /// CPU of all worker processes together (cores).
    pub workers_cpu: f64,
    /// `train.max_policy_lag` of the run.
    pub max_policy_lag: u64,
    /// Gradients the server dropped or shed (all reasons).
    pub dropped: u64,
}

/// One run to a solved model.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Solve {
    /// Worker processes.
    pub workers: usize,
    /// Bipeds each worker process simulates.
    pub walkers_per_worker: usize,
    /// Its seed.
    pub seed: u64,
    /// The episode at which a judged policy first walked judge_steps.
    pub solved_at: Option<u64>,
    /// The first episode whose reward reached the target (no judging in
    /// it: the learning speed alone, where `solved_at` also waits for the
    /// server's paced judge).
    pub first_at_target: Option<u64>,
    /// Wall seconds from the start of the processes to the server's exit.
    pub wall_s: f64,
}

/// Runs the measurements and prints them.
pub fn run(a: BenchTrainArgs) -> Result<()> {
    anyhow::ensure!(
        a.workers.iter().all(|&w| (1..=64).contains(&w)),
        "--workers: each count must be in 1..=64"
    );
    let mut base = runs::select_config(a.config.as_deref(), None)?.0;
    if let Some(w) = a.walkers {
        base.train.walkers_per_worker = w as usize;
        base.validate().context("--walkers")?;
    }
    let walkers = base.train.walkers_per_worker;
    let tmp = std::env::temp_dir().join(format!("biped-bench-train-{}", std::process::id()));
    let result = (|| {
        if let Some(k) = a.solve {
            for &w in &a.workers {
                let mut runs = Vec::new();
                for i in 0..k {
                    let s = solve(&base, &tmp, w, base.run.seed + u64::from(i))?;
                    if a.json {
                        println!("{}", serde_json::to_string(&s)?);
                    } else {
                        println!(
                            "workers {w} × {walkers} bipeds, seed {}: solved at episode {} (first at the target reward {}), {:.1} s",
                            s.seed,
                            s.solved_at.map_or("-".into(), |e| e.to_string()),
                            s.first_at_target.map_or("-".into(), |e| e.to_string()),
                            s.wall_s
                        );
                    }
                    runs.push(s);
                }
                let eps: Vec<f64> = runs
                    .iter()
                    .filter_map(|s| s.solved_at.map(|e| e as f64))
                    .collect();
                let walls: Vec<f64> = runs.iter().map(|s| s.wall_s).collect();
                let first: Vec<f64> = runs
                    .iter()
                    .filter_map(|s| s.first_at_target.map(|e| e as f64))
                    .collect();
                let summary = serde_json::json!({
                    "workers": w,
                    "walkers_per_worker": walkers,
                    "runs": runs.len(),
                    "solved": eps.len(),
                    "median_episodes": median(eps),
                    "median_first_at_target": median(first),
                    "median_wall_s": median(walls),
                });
                println!("{summary}");
            }
        } else {
            let mut pts = Vec::new();
            for &w in &a.workers {
                let t = throughput(&base, &tmp, w, a.seconds)?;
                pts.push((w as f64, t.steps_per_s));
                if a.json {
                    println!("{}", serde_json::to_string(&t)?);
                } else {
                    println!(
                        "workers {w} × {walkers} bipeds: {:.0} env steps/s, {:.0} updates/s, staleness {:.1} (max {}), server {:.2} cores, workers {:.2} cores, {} dropped",
                        t.steps_per_s, t.updates_per_s, t.staleness_mean, t.staleness_max, t.server_cpu, t.workers_cpu, t.dropped
                    );
                }
            }
            if let Some(path) = &a.svg {
                lab::plot::lines(
                    path,
                    "biped train: env steps per second",
                    "worker processes",
                    "env steps / s",
                    &[("env steps/s", pts.as_slice())],
                )?;
            }
        }
        anyhow::Ok(())
    })();
    let _ = std::fs::remove_dir_all(&tmp);
    result
}

/// A run of `base` with `workers` workers on a free port in `tmp`.
fn config(
    base: &RunConfig,
    tmp: &std::path::Path,
    name: &str,
    workers: usize,
) -> Result<RunConfig> {
    let mut c = base.clone();
    c.run.name = name.to_string();
    c.run.dir = tmp.display().to_string();
    c.train.workers = workers;
    cluster::on_free_port(&mut c)?;
    c.validate().context("invalid config")?;
    Ok(c)
}

struct Cluster {
    server: cluster::Proc,
    workers: Vec<cluster::Proc>,
    dir: RunDir,
}

fn start(c: &RunConfig) -> Result<Cluster> {
    let dir = RunDir::of(c);
    dir.write_config(c)?;
    let exe = std::env::current_exe().context("cannot find the biped executable")?;
    let sup = Supervisor::new(exe, dir.clone());
    let server = sup.server("param-server", &[])?;
    let workers = sup.workers(c.train.workers)?;
    Ok(Cluster {
        server,
        workers,
        dir,
    })
}

impl Cluster {
    fn stop(mut self) {
        self.server.terminate();
        self.server.wait_or_kill(Duration::from_secs(10));
        for w in &mut self.workers {
            w.terminate();
            w.wait_or_kill(Duration::from_secs(5));
        }
    }
}

/// CPU seconds (user + system) of process `pid` (0 where /proc is absent).
fn cpu_of(pid: u32) -> f64 {
    crate::bench::cpu_seconds_in(std::path::Path::new(&format!("/proc/{pid}/stat")))
}

/// The progress messages of `seconds` of training after a warm-up of 3 s
/// from the first one with steps, the seconds they took, and `cpu()` (the
/// server's and the workers' CPU seconds) when the measurement began.
async fn measured(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    run: &str,
    logs: &std::path::Path,
    seconds: f64,
    cpu: &dyn Fn() -> (f64, f64),
) -> Result<(Vec<Progress>, f64, (f64, f64))> {
    // warm-up: 3 s from the first progress with steps
    let t_start = Instant::now();
    let mut warm_from = None;
    let mut samples: Vec<Progress> = Vec::new();
    let mut cpu0 = None;
    let mut t_measure = None;
    loop {
        anyhow::ensure!(
            t_start.elapsed() < Duration::from_secs(120),
            "no training progress within 120 s: see the logs in {}",
            logs.display()
        );
        let s = tokio::time::timeout(Duration::from_secs(10), sub.recv_async())
            .await
            .context("no progress message for 10 s")?
            .zerr()?;
        let Ok((_, p)) = proto::decode_json::<Progress>(&s.payload().to_bytes(), run) else {
            continue;
        };
        if warm_from.is_none() && p.steps_per_s > 0.0 {
            warm_from = Some(Instant::now());
        }
        let Some(w0) = warm_from else { continue };
        if w0.elapsed() < Duration::from_secs(3) {
            continue;
        }
        if cpu0.is_none() {
            cpu0 = Some(cpu());
            t_measure = Some(Instant::now());
        }
        samples.push(p);
        if t_measure.is_some_and(|t| t.elapsed().as_secs_f64() >= seconds) {
            break;
        }
    }
    let dt = t_measure.map_or(1.0, |t| t.elapsed().as_secs_f64());
    Ok((samples, dt, cpu0.unwrap_or((0.0, 0.0))))
}

fn throughput(
    base: &RunConfig,
    tmp: &std::path::Path,
    workers: usize,
    seconds: f64,
) -> Result<Throughput> {
    let mut c = config(base, tmp, &format!("bench-train-{workers}"), workers)?;
    c.train.stop_when_solved = false;
    c.train.episodes = u64::MAX / 4;
    c.train.progress_hz = 4.0;
    let cl = start(&c)?;
    let rt = process::runtime()?;
    let pids: Vec<u32> = cl.workers.iter().map(|w| w.pid()).collect();
    let server_pid = cl.server.pid();
    let r = rt.block_on(async {
        let watcher = net::NetConfig {
            shared_memory: false,
            ..c.net.clone()
        };
        let session = net::open(&watcher, net::Role::Connect, &c.net.connect).await?;
        let sub = session
            .declare_subscriber(keys::progress(&c.run.name))
            .await
            .zerr()?;
        let cpu = || {
            (
                cpu_of(server_pid),
                pids.iter().map(|&p| cpu_of(p)).sum::<f64>(),
            )
        };
        let (samples, dt, (s0, w0)) =
            measured(&sub, &c.run.name, &cl.dir.logs(), seconds, &cpu).await?;
        let (s1, w1) = cpu();
        let _ = session.close().await;
        let med =
            |f: &dyn Fn(&Progress) -> f64| median(samples.iter().map(f).collect()).unwrap_or(0.0);
        let first = samples.first().map_or(0, |p| p.rejected.total());
        let last = samples.last().map_or(0, |p| p.rejected.total());
        anyhow::Ok(Throughput {
            workers,
            walkers_per_worker: c.train.walkers_per_worker,
            steps_per_s: med(&|p| p.steps_per_s),
            updates_per_s: med(&|p| p.updates_per_s),
            staleness_mean: med(&|p| p.staleness_mean),
            staleness_max: samples.iter().map(|p| p.staleness_max).max().unwrap_or(0),
            server_cpu: (s1 - s0) / dt,
            workers_cpu: (w1 - w0) / dt,
            max_policy_lag: c.train.max_policy_lag,
            dropped: last.saturating_sub(first),
        })
    });
    cl.stop();
    r
}

fn solve(base: &RunConfig, tmp: &std::path::Path, workers: usize, seed: u64) -> Result<Solve> {
    let mut c = config(base, tmp, &format!("bench-solve-{workers}-{seed}"), workers)?;
    c.run.seed = seed;
    c.train.stop_when_solved = true;
    let t0 = Instant::now();
    let mut cl = start(&c)?;
    let limit = Duration::from_secs(600);
    while cl.server.running() && t0.elapsed() < limit {
        std::thread::sleep(Duration::from_millis(20));
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let dir = cl.dir.clone();
    let log = cl.server.log.clone();
    cl.stop();
    let summary = dir
        .read_summary()
        .with_context(|| format!("the server left no summary: see {}", log.display()))?;
    Ok(Solve {
        workers,
        walkers_per_worker: c.train.walkers_per_worker,
        seed,
        solved_at: summary.solved_at,
        first_at_target: summary.first_at_target,
        wall_s,
    })
}
