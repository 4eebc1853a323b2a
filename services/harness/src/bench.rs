//! `biped bench-server`: how fast the parameter server takes gradients.
//!
//! Starts a param-server in this process on a loopback port and N synthetic
//! workers (each its own zenoh client session) that publish valid
//! gradients (encoded afresh for each put, as a worker does) as fast as the
//! server takes them. Per worker count and transport (zenoh's shared
//! memory, or TCP alone) it reports gradients applied per second, the
//! staleness the server saw, the CPU its learning thread and the whole
//! process used, the loopback bytes per applied gradient (a few hundred
//! when the payloads go through shared memory), and, with one publisher
//! that waits for each acknowledgement, the round trip encode → zenoh →
//! decode → apply → weights back. Each line carries the physical
//! references measured in the same run: a memcpy of the gradient's bytes
//! and a plain loopback TCP echo of them (`limit_round_trip_ms`).

use std::io::{Read, Write};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use net::ZResultExt;
use proto::{keys, Envelope, Gradient, Progress};
use zenoh::qos::CongestionControl;

/// Results of one measurement.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchResult {
    /// Synthetic workers.
    pub workers: usize,
    /// `shm` (zenoh's shared memory between the sessions) or `tcp`.
    pub transport: String,
    /// How gradients and weights write their numbers (`net.wire`).
    pub wire: proto::Dtype,
    /// The server's `train.apply`.
    pub apply: String,
    /// Gradients applied per second at the server.
    pub applied_per_s: f64,
    /// Median round trip of one gradient (ms), one waiting publisher.
    pub round_trip_ms: f64,
    /// A plain loopback TCP echo of the gradient's bytes (ms, median):
    /// the round trip's physical reference.
    pub limit_round_trip_ms: f64,
    /// A memcpy of the gradient's bytes (ms, median).
    pub memcpy_ms: f64,
    /// zenoh alone, on the same transport, sessions and config: messages of
    /// the gradient's size per second that one subscriber receives from
    /// `workers` publishers putting as fast as zenoh takes them, with
    /// nothing decoded, applied or sent back. Every applied gradient
    /// crosses the wire once, so no server can apply more than this.
    pub limit_applied_per_s: f64,
    /// CPU (ms, this whole process: senders, receiver, zenoh) per message
    /// in that ceiling's run: what moving one gradient's bytes costs.
    pub limit_cpu_ms_per_message: f64,
    /// Bytes of one gradient message (up, worker to server).
    pub message_bytes: usize,
    /// Bytes of one weights message (down, server to each worker).
    pub weights_bytes: usize,
    /// Mean staleness (versions) in the server's last progress message.
    pub staleness_mean: f64,
    /// CPU of the server's learning thread (cores) while publishing.
    pub server_compute_cpu: f64,
    /// CPU of this whole process (cores): server, synthetic workers, zenoh.
    pub process_cpu: f64,
    /// Loopback bytes received per applied gradient (all directions).
    pub lo_bytes_per_gradient: f64,
    /// Gradients the server dropped or shed while publishing.
    pub dropped: u64,
}

/// Arguments of `biped bench-server`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Synthetic workers, e.g. --workers 1,2,4,8,16,32.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16,32")]
    pub workers: Vec<usize>,
    /// Transports, side by side: shm (zenoh's shared memory) and tcp.
    #[arg(long, value_delimiter = ',', default_value = "shm,tcp")]
    pub transport: Vec<Transport>,
    /// Seconds of publishing per measurement, in (0, 86400].
    #[arg(long, value_parser = crate::args::seconds, default_value_t = 3.0)]
    pub seconds: f64,
    /// Loopback port to use (default: a free one).
    #[arg(long)]
    pub port: Option<u16>,
    /// Print one JSON object per line instead of a table.
    #[arg(long)]
    pub json: bool,
    /// The server's train.apply: each (one step per gradient) or sum.
    #[arg(long, default_value = "each")]
    pub apply: String,
    /// Also draw gradients applied/s against workers, per transport, as an
    /// SVG at this path.
    #[arg(long)]
    pub svg: Option<std::path::PathBuf>,
    /// Wire formats of gradients and weights (`net.wire`), side by side.
    #[arg(long, value_delimiter = ',', default_value = "f32", value_parser = parse_dtype)]
    pub wire: Vec<proto::Dtype>,
    /// A zenoh config file (JSON5) for every session of the bench (server
    /// and synthetic workers), as `net.zenoh_config`: to measure zenoh's
    /// own settings.
    #[arg(long)]
    pub zenoh_config: Option<String>,
}

