//! The live view of a run: `biped watch`, and the progress part of `biped train`.

use std::time::Duration;

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use proto::{keys, Progress};
use zenoh::Session;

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
        "v{} | reward mean {:.1} best {:.0} | {:.0} steps/s {:.0} upd/s | workers {} | staleness {:.1} (max {}) | N [{}] | judged {} | dropped {}",
        // dropped: at the server by reason, then at the workers
        p.version,
        p.mean_reward,
        p.best_reward,
        p.steps_per_s,
        p.updates_per_s,
        p.workers_alive,
        p.staleness_mean,
        p.staleness_max,
        periods.join(" "),
        p.judged_steps.map(|s| s.to_string()).unwrap_or_else(|| "-".into()),
        dropped(p)
    )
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
        .map_err(|e| anyhow::anyhow!("{e}"))?;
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
