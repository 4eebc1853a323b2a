//! Process plumbing shared by the two services and `biped`, as mini-redis
//! keeps its `shutdown.rs`: logging set-up, candle's thread count, the tokio
//! runtime, SIGINT/SIGTERM, the shutdown watch, and how a `main` reports an
//! error. Nothing here knows of zenoh or of the run.

use std::process::ExitCode;

use anyhow::{Context, Result};
use tokio::sync::watch;

/// Logging on stderr from `RUST_LOG`; without it, `info` for this project
/// and `error` for zenoh (whose warnings while a peer is away are noise to
/// a user). Colours only on a terminal (not in log files or `docker logs`).
/// Whatever the filter, zenoh's failures to read a shared-memory buffer
/// (which it logs at debug and drops the message) are counted
/// ([`shm_failures`]) for the services to report at warn.
pub fn init_tracing() {
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    use tracing_subscriber::Layer;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(DEFAULT_LOG));
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let fmt = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(ansi)
        .with_filter(filter);
    let shm = ShmFailureLayer.with_filter(
        ZENOH_RX_TARGETS
            .iter()
            .fold(tracing_subscriber::filter::Targets::new(), |t, target| {
                t.with_target(*target, tracing::Level::DEBUG)
            }),
    );
    let _ = tracing_subscriber::registry()
        .with(fmt)
        .with(shm)
        .try_init();
}

/// The modules of zenoh's receive paths whose debug events say when a
/// shared-memory buffer could not be read (`Error receiving SHM buffer:
/// …`): only these, so that no other debug event of zenoh's is built on
/// the hot path.
const ZENOH_RX_TARGETS: [&str; 3] = [
    "zenoh_transport::unicast::universal::rx",
    "zenoh_transport::unicast::lowlatency::rx",
    "zenoh_transport::multicast::rx",
];

static SHM_FAILURES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
static SHM_LAST: std::sync::Mutex<String> = std::sync::Mutex::new(String::new());

/// zenoh's failures to read a shared-memory buffer in this process so
/// far, and the last one's text.
pub fn shm_failures() -> (u64, String) {
    let n = SHM_FAILURES.load(std::sync::atomic::Ordering::Relaxed);
    let last = SHM_LAST.lock().map(|s| s.clone()).unwrap_or_default();
    (n, last)
}

/// Counts zenoh's "Error receiving SHM buffer" events.
struct ShmFailureLayer;

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for ShmFailureLayer {
    fn on_event(
        &self,
        event: &tracing::Event<'_>,
        _ctx: tracing_subscriber::layer::Context<'_, S>,
    ) {
        let mut v = MessageText(String::new());
        event.record(&mut v);
        if v.0.contains("SHM buffer") {
            SHM_FAILURES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            if let Ok(mut last) = SHM_LAST.lock() {
                *last = v.0;
            }
        }
    }
}

struct MessageText(String);

impl tracing::field::Visit for MessageText {
    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }
}

/// Says at warn, at a bounded rate, that zenoh failed to read shared
/// memory in this process: the first failure at once, then at most once
/// every [`ShmFailureLog::EVERY`] with the count since.
#[derive(Debug, Default)]
pub struct ShmFailureLog {
    said: u64,
    at: Option<std::time::Instant>,
}

impl ShmFailureLog {
    /// The shortest time between two warnings.
    pub const EVERY: std::time::Duration = std::time::Duration::from_secs(10);

    /// Warns when there are new failures and the last warning is old
    /// enough; returns the count so far.
    pub fn poll(&mut self) -> u64 {
        // the count alone on every call (a worker polls each turn of its
        // loop); the last failure's text only when there is news to say
        let mut n = SHM_FAILURES.load(std::sync::atomic::Ordering::Relaxed);
        if n > self.said && self.at.is_none_or(|t| t.elapsed() >= Self::EVERY) {
            let last;
            (n, last) = shm_failures();
            tracing::warn!(
                "zenoh could not read {} shared-memory message(s) addressed to this process ({n} in all) and dropped them; the last: {last}. If it names OS error 12, the memlock limit is too small (`ulimit -l`; or net.shared_memory = false)",
                n - self.said
            );
            self.said = n;
            self.at = Some(std::time::Instant::now());
        }
        n
    }
}

/// The log filter when `RUST_LOG` is unset.
pub const DEFAULT_LOG: &str = "info,zenoh=error";

/// Keeps candle (rayon) on one thread per process (ARCHITECTURE.md,
/// "Invariants") unless `RAYON_NUM_THREADS` says otherwise. Call it first in
/// `main`, before any thread starts.
pub fn one_compute_thread() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // called from `main` before any other thread exists
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
}

/// The multi-threaded tokio runtime every process runs zenoh on (zenoh
/// needs one; two threads, as the machine has two cores).
pub fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")
}

/// Resolves at SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        let mut term = match signal(SignalKind::terminate()) {
            Ok(s) => s,
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
                return;
            }
        };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// A shutdown watch that turns true at SIGINT or SIGTERM (spawned on the
/// current runtime): what a service's `run` takes as `shutdown`.
pub fn shutdown_on_signal() -> watch::Receiver<bool> {
    let (tx, rx) = watch::channel(false);
    tokio::spawn(async move {
        shutdown_signal().await;
        let _ = tx.send(true);
    });
    rx
}

