//! A run directory, `runs/<name>/`, and the typed files in it:
//!
//! | file | written by | type |
//! |---|---|---|
//! | `config.toml` | whoever creates the run (`biped train`, a param-server given `--config`) | [`RunConfig`] |
//! | `metrics.jsonl` | the param-server or the in-process driver (`a3c::local`, through `lab::learn`), one line per counted episode | [`MetricLine`] |
//! | `judged.jsonl` | the same, one line per judgement | [`JudgedLine`] |
//! | `summary.json` | the same, at the end | [`Summary`] |
//! | `model.safetensors` | the same, when the cycle completes | `agent::model` |
//! | `checkpoints/` | the param-server and the in-process driver ([`RunDir::save_checkpoint`]) | `agent::checkpoint` |
//! | `logs/` | `biped train`'s supervisor | text |

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::error::RunError;
use run_config::RunConfig;

/// One line of `metrics.jsonl`: one counted episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetricLine {
    /// Global episode number, from 1.
    pub episode: u64,
    /// Worker id.
    pub worker: String,
    /// Reward.
    pub reward: f64,
    /// Steps attempted.
    pub steps: u64,
    /// How it ended.
    pub end: proto::EpisodeEnd,
    /// Mean step time (s).
    pub mean_step_time: f64,
    /// Weights version at the learner when counted.
    pub version: u64,
    /// The worker's segment length.
    #[serde(default)]
    pub period: u32,
    /// Seconds since this learner (server incarnation) started.
    #[serde(default)]
    pub t: f64,
}

impl MetricLine {
    /// The line of episode number `episode`, reported by `worker`, counted
    /// at weights `version`, `t` seconds after the learner started.
    pub fn of(
        episode: u64,
        worker: &str,
        version: u64,
        t: f64,
        rep: &proto::EpisodeReport,
    ) -> Self {
        Self {
            episode,
            worker: worker.to_string(),
            reward: rep.reward,
            steps: rep.steps,
            end: rep.end,
            mean_step_time: rep.mean_step_time,
            version,
            period: rep.period,
            t,
        }
    }
}

/// One line of `judged.jsonl`: one judgement of the deterministic policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JudgedLine {
    /// Episodes counted when it was made.
    pub episode: u64,
    /// Weights version judged.
    pub version: u64,
    /// Steps walked.
    pub steps: u64,
    /// Environment steps in the gradients applied to the judged weights
    /// (this incarnation's).
    #[serde(default)]
    pub env_steps: u64,
    /// Seconds since the learner started.
    #[serde(default)]
    pub seconds: f64,
}

/// `summary.json`: what a run (or one server incarnation of it) left.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Run id.
    #[serde(default)]
    pub run: String,
    /// Whether it was learnt in one process (`biped train --in-process`,
    /// `biped experiments`).
    #[serde(default)]
    pub in_process: bool,
    /// Episodes counted.
    pub episodes: u64,
    /// Final weights version.
    pub version: u64,
    /// Environment steps simulated (this incarnation).
    #[serde(default)]
    pub steps: u64,
    /// Episodes counted when a judged policy first walked the goal.
    pub solved_at: Option<u64>,
    /// Environment steps in the gradients applied to the weights that
    /// walked then: the steps it took to learn them, where `steps` goes on
    /// counting while the judge walks (none when this incarnation resumed
    /// a run solved before).
    #[serde(default)]
    pub solved_env_steps: Option<u64>,
    /// First episode at the target reward.
    pub first_at_target: Option<u64>,
    /// Steps the saved model walked when judged.
    #[serde(alias = "best_judged_steps")]
    pub model_judged_steps: Option<u64>,
    /// Whether the cycle completed (false: stopped by a shutdown).
    pub completed: bool,
    /// Version and episodes this incarnation resumed from, if any.
    #[serde(default)]
    pub resumed_from: Option<(u64, u64)>,
    /// Dropped messages.
    #[serde(default)]
    pub rejected: proto::Rejections,
    /// Messages each worker refused (weights, control), as last reported.
    #[serde(default)]
    pub worker_dropped: std::collections::BTreeMap<String, u64>,
    /// Wall time of this incarnation (s).
    #[serde(default)]
    pub wall_s: f64,
}

/// A run directory: every path in it, and the only code that reads or
/// writes its typed files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunDir {
    root: PathBuf,
}

