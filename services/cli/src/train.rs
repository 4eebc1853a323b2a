//! `biped train`: a param-server and N worker processes on this host, with
//! live progress; or `--in-process`, the same learning in one process.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use agent::RunConfig;
use anyhow::{Context, Result};

use crate::watch::{self, View};

/// Options of `biped train`.
#[derive(Debug, Clone)]
pub struct TrainOpts {
    /// The resolved configuration.
    pub config: RunConfig,
    /// Learn in this process (threads and channels) instead.
    pub in_process: bool,
    /// Progress view.
    pub view: View,
}

fn run_dir(cfg: &RunConfig) -> PathBuf {
    PathBuf::from(&cfg.run.dir).join(&cfg.run.name)
}

pub(crate) fn spawn(exe: &Path, args: &[String], log: &Path) -> Result<Child> {
    let out = fs::File::create(log).with_context(|| format!("cannot create {}", log.display()))?;
    let err = out.try_clone()?;
    Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .with_context(|| format!("cannot start {}", exe.display()))
}

/// Starts `biped param-server` on `config` with run directory `dir`.
pub(crate) fn spawn_server(exe: &Path, config: &Path, dir: &Path, log: &Path) -> Result<Child> {
    spawn(
        exe,
        &[
            "param-server".into(),
            "--config".into(),
            config.display().to_string(),
            "--run-dir".into(),
            dir.display().to_string(),
        ],
        log,
    )
}

/// Starts `biped worker` on `config` as worker `id`.
pub(crate) fn spawn_worker(exe: &Path, config: &Path, id: &str, log: &Path) -> Result<Child> {
    spawn(
        exe,
        &[
            "worker".into(),
            "--config".into(),
            config.display().to_string(),
            "--id".into(),
            id.to_string(),
        ],
        log,
    )
}

pub(crate) fn terminate(child: &mut Child) {
    if let Ok(None) = child.try_wait() {
        let _ = Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .stderr(Stdio::null())
            .status();
    }
}