fn parse_dtype(s: &str) -> Result<proto::Dtype, String> {
    match s {
        "f32" => Ok(proto::Dtype::F32),
        "bf16" => Ok(proto::Dtype::Bf16),
        other => Err(format!("expected f32 or bf16, got `{other}`")),
    }
}

/// One measurement's set-up.
#[derive(Debug, Clone)]
pub struct Spec {
    /// Synthetic workers.
    pub workers: usize,
    /// Shared memory or TCP alone.
    pub transport: Transport,
    /// `net.wire`.
    pub wire: proto::Dtype,
    /// The server's `train.apply`.
    pub apply: run_config::ApplyMode,
    /// Seconds of publishing.
    pub seconds: f64,
    /// The loopback port.
    pub port: u16,
    /// `net.zenoh_config`.
    pub zenoh_config: Option<String>,
}

/// A transport between same-host sessions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Transport {
    /// zenoh's shared memory for large payloads (`net.shared_memory`).
    Shm,
    /// The TCP link alone.
    Tcp,
}

impl Transport {
    fn name(self) -> &'static str {
        match self {
            Self::Shm => "shm",
            Self::Tcp => "tcp",
        }
    }
}

/// Runs every (workers, transport) measurement and prints them.
pub fn run(a: BenchArgs) -> Result<()> {
    anyhow::ensure!(
        a.workers.iter().all(|&w| (1..=256).contains(&w)),
        "--workers: each count must be in 1..=256"
    );
    let apply = match a.apply.as_str() {
        "each" => run_config::ApplyMode::Each,
        "sum" => run_config::ApplyMode::Sum,
        other => anyhow::bail!("--apply must be each or sum, got `{other}`"),
    };
    let n = agent::Policy::new(
        &run_config::RunConfig::default().agent,
        &walker::WalkerConfig::default(),
        0,
    )?
    .net
    .len();
    let bytes = sample_gradient(n, proto::Dtype::F32).len();
    let (memcpy_ms, echo_ms) = (memcpy_ms(bytes), tcp_echo_ms(bytes)?);
    if !a.json {
        print_header(bytes, memcpy_ms, echo_ms);
    }
    let mut all: Vec<BenchResult> = Vec::new();
    for &w in &a.workers {
        for (&t, &wire) in a
            .transport
            .iter()
            .flat_map(|t| a.wire.iter().map(move |d| (t, d)))
        {
            let port = match a.port {
                Some(p) => p,
                None => cluster::free_port()?,
            };
            let spec = Spec {
                workers: w,
                transport: t,
                wire,
                apply,
                seconds: a.seconds,
                port,
                zenoh_config: a.zenoh_config.clone(),
            };
            let mut r = measure(&spec)?;
            (r.limit_applied_per_s, r.limit_cpu_ms_per_message) =
                zenoh_ceiling(&spec, r.message_bytes)?;
            r.memcpy_ms = memcpy_ms;
            r.limit_round_trip_ms = echo_ms;
            if a.json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                print_row(&r);
            }
            all.push(r);
        }
    }
    if let Some(path) = &a.svg {
        draw(path, &a, &all)?;
    }
    Ok(())
}

/// The table's references line and column heads.
fn print_header(bytes: usize, memcpy_ms: f64, echo_ms: f64) {
    println!(
        "references: memcpy of {bytes} bytes {memcpy_ms:.3} ms, loopback TCP echo {echo_ms:.3} ms"
    );
    println!(
        "{:>7} {:>9} {:>5} {:>12} {:>12} {:>10} {:>9} {:>9} {:>8} {:>8} {:>8} {:>12} {:>9} {:>9}",
        "workers",
        "transport",
        "wire",
        "applied/s",
        "zenoh max/s",
        "cpu ms/msg",
        "rtt ms",
        "rtt/echo",
        "stale",
        "srv cpu",
        "proc cpu",
        "lo B/grad",
        "grad B",
        "wts B"
    );
}

