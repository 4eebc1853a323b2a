//! The one writer of a run's files while it trains: one line per counted
//! episode (`metrics.jsonl`), one per judgement (`judged.jsonl`), the
//! TensorBoard curves, `model.safetensors`, the checkpoints on their
//! schedule and, at the end, `summary.json`. The param-server and the
//! in-process runs (`biped train --in-process`, `biped experiments`) both
//! write through a [`RunWriter`]; what they write is encoded by the caller
//! (this crate builds neither candle nor zenoh).
//!
//! A write the disk refuses (a full disk) never stops training: the lines
//! are kept (up to [`crate::dir::MAX_PENDING_LINES`] per file), a refused
//! model is kept, and both are retried with a backoff ([`Disk`]); no
//! checkpoint is written while lines wait, so that a resume never leaves a
//! gap in the episode numbers. The curves are a view of the lines and of
//! the progress: the first write they refuse ends them, with a warning (a
//! torn record would end the file for every reader anyway).

use std::fmt::Display;
use std::time::{Duration, Instant};

use crate::dir::Appender;
use crate::tensorboard::Curves;
use run_config::TrainConfig;

use crate::{JudgedLine, MetricLine, RunDir, RunError, Summary};

/// The first wait after a refused write; it doubles up to [`MAX_BACKOFF`].
pub const MIN_BACKOFF: Duration = Duration::from_millis(100);
/// The longest wait between two tries of a refused write.
pub const MAX_BACKOFF: Duration = Duration::from_secs(30);
/// A disk that keeps refusing is logged at most this often.
pub const LOG_EVERY: Duration = Duration::from_secs(60);
/// Tries of the run's last files before [`RunWriter::finish`] gives up.
pub const FINISH_TRIES: u32 = 6;

/// Writes the disk refused: how many, when to try again, when it was last
/// logged.
#[derive(Debug, Default)]
pub struct Disk {
    failures: u64,
    last_log: Option<Instant>,
    next_try: Option<Instant>,
    backoff: Duration,
}

impl Disk {
    /// A write of `what` failed with `e`: counted, logged at most once a
    /// [`LOG_EVERY`], and the next try put off by the backoff.
    pub fn failed(&mut self, what: &str, e: &dyn Display) {
        self.failures += 1;
        if self.last_log.is_none_or(|t| t.elapsed() >= LOG_EVERY) {
            self.last_log = Some(Instant::now());
            tracing::warn!(
                "cannot write {what}: {e}; training goes on, what was not written is kept and retried ({} failed writes so far; logged at most once a minute)",
                self.failures
            );
        }
        self.backoff = (self.backoff * 2).clamp(MIN_BACKOFF, MAX_BACKOFF);
        self.next_try = Some(Instant::now() + self.backoff);
    }

    /// The writes went through: said once if some had failed.
    pub fn ok(&mut self) {
        if self.failures > 0 {
            tracing::info!(
                "the run directory takes writes again (after {} failed writes)",
                self.failures
            );
        }
        *self = Self::default();
    }

    /// How long to wait before the next try.
    pub fn backoff(&self) -> Duration {
        self.backoff
    }

    /// Whether the next try is due.
    pub fn due(&self) -> bool {
        self.next_try.is_none_or(|t| Instant::now() >= t)
    }

    /// Whether some write is failing.
    pub fn troubled(&self) -> bool {
        self.failures > 0
    }
}

/// What [`RunWriter::finish`] writes, encoded by the caller.
#[derive(Debug)]
pub struct Final {
    /// A last checkpoint: its weights version and bytes.
    pub checkpoint: Option<(u64, Vec<u8>)>,
    /// The model to write; `None` writes only one the disk refused before.
    pub model: Option<Vec<u8>>,
    /// `summary.json`.
    pub summary: Summary,
}

/// A run's files, written as it trains.
#[derive(Debug)]
pub struct RunWriter {
    dir: RunDir,
    metrics: Appender,
    judged: Appender,
    curves: Option<Curves>,
    disk: Disk,
    /// A model the disk refused, written at the next try.
    model: Option<Vec<u8>>,
    keep_checkpoints: usize,
    checkpoint_every: Duration,
    last_checkpoint: Instant,
    /// The weights version and episodes of the last checkpoint.
    checkpointed: (u64, u64),
}

