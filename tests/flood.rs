//! Floods: a client that sends valid gradients as fast as its link takes
//! them, with the server's live incarnation and current version (so that
//! each would be applied), beside two real workers. The server's inbox serves
//! the workers in turn and keeps each one's queue short: the real workers
//! keep training at a bounded fraction of their unflooded rate, and the
//! server's memory stays bounded.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use crate::util::*;

/// Resident memory of `pid` in MiB.
fn rss_mib(pid: u32) -> f64 {
    biped::soak::rss_kib(pid).map_or(0.0, |kb| kb as f64 / 1024.0)
}

fn applied(p: &proto::Progress, w: &str) -> u64 {
    p.gradients.get(w).copied().unwrap_or(0)
}

#[test]
fn a_client_flooding_gradients_cannot_starve_the_workers_nor_grow_the_server() {
    let (c, server) = Cluster::serving(ENDLESS, 2);
    let pid = c.procs[server].pid();
    let n = default_params();
    let run = c.run.clone();
    let endpoint = c.endpoint();
    let rt = process::runtime().unwrap();
    rt.block_on(async {
        let session = client(&endpoint, None).await;
        wait_alive(&session, &run, "worker", 2, 60).await;
        let sub = progress_subscriber(&session, &run).await;
        let both = |p: &proto::Progress| applied(p, "w0") > 0 && applied(p, "w1") > 0;
        let p0 = progress_on(&sub, &run, 60, "both workers train", both).await;
        // the unflooded rate: 8 s of the server's own clock
        let p1 = progress_on(&sub, &run, 30, "8 s of training", |p| {
            p.elapsed_s >= p0.elapsed_s + 8.0
        })
        .await;
        let dt1 = p1.elapsed_s - p0.elapsed_s;
        let base = |w: &str| (applied(&p1, w) - applied(&p0, w)) as f64 / dt1;
        let rss0 = rss_mib(pid);

        // the flooder (biped::flood) follows the live version from the
        // weights it receives
        let stop = Arc::new(AtomicBool::new(false));
        let sent = Arc::new(AtomicU64::new(0));
        let flood_net = net::NetConfig {
            connect: endpoint.clone(),
            ..net::NetConfig::default()
        };
        let flooder =
            biped::flood::spawn(&flood_net, &run, n, stop.clone(), sent.clone()).unwrap();
        // 2 s to build the backlog, then 10 s measured
        let p2 = progress_on(&sub, &run, 30, "2 s of flood", |p| {
            p.elapsed_s >= p1.elapsed_s + 2.0
        })
        .await;
        let sent2_at = sent.load(Ordering::SeqCst);
        let mut rss_max = rss_mib(pid);
        let p3 = progress_on(&sub, &run, 40, "10 s of flood", |p| {
            rss_max = rss_max.max(rss_mib(pid));
            p.elapsed_s >= p2.elapsed_s + 10.0
        })
        .await;
        let flood_sent = sent.load(Ordering::SeqCst) - sent2_at;
        stop.store(true, Ordering::SeqCst);
        flooder.join().unwrap().unwrap();
        let dt3 = p3.elapsed_s - p2.elapsed_s;
        let during = |w: &str| (applied(&p3, w) - applied(&p2, w)) as f64 / dt3;
        let flood_rate = flood_sent as f64 / dt3;
        let flood_applied = (applied(&p3, biped::flood::FLOOD_ID)
            - applied(&p2, biped::flood::FLOOD_ID)) as f64
            / dt3;
        let real = during("w0") + during("w1");
        eprintln!(
            "flood: unflooded w0 {:.0}/s w1 {:.0}/s; flooded w0 {:.0}/s w1 {:.0}/s; the flooder sent {flood_rate:.0}/s, {flood_applied:.0}/s applied; real workers' share {:.2}; shed {}; server RSS {rss0:.0} -> max {rss_max:.0} MiB",
            base("w0"),
            base("w1"),
            during("w0"),
            during("w1"),
            real / (real + flood_applied),
            p3.rejected.shed,
        );
        // the flood is a flood: the flooder offers the server more than it
        // takes from it, and more than the real workers' whole unflooded
        // rate (a real worker sends a gradient per walker's segment, 8 a
        // round, so one client cannot reach the 20× of a worker the issue
        // asked for on this 2-core machine; overload is what matters)
        let ratio = flood_rate / during("w0").max(during("w1"));
        eprintln!("flood: the flooder sent {ratio:.1}× the busier real worker's rate");
        assert!(
            flood_rate >= 1.5 * flood_applied && flood_rate > base("w0") + base("w1"),
            "not a flood: the flooder sent {flood_rate:.0}/s, {flood_applied:.0}/s of it applied"
        );
        // its backlog was shed, not queued
        assert!(p3.rejected.shed > 0, "{:?}", p3.rejected);
        // each real worker keeps at least 15 % of its unflooded rate (in
        // arrival order, behind the flooder's backlog, each would wait out
        // its 1-s sync after every gradient: a few per second, under 1 %;
        // served in turn while the whole suite loaded 2 cores, 24 % was seen)
        for w in ["w0", "w1"] {
            assert!(
                during(w) >= 0.15 * base(w),
                "{w}: {:.0}/s flooded vs {:.0}/s",
                during(w),
                base(w)
            );
        }
        // and the server's memory stays bounded: the flooder's queue holds
        // at most the gradients a worker keeps in flight + 4 (12 of 0.5 MB at
        // the defaults)
        assert!(
            rss_max - rss0 <= 100.0,
            "server RSS grew from {rss0:.0} to {rss_max:.0} MiB"
        );
        session.close().await.unwrap();
    });
}
