//! `biped soak`: a long run under churn, with its checks.
//!
//! A param-server and N workers on loopback; every `kill_every` seconds one
//! worker (in turn) is killed with SIGKILL and started again under the same
//! id; once, half-way, the param-server is killed with SIGKILL and started
//! again (it resumes from its newest checkpoint). At the end everything is
//! stopped with SIGTERM and checked: the episode numbers in `metrics.jsonl`
//! run 1..N with no gap or repeat and N is the server's count; every
//! checkpoint left decodes (magic, CRC); the param-server's resident memory
//! did not grow by more than `max_growth`: per server incarnation, the
//! median of its last minute against the median of its first minute after
//! warm-up (the peak is reported too: the bounded buffers in flight under a
//! flood swing it by a few MiB, which is not growth). Writes `soak.json` and
//! `soak.svg` (memory and episodes over time) into the run directory.

use std::fs;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use cluster::{Proc, Supervisor};
use runs::RunDir;
use serde::Serialize;

/// Arguments of `biped soak`.
#[derive(Debug, Clone, clap::Args)]
pub struct SoakArgs {
    /// The run's TOML config (its [net] gets a free loopback port).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run id (a fresh run directory is required).
    #[arg(long, default_value = "soak")]
    pub run: String,
    /// Minutes to run, in (0, 1440].
    #[arg(long, default_value_t = 10.0)]
    pub minutes: f64,
    /// Worker processes.
    #[arg(long, value_parser = crate::args::count, default_value_t = 4)]
    pub workers: u64,
    /// Seconds between worker kills, in [1, 3600].
    #[arg(long, default_value_t = 30.0)]
    pub kill_every: f64,
    /// Seconds after each server start excluded from the memory check.
    #[arg(long, default_value_t = 60.0)]
    pub warmup: f64,
    /// Largest allowed growth of the server's memory after warm-up.
    #[arg(long, default_value_t = 0.10)]
    pub max_growth: f64,
    /// Also run a client that floods the server with valid gradients as
    /// fast as the link takes them (`biped::flood`).
    #[arg(long)]
    pub flood: bool,
}

impl SoakArgs {
    /// The options these arguments give, checked.
    pub fn opts(&self) -> Result<SoakOpts> {
        let secs = |name: &str, v: f64, lo: f64, hi: f64| -> Result<Duration> {
            if !(v.is_finite() && v >= lo && v <= hi) {
                bail!("--{name} must be in [{lo}, {hi}], got {v}");
            }
            Ok(Duration::from_secs_f64(v))
        };
        if self.minutes <= 0.0 {
            bail!("--minutes must be above 0, got {}", self.minutes);
        }
        let duration = secs("minutes", self.minutes * 60.0, 1.0, 86_400.0)?;
        let kill_every = secs("kill-every", self.kill_every, 1.0, 3600.0)?;
        let warmup = secs("warmup", self.warmup, 0.0, 86_400.0)?;
        if !(self.max_growth.is_finite() && self.max_growth >= 0.0) {
            bail!(
                "--max-growth must be a fraction >= 0, got {}",
                self.max_growth
            );
        }
        let mut cfg = runs::select_config(self.config.as_deref(), None)?.0;
        cfg.run.name = self.run.clone();
        cfg.validate()?;
        Ok(SoakOpts {
            config: cfg,
            duration,
            workers: self.workers as usize,
            kill_every,
            warmup,
            max_growth: self.max_growth,
            flood: self.flood,
        })
    }
}

/// Runs the soak and prints its report; fails when a check failed.
pub fn run(a: SoakArgs) -> Result<()> {
    let r = soak(&a.opts()?)?;
    println!("{}", serde_json::to_string_pretty(&r)?);
    if !r.passed {
        bail!("the soak failed a check (see above)");
    }
    Ok(())
}

/// Options of a soak.
#[derive(Debug, Clone)]
pub struct SoakOpts {
    /// The run's config (its `[net]` is replaced by a free loopback port).
    pub config: run_config::RunConfig,
    /// Length of the soak.
    pub duration: Duration,
    /// Worker processes.
    pub workers: usize,
    /// Seconds between worker kills.
    pub kill_every: Duration,
    /// Warm-up after each server start, excluded from the memory check.
    pub warmup: Duration,
    /// Largest allowed growth of the server's RSS after warm-up (0.10 = 10 %).
    pub max_growth: f64,
    /// Run the flooder beside the workers.
    pub flood: bool,
}

