//! Shared memory as users have it: an unprivileged user under the memlock
//! limit an ordinary Linux account gets (8 MiB), one under a limit that
//! holds no pool, what each process really locks against the plan, and
//! zenoh-shm's watchdog starved (a thread of the server's at the start and
//! at a rejoin, a worker's mid-run). Every fault is set up by the test
//! itself and checked; a test that cannot set it up fails.

use std::fs;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::util::*;

/// The unprivileged uid and gid the children drop to (`nobody`).
const NOBODY: u32 = 65534;
const MIB: u64 = 1 << 20;

/// `cmd` as an unprivileged user: uid and gid [`NOBODY`], no supplementary
/// groups and so no capabilities (std drops them with the uid), and an
/// `RLIMIT_MEMLOCK` of `memlock` bytes, soft and hard.
#[allow(unsafe_code)]
fn as_user(cmd: &mut Command, memlock: u64) -> &mut Command {
    cmd.uid(NOBODY).gid(NOBODY);
    let limit = rustix::process::Rlimit {
        current: Some(memlock),
        maximum: Some(memlock),
    };
    // SAFETY: the closure runs in the child between fork and exec and makes
    // one system call (rustix's setrlimit is the raw syscall: no allocation,
    // no lock, async-signal-safe)
    unsafe {
        cmd.pre_exec(move || {
            rustix::process::setrlimit(rustix::process::Resource::Memlock, limit)
                .map_err(std::io::Error::from)
        });
    }
    cmd
}

/// A folder the unprivileged user owns, holding a copy of the binary under
/// test and the repository's `configs/` (the user's checkout, wherever the
/// real one lies), and a free port.
struct UserHome {
    tmp: tempfile::TempDir,
    port: u16,
}

impl UserHome {
    fn new() -> Self {
        let tmp = tempfile::tempdir().expect("temp dir");
        let root = tmp.path();
        fs::copy(biped(), root.join("biped")).expect("copy the binary");
        let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
        fs::create_dir_all(root.join("configs")).unwrap();
        fs::copy(
            configs.join("default.toml"),
            root.join("configs/default.toml"),
        )
        .expect("copy configs/default.toml");
        for entry in walk(root) {
            std::os::unix::fs::chown(&entry, Some(NOBODY), Some(NOBODY)).expect("chown");
        }
        Self {
            tmp,
            port: cluster::free_port().expect("a free port"),
        }
    }

    fn path(&self) -> &Path {
        self.tmp.path()
    }

    /// `./biped train --listen … <extra>` as the user with `memlock`, to
    /// its end (at most `secs`: then stopped, and the test fails with its
    /// output and logs).
    fn train(&self, memlock: u64, extra: &[&str], secs: u64) -> Trained {
        let out = self.path().join("train.out");
        let err = self.path().join("train.err");
        let listen = format!("tcp/127.0.0.1:{}", self.port);
        let mut cmd = Command::new(self.path().join("biped"));
        cmd.args(["train", "--listen", &listen])
            .args(extra)
            .current_dir(self.path())
            .env("HOME", self.path())
            .env("RUST_BACKTRACE", "0")
            .env_remove("RUST_LOG")
            .stdin(Stdio::null())
            .stdout(fs::File::create(&out).unwrap())
            .stderr(fs::File::create(&err).unwrap());
        as_user(&mut cmd, memlock);
        let child = cmd.spawn().expect("biped train starts as the user");
        let status = wait_bounded(child, secs, || self.report(&out, &err));
        let read = |p: &PathBuf| fs::read_to_string(p).unwrap_or_default();
        Trained {
            ok: status,
            stdout: read(&out),
            stderr: read(&err),
            report: self.report(&out, &err),
            dir: runs::RunDir::new(self.path().join("runs/default")),
        }
    }

    /// train's output and every log of the run, for a failing assertion.
    fn report(&self, out: &Path, err: &Path) -> String {
        let mut s = String::new();
        for p in [out.to_path_buf(), err.to_path_buf()]
            .into_iter()
            .chain(walk(&self.path().join("runs/default/logs")))
        {
            if p.is_file() {
                s.push_str(&format!(
                    "--- {}\n{}\n",
                    p.display(),
                    fs::read_to_string(&p).unwrap_or_default()
                ));
            }
        }
        s
    }
}

/// What a user's `biped train` left.
struct Trained {
    ok: bool,
    stdout: String,
    stderr: String,
    report: String,
    dir: runs::RunDir,
}

impl Trained {
    /// It exited 0 with a completed, solved summary, and nothing in its
    /// logs says zenoh dropped shared-memory messages.
    fn assert_walks(&self) -> runs::Summary {
        assert!(self.ok, "train failed\n{}", self.report);
        assert!(self.stdout.contains("finished after"), "{}", self.report);
        let s = self.dir.read_summary().expect("a summary");
        assert!(
            s.completed && s.solved_at.is_some(),
            "{s:?}\n{}",
            self.report
        );
        assert!(
            !self.report.contains("could not read"),
            "zenoh dropped shared-memory messages\n{}",
            self.report
        );
        s
    }
}

