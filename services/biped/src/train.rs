//! `biped train`: a param-server and N worker processes on this host (the
//! local-cluster supervisor), with live progress; or `--in-process`, the
//! same learning in one process.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use cluster::Supervisor;
use run_config::RunConfig;
use runs::RunDir;

use crate::watch::{self, View};

/// Arguments of `biped train`.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// The run's TOML config (default: configs/default.toml when it exists,
    /// else the built-in defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Worker processes (overrides train.workers).
    #[arg(long, value_parser = crate::args::count)]
    pub workers: Option<u64>,
    /// Bipeds each worker process simulates (overrides
    /// train.walkers_per_worker, 1..=64): more env steps/s per core, at the
    /// cost of staler gradients and more episodes to a walking model.
    #[arg(long, value_parser = crate::args::count)]
    pub walkers: Option<u64>,
    /// Run id (overrides run.name).
    #[arg(long)]
    pub run: Option<String>,
    /// Endpoint the server listens on (overrides net.listen and net.connect).
    #[arg(long)]
    pub listen: Option<String>,
    /// With --listen beyond loopback: listen without authentication (sets
    /// net.insecure).
    #[arg(long)]
    pub insecure: bool,
    /// Learn in this process (threads and channels), no zenoh.
    #[arg(long)]
    pub in_process: bool,
    /// Print progress as JSON lines instead of a bar.
    #[arg(long)]
    pub json: bool,
}

impl TrainArgs {
    /// The configuration these arguments select.
    pub fn config(&self) -> Result<RunConfig> {
        let mut cfg = runs::select_config(self.config.as_deref(), None)?.0;
        run_config::Overrides {
            workers: self.workers.map(|w| w as usize),
            walkers: self.walkers.map(|w| w as usize),
            run: self.run.clone(),
            listen: self.listen.clone(),
            listen_is_connect: true,
            insecure: self.insecure,
            ..Default::default()
        }
        .apply(&mut cfg)
        .context("invalid options")?;
        Ok(cfg)
    }
}

/// `3 worker processes on tcp/…, each simulating one biped` (or `…, each
/// simulating 8 bipeds`).
pub fn what_runs(workers: usize, walkers: usize, at: &str) -> String {
    let bipeds = if walkers == 1 {
        "one biped".to_string()
    } else {
        format!("{walkers} bipeds")
    };
    if workers == 1 {
        format!("1 worker process on {at}, simulating {bipeds}")
    } else {
        format!("{workers} worker processes on {at}, each simulating {bipeds}")
    }
}

/// Runs the training and prints a summary.
pub fn run(args: TrainArgs) -> Result<()> {
    let cfg = args.config()?;
    let view = if args.json { View::Json } else { View::Bar };
    let dir = RunDir::of(&cfg);
    if args.in_process {
        // held for the whole run: it writes the run's files itself
        let _lock = dir.lock()?;
        return in_process(&cfg, &dir);
    }
    // nothing of a running run is touched: the lock is free (its
    // param-server takes it next) or this refuses before writing anything
    drop(dir.lock()?);
    // the run directory's config.toml is the children's only config
    dir.write_config(&cfg)?;
    let exe = std::env::current_exe().context("cannot find the biped executable")?;
    let sup = Supervisor::new(exe, dir.clone());
    let t0 = Instant::now();
    let mut server = sup.server("param-server", &[])?;
    let mut workers = sup.workers(cfg.train.workers)?;
    eprintln!(
        "run `{}`: param-server and {} (logs in {})",
        cfg.run.name,
        what_runs(
            cfg.train.workers,
            cfg.train.walkers_per_worker,
            &cfg.net.listen
        ),
        sup.logs().display()
    );
    // what goes through shared memory, said here once when the memlock
    // limit cut it (the processes' logs say it too)
    if let Some(why) = net::shm::Plan::for_run(&cfg).shortfall() {
        eprintln!("{why}");
    }
    let interrupted = follow(&cfg, view, &mut server)?;
    if interrupted {
        eprintln!("interrupted: stopping the server (it writes a checkpoint) and the workers");
        server.terminate();
    }
    server.wait_or_kill(Duration::from_secs(10));
    for w in &mut workers {
        if interrupted {
            w.terminate();
            w.wait_or_kill(Duration::from_secs(5));
        } else {
            // told to stop by the server, in milliseconds; one that joined
            // after the stop never heard it and is stopped here
            w.stop_after(Duration::from_secs(1), Duration::from_secs(5));
        }
    }
    let summary = dir
        .read_summary()
        .with_context(|| format!("the server left no summary: see {}", server.log.display()))?;
    print_summary(&summary, &cfg, &dir, t0.elapsed().as_secs_f64())
}

