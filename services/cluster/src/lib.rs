//! A local-cluster supervisor: a param-server and worker processes of the
//! `biped` executable on this host, on one run directory, each with its log
//! file; stopped with SIGTERM, waited for with a bound, or killed. Used by
//! `biped train`, `biped soak` and the end-to-end tests.
//!
//! Children read the run's configuration from the run directory's
//! `config.toml` (`--run-dir`), which the caller writes once.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use runs::RunDir;

/// A free TCP port on loopback (the OS picks one; it is free when this
/// returns, as good as any such helper can do).
pub fn free_port() -> Result<u16> {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .context("no free port on 127.0.0.1")
}

/// Points `cfg`'s `[net]` at a free loopback port: the server listens
/// there and the workers connect there. Returns the port.
pub fn on_free_port(cfg: &mut run_config::RunConfig) -> Result<u16> {
    let port = free_port()?;
    cfg.net.listen = format!("tcp/127.0.0.1:{port}");
    cfg.net.connect = cfg.net.listen.clone();
    Ok(port)
}

/// One child process and its log; killed (SIGKILL) when dropped while still
/// running.
#[derive(Debug)]
pub struct Proc {
    /// What it is (`server`, `w0`, …).
    pub name: String,
    /// Its log file (stdout and stderr).
    pub log: PathBuf,
    child: Child,
}

impl Proc {
    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Whether it has not exited yet.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// SIGTERM (a clean stop: the server writes a last checkpoint).
    pub fn terminate(&mut self) {
        if self.running() {
            let _ = Command::new("kill")
                .args(["-TERM", &self.child.id().to_string()])
                .stderr(Stdio::null())
                .status();
        }
    }

    /// SIGKILL, and reaps it.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Waits up to `within` for it to exit; returns whether it did.
    fn exited_within(&mut self, within: Duration) -> bool {
        let t0 = Instant::now();
        while t0.elapsed() < within {
            if !self.running() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }

    /// Waits up to `within` for it to exit, then kills it; returns whether
    /// it exited by itself.
    pub fn wait_or_kill(&mut self, within: Duration) -> bool {
        if self.exited_within(within) {
            return true;
        }
        self.kill();
        false
    }

    /// Waits up to `grace` for it to exit by itself, then stops it with
    /// SIGTERM, waits up to `bound` more and kills it; returns whether it
    /// exited by itself within `grace`. For a worker whose server has
    /// ended: one that joined after the server's stop never heard it.
    pub fn stop_after(&mut self, grace: Duration, bound: Duration) -> bool {
        if self.exited_within(grace) {
            return true;
        }
        self.terminate();
        self.wait_or_kill(bound);
        false
    }

    /// Its exit status, once it has exited.
    pub fn exit_status(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// The last `n` lines of its log.
    pub fn tail(&self, n: usize) -> String {
        let text = fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(n)..].join("\n")
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.running() {
            self.kill();
        }
    }
}

/// Starts `biped` children on one run directory.
#[derive(Debug, Clone)]
pub struct Supervisor {
    exe: PathBuf,
    run: RunDir,
    logs: PathBuf,
    env: Vec<(String, String)>,
}

impl Supervisor {
    /// Children of `exe` on `run` (whose `config.toml` must exist before
    /// any starts), logging into `<run>/logs/`.
    pub fn new(exe: impl Into<PathBuf>, run: RunDir) -> Self {
        let logs = run.logs();
        Self {
            exe: exe.into(),
            run,
            logs,
            env: Vec::new(),
        }
    }

    /// Logs into `dir` instead.
    pub fn logs_in(mut self, dir: impl Into<PathBuf>) -> Self {
        self.logs = dir.into();
        self
    }

    /// Sets an environment variable of every child.
    pub fn env(mut self, key: &str, value: &str) -> Self {
        self.env.push((key.into(), value.into()));
        self
    }

    /// The run directory.
    pub fn run_dir(&self) -> &RunDir {
        &self.run
    }

    /// The log directory.
    pub fn logs(&self) -> &Path {
        &self.logs
    }