/// What a soak measured.
#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    /// Seconds run.
    pub seconds: f64,
    /// Worker kills (and restarts).
    pub worker_kills: u32,
    /// Server kills (and restarts).
    pub server_kills: u32,
    /// Episodes the server counted (summary).
    pub episodes: u64,
    /// Lines in metrics.jsonl.
    pub metrics_lines: u64,
    /// Whether the episode numbers run 1..N with no gap or repeat.
    pub episodes_contiguous: bool,
    /// Weights version at the end.
    pub version: u64,
    /// (version, episodes) the restarted server resumed from.
    pub resumed_from: Option<(u64, u64)>,
    /// Checkpoint files left, and how many of them decode.
    pub checkpoints: (usize, usize),
    /// Server RSS (KiB) per incarnation after warm-up: the median of its
    /// first minute, of its last minute, and the peak.
    pub rss_kib: Vec<(u64, u64, u64)>,
    /// Largest growth of the last minute's median over the first minute's,
    /// over the incarnations (fraction): what the check bounds.
    pub rss_growth: f64,
    /// Largest growth of the peak over the first minute's median.
    pub rss_peak_growth: f64,
    /// Dropped messages at the server.
    pub rejected: u64,
    /// With `--flood`: gradients the flooder sent, per second.
    pub flood_sent_per_s: Option<f64>,
    /// With `--flood`: of the gradients the last server incarnation applied,
    /// the real workers' share (the flooder has the rest).
    pub workers_share: Option<f64>,
    /// Whether every check passed.
    pub passed: bool,
}

/// Resident memory of process `pid` in KiB (Linux `/proc`), if readable.
pub fn rss_kib(pid: u32) -> Option<u64> {
    let s = fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// Lines in `metrics.jsonl`, and whether their episode numbers run 1..N.
fn metrics_lines(dir: &RunDir) -> Result<(u64, bool)> {
    let lines = dir.read_metrics()?;
    let contiguous = lines
        .iter()
        .enumerate()
        .all(|(i, m)| m.episode == i as u64 + 1);
    Ok((lines.len() as u64, contiguous))
}

struct Server {
    proc: Proc,
    started: Instant,
    // (seconds since start, RSS KiB) after warm-up
    after: Vec<(f64, u64)>,
}

fn median(mut v: Vec<u64>) -> u64 {
    v.sort_unstable();
    v.get(v.len() / 2).copied().unwrap_or(0)
}

impl Server {
    /// (first minute's median, last minute's median, peak) after warm-up.
    fn rss(&self) -> Option<(u64, u64, u64)> {
        let (t0, t1) = (self.after.first()?.0, self.after.last()?.0);
        let within = |lo: f64, hi: f64| {
            median(
                self.after
                    .iter()
                    .filter(|(t, _)| *t >= lo && *t <= hi)
                    .map(|(_, r)| *r)
                    .collect(),
            )
        };
        let peak = self.after.iter().map(|(_, r)| *r).max()?;
        Some((within(t0, t0 + 60.0), within(t1 - 60.0, t1), peak))
    }
}

/// The processes of a soak and what is done to them: the server (killed
/// once, halfway) and the workers (one killed every `kill_every`, in
/// turn), sampled every half second.
struct Churn<'a> {
    sup: &'a Supervisor,
    server: Server,
    workers: Vec<Proc>,
    kills: u32,
    server_kills: u32,
    next_kill: Duration,
    /// Each server incarnation's (first minute, last minute, peak) RSS.
    rss_done: Vec<(u64, u64, u64)>,
    /// (t, rss MiB, episodes)
    samples: Vec<(f64, f64, f64)>,
}

impl<'a> Churn<'a> {
    /// The server; the workers come with [`Self::start_workers`].
    fn start(sup: &'a Supervisor, o: &SoakOpts) -> Result<Self> {
        Ok(Self {
            sup,
            server: Self::server(sup, 0)?,
            workers: Vec::new(),
            kills: 0,
            server_kills: 0,
            next_kill: o.kill_every,
            rss_done: Vec::new(),
            samples: Vec::new(),
        })
    }