/// One measurement as a row of the table.
fn print_row(r: &BenchResult) {
    println!(
        "{:>7} {:>9} {:>5} {:>12.0} {:>12.0} {:>10.3} {:>9.3} {:>9.1} {:>8.1} {:>8.2} {:>8.2} {:>12.0} {:>9} {:>9}",
        r.workers,
        r.transport,
        wire_name(r.wire),
        r.applied_per_s,
        r.limit_applied_per_s,
        r.limit_cpu_ms_per_message,
        r.round_trip_ms,
        r.round_trip_ms / r.limit_round_trip_ms,
        r.staleness_mean,
        r.server_compute_cpu,
        r.process_cpu,
        r.lo_bytes_per_gradient,
        r.message_bytes,
        r.weights_bytes
    );
}

/// Gradients applied per second against workers, one line per transport
/// and wire format, as an SVG at `path`.
fn draw(path: &std::path::Path, a: &BenchArgs, all: &[BenchResult]) -> Result<()> {
    let mut series: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for t in &a.transport {
        for &d in &a.wire {
            let pts = all
                .iter()
                .filter(|r| r.transport == t.name() && r.wire == d)
                .map(|r| (r.workers as f64, r.applied_per_s))
                .collect();
            series.push((format!("{} {} ({})", t.name(), wire_name(d), a.apply), pts));
        }
    }
    let refs: Vec<lab::plot::Series> = series
        .iter()
        .map(|(n, p)| (n.as_str(), p.as_slice()))
        .collect();
    lab::plot::lines(
        path,
        "param-server: gradients applied per second",
        "synthetic workers",
        "gradients applied / s",
        &refs,
    )?;
    Ok(())
}

/// A payload's slices, as zenoh holds them.
fn parts(z: &zenoh::bytes::ZBytes) -> Vec<&[u8]> {
    z.slices().collect()
}

/// `f32` or `bf16`.
fn wire_name(d: proto::Dtype) -> &'static str {
    match d {
        proto::Dtype::F32 => "f32",
        proto::Dtype::Bf16 => "bf16",
    }
}

/// A gradient message as a worker sends it: written once into the
/// sender's shared-memory pool (or a plain buffer without one).
fn message(
    pool: &net::ShmPool,
    me: &Envelope,
    g: &Gradient,
    dtype: proto::Dtype,
    scratch: &mut Vec<u8>,
) -> zenoh::bytes::ZBytes {
    let header = proto::gradient_header(me, g, g.grad.len(), dtype);
    pool.wrap_parts(&[&header, proto::vector_bytes(&g.grad, dtype, scratch)])
}

fn sample_gradient(n: usize, dtype: proto::Dtype) -> Vec<u8> {
    let me = Envelope {
        run: "bench".into(),
        sender: "b0".into(),
    };
    proto::encode_gradient_as(
        &me,
        &Gradient {
            base_version: 0,
            incarnation: 0,
            seq: 1,
            steps: 10,
            period: 10,
            episode_reward: 0.0,
            losses: Default::default(),
            grad: vec![1e-6; n],
            wants_weights: false,
        },
        dtype,
    )
}

/// The median (the upper one of an even count); `None` when empty.
pub(crate) fn median(mut v: Vec<f64>) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