/// Shows the run's progress until its server ends or the user
/// interrupts (returned: then the processes are to be stopped).
fn follow(cfg: &RunConfig, view: View, server: &mut cluster::Proc) -> Result<bool> {
    let rt = process::runtime()?;
    rt.block_on(async {
        // the view reads small JSON messages: it maps no shared memory
        let view_net = net::NetConfig {
            shared_memory: false,
            ..cfg.net.clone()
        };
        let session = net::open(&view_net, net::Role::Connect, &cfg.net.listen).await?;
        let (int_tx, int_rx) = tokio::sync::oneshot::channel::<()>();
        tokio::spawn(async move {
            process::shutdown_signal().await;
            let _ = int_tx.send(());
        });
        let server_gone = async {
            while server.running() {
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        };
        let mut interrupted = false;
        tokio::select! {
            r = watch::follow(&session, &cfg.run.name, view, None, server_gone) => { r?; }
            _ = int_rx => { interrupted = true; }
        }
        let _ = session.close().await;
        anyhow::Ok(interrupted)
    })
}

/// What the judge found: the episode a judged policy first walked
/// `steps`, or the best it walked.
fn judged(solved_at: Option<u64>, best: Option<u64>, steps: u64) -> String {
    match (solved_at, best) {
        (Some(e), _) => format!("a judged policy first walked {steps} steps at episode {e}"),
        (None, Some(b)) => format!("no judged policy walked {steps} steps (best {b})"),
        (None, None) => "nothing judged".to_string(),
    }
}

/// What the run ended with, where its files are, and the model's gait.
fn print_summary(
    summary: &runs::Summary,
    cfg: &RunConfig,
    dir: &RunDir,
    seconds: f64,
) -> Result<()> {
    println!(
        "{} after {:.1} s: {} episodes, {} updates; first reward ≥ {} at episode {}; {}",
        if summary.completed {
            "finished"
        } else {
            "stopped (resumable)"
        },
        seconds,
        summary.episodes,
        summary.version,
        cfg.agent.target_reward,
        summary
            .first_at_target
            .map(|e| e.to_string())
            .unwrap_or_else(|| "-".into()),
        judged(
            summary.solved_at,
            summary.model_judged_steps,
            cfg.train.judge_steps
        ),
    );
    if summary.rejected.total() > 0 {
        println!("dropped messages: {:?}", summary.rejected);
    }
    println!("run directory: {}", dir.path().display());
    if summary.completed {
        println!("model: {}", dir.model_path().display());
        print_gait(dir, cfg)?;
    }
    Ok(())
}

/// The model's gait with no disturbance: step time and speed over the
/// judged run's steps (as `biped eval` reports them).
fn print_gait(dir: &RunDir, cfg: &RunConfig) -> Result<()> {
    let opts = lab::eval::EvalOpts {
        steps: cfg.train.judge_steps,
        theta_dot0: cfg.train.judge_theta_dot0,
        disturbance: lab::eval::Disturbance::None,
        seed: 0,
        out: None,
    };
    let r = lab::eval::run(&dir.model_path(), &opts)?;
    println!(
        "gait ({} hip, {}): {} of {} steps, step time {:.3} s (min {:.3}, max {:.3}), {:.2} km/h{}",
        r.hip,
        r.variant,
        r.steps_walked,
        r.steps_asked,
        r.step_time_mean,
        r.step_time_min,
        r.step_time_max,
        r.speed_kmh,
        r.fell
            .map(|k| format!(", then a {k} fall"))
            .unwrap_or_default()
    );
    Ok(())
}

fn in_process(cfg: &RunConfig, dir: &RunDir) -> Result<()> {
    let bar = indicatif::ProgressBar::new(cfg.train.episodes);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30.cyan/blue} {pos}/{len} episodes  {elapsed} ETA {eta}  {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let t0 = Instant::now();
    let out = lab::learn::learn(cfg, dir, |line| {
        bar.set_position(line.episode);
        bar.set_message(format!("reward {:.0}", line.reward));
    })?;
    let out = out.summary;
    bar.finish();
    let judged = judged(out.solved_at, out.model_judged_steps, cfg.train.judge_steps);
    println!(
        "in-process run finished after {:.1} s: {} episodes, {} updates; first reward ≥ {} at episode {}; {judged}",
        t0.elapsed().as_secs_f64(),
        out.episodes,
        out.version,
        cfg.agent.target_reward,
        out.first_at_target
            .map(|e| e.to_string())
            .unwrap_or_else(|| "-".into()),
    );
    println!("model: {}", dir.model_path().display());
    print_gait(dir, cfg)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_header_says_what_runs() {
        assert_eq!(
            what_runs(3, 1, "tcp/h:1"),
            "3 worker processes on tcp/h:1, each simulating one biped"
        );
        assert_eq!(
            what_runs(1, 1, "tcp/h:1"),
            "1 worker process on tcp/h:1, simulating one biped"
        );
        assert_eq!(
            what_runs(2, 8, "tcp/h:1"),
            "2 worker processes on tcp/h:1, each simulating 8 bipeds"
        );
    }

    #[test]
    fn walkers_packs_bipeds_into_each_process_and_is_checked() {
        let args = |walkers| TrainArgs {
            config: None,
            workers: Some(2),
            walkers,
            run: None,
            listen: None,
            insecure: false,
            in_process: false,
            json: false,
        };
        let c = args(None).config().unwrap();
        assert_eq!((c.train.workers, c.train.walkers_per_worker), (2, 1));
        let c = args(Some(8)).config().unwrap();
        assert_eq!(c.train.walkers_per_worker, 8);
        let e = format!("{:#}", args(Some(65)).config().unwrap_err());
        assert!(e.contains("train.walkers_per_worker"), "{e}");
    }
}