    fn start_workers(&mut self, o: &SoakOpts) -> Result<()> {
        self.workers = (0..o.workers)
            .map(|i| self.worker(i, 0))
            .collect::<Result<_>>()?;
        Ok(())
    }

    fn server(sup: &Supervisor, n: u32) -> Result<Server> {
        Ok(Server {
            proc: sup.server(&format!("param-server-{n}"), &[])?,
            started: Instant::now(),
            after: Vec::new(),
        })
    }

    fn worker(&self, i: usize, n: u32) -> Result<Proc> {
        self.sup.worker(&format!("w{i}"), &format!("w{i}-{n}"), &[])
    }

    /// One sample at `now` into the run, and the kills that are due;
    /// returns the episodes counted and the server's RSS.
    fn tick(&mut self, o: &SoakOpts, run: &RunDir, now: Duration) -> Result<(u64, Option<u64>)> {
        let episodes = run.count_metrics();
        let rss = rss_kib(self.server.proc.pid());
        if let Some(r) = rss {
            let up = self.server.started.elapsed();
            if up >= o.warmup {
                self.server.after.push((up.as_secs_f64(), r));
            }
            self.samples
                .push((now.as_secs_f64(), r as f64 / 1024.0, episodes as f64));
        }
        if self.server_kills == 0 && now >= o.duration / 2 {
            self.server.proc.kill();
            self.rss_done.extend(self.server.rss());
            self.server_kills += 1;
            self.server = Self::server(self.sup, self.server_kills)?;
        }
        if now >= self.next_kill {
            let i = self.kills as usize % o.workers;
            self.workers[i].kill();
            self.kills += 1;
            self.workers[i] = self.worker(i, self.kills)?;
            self.next_kill += o.kill_every;
        }
        Ok((episodes, rss))
    }

    /// Stops the server (it writes its summary) and the workers.
    fn stop(&mut self) {
        self.server.proc.terminate();
        self.server.proc.wait_or_kill(Duration::from_secs(20));
        self.rss_done.extend(self.server.rss());
        for w in &mut self.workers {
            w.terminate();
            w.wait_or_kill(Duration::from_secs(10));
        }
    }
}

/// The checkpoint files, and those that decode.
fn checkpoints(run: &RunDir) -> (usize, usize) {
    let mut cks = (0usize, 0usize);
    for p in run.checkpoint_files() {
        cks.0 += 1;
        let ok = fs::read(&p)
            .ok()
            .is_some_and(|b| agent::checkpoint::Checkpoint::decode(&b).is_ok());
        if ok {
            cks.1 += 1;
        }
    }
    cks
}

/// The flooder, with `--flood`: its thread, told to stop by `stop`, and
/// the gradients it sent.
struct Flood {
    thread: Option<std::thread::JoinHandle<Result<crate::flood::FloodStats>>>,
    stop: Arc<AtomicBool>,
    sent: Arc<AtomicU64>,
}

impl Flood {
    fn start(o: &SoakOpts, cfg: &run_config::RunConfig) -> Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let sent = Arc::new(AtomicU64::new(0));
        let thread = if o.flood {
            let n = agent::Policy::new(&cfg.agent, &cfg.walker, 0)?.net.len();
            Some(crate::flood::spawn(
                &cfg.net,
                &cfg.run.name,
                n,
                stop.clone(),
                sent.clone(),
            )?)
        } else {
            None
        };
        Ok(Self { thread, stop, sent })
    }

    fn finish(self) -> Result<Option<crate::flood::FloodStats>> {
        self.stop.store(true, Ordering::SeqCst);
        self.thread
            .map(|h| {
                h.join()
                    .map_err(|_| anyhow::anyhow!("the flooder panicked"))?
            })
            .transpose()
    }
}

