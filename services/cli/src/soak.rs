//! `biped soak`: a long run under churn, with its checks.
//!
//! A param-server and N workers on loopback; every `kill_every` seconds one
//! worker (in turn) is killed with SIGKILL and started again under the same
//! id; once, half-way, the param-server is killed with SIGKILL and started
//! again (it resumes from its newest checkpoint). At the end everything is
//! stopped with SIGTERM and checked: the episode numbers in `metrics.jsonl`
//! run 1..N with no gap or repeat and N is the server's count; every
//! checkpoint left decodes (magic, CRC); the param-server's resident memory
//! after warm-up grew by at most `max_growth`. Writes `soak.json` and
//! `soak.svg` (memory and episodes over time) into the run directory.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use serde::Serialize;

use crate::train::{spawn_server, spawn_worker, terminate, wait_or_kill};

/// Options of `biped soak`.
#[derive(Debug, Clone)]
pub struct SoakOpts {
    /// The run's config (its `[net]` is replaced by a free loopback port).
    pub config: agent::RunConfig,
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
    /// Server RSS (KiB) at the end of warm-up and the largest after it,
    /// per server incarnation.
    pub rss_kib: Vec<(u64, u64)>,
    /// Largest growth after warm-up over the incarnations (fraction).
    pub rss_growth: f64,
    /// Dropped messages at the server.
    pub rejected: u64,
    /// Whether every check passed.
    pub passed: bool,
}

