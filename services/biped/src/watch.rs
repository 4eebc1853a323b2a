//! The watch client: `biped watch` (any host), and the progress part of
//! `biped train`.

use std::time::Duration;

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use net::ZResultExt;
use proto::{keys, Progress};
use zenoh::Session;

/// Arguments of `biped watch`.
#[derive(Debug, Clone, clap::Args)]
pub struct WatchArgs {
    /// Endpoint of the param-server.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    pub connect: String,
    /// Run id.
    #[arg(long, default_value = "default")]
    pub run: String,
    /// Print progress as JSON lines instead of a bar.
    #[arg(long)]
    pub json: bool,
    /// Give up after this many seconds without a progress message, in
    /// (0, 86400].
    #[arg(long, value_parser = harness::args::seconds)]
    pub idle_timeout: Option<f64>,
    /// A zenoh config file (JSON5) for TLS or authentication.
    #[arg(long)]
    pub zenoh_config: Option<String>,
}

/// Follows the run until it is done, the user interrupts, or it goes quiet.
pub fn run(a: WatchArgs) -> Result<()> {
    let cfg = net::NetConfig {
        connect: a.connect.clone(),
        zenoh_config: a.zenoh_config.clone(),
        // a watcher reads small JSON messages: it maps no shared memory
        shared_memory: false,
        ..net::NetConfig::default()
    };
    let rt = process::runtime()?;
    rt.block_on(async {
        let session = net::open(&cfg, net::Role::Connect, &a.connect).await?;
        let view = if a.json { View::Json } else { View::Bar };
        let idle = a.idle_timeout.map(Duration::from_secs_f64);
        if view == View::Json {
            eprintln!("waiting for progress of run `{}` at {}", a.run, a.connect);
        }
        let last = follow(&session, &a.run, view, idle, process::shutdown_signal()).await?;
        let _ = session.close().await;
        let run = &a.run;
        match last {
            Some(p) if p.done => eprintln!(
                "run `{run}` finished: {} episodes, version {}",
                p.episodes, p.version
            ),
            Some(p) => eprintln!(
                "left run `{run}` at {} episodes, version {}",
                p.episodes, p.version
            ),
            None => anyhow::bail!(
                "no progress from run `{run}` at {}: is it running?",
                a.connect
            ),
        }
        anyhow::Ok(())
    })
}

/// How to show progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// A progress bar with rates and ETA on stderr.
    Bar,
    /// One JSON object per progress message on stdout.
    Json,
}

fn line(p: &Progress) -> String {
    let periods: Vec<String> = p.periods.iter().map(|(w, n)| format!("{w}:{n}")).collect();
    format!(
        "v{} | reward mean {:.1} best {:.0} | {:.0} steps/s {:.0} upd/s | workers {}{} | staleness {:.1} (max {}) | update period {} | judged {} | dropped {}",
        // dropped: at the server by reason, then at the workers
        p.version,
        p.mean_reward,
        p.best_reward,
        p.steps_per_s,
        p.updates_per_s,
        p.workers_alive,
        bipeds_each(p.walkers_per_worker),
        p.staleness_mean,
        p.staleness_max,
        periods.join(" "),
        p.judged_steps.map(|s| s.to_string()).unwrap_or_else(|| "-".into()),
        dropped(p)
    ) + &shared_memory(p)
}

/// ` (1 biped each)`, ` (8 bipeds each)`: what each worker process
/// simulates; nothing from a server that does not say.
pub fn bipeds_each(walkers: u32) -> String {
    match walkers {
        0 => String::new(),
        1 => " (1 biped each)".into(),
        n => format!(" ({n} bipeds each)"),
    }
}

/// ` | shared memory: …` when the run fell back from shared memory (the
/// memlock limit cut the plan, zenoh failed to read some of it, a buffer
/// died) or workers' fetches of the weights failed; nothing otherwise.
fn shared_memory(p: &Progress) -> String {
    let mut parts = Vec::new();
    if p.shared_memory_cut {
        parts.push(format!(
            "shared memory: {} (memlock limit)",
            p.shared_memory
        ));
    }
    let applied: u64 = p.gradients.values().sum();
    if p.shm_gradients_planned && applied > 0 && p.shm_gradients * 100 < applied * 99 {
        // some worker sends over the link what the plan put in shared
        // memory (it moved there when the server could not read it)
        parts.push(format!(
            "gradients through shm {:.0} %",
            100.0 * p.shm_gradients as f64 / applied as f64
        ));
    }
    if p.shm_read_failures > 0 {
        parts.push(format!("{} unreadable shm messages", p.shm_read_failures));
    }
    if p.weights_dead > 0 {
        parts.push(format!("{} dead weights buffers re-sent", p.weights_dead));
    }
    if p.weights_fetch_failed > 0 {
        parts.push(format!("{} empty weights fetches", p.weights_fetch_failed));
    }
    parts.iter().map(|s| format!(" | {s}")).collect()
}