/// Every path under `root`, `root` included.
fn walk(root: &Path) -> Vec<PathBuf> {
    let mut out = vec![root.to_path_buf()];
    if let Ok(rd) = fs::read_dir(root) {
        for e in rd.flatten() {
            out.extend(walk(&e.path()));
        }
    }
    out
}

/// Waits at most `secs` for `child` (SIGTERM, then SIGKILL past them: the
/// test then fails with `report`); returns whether it exited 0.
fn wait_bounded(mut child: Child, secs: u64, report: impl Fn() -> String) -> bool {
    let t0 = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("wait") {
            return status.success();
        }
        if t0.elapsed() > Duration::from_secs(secs) {
            let _ = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status();
            std::thread::sleep(Duration::from_secs(5));
            let _ = child.kill();
            let _ = child.wait();
            panic!("not finished within {secs} s\n{}", report());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn an_ordinary_user_with_the_8_mib_memlock_limit_trains_the_default_run_and_8_workers() {
    let _g = lock();
    let home = UserHome::new();
    let t = home.train(8 * MIB, &[], 180);
    t.assert_walks();
    // the plan was cut to the limit and said so once, on train's stderr
    assert!(
        t.stderr.contains("may lock 8.0 MiB") && t.stderr.contains("ulimit -l"),
        "{}",
        t.report
    );
    // the weights still go through shared memory
    assert!(t.stderr.contains("so: weights ("), "{}", t.report);
    // 8 worker processes (another run of the same home)
    let t = home.train(8 * MIB, &["--workers", "8", "--run", "eight"], 240);
    let t = Trained {
        dir: runs::RunDir::new(home.path().join("runs/eight")),
        ..t
    };
    let s = t.assert_walks();
    assert!(s.worker_dropped.len() <= 8, "{s:?}");
    let logs = fs::read_dir(home.path().join("runs/eight/logs"))
        .unwrap()
        .count();
    assert_eq!(logs, 9, "a server and 8 workers\n{}", t.report);
}

#[test]
fn under_a_memlock_limit_that_holds_no_pool_a_user_trains_over_the_network_and_is_told_why() {
    let _g = lock();
    let home = UserHome::new();
    let t = home.train(256 << 10, &[], 180);
    t.assert_walks();
    for said in [
        "may lock 0.2 MiB",
        "off: the memlock limit",
        "net.shared_memory = false",
    ] {
        assert!(t.stderr.contains(said), "no `{said}` in\n{}", t.report);
    }
}

/// The `VmLck` of process `pid`, in bytes.
fn locked(pid: u32) -> u64 {
    let status = fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let line = status.lines().find(|l| l.starts_with("VmLck:")).unwrap();
    line.split_whitespace()
        .nth(1)
        .unwrap()
        .parse::<u64>()
        .unwrap()
        * 1024
}

#[test]
fn what_each_process_locks_stays_within_the_plan_and_the_pools_are_real() {
    let mut c = Cluster::new(
        "episodes = 100000000\nstop_when_solved = false\nwait_for_workers = 3\nworkers = 3",
    );
    let server = c.server();
    let workers: Vec<usize> = (0..3).map(|i| c.worker(&format!("w{i}"))).collect();
    c.wait_episodes(60, 120);
    let cfg = runs::load_config(Path::new(&c.config())).unwrap();
    // as root nothing limits the plan: every pool at its roomiest
    let plan = net::shm::Plan::new(net::shm::Demand::of(&cfg), net::shm::Lockable::Unlimited);
    let (weights, grads) = (plan.weights.unwrap(), plan.gradients.unwrap());
    let s = locked(c.procs[server].pid());
    assert!(
        s <= plan.server_locks(),
        "the server locks {s} B, over the plan's {} B",
        plan.server_locks()
    );
    assert!(s >= net::shm::METADATA_BYTES + weights.bytes, "{s}");
    for w in workers {
        let l = locked(c.procs[w].pid());
        assert!(
            l <= plan.worker_locks(),
            "a worker locks {l} B, over the plan's {} B",
            plan.worker_locks()
        );
        assert!(l >= net::shm::METADATA_BYTES + grads.bytes, "{l}");
        eprintln!(
            "locked: server {s} B of the plan's {}, worker {l} B of {}",
            plan.server_locks(),
            plan.worker_locks()
        );
    }
    c.procs[server].terminate();
    c.wait_summary(60);
}

/// The thread of process `pid` whose name is `comm` (`/proc/PID/task/*/comm`),
/// waited for at most 10 s.
fn thread_named(pid: u32, comm: &str) -> u32 {
    let t0 = Instant::now();
    loop {
        for task in fs::read_dir(format!("/proc/{pid}/task")).unwrap().flatten() {
            let name = fs::read_to_string(task.path().join("comm")).unwrap_or_default();
            if name.trim_end() == comm {
                return task.file_name().to_str().unwrap().parse().unwrap();
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "process {pid} has no thread `{comm}`: the fault cannot be set up"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// zenoh-shm's watchdog confirmator thread (`Watchdog Confirmator`, cut to
/// the kernel's 15 characters).
const CONFIRMATOR: &str = "Watchdog Confir";

/// `chrt <policy> -p [<prio>] TID`, failing the test if it fails.
fn chrt(policy: &[&str], tid: u32) -> String {
    let prio: &[&str] = if policy.is_empty() { &[] } else { &["0"] };
    let out = Command::new("chrt")
        .args(policy)
        .arg("-p")
        .args(prio)
        .arg(tid.to_string())
        .output()
        .expect("chrt (util-linux) runs");
    assert!(
        out.status.success(),
        "chrt {policy:?} -p {tid}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Starves thread `tid` for `d`: SCHED_IDLE (checked) while six busy
/// threads of this test hold both cores, then SCHED_OTHER again.
fn starve(tid: u32, d: Duration) {
    chrt(&["-i"], tid);
    let policy = chrt(&[], tid);
    assert!(policy.contains("SCHED_IDLE"), "not starved: {policy}");
    let until = Instant::now() + d;
    let busy: Vec<_> = (0..6)
        .map(|_| {
            std::thread::spawn(move || {
                let mut x = 0u64;
                while Instant::now() < until {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                    std::hint::black_box(x);
                }
            })
        })
        .collect();
    for b in busy {
        b.join().unwrap();
    }
    chrt(&["-o"], tid);
}

#[test]
fn a_server_starved_of_its_watchdog_at_the_start_and_at_a_rejoin_trains_within_10_s() {
    let mut c = Cluster::new(
        "episodes = 100000000\nstop_when_solved = false\nwait_for_workers = 3\nworkers = 3",
    );
    let server = c.server();
    let spid = c.procs[server].pid();
    // the server writes its first weights into shared memory at once, and
    // holds them alone until workers come: starved, their watchdog fires
    let tid = thread_named(spid, CONFIRMATOR);
    let rt = process::runtime().unwrap();
    let (endpoint, run) = (c.endpoint(), c.run.clone());
    let session = rt.block_on(client(&endpoint, None));
    let sub = rt.block_on(progress_subscriber(&session, &run));
    let dead = |at_least: u64, what: &str| {
        rt.block_on(progress_on(&sub, &run, 10, what, |p| {
            p.weights_dead >= at_least
        }))
        .weights_dead
    };
    starve(tid, Duration::from_secs(3));
    let first = dead(1, "the server sees its weights' buffer die (the fault)");
    for i in 0..3 {
        c.worker(&format!("w{i}"));
    }
    c.wait_episodes(1, 10);
    // every worker killed; the server's weights starved again; new workers
    for i in 1..=3 {
        c.kill9(i);
    }
    let before = rt
        .block_on(progress_on(&sub, &run, 10, "a progress message", |_| true))
        .weights_dead;
    assert!(before >= first);
    starve(tid, Duration::from_secs(3));
    dead(
        before + 1,
        "the server sees its weights' buffer die again (the fault)",
    );
    let again = c.episodes();
    for i in 3..6 {
        c.worker(&format!("w{i}"));
    }
    c.wait_episodes(again + 1, 10);
    rt.block_on(async { session.close().await }).unwrap();
    c.procs[server].terminate();
    let s = c.wait_summary(60);
    assert!(s.episodes > again, "{s:?}");
}

#[test]
fn a_worker_starved_of_its_watchdog_mid_run_trains_on() {
    let mut c = Cluster::new(
        "episodes = 100000000\nstop_when_solved = false\nwait_for_workers = 2\nworkers = 2",
    );
    let server = c.server();
    let w0 = c.worker("w0");
    c.worker("w1");
    c.wait_episodes(20, 60);
    let tid = thread_named(c.procs[w0].pid(), CONFIRMATOR);
    let rt = process::runtime().unwrap();
    let (endpoint, run) = (c.endpoint(), c.run.clone());
    let (before, after) = rt.block_on(async {
        let session = client(&endpoint, None).await;
        let sub = progress_subscriber(&session, &run).await;
        let before = progress_on(&sub, &run, 30, "a progress message", |_| true).await;
        starve(tid, Duration::from_secs(3));
        let restored = progress_on(&sub, &run, 30, "a progress message", |_| true).await;
        let g = |p: &proto::Progress| p.gradients.get("w0").copied().unwrap_or(0);
        let after = progress_on(&sub, &run, 10, "w0 trains on within 10 s", |p| {
            g(p) > g(&restored) && p.episodes > restored.episodes
        })
        .await;
        session.close().await.unwrap();
        (before, after)
    });
    // what the starvation cost, for the record
    eprintln!(
        "w0 starved 3 s: shm reads the server failed {} -> {}, dead weights buffers {} -> {}, empty fetches {} -> {}",
        before.shm_read_failures,
        after.shm_read_failures,
        before.weights_dead,
        after.weights_dead,
        before.weights_fetch_failed,
        after.weights_fetch_failed
    );
    c.procs[server].terminate();
    let s = c.wait_summary(60);
    assert_eq!(c.episode_numbers(), (1..=s.episodes).collect::<Vec<_>>());
}

/// Children killed when dropped.
struct Children(Vec<Child>);

impl Drop for Children {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

#[test]
fn workers_beyond_the_plan_under_the_memlock_limit_move_to_the_link_and_it_is_said() {
    let _g = lock();
    // a plan for one worker of one walker, which fits 8 MiB with both pools
    // in f32; four workers join, so the server cannot map the pools of the
    // three it did not plan for
    let home = UserHome::new();
    let run = format!("u{}", home.port);
    let dir = home.path().join(&run);
    fs::create_dir_all(&dir).unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", home.port);
    fs::write(
        dir.join("config.toml"),
        format!(
            "[run]\nname = \"{run}\"\nseed = 3\ndir = \"{}\"\n\n[train]\nepisodes = 100000000\nstop_when_solved = false\nworkers = 1\nwalkers_per_worker = 1\nprogress_hz = 10.0\n\n[net]\nlisten = \"{endpoint}\"\nconnect = \"{endpoint}\"\n",
            home.path().display()
        ),
    )
    .unwrap();
    let cfg = runs::load_config(&dir.join("config.toml")).unwrap();
    let plan = net::shm::Plan::new(
        net::shm::Demand::of(&cfg),
        net::shm::Lockable::Bytes(8 * MIB),
    );
    assert!(plan.is_full(), "the premise: {plan:?}");
    for p in walk(home.path()) {
        std::os::unix::fs::chown(&p, Some(NOBODY), Some(NOBODY)).unwrap();
    }
    let spawn = |args: &[&str], log: &str| {
        let f = fs::File::create(home.path().join(log)).unwrap();
        std::os::unix::fs::chown(home.path().join(log), Some(NOBODY), Some(NOBODY)).unwrap();
        let mut cmd = Command::new(home.path().join("biped"));
        cmd.args(args)
            .env("HOME", home.path())
            .env("RUST_LOG", "info,zenoh=warn")
            .stdin(Stdio::null())
            .stdout(f.try_clone().unwrap())
            .stderr(f);
        as_user(&mut cmd, 8 * MIB)
            .spawn()
            .expect("starts as the user")
    };
    let d = dir.display().to_string();
    let mut kids = Children(vec![spawn(
        &["param-server", "--run-dir", &d],
        "server.log",
    )]);
    for i in 0..4 {
        let id = format!("w{i}");
        kids.0.push(spawn(
            &["worker", "--run-dir", &d, "--id", &id],
            &format!("{id}.log"),
        ));
    }
    let logs = || {
        let mut s = String::new();
        for name in ["server", "w0", "w1", "w2", "w3"] {
            let text =
                fs::read_to_string(home.path().join(format!("{name}.log"))).unwrap_or_default();
            s.push_str(&format!("--- {name}\n{text}\n"));
        }
        s
    };
    let rt = process::runtime().unwrap();
    let p = rt.block_on(async {
        let session = client(&endpoint, None).await;
        // every worker's gradients applied within 30 s: those the server
        // could not map moved to the link
        let p = progress_until(
            &session,
            &run,
            30,
            "all four workers' gradients applied",
            |p| (0..4).all(|i| p.gradients.get(&format!("w{i}")).copied().unwrap_or(0) > 0),
        )
        .await;
        session.close().await.unwrap();
        p
    });
    let text = logs();
    assert!(
        p.shm_read_failures > 0,
        "no failed read counted: {p:?}\n{text}"
    );
    assert!(
        text.contains("zenoh could not read") && text.contains("OS error 12"),
        "the server did not say it\n{text}"
    );
    assert!(
        text.contains("Sending them over the link for"),
        "no worker moved to the link\n{text}"
    );
    assert!(line_says(&p), "{p:?}");
}

/// The progress line says the gradients did not all come through shared
/// memory.
fn line_says(p: &proto::Progress) -> bool {
    p.shm_gradients_planned && p.shm_gradients < p.gradients.values().sum::<u64>()
}
