//! The per-test cluster: a run directory in a temporary folder, a free
//! loopback port, and `biped` processes started by the shared supervisor
//! (`cluster::Supervisor`); bounded waits that fail with the logs.

use std::fs;
use std::path::PathBuf;
use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use cluster::{Proc, Supervisor};
use runs::{RunDir, Summary};
use serde_json::Value;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// The tests run one at a time: each starts its own cluster.
pub fn lock() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// The `biped` executable under test: this crate's `biped-e2e` (the same
/// `biped::main`), always built fresh for these tests.
pub fn biped() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_biped-e2e"))
}

/// `biped <args>` run to the end, with its output.
pub fn biped_output(args: &[&str]) -> std::process::Output {
    Command::new(biped())
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("biped runs")
}

/// Parameters of the default config's networks (the length of every
/// gradient and weights vector).
pub fn default_params() -> usize {
    let cfg = run_config::RunConfig::default();
    agent::Policy::new(&cfg.agent, &cfg.walker, 0)
        .unwrap()
        .net
        .len()
}

/// One test's cluster.
pub struct Cluster {
    tmp_dir: tempfile::TempDir,
    sup: Supervisor,
    /// The loopback port the server listens on.
    pub port: u16,
    /// The run id.
    pub run: String,
    /// Every process started, in order.
    pub procs: Vec<Proc>,
    /// One test's cluster at a time (dropped last, after its processes).
    _one: std::sync::MutexGuard<'static, ()>,
}

/// `[train]` lines of a run that cannot end by itself: the test stops it.
pub const ENDLESS: &str = "episodes = 100000000\nstop_when_solved = false";

impl Cluster {
    /// A run with `[train]` lines `train` on a free port; its config.toml
    /// is in the run directory, where the children read it. It holds the
    /// tests' [`lock`] until dropped.
    pub fn new(train: &str) -> Self {
        let one = lock();
        let tmp = tempfile::tempdir().expect("temp dir");
        let port = cluster::free_port().expect("a free port");
        let run = format!("t{port}");
        // checkpoints every 0.2 s unless `train` says otherwise
        let ck = if train.contains("checkpoint_every_s") {
            ""
        } else {
            "checkpoint_every_s = 0.2\n"
        };
        let cfg = format!(
            "[run]\nname = \"{run}\"\nseed = 3\ndir = \"{}\"\n\n[train]\n{ck}progress_hz = 10.0\n{train}\n\n[net]\nlisten = \"tcp/127.0.0.1:{port}\"\nconnect = \"tcp/127.0.0.1:{port}\"\n",
            tmp.path().display()
        );
        let dir = RunDir::new(tmp.path().join(&run));
        dir.create().expect("run directory");
        fs::write(dir.config_path(), cfg).expect("write config");
        let sup = Supervisor::new(biped(), dir)
            .logs_in(tmp.path())
            .env("RUST_LOG", "info,zenoh=warn")
            .env("RUST_BACKTRACE", "0");
        Self {
            tmp_dir: tmp,
            sup,
            port,
            run,
            procs: Vec::new(),
            _one: one,
        }
    }

    /// [`Self::new`] with its server and `workers` workers (`w0`, …)
    /// started; the server's index in `procs`.
    pub fn serving(train: &str, workers: usize) -> (Self, usize) {
        let mut c = Self::new(train);
        let server = c.server();
        for i in 0..workers {
            c.worker(&format!("w{i}"));
        }
        (c, server)
    }

    /// The temporary folder that holds the run directory and the logs.
    pub fn tmp(&self) -> &std::path::Path {
        self.tmp_dir.path()
    }

    /// The run's config.toml.
    pub fn config(&self) -> String {
        self.dir().config_path().display().to_string()
    }

    /// The run directory.
    pub fn dir(&self) -> &RunDir {
        self.sup.run_dir()
    }

    /// The server's endpoint.
    pub fn endpoint(&self) -> String {
        format!("tcp/127.0.0.1:{}", self.port)
    }

    fn keep(&mut self, p: Proc) -> usize {
        self.procs.push(p);
        self.procs.len() - 1
    }

    /// `biped <args>` as `name`; its index in `procs`.
    pub fn spawn(&mut self, name: &str, args: &[&str]) -> usize {
        let p = self.sup.spawn(name, name, args).expect("biped starts");
        self.keep(p)
    }

    /// A param-server on the run directory.
    pub fn server(&mut self) -> usize {
        let p = self.sup.server("server", &[]).expect("server starts");
        self.keep(p)
    }

    /// Worker `id` on the run directory.
    pub fn worker(&mut self, id: &str) -> usize {
        let p = self.sup.worker(id, id, &[]).expect("worker starts");
        self.keep(p)
    }

    /// SIGKILL.
    pub fn kill9(&mut self, i: usize) {
        self.procs[i].kill();
    }

    /// The last lines of every log.
    pub fn logs(&self) -> String {
        cluster::tails(&self.procs, 15)
    }