impl RunWriter {
    /// Appends to `dir`'s lines (as they are: a resumed run trims them
    /// first, [`RunDir::trim_metrics`] and [`RunDir::trim_judged`]) and
    /// starts the curves; `at` is the version and episodes the run starts
    /// from, `train` gives the checkpoints' schedule.
    pub fn open(dir: RunDir, train: &TrainConfig, at: (u64, u64)) -> Result<Self, RunError> {
        let (metrics, judged) = dir.appenders()?;
        let curves = Curves::create(dir.path())
            .map_err(|e| tracing::warn!("no TensorBoard curves for this run: {e}"))
            .ok();
        Ok(Self {
            dir,
            metrics,
            judged,
            curves,
            disk: Disk::default(),
            model: None,
            keep_checkpoints: train.keep_checkpoints,
            checkpoint_every: train.checkpoint_every(),
            last_checkpoint: Instant::now(),
            checkpointed: at,
        })
    }

    /// A new run in `dir`: empties the lines an earlier run left there,
    /// then [`Self::open`] from the start.
    pub fn fresh(dir: RunDir, train: &TrainConfig) -> Result<Self, RunError> {
        dir.create()?;
        dir.trim_metrics(0)?;
        dir.trim_judged(0)?;
        Self::open(dir, train, (0, 0))
    }

    /// Writes to the curves while they take writes.
    fn curves(&mut self, write: impl FnOnce(&mut Curves) -> Result<(), RunError>) {
        if let Some(Err(e)) = self.curves.as_mut().map(write) {
            tracing::warn!("the TensorBoard curves of this run stop here: {e}");
            self.curves = None;
        }
    }

    /// A counted episode: its line (kept while the disk refuses it) and
    /// its curves.
    pub fn episode(&mut self, line: &MetricLine) {
        if let Err(e) = self.metrics.push(line) {
            self.disk.failed("metrics.jsonl", &e);
        }
        self.curves(|c| c.episode(line));
    }

    /// A recorded judgement: its line and its curve.
    pub fn judged(&mut self, line: &JudgedLine) {
        if let Err(e) = self.judged.push(line) {
            self.disk.failed("judged.jsonl", &e);
        }
        self.curves(|c| c.judged(line));
    }

    /// A progress tick on the curves (flushed).
    pub fn tick(&mut self, p: &proto::Progress) {
        self.curves(|c| c.tick(p.episodes, &p.into()));
    }

    /// A better model: written now, kept and retried if the disk refuses.
    pub fn model<E: Display>(&mut self, bytes: Result<Vec<u8>, E>) {
        match bytes {
            Ok(b) => {
                self.model = match self.dir.write_model(&b) {
                    Ok(()) => None,
                    Err(e) => {
                        self.disk.failed("model.safetensors", &e);
                        Some(b)
                    }
                }
            }
            Err(e) => self.disk.failed("model.safetensors", &e),
        }
    }

    /// Tries again what the disk refused, once its backoff has passed.
    pub fn retry_if_due(&mut self) {
        if !(self.disk.troubled() && self.disk.due()) {
            return;
        }
        let r = self
            .metrics
            .retry()
            .and_then(|()| self.judged.retry())
            .and_then(|()| match &self.model {
                Some(b) => self.dir.write_model(b),
                None => Ok(()),
            });
        match r {
            Ok(()) => {
                self.model = None;
                self.disk.ok();
            }
            Err(e) => self.disk.failed("the run directory", &e),
        }
    }

    /// Whether a checkpoint of the state `at` (its weights version and
    /// episodes) is due: `train.checkpoint_every_s` has passed since the
    /// last and the state moved on.
    pub fn checkpoint_due(&self, at: (u64, u64)) -> bool {
        self.last_checkpoint.elapsed() >= self.checkpoint_every && at != self.checkpointed
    }

    /// A checkpoint of the state `at`, encoded by `encode`, once every line
    /// it counts is on disk (synced first: a resume never leaves a gap in
    /// the episode numbers); returns whether one was written.
    pub fn checkpoint<E: Display>(
        &mut self,
        at: (u64, u64),
        encode: impl FnOnce() -> Result<Vec<u8>, E>,
    ) -> bool {
        if self.metrics.pending() != 0 {
            return false;
        }
        self.last_checkpoint = Instant::now();
        let r = self
            .sync_lines()
            .map_err(|e| e.to_string())
            .and_then(|()| encode().map_err(|e| e.to_string()))
            .and_then(|b| {
                self.dir
                    .save_checkpoint(at.0, &b, self.keep_checkpoints)
                    .map_err(|e| e.to_string())
            });
        match r {
            Ok(_) => {
                self.checkpointed = at;
                true
            }
            Err(e) => {
                self.disk.failed("a checkpoint", &e);
                false
            }
        }
    }