/// Resolves once the watch value is true (or its sender is gone).
pub async fn wait_true(rx: &mut watch::Receiver<bool>) {
    while !*rx.borrow() {
        if rx.changed().await.is_err() {
            return;
        }
    }
}

/// Runs `work` on a thread of its own named `name` (not a tokio or zenoh
/// thread: a service's compute loop) until it returns, or until
/// `shutdown` turns true: then `stop` is set, for `work` to see at its next
/// turn, and its result is still waited for. The thread is joined before
/// this returns.
pub async fn compute_thread<T: Send + 'static>(
    name: &str,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    shutdown: &mut watch::Receiver<bool>,
    work: impl FnOnce() -> Result<T> + Send + 'static,
) -> Result<T> {
    let (done_tx, mut done_rx) = tokio::sync::oneshot::channel();
    let thread = std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            let _ = done_tx.send(work());
        })
        .with_context(|| format!("cannot start the {name} thread"))?;
    let result = tokio::select! {
        r = &mut done_rx => r,
        _ = wait_true(shutdown) => {
            stop.store(true, std::sync::atomic::Ordering::SeqCst);
            (&mut done_rx).await
        }
    };
    let _ = tokio::task::spawn_blocking(move || thread.join()).await;
    result.map_err(|_| anyhow::anyhow!("the {name} thread died"))?
}

/// `error: …` and its causes, one per line: what a user sees of an error.
pub fn describe(e: &anyhow::Error) -> String {
    let mut s = format!("error: {e}");
    for cause in e.chain().skip(1) {
        s.push_str(&format!("\n  caused by: {cause}"));
    }
    s
}

/// The end of a `main`: prints an error with its causes (and a backtrace
/// only when `BIPED_BACKTRACE=1`, whatever `RUST_BACKTRACE` says) and
/// returns the exit code.
pub fn exit(result: Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{}", describe(&e));
            if std::env::var_os("BIPED_BACKTRACE").is_some_and(|v| v == "1") {
                eprintln!("{}", std::backtrace::Backtrace::force_capture());
            }
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_error_shows_its_causes_and_no_backtrace() {
        let e = Err::<(), _>(std::io::Error::other("disk on fire"))
            .context("cannot write runs/a/summary.json")
            .unwrap_err();
        assert_eq!(
            describe(&e),
            "error: cannot write runs/a/summary.json\n  caused by: disk on fire"
        );
    }

    #[tokio::test]
    async fn a_compute_thread_returns_its_result_or_is_stopped_by_the_shutdown() {
        use std::sync::atomic::{AtomicBool, Ordering};
        use std::sync::Arc;
        let (_tx, mut rx) = watch::channel(false);
        let stop = Arc::new(AtomicBool::new(false));
        let r = compute_thread("t", stop.clone(), &mut rx, || Ok(7)).await;
        assert_eq!(r.unwrap(), 7);
        // a loop that runs until told: the shutdown sets `stop`, and its
        // result comes back
        let (tx, mut rx) = watch::channel(false);
        let s2 = stop.clone();
        let h = tokio::spawn(async move {
            compute_thread("t", s2.clone(), &mut rx, move || {
                let mut turns = 0u64;
                while !s2.load(Ordering::SeqCst) {
                    turns += 1;
                    std::thread::yield_now();
                }
                Ok(turns)
            })
            .await
        });
        tx.send(true).unwrap();
        assert!(h.await.unwrap().is_ok());
        assert!(stop.load(Ordering::SeqCst));
        // a thread that panics is an error, not a hang
        let (_tx, mut rx) = watch::channel(false);
        let e = compute_thread::<()>("boom", Arc::new(AtomicBool::new(false)), &mut rx, || {
            panic!("on purpose")
        })
        .await
        .unwrap_err();
        assert!(e.to_string().contains("boom thread died"), "{e}");
    }

    #[test]
    fn zenohs_failed_shared_memory_reads_are_counted_whatever_the_filter() {
        // RUST_LOG unset here: zenoh at `error`, yet its debug event counts
        init_tracing();
        let (before, _) = shm_failures();
        tracing::debug!(
            target: "zenoh_transport::unicast::universal::rx",
            "Error receiving SHM buffer: Unable to open POSIX shm segment: OS error 12"
        );
        tracing::debug!(target: "zenoh_transport::unicast::universal::rx", "something else");
        tracing::debug!(target: "elsewhere", "Error receiving SHM buffer: not zenoh's");
        let (after, last) = shm_failures();
        assert_eq!(after, before + 1);
        assert!(last.contains("OS error 12"), "{last}");
        let mut log = ShmFailureLog::default();
        assert_eq!(log.poll(), after);
        assert_eq!(log.said, after);
    }

    #[tokio::test]
    async fn wait_true_returns_at_true_or_when_the_sender_is_gone() {
        let (tx, mut rx) = watch::channel(false);
        let h = tokio::spawn(async move {
            wait_true(&mut rx).await;
            *rx.borrow()
        });
        tx.send(true).unwrap();
        assert!(h.await.unwrap());
        let (tx, mut rx) = watch::channel(false);
        drop(tx);
        wait_true(&mut rx).await;
        assert!(!*rx.borrow());
    }
}
