//! The trust shared memory changes: a same-host peer that maps a segment
//! can write it. A rogue client here puts valid gradients through shared
//! memory, then rewrites each one's vector with NaN and infinities in a
//! loop while the server reads it. The server copies each gradient out of
//! shared memory before it checks and applies it, so every rewrite that
//! lands before the copy is refused as non-finite, every one after it is
//! harmless, and the weights stay finite.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use zenoh::shm::{GarbageCollect, ShmProviderBuilder};
use zenoh::Wait;

use crate::util::*;

const ROGUE: &str = "rogue";

/// What the rogue did.
#[derive(Debug, Default)]
struct Rogue {
    /// Gradients put in shared memory.
    sent: u64,
    /// Whole passes of NaN/∞ written over a vector after its put.
    rewrites: u64,
}

/// Puts valid gradients (the live version and incarnation,
/// `biped::flood::Live`) through shared memory until `stop`, rewriting each vector for
/// 2 ms after its put.
#[allow(unsafe_code)]
fn rogue(endpoint: &str, run: &str, n: usize, stop: &AtomicBool) -> Rogue {
    let rt = process::runtime().unwrap();
    let cfg = net::NetConfig {
        connect: endpoint.to_string(),
        shared_memory: true,
        ..net::NetConfig::default()
    };
    let session = rt
        .block_on(net::open(&cfg, net::Role::Connect, endpoint))
        .expect("the rogue's session");
    let (live, _weights) = biped::flood::Live::follow(&session, run).unwrap();
    let me = proto::Envelope {
        run: run.to_string(),
        sender: ROGUE.into(),
    };
    let key = proto::keys::grad(run, ROGUE);
    let pool = ShmProviderBuilder::default_backend(4 * proto::max_binary_len(n))
        .wait()
        .expect("the rogue's pool");
    let mut out = Rogue::default();
    let mut seq = 0;
    while !stop.load(Ordering::SeqCst) {
        if !live.heard() {
            std::thread::sleep(Duration::from_millis(10));
            continue;
        }
        seq += 1;
        let g = live.gradient(seq, n, 1e-6);
        let bytes = proto::encode_gradient_as(&me, &g, proto::Dtype::F32);
        // a chunk is free again once the server has dropped its copy
        let t_alloc = Instant::now();
        let mut buf = loop {
            match pool
                .alloc(bytes.len())
                .with_policy::<GarbageCollect>()
                .wait()
            {
                Ok(b) => break b,
                Err(e) => {
                    assert!(
                        t_alloc.elapsed() < Duration::from_secs(5),
                        "no chunk of the rogue's pool free in 5 s: {e:?}"
                    );
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
        };
        buf.copy_from_slice(&bytes);
        // the vector: the message's last 4·n bytes
        let vector = buf[bytes.len() - 4 * n..].as_mut_ptr().cast::<f32>();
        session
            .put(&key, zenoh::bytes::ZBytes::from(buf))
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .unwrap();
        out.sent += 1;
        let t0 = Instant::now();
        let mut k = 0usize;
        while t0.elapsed() < Duration::from_millis(2) {
            let v = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][k % 3];
            for i in 0..n {
                // SAFETY: the chunk stays mapped while `pool` lives, and
                // no chunk is allocated again until this loop ends
                unsafe { vector.add(i).write_volatile(v) };
            }
            k += 1;
        }
        out.rewrites += k as u64;
    }
    let _ = session.close().wait();
    out
}

#[test]
fn a_worker_that_rewrites_its_shared_gradient_after_each_put_cannot_make_the_weights_non_finite() {
    let (mut c, server) = Cluster::serving(
        "episodes = 100000000\nstop_when_solved = false\nworkers = 2",
        1,
    );
    let n = default_params();
    let (endpoint, run) = (c.endpoint(), c.run.clone());
    let stop = AtomicBool::new(false);
    let rt = process::runtime().unwrap();
    let session = rt.block_on(client(&endpoint, None));
    let sub = rt.block_on(progress_subscriber(&session, &run));
    // every weights message the server broadcasts, decoded: a non-finite
    // vector fails to decode
    let decoded = Arc::new(AtomicU64::new(0));
    let failed = Arc::new(AtomicU64::new(0));
    let (d2, f2, r2) = (decoded.clone(), failed.clone(), run.clone());
    let _weights = session
        .declare_subscriber(proto::keys::weights(&run))
        .callback(move |s| {
            match proto::decode_weights(&s.payload().to_bytes(), &r2, Some(n)) {
                Ok(_) => d2.fetch_add(1, Ordering::SeqCst),
                Err(_) => f2.fetch_add(1, Ordering::SeqCst),
            };
        })
        .wait()
        .unwrap();
    let applied = |p: &proto::Progress, w: &str| p.gradients.get(w).copied().unwrap_or(0);
    let before = rt.block_on(progress_on(&sub, &run, 60, "w0 trains", |p| {
        applied(p, "w0") > 0
    }));
    let (done, after) = std::thread::scope(|s| {
        let r = s.spawn(|| rogue(&endpoint, &run, n, &stop));
        let after = rt.block_on(progress_on(&sub, &run, 60, "8 s beside the rogue", |p| {
            p.elapsed_s >= before.elapsed_s + 8.0
        }));
        stop.store(true, Ordering::SeqCst);
        (r.join().unwrap(), after)
    });
    let refused = after.rejected.non_finite - before.rejected.non_finite;
    let harmless = applied(&after, ROGUE);
    let shm = after.shm_gradients - before.shm_gradients;
    eprintln!(
        "rogue: {} gradients put in shared memory, {} passes of NaN/∞ over them; the server: {shm} gradients read from shared memory, {refused} refused as non-finite, {harmless} applied, {} shed; weights messages {} decoded, {} not",
        done.sent,
        done.rewrites,
        after.rejected.shed - before.rejected.shed,
        decoded.load(Ordering::SeqCst),
        failed.load(Ordering::SeqCst),
    );
    // the fault was real: the rogue's gradients came through shared memory
    // and its rewrites reached what the server read
    assert!(done.sent >= 100 && done.rewrites >= done.sent, "{done:?}");
    assert!(
        shm >= done.sent / 2,
        "{shm} of {} through shared memory",
        done.sent
    );
    assert!(refused > 0, "no rewrite landed before the server's copy");
    // every rewrite that landed was refused; the rest applied what was checked
    assert_eq!(
        after.rejected.malformed + after.rejected.wrong_length,
        before.rejected.malformed + before.rejected.wrong_length
    );
    let shed = after.rejected.shed - before.rejected.shed;
    assert!(refused + harmless + shed <= done.sent);
    assert!(
        refused + harmless + shed >= done.sent * 9 / 10,
        "the server lost track of the rogue's gradients"
    );
    // the weights stayed finite, and the real worker trained on
    assert!(decoded.load(Ordering::SeqCst) > 0);
    assert_eq!(
        failed.load(Ordering::SeqCst),
        0,
        "a weights message did not decode"
    );
    let end = rt.block_on(progress_on(
        &sub,
        &run,
        30,
        "w0 trains after the rogue",
        |p| applied(p, "w0") > applied(&after, "w0"),
    ));
    assert!(end.version > after.version);
    rt.block_on(async { session.close().await }).unwrap();
    c.procs[server].terminate();
    let s = c.wait_summary(60);
    assert!(s.episodes > 0, "{s:?}");
}