fn io(action: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> RunError {
    let path = path.to_path_buf();
    move |source| RunError::Io {
        action,
        path,
        source,
    }
}

/// Writes `bytes` to `path` through a temporary file (`.<name>.tmp`) and a
/// rename, so that a reader never sees half a file; fsyncs the file, then
/// the directory (so that the rename survives a crash). A failed write
/// leaves no temporary file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RunError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    let r = (|| {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    if r.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    r.map_err(io("write", path))?;
    if let Some(dir) = path.parent().and_then(|d| fs::File::open(d).ok()) {
        let _ = dir.sync_all();
    }
    Ok(())
}

fn read_lines<T: DeserializeOwned>(path: &Path) -> Result<Vec<T>, RunError> {
    let text = fs::read_to_string(path).map_err(io("read", path))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|e| RunError::Parse {
                path: path.to_path_buf(),
                line: Some(i + 1),
                reason: e.to_string(),
            })
        })
        .collect()
}

fn lines_of<T: Serialize>(items: &[T]) -> String {
    let mut s = String::new();
    for it in items {
        // these types always serialise
        s.push_str(&serde_json::to_string(it).unwrap_or_default());
        s.push('\n');
    }
    s
}

impl RunDir {
    /// The run directory at `root`.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// `<run.dir>/<run.name>`.
    pub fn of(cfg: &RunConfig) -> Self {
        Self::new(PathBuf::from(&cfg.run.dir).join(&cfg.run.name))
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.root
    }

    /// Creates the directory (and its parents).
    pub fn create(&self) -> Result<(), RunError> {
        fs::create_dir_all(&self.root).map_err(io("create the run directory", &self.root))
    }

    /// `config.toml`.
    pub fn config_path(&self) -> PathBuf {
        self.root.join("config.toml")
    }
    /// `metrics.jsonl`.
    pub fn metrics_path(&self) -> PathBuf {
        self.root.join("metrics.jsonl")
    }
    /// `judged.jsonl`.
    pub fn judged_path(&self) -> PathBuf {
        self.root.join("judged.jsonl")
    }
    /// `summary.json`.
    pub fn summary_path(&self) -> PathBuf {
        self.root.join("summary.json")
    }
    /// `model.safetensors`.
    pub fn model_path(&self) -> PathBuf {
        self.root.join("model.safetensors")
    }
    /// `checkpoints/`.
    pub fn checkpoints(&self) -> PathBuf {
        self.root.join("checkpoints")
    }
    /// `logs/`.
    pub fn logs(&self) -> PathBuf {
        self.root.join("logs")
    }

    /// Creates the directory and writes `config.toml` (the resolved
    /// configuration) unless the same text is there already.
    pub fn write_config(&self, cfg: &RunConfig) -> Result<(), RunError> {
        self.create()?;
        let text = cfg.to_toml();
        let path = self.config_path();
        if fs::read_to_string(&path).is_ok_and(|t| t == text) {
            return Ok(());
        }
        write_atomic(&path, text.as_bytes())
    }

    /// Reads and validates `config.toml`.
    pub fn read_config(&self) -> Result<RunConfig, RunError> {
        crate::load_config(&self.config_path())
    }

    /// Every line of `metrics.jsonl`; an unparsable line is an error that
    /// names the file and line.
    pub fn read_metrics(&self) -> Result<Vec<MetricLine>, RunError> {
        read_lines(&self.metrics_path())
    }

    /// Lines in `metrics.jsonl` now (a live count: a half-written last line
    /// counts), 0 when absent.
    pub fn count_metrics(&self) -> u64 {
        fs::read(self.metrics_path())
            .map(|b| b.iter().filter(|&&c| c == b'\n').count() as u64)
            .unwrap_or(0)
    }

    /// Every line of `judged.jsonl`; `None` when there is none.
    pub fn read_judged(&self) -> Result<Option<Vec<JudgedLine>>, RunError> {
        let path = self.judged_path();
        if !path.exists() {
            return Ok(None);
        }
        read_lines(&path).map(Some)
    }

    /// `summary.json`.
    pub fn read_summary(&self) -> Result<Summary, RunError> {
        let path = self.summary_path();
        let text = fs::read_to_string(&path).map_err(io("read", &path))?;
        serde_json::from_str(&text).map_err(|e| RunError::Parse {
            path,
            line: None,
            reason: e.to_string(),
        })
    }