pub(crate) fn wait_or_kill(child: &mut Child, within: Duration) {
    let t0 = Instant::now();
    while t0.elapsed() < within {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    let _ = child.wait();
}

/// Runs the training and prints a summary.
pub fn run(opts: TrainOpts) -> Result<()> {
    let cfg = opts.config;
    let dir = run_dir(&cfg);
    if opts.in_process {
        // `learn` writes the run directory and its config
        return in_process(&cfg, &dir);
    }
    fs::create_dir_all(&dir)
        .with_context(|| format!("cannot create the run directory {}", dir.display()))?;
    let cfg_path = dir.join("config.toml");
    fs::write(&cfg_path, cfg.to_toml())
        .with_context(|| format!("cannot write {}", cfg_path.display()))?;
    let exe = std::env::current_exe().context("cannot find the biped executable")?;
    let logs = dir.join("logs");
    fs::create_dir_all(&logs)?;
    let t0 = Instant::now();
    let mut server = spawn_server(&exe, &cfg_path, &dir, &logs.join("param-server.log"))?;
    let mut workers = Vec::new();
    for i in 0..cfg.train.workers {
        let id = format!("w{i}");
        workers.push(spawn_worker(
            &exe,
            &cfg_path,
            &id,
            &logs.join(format!("{id}.log")),
        )?);
    }
    eprintln!(
        "run `{}`: param-server and {} workers on {} (logs in {})",
        cfg.run.name,
        cfg.train.workers,
        cfg.net.listen,
        logs.display()
    );
    let rt = net::runtime()?;
    let interrupted = rt.block_on(async {
        let session = net::open(&cfg.net, net::Role::Connect, &cfg.net.listen).await?;
        let (int_tx, int_rx) = tokio::sync::oneshot::channel::<()>();
        tokio::spawn(async move {
            param_server::cli::shutdown_signal().await;
            let _ = int_tx.send(());
        });
        let server_gone = async {
            loop {
                tokio::time::sleep(Duration::from_millis(200)).await;
                if !matches!(server.try_wait(), Ok(None)) {
                    break;
                }
            }
        };
        let mut interrupted = false;
        tokio::select! {
            r = watch::follow(&session, &cfg.run.name, opts.view, None, server_gone) => { r?; }
            _ = int_rx => { interrupted = true; }
        }
        let _ = session.close().await;
        anyhow::Ok(interrupted)
    })?;
    if interrupted {
        eprintln!("interrupted: stopping the server (it writes a checkpoint) and the workers");
        terminate(&mut server);
    }
    wait_or_kill(&mut server, Duration::from_secs(10));
    for w in &mut workers {
        if interrupted {
            terminate(w);
        }
        wait_or_kill(w, Duration::from_secs(5));
    }
    let summary_path = dir.join("summary.json");
    let summary: param_server::Summary =
        serde_json::from_str(&fs::read_to_string(&summary_path).with_context(|| {
            format!(
                "the server left no {}: see {}",
                summary_path.display(),
                logs.join("param-server.log").display()
            )
        })?)?;
    println!(
        "{} after {:.1} s: {} episodes, {} updates; first reward ≥ {} at episode {}; a judged policy walked {} steps at episode {}",
        if summary.completed { "finished" } else { "stopped (resumable)" },
        t0.elapsed().as_secs_f64(),
        summary.episodes,
        summary.version,
        cfg.agent.target_reward,
        summary.first_at_target.map(|e| e.to_string()).unwrap_or_else(|| "-".into()),
        cfg.train.judge_steps,
        summary.solved_at.map(|e| e.to_string()).unwrap_or_else(|| "-".into()),
    );
    if summary.rejected.total() > 0 {
        println!("dropped messages: {:?}", summary.rejected);
    }
    println!("run directory: {}", dir.display());
    if summary.completed {
        let model = dir.join("model.safetensors");
        println!("model: {}", model.display());
        print_gait(&model, &cfg)?;
    }
    Ok(())
}

/// The model's gait with no disturbance: step time and speed over the
/// judged run's steps (as `biped eval` reports them).
fn print_gait(model: &Path, cfg: &RunConfig) -> Result<()> {
    let opts = crate::eval::EvalOpts {
        steps: cfg.train.judge_steps,
        theta_dot0: cfg.train.judge_theta_dot0,
        disturbance: crate::eval::Disturbance::None,
        seed: 0,
        out: None,
    };
    let r = crate::eval::run(model, &opts)?;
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

/// One in-process training run into `dir`: writes `config.toml`,
/// `metrics.jsonl` (the same lines the param-server writes), the best judged
/// `model.safetensors` and `summary.json`. `tick` sees every episode.
pub fn learn(
    cfg: &RunConfig,
    dir: &Path,
    mut tick: impl FnMut(&agent::EpisodeRecord),
) -> Result<agent::TrainOutcome> {
    fs::create_dir_all(dir)
        .with_context(|| format!("cannot create the run directory {}", dir.display()))?;
    let cfg_path = dir.join("config.toml");
    fs::write(&cfg_path, cfg.to_toml())
        .with_context(|| format!("cannot write {}", cfg_path.display()))?;
    let run = agent::InProcess::of(cfg);
    let mut metrics = String::new();
    let out = agent::train_in_process(&cfg.agent, &cfg.walker, &run, |r| {
        tick(r);
        metrics.push_str(
            &serde_json::json!({
                "episode": r.episode, "worker": format!("w{}", r.worker), "reward": r.summary.reward,
                "steps": r.summary.steps, "end": r.summary.end, "mean_step_time": r.summary.mean_step_time,
                "version": r.version,
            })
            .to_string(),
        );
        metrics.push('\n');
    })?;
    let write = |name: &str, bytes: &[u8]| {
        let p = dir.join(name);
        fs::write(&p, bytes).with_context(|| format!("cannot write {}", p.display()))
    };
    let judged: String = out
        .judgements
        .iter()
        .map(|j| {
            serde_json::json!({"episode": j.episode, "version": j.version, "steps": j.steps_walked})
                .to_string()
                + "\n"
        })
        .collect();
    write("judged.jsonl", judged.as_bytes())?;
    write("metrics.jsonl", metrics.as_bytes())?;
    write(
        "model.safetensors",
        &agent::model::encode(&out.policy, &cfg.hash())?,
    )?;
    let best = out.judgements.iter().map(|j| j.steps_walked).max();
    let summary = serde_json::json!({
        "run": cfg.run.name,
        "in_process": true,
        "completed": true,
        "episodes": out.history.len(),
        "version": out.updates,
        "steps": out.steps,
        "first_at_target": out.first_at_target(cfg.agent.target_reward),
        "solved_at": out.solved_at,
        "best_judged_steps": best,
    });
    write(
        "summary.json",
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    Ok(out)
}

fn in_process(cfg: &RunConfig, dir: &Path) -> Result<()> {
    let bar = indicatif::ProgressBar::new(cfg.train.episodes);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30.cyan/blue} {pos}/{len} episodes  {elapsed} ETA {eta}  {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let t0 = Instant::now();
    let out = learn(cfg, dir, |r| {
        bar.set_position(r.episode);
        bar.set_message(format!("reward {:.0}", r.summary.reward));
    })?;
    bar.finish();
    let judged = match (
        out.solved_at,
        out.judgements.iter().map(|j| j.steps_walked).max(),
    ) {
        (Some(e), _) => format!(
            "a judged policy first walked {} steps at episode {e}",
            cfg.train.judge_steps
        ),
        (None, Some(b)) => format!(
            "no judged policy walked {} steps (best {b})",
            cfg.train.judge_steps
        ),
        (None, None) => "nothing judged".to_string(),
    };
    println!(
        "in-process run finished after {:.1} s: {} episodes, {} updates; first reward ≥ {} at episode {}; {judged}",
        t0.elapsed().as_secs_f64(),
        out.history.len(),
        out.updates,
        cfg.agent.target_reward,
        out.first_at_target(cfg.agent.target_reward)
            .map(|e| e.to_string())
            .unwrap_or_else(|| "-".into()),
    );
    let model = dir.join("model.safetensors");
    println!("model: {}", model.display());
    print_gait(&model, cfg)?;
    Ok(())
}