fn rss_kib(pid: u32) -> Option<u64> {
    let s = fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

fn metrics_lines(path: &Path) -> (u64, bool) {
    let text = fs::read_to_string(path).unwrap_or_default();
    let mut n = 0u64;
    let mut ok = true;
    for line in text.lines() {
        n += 1;
        let e = serde_json::from_str::<serde_json::Value>(line)
            .ok()
            .and_then(|v| v["episode"].as_u64());
        if e != Some(n) {
            ok = false;
        }
    }
    (n, ok)
}

struct Server {
    child: Child,
    started: Instant,
    warm_rss: Option<u64>,
    max_rss: u64,
}

/// Runs the soak; returns its report (and fails if a check failed).
pub fn run(o: &SoakOpts) -> Result<SoakReport> {
    let mut cfg = o.config.clone();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .context("no free port")?;
    cfg.net.listen = format!("tcp/127.0.0.1:{port}");
    cfg.net.connect = cfg.net.listen.clone();
    cfg.train.stop_when_solved = false;
    cfg.train.episodes = u64::MAX / 4;
    let dir = PathBuf::from(&cfg.run.dir).join(&cfg.run.name);
    if dir.exists() {
        bail!(
            "{} exists: a soak starts from nothing (remove it or pass --run NAME)",
            dir.display()
        );
    }
    let logs = dir.join("logs");
    fs::create_dir_all(&logs).with_context(|| format!("cannot create {}", logs.display()))?;
    let cfg_path = dir.join("config.toml");
    fs::write(&cfg_path, cfg.to_toml())?;
    let exe = std::env::current_exe().context("cannot find the biped executable")?;
    let start_server = |n: u32| -> Result<Server> {
        let log = logs.join(format!("param-server-{n}.log"));
        Ok(Server {
            child: spawn_server(&exe, &cfg_path, &dir, &log)?,
            started: Instant::now(),
            warm_rss: None,
            max_rss: 0,
        })
    };
    let start_worker = |i: usize, n: u32| -> Result<Child> {
        spawn_worker(
            &exe,
            &cfg_path,
            &format!("w{i}"),
            &logs.join(format!("w{i}-{n}.log")),
        )
    };
    let mut server = start_server(0)?;
    let mut workers: Vec<Child> = (0..o.workers)
        .map(|i| start_worker(i, 0))
        .collect::<Result<_>>()?;
    let bar = indicatif::ProgressBar::new(o.duration.as_secs());
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30.cyan/blue} {pos}/{len} s  ETA {eta}  {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let t0 = Instant::now();
    let (mut kills, mut server_kills, mut next_kill) = (0u32, 0u32, o.kill_every);
    let mut rss_done: Vec<(u64, u64)> = Vec::new();
    let mut samples: Vec<(f64, f64, f64)> = Vec::new(); // (t, rss MiB, episodes)
    let metrics = dir.join("metrics.jsonl");
    while t0.elapsed() < o.duration {
        std::thread::sleep(Duration::from_millis(500));
        let now = t0.elapsed();
        let episodes = metrics_lines(&metrics).0;
        let rss = rss_kib(server.child.id());
        if let Some(r) = rss {
            if server.started.elapsed() >= o.warmup {
                let w = *server.warm_rss.get_or_insert(r);
                server.max_rss = server.max_rss.max(r).max(w);
            }
            samples.push((now.as_secs_f64(), r as f64 / 1024.0, episodes as f64));
        }
        if server_kills == 0 && now >= o.duration / 2 {
            server.child.kill().ok();
            server.child.wait().ok();
            if let Some(w) = server.warm_rss {
                rss_done.push((w, server.max_rss));
            }
            server_kills += 1;
            server = start_server(server_kills)?;
        }
        if now >= next_kill {
            let i = kills as usize % o.workers;
            workers[i].kill().ok();
            workers[i].wait().ok();
            kills += 1;
            workers[i] = start_worker(i, kills)?;
            next_kill += o.kill_every;
        }
        bar.set_position(now.as_secs());
        bar.set_message(format!(
            "{episodes} episodes, {kills} worker kills, {server_kills} server kill, server RSS {:.0} MiB",
            rss.unwrap_or(0) as f64 / 1024.0
        ));
    }
    bar.finish_and_clear();
    terminate(&mut server.child);
    wait_or_kill(&mut server.child, Duration::from_secs(20));
    if let Some(w) = server.warm_rss {
        rss_done.push((w, server.max_rss));
    }
    for w in &mut workers {
        terminate(w);
        wait_or_kill(w, Duration::from_secs(10));
    }
    let summary_path = dir.join("summary.json");
    let summary: param_server::Summary = serde_json::from_str(
        &fs::read_to_string(&summary_path)
            .with_context(|| format!("the server left no {}", summary_path.display()))?,
    )?;
    let (lines, contiguous) = metrics_lines(&metrics);
    let ck_dir = dir.join("checkpoints");
    let mut cks = (0usize, 0usize);
    for e in fs::read_dir(&ck_dir)
        .with_context(|| format!("cannot list {}", ck_dir.display()))?
        .flatten()
    {
        if e.path().extension().is_some_and(|x| x == "bin") {
            cks.0 += 1;
            let ok = fs::read(e.path())
                .ok()
                .is_some_and(|b| agent::checkpoint::Checkpoint::decode(&b).is_ok());
            if ok {
                cks.1 += 1;
            }
        }
    }
    let growth = rss_done
        .iter()
        .map(|(w, m)| (*m as f64 - *w as f64) / (*w).max(1) as f64)
        .fold(0.0, f64::max);
    let passed = contiguous
        && lines == summary.episodes
        && cks.0 > 0
        && cks.0 == cks.1
        && growth <= o.max_growth
        && server_kills == 1
        && summary.resumed_from.is_some();
    let report = SoakReport {
        seconds: t0.elapsed().as_secs_f64(),
        worker_kills: kills,
        server_kills,
        episodes: summary.episodes,
        metrics_lines: lines,
        episodes_contiguous: contiguous,
        version: summary.version,
        resumed_from: summary.resumed_from,
        checkpoints: cks,
        rss_kib: rss_done,
        rss_growth: growth,
        rejected: summary.rejected.total(),
        passed,
    };
    fs::write(
        dir.join("soak.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    let rss: Vec<(f64, f64)> = samples.iter().map(|s| (s.0, s.1)).collect();
    let eps: Vec<(f64, f64)> = samples.iter().map(|s| (s.0, s.2 / 1000.0)).collect();
    crate::plot::lines(
        &dir.join("soak.svg"),
        "soak: param-server RSS (MiB) and episodes (thousands) over time",
        "seconds",
        "MiB / thousand episodes",
        &[("server RSS [MiB]", &rss), ("episodes [k]", &eps)],
    )?;
    Ok(report)
}