    /// Writes `summary.json` (atomically).
    pub fn write_summary(&self, s: &Summary) -> Result<(), RunError> {
        let text = serde_json::to_string_pretty(s).unwrap_or_default();
        write_atomic(&self.summary_path(), text.as_bytes())
    }

    /// Writes `model.safetensors` (atomically).
    pub fn write_model(&self, bytes: &[u8]) -> Result<(), RunError> {
        write_atomic(&self.model_path(), bytes)
    }

    /// Writes checkpoint `bytes` of weights `version` into `checkpoints/`
    /// (`ckpt-<version>.bin`, atomically) and removes all but the newest
    /// `keep` checkpoint files.
    pub fn save_checkpoint(
        &self,
        version: u64,
        bytes: &[u8],
        keep: usize,
    ) -> Result<PathBuf, RunError> {
        let dir = self.checkpoints();
        fs::create_dir_all(&dir).map_err(io("create", &dir))?;
        let path = dir.join(format!("ckpt-{version:012}.bin"));
        write_atomic(&path, bytes)?;
        let mut all = self.checkpoint_files();
        while all.len() > keep {
            let old = all.remove(0);
            let _ = fs::remove_file(old);
        }
        Ok(path)
    }

    /// The checkpoint files in `checkpoints/`, oldest first (none when
    /// the folder is missing).
    pub fn checkpoint_files(&self) -> Vec<PathBuf> {
        let Ok(rd) = fs::read_dir(self.checkpoints()) else {
            return Vec::new();
        };
        let mut all: Vec<PathBuf> = rd
            .flatten()
            .map(|e| e.path())
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("ckpt-") && n.ends_with(".bin"))
            })
            .collect();
        all.sort();
        all
    }

    /// Writes the whole of `metrics.jsonl` and `judged.jsonl` (in-process
    /// runs, which write them once at the end).
    pub fn write_lines(
        &self,
        metrics: &[MetricLine],
        judged: &[JudgedLine],
    ) -> Result<(), RunError> {
        write_atomic(&self.metrics_path(), lines_of(metrics).as_bytes())?;
        write_atomic(&self.judged_path(), lines_of(judged).as_bytes())
    }

    /// Appenders to `metrics.jsonl` and `judged.jsonl` (the param-server,
    /// which writes them as it counts).
    pub fn appenders(&self) -> Result<(Appender, Appender), RunError> {
        Ok((
            Appender::open(self.metrics_path())?,
            Appender::open(self.judged_path())?,
        ))
    }

    /// Removes the temporary files (`.<name>.tmp`) that an interrupted write
    /// left in the run directory and in `checkpoints/`; returns them.
    pub fn remove_stale_tmp(&self) -> Vec<PathBuf> {
        let mut removed = Vec::new();
        for d in [self.root.clone(), self.checkpoints()] {
            let Ok(entries) = fs::read_dir(&d) else {
                continue;
            };
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if name.starts_with('.')
                    && name.ends_with(".tmp")
                    && fs::remove_file(e.path()).is_ok()
                {
                    removed.push(e.path());
                }
            }
        }
        removed
    }

    /// Keeps the first `episodes` lines of `metrics.jsonl` (a resumed run
    /// recounts what came after its checkpoint).
    pub fn trim_metrics(&self, episodes: u64) -> Result<(), RunError> {
        let path = self.metrics_path();
        let Ok(text) = fs::read_to_string(&path) else {
            return Ok(());
        };
        let kept: Vec<&str> = text.lines().take(episodes as usize).collect();
        let mut out = kept.join("\n");
        if !out.is_empty() {
            out.push('\n');
        }
        write_atomic(&path, out.as_bytes())
    }

    /// `server.lock`: held by the one process that trains this run.
    pub fn lock_path(&self) -> PathBuf {
        self.root.join("server.lock")
    }

    /// Takes the run directory's lock (an OS file lock, released when the
    /// process ends however it ends), or says who holds it. The lock file
    /// names its holder (`pid <n>`).
    pub fn lock(&self) -> Result<RunLock, RunError> {
        use std::io::{Seek, Write};
        self.create()?;
        let path = self.lock_path();
        let mut file = fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(&path)
            .map_err(io("open", &path))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                let holder = fs::read_to_string(&path).unwrap_or_default();
                let holder = holder.trim();
                return Err(RunError::Locked {
                    path,
                    holder: if holder.is_empty() {
                        "unknown".into()
                    } else {
                        holder.to_string()
                    },
                });
            }
            Err(fs::TryLockError::Error(e)) => return Err(io("lock", &path)(e)),
        }
        file.set_len(0).map_err(io("write", &path))?;
        file.rewind().map_err(io("write", &path))?;
        writeln!(file, "pid {}", std::process::id()).map_err(io("write", &path))?;
        Ok(RunLock { _file: file })
    }

    /// Keeps only the judgements made at or before `episodes` episodes.
    pub fn trim_judged(&self, episodes: u64) -> Result<(), RunError> {
        let path = self.judged_path();
        let Ok(text) = fs::read_to_string(&path) else {
            return Ok(());
        };
        let mut out = String::new();
        for l in text.lines() {
            let keep = serde_json::from_str::<JudgedLine>(l).is_ok_and(|j| j.episode <= episodes);
            if keep {
                out.push_str(l);
                out.push('\n');
            }
        }
        if out.len() == text.len() {
            return Ok(());
        }
        write_atomic(&path, out.as_bytes())
    }
}

