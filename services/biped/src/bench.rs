//! `biped bench-server`: how fast the parameter server takes gradients.
//!
//! Starts a param-server in this process on a loopback port and N synthetic
//! workers (each its own zenoh client session) that publish valid,
//! precomputed gradients as fast as the server takes them; reports gradients
//! applied per second, and with one publisher that waits for each
//! acknowledgement, the round trip encode → zenoh → decode → apply →
//! weights back.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use net::ZResultExt;
use proto::{keys, Envelope, Gradient};
use zenoh::qos::CongestionControl;

/// Results of one measurement.
#[derive(Debug, serde::Serialize)]
pub struct BenchResult {
    /// Synthetic workers.
    pub workers: usize,
    /// Gradients applied per second at the server.
    pub applied_per_s: f64,
    /// Mean round trip of one gradient (ms), measured with one waiting publisher.
    pub round_trip_ms: Option<f64>,
}

async fn incarnation(session: &zenoh::Session, run: &str, n: usize) -> Result<(u64, u64)> {
    let t0 = Instant::now();
    loop {
        let replies = session
            .get(keys::weights(run))
            .timeout(Duration::from_secs(2))
            .await
            .zerr()?;
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                let (_, w) = proto::decode_weights(&s.payload().to_bytes(), run, Some(n))?;
                return Ok((w.incarnation, w.version));
            }
        }
        anyhow::ensure!(
            t0.elapsed() < Duration::from_secs(30),
            "the server did not answer"
        );
    }
}

/// Arguments of `biped bench-server`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Synthetic workers, e.g. --workers 1,2,4.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    pub workers: Vec<usize>,
    /// Seconds of publishing per measurement, in (0, 86400].
    #[arg(long, value_parser = crate::args::seconds, default_value_t = 3.0)]
    pub seconds: f64,
    /// Loopback port to use.
    #[arg(long, default_value_t = 17999)]
    pub port: u16,
}

/// One JSON line per worker count.
pub fn run(a: BenchArgs) -> Result<()> {
    for w in a.workers {
        let r = measure(w, a.seconds, a.port)?;
        println!("{}", serde_json::to_string(&r)?);
    }
    Ok(())
}

/// Measures with `workers` publishers for `seconds`.
pub fn measure(workers: usize, seconds: f64, port: u16) -> Result<BenchResult> {
    let mut cfg = runs::RunConfig::default();
    cfg.run.name = format!("bench{port}");
    cfg.net.listen = format!("tcp/127.0.0.1:{port}");
    cfg.net.connect = cfg.net.listen.clone();
    cfg.train.episodes = u64::MAX / 2;
    cfg.train.judge_every = 0;
    cfg.train.checkpoint_every_s = 3600.0;
    let dir = tempfile_dir()?;
    let n = agent::Policy::new(&cfg.agent, &cfg.walker, 0)?.net.len();
    let rt = process::runtime()?;
    rt.block_on(async move {
        let server_session = net::open(&cfg.net, net::Role::Listen, &cfg.net.listen).await?;
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
        let opts = param_server::ServerOptions {
            config: cfg.clone(),
            run_dir: dir.clone(),
        };
        let server = tokio::spawn(param_server::run(server_session.clone(), opts, stop_rx));
        let run = cfg.run.name.clone();
        let mut sessions = Vec::new();
        for _ in 0..workers.max(1) {
            sessions.push(net::open(&cfg.net, net::Role::Connect, &cfg.net.connect).await?);
        }
        let (inc, v0) = incarnation(&sessions[0], &run, n).await?;
        // round trip: one publisher waiting for each acknowledgement
        let rtt = {
            let s = &sessions[0];
            let sub = s.declare_subscriber(keys::weights(&run)).await.zerr()?;
            let publ = s
                .declare_publisher(keys::grad(&run, "rtt"))
                .congestion_control(CongestionControl::Block)
                .await
                .zerr()?;
            let me = Envelope {
                run: run.clone(),
                sender: "rtt".into(),
            };
            let mut total = Duration::ZERO;
            let k = 200u64;
            for seq in 1..=k {
                let g = Gradient {
                    base_version: v0,
                    incarnation: inc,
                    seq,
                    steps: 10,
                    period: 10,
                    episode_reward: 0.0,
                    grad: vec![1e-6; n],
                };
                let t0 = Instant::now();
                publ.put(proto::encode_gradient(&me, &g)).await.zerr()?;
                loop {
                    let sample = tokio::time::timeout(Duration::from_secs(5), sub.recv_async())
                        .await
                        .context("no weights within 5 s")?
                        .zerr()?;
                    let (_, w) =
                        proto::decode_weights(&sample.payload().to_bytes(), &run, Some(n))?;
                    if w.acks.get("rtt").copied().unwrap_or(0) >= seq {
                        break;
                    }
                }
                total += t0.elapsed();
            }
            total.as_secs_f64() * 1e3 / k as f64
        };
        // throughput: every publisher as fast as it can
        let (_, va) = incarnation(&sessions[0], &run, n).await?;
        let t0 = Instant::now();
        let deadline = Duration::from_secs_f64(seconds);
        let mut tasks = Vec::new();
        for (i, s) in sessions.iter().enumerate() {
            let s = s.clone();
            let run = run.clone();
            tasks.push(tokio::spawn(async move {
                let id = format!("b{i}");
                let publ = s
                    .declare_publisher(keys::grad(&run, &id))
                    .congestion_control(CongestionControl::Block)
                    .await
                    .zerr()?;
                let me = Envelope {
                    run: run.clone(),
                    sender: id,
                };
                let mut g = Gradient {
                    base_version: va,
                    incarnation: inc,
                    seq: 0,
                    steps: 10,
                    period: 10,
                    episode_reward: 0.0,
                    grad: vec![1e-6; n],
                };
                while t0.elapsed() < deadline {
                    g.seq += 1;
                    publ.put(proto::encode_gradient(&me, &g)).await.zerr()?;
                }
                anyhow::Ok(())
            }));
        }
        for t in tasks {
            t.await??;
        }
        // let the server drain what is queued, then read its version
        tokio::time::sleep(Duration::from_millis(500)).await;
        let (_, vb) = incarnation(&sessions[0], &run, n).await?;
        let elapsed = t0.elapsed().as_secs_f64();
        let _ = stop_tx.send(true);
        let _ = server.await;
        for s in sessions {
            let _ = s.close().await;
        }
        let _ = server_session.close().await;
        let _ = std::fs::remove_dir_all(&dir);
        Ok(BenchResult {
            workers,
            applied_per_s: (vb - va) as f64 / elapsed,
            round_trip_ms: Some(rtt),
        })
    })
}

fn tempfile_dir() -> Result<std::path::PathBuf> {
    let d = std::env::temp_dir().join(format!("biped-bench-{}", std::process::id()));
    std::fs::create_dir_all(&d)?;
    Ok(d)
}