/// Runs the soak; returns its report.
pub fn soak(o: &SoakOpts) -> Result<SoakReport> {
    let mut cfg = o.config.clone();
    cluster::on_free_port(&mut cfg)?;
    cfg.train.stop_when_solved = false;
    cfg.train.episodes = u64::MAX / 4;
    let run = RunDir::of(&cfg);
    if run.path().exists() {
        bail!(
            "{} exists: a soak starts from nothing (remove it or pass --run NAME)",
            run.path().display()
        );
    }
    run.write_config(&cfg)?;
    let exe = std::env::current_exe().context("cannot find the biped executable")?;
    let sup = Supervisor::new(exe, run.clone());
    let mut churn = Churn::start(&sup, o)?;
    let flood = Flood::start(o, &cfg)?;
    churn.start_workers(o)?;
    let bar = indicatif::ProgressBar::new(o.duration.as_secs());
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30.cyan/blue} {pos}/{len} s  ETA {eta}  {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let t0 = Instant::now();
    while t0.elapsed() < o.duration {
        std::thread::sleep(Duration::from_millis(500));
        let now = t0.elapsed();
        let (episodes, rss) = churn.tick(o, &run, now)?;
        bar.set_position(now.as_secs());
        bar.set_message(format!(
            "{episodes} episodes, {} worker kills, {} server kill, server RSS {:.0} MiB",
            churn.kills,
            churn.server_kills,
            rss.unwrap_or(0) as f64 / 1024.0
        ));
    }
    bar.finish_and_clear();
    let sent = flood.sent.clone();
    let flood = flood.finish()?;
    churn.stop();
    let seconds = t0.elapsed().as_secs_f64();
    let flood_sent_per_s = flood
        .as_ref()
        .map(|_| sent.load(Ordering::SeqCst) as f64 / seconds);
    let report = report(o, &run, &churn, seconds, flood.as_ref(), flood_sent_per_s)?;
    let dir = run.path();
    fs::write(
        dir.join("soak.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    draw(&dir.join("soak.svg"), &churn.samples)?;
    Ok(report)
}

/// The soak's report from the run's files and what the churn saw.
fn report(
    o: &SoakOpts,
    run: &RunDir,
    churn: &Churn<'_>,
    seconds: f64,
    flood: Option<&crate::flood::FloodStats>,
    flood_sent_per_s: Option<f64>,
) -> Result<SoakReport> {
    let summary = run.read_summary().context("the server left no summary")?;
    let (lines, contiguous) = metrics_lines(run)?;
    let cks = checkpoints(run);
    let rss_done = churn.rss_done.clone();
    let grown = |to: fn(&(u64, u64, u64)) -> u64| {
        rss_done
            .iter()
            .map(|r| (to(r) as f64 - r.0 as f64) / r.0.max(1) as f64)
            .fold(0.0, f64::max)
    };
    let growth = grown(|r| r.1);
    let peak_growth = grown(|r| r.2);
    let passed = contiguous
        && lines == summary.episodes
        && cks.0 > 0
        && cks.0 == cks.1
        && rss_done.len() == 2
        && growth <= o.max_growth
        && churn.server_kills == 1
        && summary.resumed_from.is_some();
    Ok(SoakReport {
        seconds,
        worker_kills: churn.kills,
        server_kills: churn.server_kills,
        episodes: summary.episodes,
        metrics_lines: lines,
        episodes_contiguous: contiguous,
        version: summary.version,
        resumed_from: summary.resumed_from,
        checkpoints: cks,
        rss_kib: rss_done,
        rss_growth: growth,
        rss_peak_growth: peak_growth,
        rejected: summary.rejected.total(),
        flood_sent_per_s,
        workers_share: flood.and_then(|f| f.last_progress.as_ref()).map(|p| {
            let all: u64 = p.gradients.values().sum();
            let flooder = p
                .gradients
                .get(crate::flood::FLOOD_ID)
                .copied()
                .unwrap_or(0);
            (all - flooder) as f64 / all.max(1) as f64
        }),
        passed,
    })
}

/// The server's RSS and the episodes over time, as an SVG at `path`.
fn draw(path: &std::path::Path, samples: &[(f64, f64, f64)]) -> Result<()> {
    let rss: Vec<(f64, f64)> = samples.iter().map(|s| (s.0, s.1)).collect();
    let eps: Vec<(f64, f64)> = samples.iter().map(|s| (s.0, s.2 / 1000.0)).collect();
    lab::plot::lines(
        path,
        "soak: param-server RSS (MiB) and episodes (thousands) over time",
        "seconds",
        "MiB / thousand episodes",
        &[("server RSS [MiB]", &rss), ("episodes [k]", &eps)],
    )
}