/// Appends typed lines to one JSON-lines file of a run directory.
#[derive(Debug)]
pub struct Appender {
    path: PathBuf,
    file: fs::File,
    // lines not yet on disk (a full disk), oldest first
    pending: std::collections::VecDeque<String>,
    lost: u64,
}

/// Lines an [`Appender`] keeps in memory while the disk refuses them; past
/// this the oldest are lost (and counted).
pub const MAX_PENDING_LINES: usize = 100_000;

impl Appender {
    fn open(path: PathBuf) -> Result<Self, RunError> {
        let file = fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(io("open", &path))?;
        Ok(Self {
            path,
            file,
            pending: Default::default(),
            lost: 0,
        })
    }

    /// Appends one line, after any the disk refused before. On an error
    /// (a full disk) the file is cut back to its last whole line and the
    /// line is kept to be written by the next `push` or [`Self::retry`].
    pub fn push<T: Serialize>(&mut self, line: &T) -> Result<(), RunError> {
        let mut s = serde_json::to_string(line).unwrap_or_default();
        s.push('\n');
        if self.pending.len() >= MAX_PENDING_LINES {
            self.pending.pop_front();
            self.lost += 1;
        }
        self.pending.push_back(s);
        self.retry()
    }

    /// Writes the lines kept back, oldest first.
    pub fn retry(&mut self) -> Result<(), RunError> {
        while let Some(s) = self.pending.front() {
            let before = self.file.metadata().map(|m| m.len()).ok();
            if let Err(e) = self.file.write_all(s.as_bytes()) {
                // no half line stays behind
                if let Some(len) = before {
                    let _ = self.file.set_len(len);
                }
                return Err(io("append to", &self.path)(e));
            }
            self.pending.pop_front();
        }
        Ok(())
    }

    /// Lines waiting for the disk.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Lines lost because more than [`MAX_PENDING_LINES`] waited.
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Flushes to the disk.
    pub fn sync(&mut self) -> Result<(), RunError> {
        self.file.sync_data().map_err(io("sync", &self.path))
    }
}