/// `3 (malformed 2, non_finite 1) + 1 at workers`, or `0`.
fn dropped(p: &Progress) -> String {
    let r = &p.rejected;
    let parts: Vec<String> = [
        ("malformed", r.malformed),
        ("foreign_run", r.foreign_run),
        ("wrong_version", r.wrong_version),
        ("wrong_length", r.wrong_length),
        ("non_finite", r.non_finite),
        ("stale", r.stale),
        ("oversized", r.oversized),
        ("shed", r.shed),
    ]
    .iter()
    .filter(|(_, n)| *n > 0)
    .map(|(k, n)| format!("{k} {n}"))
    .collect();
    let mut s = r.total().to_string();
    if !parts.is_empty() {
        s.push_str(&format!(" ({})", parts.join(", ")));
    }
    let at_workers: u64 = p.worker_dropped.values().sum();
    if at_workers > 0 {
        s.push_str(&format!(" + {at_workers} at workers"));
    }
    s
}

/// Follows `biped/<run>/progress` until a message says done, `stop` resolves,
/// or nothing arrives for `idle` (then `Ok(None)` if nothing came at all).
pub async fn follow(
    session: &Session,
    run: &str,
    view: View,
    idle: Option<Duration>,
    stop: impl std::future::Future<Output = ()>,
) -> Result<Option<Progress>> {
    let sub = session
        .declare_subscriber(keys::progress(run))
        .await
        .zerr()?;
    let bar = match view {
        View::Bar => {
            let b = ProgressBar::new(1);
            b.set_style(
                ProgressStyle::with_template(
                    "{bar:30.cyan/blue} {pos}/{len} episodes  {elapsed} ETA {eta}\n{msg}",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            b.set_message(format!(
                "waiting for progress on {} ...",
                keys::progress(run)
            ));
            b.enable_steady_tick(Duration::from_millis(200));
            Some(b)
        }
        View::Json => None,
    };
    let mut last: Option<Progress> = None;
    tokio::pin!(stop);
    loop {
        let next = async {
            match idle {
                Some(d) => tokio::time::timeout(d, sub.recv_async()).await.ok(),
                None => Some(sub.recv_async().await),
            }
        };
        let sample = tokio::select! {
            s = next => s,
            _ = &mut stop => break,
        };
        let Some(Ok(sample)) = sample else { break };
        let Ok((_, p)) = proto::decode_json::<Progress>(&sample.payload().to_bytes(), run) else {
            continue;
        };
        match (&bar, view) {
            (Some(b), _) => {
                b.set_length(p.total_episodes);
                b.set_position(p.episodes.min(p.total_episodes));
                b.set_message(line(&p));
            }
            (None, View::Json) => println!("{}", serde_json::to_string(&p)?),
            _ => {}
        }
        let done = p.done;
        last = Some(p);
        if done {
            break;
        }
    }
    if let Some(b) = bar {
        b.finish();
    }
    Ok(last)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_progress_line_names_what_it_shows() {
        let p = Progress {
            version: 812,
            mean_reward: 97.3,
            best_reward: 150.0,
            workers_alive: 2,
            periods: [("w0".to_string(), 10), ("w1".to_string(), 37)].into(),
            judged_steps: Some(5500),
            ..Progress::default()
        };
        let l = line(&p);
        assert!(l.starts_with("v812 | reward mean 97.3 best 150 |"), "{l}");
        assert!(l.contains("| workers 2 | staleness"), "{l}");
        assert!(l.contains("| update period w0:10 w1:37 |"), "{l}");
        for (walkers, says) in [
            (1, "| workers 2 (1 biped each) |"),
            (8, "| workers 2 (8 bipeds each) |"),
        ] {
            let l = line(&Progress {
                walkers_per_worker: walkers,
                ..p.clone()
            });
            assert!(l.contains(says), "no `{says}` in {l}");
        }
        assert!(l.contains("| judged 5500 | dropped 0"), "{l}");
        // nothing about shared memory while nothing fell back
        assert!(l.ends_with("dropped 0"), "{l}");
    }

    #[test]
    fn the_progress_line_says_what_fell_back_from_shared_memory() {
        let p = Progress {
            shared_memory: "weights (8 slots, f32); gradients over the link (bf16)".into(),
            shared_memory_cut: true,
            ..Progress::default()
        };
        assert!(
            line(&p).ends_with(
                "| shared memory: weights (8 slots, f32); gradients over the link (bf16) (memlock limit)"
            ),
            "{}",
            line(&p)
        );
        let p = Progress {
            shm_gradients_planned: true,
            shm_gradients: 50,
            gradients: [("w0".to_string(), 50), ("w1".to_string(), 50)].into(),
            shm_read_failures: 3,
            weights_dead: 2,
            weights_fetch_failed: 4,
            ..Progress::default()
        };
        let l = line(&p);
        for part in [
            "| gradients through shm 50 %",
            "| 3 unreadable shm messages",
            "| 2 dead weights buffers re-sent",
            "| 4 empty weights fetches",
        ] {
            assert!(l.contains(part), "no `{part}` in {l}");
        }
        // all gradients through shared memory, as planned: not said
        let p = Progress {
            shm_gradients_planned: true,
            shm_gradients: 100,
            gradients: [("w0".to_string(), 100)].into(),
            ..Progress::default()
        };
        assert!(line(&p).ends_with("dropped 0"), "{}", line(&p));
    }
}