/// Median time of copying `bytes` bytes into a buffer already allocated.
pub fn memcpy_ms(bytes: usize) -> f64 {
    let src = vec![7u8; bytes];
    let mut dst = vec![0u8; bytes];
    let samples = (0..200)
        .map(|_| {
            let t0 = Instant::now();
            dst.copy_from_slice(std::hint::black_box(&src));
            std::hint::black_box(&mut dst);
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    median(samples).unwrap_or(f64::NAN)
}

/// Median round trip of `bytes` bytes to a plain TCP echo thread on
/// loopback and back.
pub fn tcp_echo_ms(bytes: usize) -> Result<f64> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    let addr = listener.local_addr()?;
    let echo = std::thread::spawn(move || -> std::io::Result<()> {
        let (mut s, _) = listener.accept()?;
        s.set_nodelay(true)?;
        let mut buf = vec![0u8; bytes];
        loop {
            match s.read_exact(&mut buf) {
                Ok(()) => s.write_all(&buf)?,
                Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(()),
                Err(e) => return Err(e),
            }
        }
    });
    let mut c = std::net::TcpStream::connect(addr)?;
    c.set_nodelay(true)?;
    let out = vec![1u8; bytes];
    let mut back = vec![0u8; bytes];
    let mut samples = Vec::new();
    for i in 0..220 {
        let t0 = Instant::now();
        c.write_all(&out)?;
        c.read_exact(&mut back)?;
        if i >= 20 {
            samples.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    drop(c);
    echo.join()
        .map_err(|_| anyhow::anyhow!("the echo thread panicked"))??;
    Ok(median(samples).unwrap_or(f64::NAN))
}

/// CPU seconds (user + system) of this process, and of its threads whose
/// name starts with `thread`, from /proc (0 where /proc is absent).
fn cpu_seconds(thread: &str) -> (f64, f64) {
    let process = process_cpu_seconds();
    let mut named = 0.0;
    if let Ok(tasks) = std::fs::read_dir("/proc/self/task") {
        for t in tasks.flatten() {
            let comm = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default();
            if comm.trim_end().starts_with(thread) {
                named += cpu_seconds_in(&t.path().join("stat"));
            }
        }
    }
    (process, named)
}

/// CPU seconds (user + system) of this process (0 where /proc is absent).
fn process_cpu_seconds() -> f64 {
    cpu_seconds_in(std::path::Path::new("/proc/self/stat"))
}

/// CPU seconds (user + system) in a /proc `stat` file of a process or a
/// thread (0 where it cannot be read).
pub(crate) fn cpu_seconds_in(stat: &std::path::Path) -> f64 {
    let ticks = 100.0; // USER_HZ on Linux
    let text = std::fs::read_to_string(stat).unwrap_or_default();
    // fields after the parenthesised name: utime is the 12th, stime the 13th
    let rest = text.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let get = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (get(11) + get(12)) / ticks
}

/// Bytes received on the loopback interface so far (0 where unknown).
fn loopback_bytes() -> u64 {
    std::fs::read_to_string("/proc/net/dev")
        .ok()
        .and_then(|t| {
            t.lines().find_map(|l| {
                let (name, rest) = l.split_once(':')?;
                (name.trim() == "lo")
                    .then(|| rest.split_whitespace().next()?.parse().ok())
                    .flatten()
            })
        })
        .unwrap_or(0)
}

/// The server's (incarnation, version, message bytes), from its queryable.
async fn current(session: &zenoh::Session, run: &str, n: usize) -> Result<(u64, u64, usize)> {
    let t0 = Instant::now();
    loop {
        let replies = session
            .get(keys::weights(run))
            .timeout(Duration::from_secs(2))
            .await
            .zerr()?;
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                let bytes = s.payload().to_bytes();
                let (_, w) = proto::decode_weights(&bytes, run, Some(n))?;
                return Ok((w.incarnation, w.version, bytes.len()));
            }
        }
        anyhow::ensure!(
            t0.elapsed() < Duration::from_secs(30),
            "the server did not answer"
        );
    }
}

/// zenoh's own ceiling for `spec`: `spec.workers` client sessions put
/// messages of `bytes` bytes (written into their shared-memory pools where
/// the transport has them, as a worker's are) to a peer session that
/// listens, as fast as zenoh takes them (congestion control `Block`, no
/// window), for `spec.seconds`; returns the messages per second its one
/// subscriber received and the process's CPU milliseconds per message. No decode, no apply, nothing sent back: the
/// transport's limit for a gradient's bytes with these sessions and this
/// config, the bound of `applied_per_s`.
pub fn zenoh_ceiling(spec: &Spec, bytes: usize) -> Result<(f64, f64)> {
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::Arc;
    let mut net_cfg = run_config::RunConfig::default().net;
    net_cfg.listen = format!("tcp/127.0.0.1:{}", spec.port);
    net_cfg.shared_memory = spec.transport == Transport::Shm;
    net_cfg.zenoh_config = spec.zenoh_config.clone();
    let key = format!("bench/ceiling/{}", spec.port);
    let rt = process::runtime()?;
    rt.block_on(async move {
        let listener = net::open(&net_cfg, net::Role::Listen, &net_cfg.listen).await?;
        let received = Arc::new(AtomicU64::new(0));
        let counter = received.clone();
        let _sub = listener
            .declare_subscriber(&key)
            .callback(move |sample| {
                // touch the bytes as a decoder would begin to: its length
                if sample.payload().len() == bytes {
                    counter.fetch_add(1, Ordering::Relaxed);
                }
            })
            .await
            .zerr()?;
        let mut sessions = Vec::new();
        for _ in 0..spec.workers.max(1) {
            sessions.push(net::open(&net_cfg, net::Role::Connect, &net_cfg.listen).await?);
        }
        // the subscriber's declaration reaches every client before timing
        let warm = Instant::now();
        while received.load(Ordering::Relaxed) < sessions.len() as u64 {
            for s in &sessions {
                s.put(&key, vec![0u8; bytes]).await.zerr()?;
            }
            anyhow::ensure!(
                warm.elapsed() < Duration::from_secs(30),
                "zenoh's ceiling: the subscriber received nothing in 30 s"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let deadline = Duration::from_secs_f64(spec.seconds);
        let r0 = received.load(Ordering::Relaxed);
        let cpu0 = process_cpu_seconds();
        let t0 = Instant::now();
        let mut tasks = Vec::new();
        for s in &sessions {
            let (s, key) = (s.clone(), key.clone());
            let pool =
                net::ShmPool::with_room(net_cfg.shared_memory, bytes, 8, "the bench's messages");
            tasks.push(tokio::spawn(async move {
                let publ = s
                    .declare_publisher(key)
                    .congestion_control(CongestionControl::Block)
                    .await
                    .zerr()?;
                let body = vec![1u8; bytes];
                while t0.elapsed() < deadline {
                    publ.put(pool.wrap(&body)).await.zerr()?;
                }
                anyhow::Ok(())
            }));
        }
        for t in tasks {
            t.await??;
        }
        let got = received.load(Ordering::Relaxed) - r0;
        let rate = got as f64 / t0.elapsed().as_secs_f64();
        let cpu_ms = (process_cpu_seconds() - cpu0) * 1e3 / got.max(1) as f64;
        for s in sessions {
            let _ = s.close().await;
        }
        let _ = listener.close().await;
        Ok((rate, cpu_ms))
    })
}

/// Gradients each synthetic worker keeps in flight (not yet acknowledged
/// in the weights), whatever the config's policy lag: the figures stay
/// comparable across sessions (a real worker at the defaults keeps up to a
/// round of its walkers', `TrainConfig::gradients_in_flight`).
const SYNTHETIC_IN_FLIGHT: u64 = 4;

/// The run a measurement serves: the defaults on `spec`'s port and
/// transport, never finished, judging and checkpoints off.
fn bench_config(spec: &Spec) -> run_config::RunConfig {
    let port = spec.port;
    let mut cfg = run_config::RunConfig::default();
    cfg.run.name = format!("bench{port}");
    cfg.net.listen = format!("tcp/127.0.0.1:{port}");
    cfg.net.connect = cfg.net.listen.clone();
    cfg.net.shared_memory = spec.transport == Transport::Shm;
    cfg.net.wire = match spec.wire {
        proto::Dtype::F32 => net::Wire::F32,
        proto::Dtype::Bf16 => net::Wire::Bf16,
    };
    cfg.net.zenoh_config = spec.zenoh_config.clone();
    cfg.train.episodes = u64::MAX / 2;
    cfg.train.judge_every = 0;
    cfg.train.checkpoint_every_s = 3600.0;
    cfg.train.progress_hz = 10.0;
    cfg.train.apply = spec.apply;
    cfg
}

/// What every synthetic worker of a measurement sends alike.
#[derive(Debug, Clone)]
struct Synthetic {
    run: String,
    /// The server's incarnation.
    incarnation: u64,
    /// Parameters of a gradient.
    n: usize,
    /// The longest gradient message.
    msg_len: usize,
    wire: proto::Dtype,
    shared_memory: bool,
}

impl Synthetic {
    /// A gradient of `seq` on `version` that asks for the weights.
    fn gradient(&self, seq: u64, version: u64) -> Gradient {
        Gradient {
            base_version: version,
            incarnation: self.incarnation,
            seq,
            steps: 10,
            period: 10,
            episode_reward: 0.0,
            losses: Default::default(),
            grad: vec![1e-6; self.n],
            wants_weights: true,
        }
    }

    /// The median round trip of one gradient: one publisher waiting for
    /// the weights that acknowledge each (200 after 20 of warm-up).
    async fn round_trip(&self, s: &zenoh::Session, v0: u64) -> Result<f64> {
        let run = &self.run;
        let sub = s.declare_subscriber(keys::weights(run)).await.zerr()?;
        let publ = s
            .declare_publisher(keys::grad(run, "rtt"))
            .congestion_control(CongestionControl::Block)
            .await
            .zerr()?;
        let me = Envelope {
            run: run.clone(),
            sender: "rtt".into(),
        };
        let pool =
            net::ShmPool::with_room(self.shared_memory, self.msg_len, 4, "the bench's gradients");
        let mut scratch = Vec::new();
        let mut samples = Vec::new();
        for seq in 1..=220u64 {
            let g = self.gradient(seq, v0);
            let t0 = Instant::now();
            publ.put(message(&pool, &me, &g, self.wire, &mut scratch))
                .await
                .zerr()?;
            loop {
                let sample = tokio::time::timeout(Duration::from_secs(5), sub.recv_async())
                    .await
                    .context("no weights within 5 s")?
                    .zerr()?;
                // the version's acks are in the header: no need to decode
                // the vector to know whether it is ours
                let (_, w) =
                    proto::decode_weights_header(&parts(sample.payload()), run, Some(self.n))?;
                if w.acks.get("rtt").copied().unwrap_or(0) >= seq {
                    break;
                }
            }
            if seq > 20 {
                samples.push(t0.elapsed().as_secs_f64() * 1e3);
            }
        }
        Ok(median(samples).unwrap_or(f64::NAN))
    }

    /// Synthetic worker `b<i>` on session `s` until `t0 + deadline`, as a
    /// worker: each gradient is computed on the newest weights' version
    /// (read from the header), and at most [`SYNTHETIC_IN_FLIGHT`] of its
    /// gradients are in flight (not yet acknowledged in the weights).
    async fn publish(
        self,
        s: zenoh::Session,
        i: usize,
        va: u64,
        t0: Instant,
        deadline: Duration,
    ) -> Result<()> {
        let lag = SYNTHETIC_IN_FLIGHT;
        let id = format!("b{i}");
        let publ = s
            .declare_publisher(keys::grad(&self.run, &id))
            .congestion_control(CongestionControl::Block)
            .await
            .zerr()?;
        let me = Envelope {
            run: self.run.clone(),
            sender: id,
        };
        let pool = net::ShmPool::with_room(
            self.shared_memory,
            self.msg_len,
            lag as usize + 2,
            "the bench's gradients",
        );
        let mut scratch = Vec::new();
        let (seen_tx, mut seen) = tokio::sync::watch::channel((va, 0u64));
        let (run2, id2) = (self.run.clone(), me.sender.clone());
        let _sub = s
            .declare_subscriber(keys::weights(&self.run))
            .callback(move |sample| {
                if let Ok((_, w)) =
                    proto::decode_weights_header(&parts(sample.payload()), &run2, None)
                {
                    let ack = w.acks.get(&id2).copied().unwrap_or(0);
                    seen_tx.send_if_modified(|v| {
                        let new = (v.0.max(w.version), v.1.max(ack));
                        let changed = new != *v;
                        *v = new;
                        changed
                    });
                }
            })
            .await
            .zerr()?;
        // a window of in-flight gradients moves on with every ack: each
        // gradient asks for the weights
        let mut g = self.gradient(0, va);
        while t0.elapsed() < deadline {
            let (version, ack) = *seen.borrow_and_update();
            if g.seq.saturating_sub(ack) >= lag {
                // at the bound: wait for weights (a missed broadcast costs
                // at most 50 ms, as a worker's refetch would)
                let _ = tokio::time::timeout(Duration::from_millis(50), seen.changed()).await;
                continue;
            }
            g.seq += 1;
            g.base_version = version;
            publ.put(message(&pool, &me, &g, self.wire, &mut scratch))
                .await
                .zerr()?;
        }
        Ok(())
    }
}

/// Gradients applied per second from the server's own counts between the
/// first and the last progress message received (in `sum` mode a version
/// is a round, not a gradient), and the last message.
fn applied_rate(
    progress: &zenoh::pubsub::Subscriber<
        zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>,
    >,
    run: &str,
) -> (Option<f64>, Option<Progress>) {
    let mut seen: Vec<Progress> = Vec::new();
    while let Ok(Some(s)) = progress.try_recv() {
        if let Ok((_, p)) = proto::decode_json::<Progress>(&s.payload().to_bytes(), run) {
            seen.push(p);
        }
    }
    let counted = |p: &Progress| p.gradients.values().sum::<u64>();
    let rate = match (seen.first(), seen.last()) {
        (Some(a), Some(b)) if b.elapsed_s > a.elapsed_s => {
            Some(counted(b).saturating_sub(counted(a)) as f64 / (b.elapsed_s - a.elapsed_s))
        }
        _ => None,
    };
    (rate, seen.pop())
}

/// Closes the measurement's sessions and removes its run directory.
async fn close(sessions: Vec<zenoh::Session>, server: zenoh::Session, dir: &std::path::Path) {
    for s in sessions {
        let _ = s.close().await;
    }
    let _ = server.close().await;
    let _ = std::fs::remove_dir_all(dir);
}

/// Measures with `spec.workers` publishers over `spec.transport` for
/// `spec.seconds`.
pub fn measure(spec: &Spec) -> Result<BenchResult> {
    let cfg = bench_config(spec);
    let dir =
        std::env::temp_dir().join(format!("biped-bench-{}-{}", std::process::id(), spec.port));
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("cannot make the run directory {}", dir.display()))?;
    let n = agent::Policy::new(&cfg.agent, &cfg.walker, 0)?.net.len();
    let rt = process::runtime()?;
    rt.block_on(async move {
        let shm = net::shm::Plan::for_run(&cfg);
        let server_session = net::open(&cfg.net, net::Role::Listen, &cfg.net.listen).await?;
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
        let opts = param_server::ServerOptions {
            config: cfg.clone(),
            run_dir: dir.clone(),
            shm,
        };
        let server = tokio::spawn(param_server::run(server_session.clone(), opts, stop_rx));
        let run = cfg.run.name.clone();
        let mut sessions = Vec::new();
        for _ in 0..spec.workers.max(1) {
            sessions.push(net::open(&cfg.net, net::Role::Connect, &cfg.net.connect).await?);
        }
        let (incarnation, v0, weights_bytes) = current(&sessions[0], &run, n).await?;
        let synthetic = Synthetic {
            run: run.clone(),
            incarnation,
            n,
            msg_len: proto::max_binary_len(n),
            wire: spec.wire,
            shared_memory: cfg.net.shared_memory,
        };
        let rtt = synthetic.round_trip(&sessions[0], v0).await?;
        // the server's own view: the last progress message
        let progress_sub = sessions[0]
            .declare_subscriber(keys::progress(&run))
            .await
            .zerr()?;
        // throughput: every publisher as fast as it can
        let (_, va, _) = current(&sessions[0], &run, n).await?;
        let (cpu0, compute0) = cpu_seconds("param-server-co");
        let lo0 = loopback_bytes();
        let t0 = Instant::now();
        let deadline = Duration::from_secs_f64(spec.seconds);
        let tasks: Vec<_> = sessions
            .iter()
            .enumerate()
            .map(|(i, s)| tokio::spawn(synthetic.clone().publish(s.clone(), i, va, t0, deadline)))
            .collect();
        for t in tasks {
            t.await??;
        }
        let (_, vb, _) = current(&sessions[0], &run, n).await?;
        let elapsed = t0.elapsed().as_secs_f64();
        let (cpu1, compute1) = cpu_seconds("param-server-co");
        let lo = loopback_bytes().saturating_sub(lo0);
        let (rate, last) = applied_rate(&progress_sub, &run);
        let _ = stop_tx.send(true);
        let _ = server.await;
        close(sessions, server_session, &dir).await;
        let applied = vb.saturating_sub(va);
        Ok(BenchResult {
            workers: spec.workers,
            transport: spec.transport.name().into(),
            wire: spec.wire,
            apply: match spec.apply {
                run_config::ApplyMode::Each => "each".into(),
                run_config::ApplyMode::Sum => "sum".into(),
            },
            applied_per_s: rate.unwrap_or(applied as f64 / elapsed),
            round_trip_ms: rtt,
            limit_round_trip_ms: f64::NAN,
            memcpy_ms: f64::NAN,
            limit_applied_per_s: f64::NAN,
            limit_cpu_ms_per_message: f64::NAN,
            message_bytes: sample_gradient(n, spec.wire).len(),
            weights_bytes,
            staleness_mean: last.as_ref().map_or(f64::NAN, |p| p.staleness_mean),
            server_compute_cpu: (compute1 - compute0) / elapsed,
            process_cpu: (cpu1 - cpu0) / elapsed,
            lo_bytes_per_gradient: lo as f64 / applied.max(1) as f64,
            dropped: last.as_ref().map_or(0, |p| p.rejected.total()),
        })
    })
}