    /// Polls `cond` every 50 ms for at most `secs`; fails with the logs.
    pub fn wait_for<T>(&self, what: &str, secs: u64, mut cond: impl FnMut() -> Option<T>) -> T {
        let t0 = Instant::now();
        loop {
            if let Some(v) = cond() {
                return v;
            }
            if t0.elapsed() > Duration::from_secs(secs) {
                panic!(
                    "timed out after {secs} s waiting for {what}\n{}",
                    self.logs()
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Episodes counted so far (lines of metrics.jsonl).
    pub fn episodes(&self) -> u64 {
        self.dir().count_metrics()
    }

    /// Waits (at most `secs`) until `metrics.jsonl` holds `n` episodes.
    pub fn wait_episodes(&self, n: u64, secs: u64) {
        self.wait_for(&format!("{n} episodes counted"), secs, || {
            (self.episodes() >= n).then_some(())
        });
    }

    /// The episode numbers of `metrics.jsonl`, in file order.
    pub fn episode_numbers(&self) -> Vec<u64> {
        self.dir()
            .read_metrics()
            .unwrap()
            .iter()
            .map(|m| m.episode)
            .collect()
    }

    /// The server's summary, once written.
    pub fn summary(&self) -> Option<Summary> {
        self.dir().read_summary().ok()
    }

    /// Waits (at most `secs`) for the server's summary.
    pub fn wait_summary(&self, secs: u64) -> Summary {
        self.wait_for("the server's summary.json", secs, || self.summary())
    }

    /// (version, episodes) of the newest checkpoint that decodes.
    pub fn newest_checkpoint(&self) -> Option<(u64, u64)> {
        let bytes = fs::read(self.dir().checkpoint_files().last()?).ok()?;
        let ck = agent::checkpoint::Checkpoint::decode(&bytes).ok()?;
        Some((ck.version, ck.episodes))
    }

    /// `biped eval --json` of the run's model.
    pub fn eval_model(&self, steps: u64) -> Value {
        let model = self.dir().model_path().display().to_string();
        let out = biped_output(&[
            "eval",
            "--model",
            &model,
            "--steps",
            &steps.to_string(),
            "--json",
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).expect("eval JSON")
    }
}

/// A client session on `endpoint`, with an optional zenoh config file.
pub async fn client(endpoint: &str, zenoh_config: Option<String>) -> zenoh::Session {
    let cfg = net::NetConfig {
        connect: endpoint.to_string(),
        zenoh_config,
        shared_memory: false,
        ..net::NetConfig::default()
    };
    net::open(&cfg, net::Role::Connect, endpoint)
        .await
        .expect("a client session")
}

/// Waits (at most `secs`) until `n` liveliness tokens of `role` are visible
/// in `run`.
pub async fn wait_alive(session: &zenoh::Session, run: &str, role: &str, n: usize, secs: u64) {
    let t0 = Instant::now();
    loop {
        let replies = session
            .liveliness()
            .get(proto::keys::alive_all(run, role))
            .await
            .unwrap();
        let mut seen = 0;
        while replies.recv_async().await.is_ok() {
            seen += 1;
        }
        if seen >= n {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(secs),
            "{n} {role}(s) of {run} not alive within {secs} s"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Publishes every `(key, bytes)` once, with `Block` congestion control.
pub async fn put_all(session: &zenoh::Session, messages: &[(String, Vec<u8>)]) {
    for (key, bytes) in messages {
        session
            .put(key, bytes.clone())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .unwrap();
    }
}

/// A subscriber to `run`'s progress (for [`progress_on`]).
pub async fn progress_subscriber(
    session: &zenoh::Session,
    run: &str,
) -> zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>> {
    session
        .declare_subscriber(proto::keys::progress(run))
        .await
        .unwrap()
}

/// Follows `run`'s progress until `done` accepts a message (it may also
/// assert on each one); fails after `secs`, or after 30 s without a
/// message, naming `what`.
pub async fn progress_until(
    session: &zenoh::Session,
    run: &str,
    secs: u64,
    what: &str,
    done: impl FnMut(&proto::Progress) -> bool,
) -> proto::Progress {
    let sub = progress_subscriber(session, run).await;
    progress_on(&sub, run, secs, what, done).await
}

/// As [`progress_until`], on a progress subscriber declared earlier (so
/// that it sees what was published after it, before this call).
pub async fn progress_on(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    run: &str,
    secs: u64,
    what: &str,
    mut done: impl FnMut(&proto::Progress) -> bool,
) -> proto::Progress {
    let limit = Duration::from_secs(secs);
    let t0 = Instant::now();
    loop {
        let wait = limit
            .saturating_sub(t0.elapsed())
            .min(Duration::from_secs(30));
        let sample = tokio::time::timeout(wait, sub.recv_async())
            .await
            .unwrap_or_else(|_| panic!("no progress within {wait:?}: {what}"))
            .unwrap();
        let (_, p) =
            proto::decode_json::<proto::Progress>(&sample.payload().to_bytes(), run).unwrap();
        if done(&p) {
            return p;
        }
        assert!(t0.elapsed() < limit, "not within {secs} s: {what}: {p:?}");
    }
}