    fn sync_lines(&mut self) -> Result<(), RunError> {
        self.metrics.sync().and_then(|()| self.judged.sync())
    }

    /// The run's last files: every line kept back, synced; the last
    /// checkpoint; the model (`last.model`, else one the disk refused);
    /// the summary. Tries [`FINISH_TRIES`] times, a second apart, then
    /// gives up with the error.
    pub fn finish(&mut self, last: &Final) -> Result<(), RunError> {
        let mut tries = 1;
        loop {
            match self.finish_once(last) {
                Ok(()) => return Ok(()),
                Err(e) if tries < FINISH_TRIES => {
                    tries += 1;
                    self.disk.failed("the run's last files", &e);
                    std::thread::sleep(Duration::from_secs(1));
                }
                Err(e) => return Err(e),
            }
        }
    }

    fn finish_once(&mut self, last: &Final) -> Result<(), RunError> {
        self.metrics.retry()?;
        self.judged.retry()?;
        self.sync_lines()?;
        if let Some((version, bytes)) = &last.checkpoint {
            self.dir
                .save_checkpoint(*version, bytes, self.keep_checkpoints)?;
        }
        if let Some(b) = last.model.as_ref().or(self.model.as_ref()) {
            self.dir.write_model(b)?;
        }
        self.model = None;
        self.dir.write_summary(&last.summary)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(episode: u64) -> MetricLine {
        let rep = proto::EpisodeReport {
            index: 0,
            reward: 1.5,
            steps: 10,
            end: proto::EpisodeEnd::Backward,
            mean_step_time: 0.0,
            distance: 0.1,
            version: 0,
            period: 10,
            dropped: 0,
            fetches_failed: 0,
        };
        MetricLine::of(episode, "w0", 1, 0.0, &rep)
    }

    fn summary() -> Summary {
        serde_json::from_str(
            r#"{"episodes":1,"version":1,"solved_at":null,"first_at_target":null,"model_judged_steps":null,"completed":true}"#,
        )
        .expect("a summary")
    }

    #[test]
    fn a_fresh_writer_empties_what_an_earlier_run_left_and_appends_in_order() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = RunDir::new(tmp.path());
        let train = TrainConfig::default();
        let mut w = RunWriter::fresh(dir.clone(), &train).unwrap();
        w.episode(&line(1));
        w.episode(&line(2));
        drop(w);
        let mut w = RunWriter::fresh(dir.clone(), &train).unwrap();
        w.episode(&line(1));
        w.finish(&Final {
            checkpoint: Some((7, b"ck".to_vec())),
            model: Some(b"model".to_vec()),
            summary: summary(),
        })
        .unwrap();
        let lines = dir.read_metrics().unwrap();
        assert_eq!(lines.iter().map(|l| l.episode).collect::<Vec<_>>(), [1]);
        assert_eq!(std::fs::read(dir.model_path()).unwrap(), b"model");
        assert_eq!(dir.checkpoint_files().len(), 1);
        assert!(dir.read_summary().is_ok());
    }

    #[test]
    fn a_checkpoint_is_due_once_its_time_passed_and_the_state_moved_on() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = RunDir::new(tmp.path());
        let train = TrainConfig {
            checkpoint_every_s: 0.0,
            ..TrainConfig::default()
        };
        let mut w = RunWriter::fresh(dir.clone(), &train).unwrap();
        let enc = || Ok::<_, String>(b"ck".to_vec());
        assert!(!w.checkpoint_due((0, 0)), "the state it started at");
        assert!(w.checkpoint_due((3, 2)));
        assert!(w.checkpoint((3, 2), enc));
        assert!(!w.checkpoint_due((3, 2)), "nothing moved");
        assert!(!w.checkpoint((4, 2), || Err("cannot encode")));
        assert!(w.disk.troubled());
        assert_eq!(dir.checkpoint_files().len(), 1);
        let slow = TrainConfig {
            checkpoint_every_s: 3600.0,
            ..TrainConfig::default()
        };
        let w = RunWriter::fresh(dir, &slow).unwrap();
        assert!(!w.checkpoint_due((9, 9)), "not due for an hour");
    }
}