    /// Starts `biped <args>` as `name`, appending to `<logs>/<log>.log`.
    pub fn spawn(&self, name: &str, log: &str, args: &[&str]) -> Result<Proc> {
        fs::create_dir_all(&self.logs)
            .with_context(|| format!("cannot create {}", self.logs.display()))?;
        let log = self.logs.join(format!("{log}.log"));
        let out = fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .with_context(|| format!("cannot open {}", log.display()))?;
        let err = out.try_clone()?;
        let mut cmd = Command::new(&self.exe);
        cmd.args(args).stdin(Stdio::null()).stdout(out).stderr(err);
        for (k, v) in &self.env {
            cmd.env(k, v);
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("cannot start {}", self.exe.display()))?;
        Ok(Proc {
            name: name.into(),
            log,
            child,
        })
    }

    fn dir_arg(&self) -> String {
        self.run.path().display().to_string()
    }

    /// `biped param-server --run-dir <run>` (plus `extra`), logging to
    /// `<log>.log`.
    pub fn server(&self, log: &str, extra: &[&str]) -> Result<Proc> {
        let dir = self.dir_arg();
        let mut args = vec!["param-server", "--run-dir", &dir];
        args.extend_from_slice(extra);
        self.spawn("server", log, &args)
    }

    /// `n` workers, `w0` … (`proto::keys::worker_id`, each logging to
    /// `<id>.log`): what `biped train` starts.
    pub fn workers(&self, n: usize) -> Result<Vec<Proc>> {
        (0..n)
            .map(|i| {
                let id = proto::keys::worker_id(i);
                self.worker(&id, &id, &[])
            })
            .collect()
    }

    /// `biped worker --run-dir <run> --id <id>` (plus `extra`), logging to
    /// `<log>.log`.
    pub fn worker(&self, id: &str, log: &str, extra: &[&str]) -> Result<Proc> {
        let dir = self.dir_arg();
        let mut args = vec!["worker", "--run-dir", &dir, "--id", id];
        args.extend_from_slice(extra);
        self.spawn(id, log, &args)
    }
}

/// The last `n` log lines of each of `procs`, headed by their names.
pub fn tails<'a>(procs: impl IntoIterator<Item = &'a Proc>, n: usize) -> String {
    let mut s = String::new();
    for p in procs {
        s.push_str(&format!("--- {} ---\n{}\n", p.name, p.tail(n)));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn children_log_stop_and_are_killed_when_they_do_not() {
        let tmp = tempfile::tempdir().unwrap();
        let sup = Supervisor::new("/bin/sh", RunDir::new(tmp.path())).env("GREETING", "hello");
        let mut p = sup
            .spawn("echo", "echo", &["-c", "echo $GREETING"])
            .unwrap();
        assert!(p.wait_or_kill(Duration::from_secs(10)));
        assert_eq!(p.tail(5), "hello");
        assert!(p.exit_status().unwrap().success());
        // SIGTERM stops a shell that waits
        let mut p = sup
            .spawn("sleeper", "sleeper", &["-c", "sleep 30"])
            .unwrap();
        assert!(p.running());
        p.terminate();
        assert!(p.wait_or_kill(Duration::from_secs(10)));
        // past its grace, one that would wait on is stopped by SIGTERM
        let mut p = sup.spawn("waiter", "waiter", &["-c", "sleep 30"]).unwrap();
        let t0 = Instant::now();
        assert!(!p.stop_after(Duration::from_millis(200), Duration::from_secs(10)));
        assert!(!p.running() && t0.elapsed() < Duration::from_secs(10));
        // one that exits within its grace is left to
        let mut p = sup.spawn("quick", "quick", &["-c", "exit 0"]).unwrap();
        assert!(p.stop_after(Duration::from_secs(10), Duration::from_secs(1)));
        assert!(p.exit_status().unwrap().success());
        // one that ignores SIGTERM is killed at the bound
        let mut p = sup
            .spawn(
                "stubborn",
                "stubborn",
                &["-c", "trap '' TERM; echo ready; sleep 30"],
            )
            .unwrap();
        let t0 = Instant::now();
        while p.tail(1) != "ready" {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "the shell never started"
            );
            std::thread::yield_now();
        }
        p.terminate();
        assert!(!p.wait_or_kill(Duration::from_millis(300)));
        assert!(!p.running());
        assert!(tails([&p], 3).starts_with("--- stubborn ---"));
    }
}