/// The run directory's lock, held until dropped (or the process ends).
#[derive(Debug)]
pub struct RunLock {
    _file: fs::File,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_process_at_a_time_holds_a_run_directory() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = RunDir::new(tmp.path().join("r"));
        dir.create().unwrap();
        let held = dir.lock().unwrap();
        // a second holder is refused, with the first one named (flock
        // locks are per open file, so this is refused within one process too)
        let e = dir.lock().unwrap_err();
        assert!(matches!(e, RunError::Locked { .. }), "{e}");
        let msg = e.to_string();
        assert!(
            msg.contains(&format!("pid {}", std::process::id())) && msg.contains("already running"),
            "{msg}"
        );
        drop(held);
        let _again = dir.lock().unwrap();
    }

    fn line(e: u64) -> MetricLine {
        MetricLine {
            episode: e,
            worker: "w0".into(),
            reward: e as f64,
            steps: e + 1,
            end: proto::EpisodeEnd::Backward,
            mean_step_time: 0.5,
            version: 2 * e,
            period: 10,
            t: 0.25,
        }
    }

    #[test]
    fn lines_round_trip_and_bad_lines_name_file_and_line() {
        let tmp = tempfile::tempdir().unwrap();
        let d = RunDir::new(tmp.path().join("r"));
        d.create().unwrap();
        let ms: Vec<MetricLine> = (1..=3).map(line).collect();
        let js = vec![JudgedLine {
            episode: 5,
            version: 9,
            steps: 12,
            env_steps: 340,
            seconds: 1.5,
        }];
        d.write_lines(&ms, &js).unwrap();
        assert_eq!(d.read_metrics().unwrap(), ms);
        assert_eq!(d.read_judged().unwrap(), Some(js));
        assert_eq!(d.count_metrics(), 3);
        d.trim_metrics(2).unwrap();
        assert_eq!(d.read_metrics().unwrap(), ms[..2]);
        let (mut m, _) = d.appenders().unwrap();
        m.push(&line(3)).unwrap();
        assert_eq!(d.read_metrics().unwrap(), ms);
        fs::write(d.metrics_path(), "{\"episode\":1}\n").unwrap();
        let e = d.read_metrics().unwrap_err().to_string();
        assert!(
            e.contains("metrics.jsonl line 1") && e.contains("missing field"),
            "{e}"
        );
        fs::remove_file(d.judged_path()).unwrap();
        assert_eq!(d.read_judged().unwrap(), None);
        // no temporary file is left behind
        let names: Vec<String> = fs::read_dir(d.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(names.iter().all(|n| !n.ends_with(".tmp")), "{names:?}");
    }

    #[test]
    fn summaries_of_both_writers_read_back() {
        let tmp = tempfile::tempdir().unwrap();
        let d = RunDir::new(tmp.path());
        // an in-process summary as the previous version wrote it
        fs::write(
            d.summary_path(),
            r#"{"run":"a","in_process":true,"completed":true,"episodes":7,"version":30,"steps":99,"first_at_target":null,"solved_at":5,"best_judged_steps":5500}"#,
        )
        .unwrap();
        let s = d.read_summary().unwrap();
        assert_eq!(
            (s.in_process, s.episodes, s.solved_at, s.model_judged_steps),
            (true, 7, Some(5), Some(5500))
        );
        d.write_summary(&s).unwrap();
        assert_eq!(d.read_summary().unwrap(), s);
        fs::write(d.summary_path(), "{").unwrap();
        let e = d.read_summary().unwrap_err().to_string();
        assert!(e.contains("summary.json"), "{e}");
    }

    #[test]
    fn the_config_is_written_once_and_reads_back() {
        let tmp = tempfile::tempdir().unwrap();
        let d = RunDir::new(tmp.path().join("x"));
        let cfg = RunConfig::default();
        d.write_config(&cfg).unwrap();
        let m0 = fs::metadata(d.config_path()).unwrap().modified().unwrap();
        d.write_config(&cfg).unwrap();
        assert_eq!(
            fs::metadata(d.config_path()).unwrap().modified().unwrap(),
            m0
        );
        assert_eq!(d.read_config().unwrap(), cfg);
        fs::write(d.config_path(), "[train]\nepisodez = 1\n").unwrap();
        let e = d.read_config().unwrap_err().to_string();
        assert!(
            e.contains("config.toml") && e.contains("train.episodez"),
            "{e}"
        );
    }

    #[test]
    fn stale_temporary_files_are_removed_and_nothing_else() {
        let tmp = tempfile::tempdir().unwrap();
        let d = RunDir::new(tmp.path());
        fs::create_dir_all(d.checkpoints()).unwrap();
        for f in [
            ".model.safetensors.tmp",
            "checkpoints/.ckpt-000000000007.bin.tmp",
        ] {
            fs::write(tmp.path().join(f), "half").unwrap();
        }
        fs::write(d.metrics_path(), "").unwrap();
        fs::write(d.checkpoints().join("ckpt-000000000007.bin"), "x").unwrap();
        let mut gone = d.remove_stale_tmp();
        gone.sort();
        assert_eq!(gone.len(), 2, "{gone:?}");
        assert!(d.metrics_path().exists());
        assert!(d.checkpoints().join("ckpt-000000000007.bin").exists());
        assert!(d.remove_stale_tmp().is_empty());
    }
}
