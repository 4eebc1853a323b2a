//! TensorBoard event files in the run directory
//! (`events.out.tfevents.<secs>.<host>.<pid>`), which `tensorboard
//! --logdir runs` reads: every run's curves beside its `metrics.jsonl`.
//!
//! The format is TFRecord framing (`u64` length, masked CRC-32C of it, the
//! bytes, masked CRC-32C of them) around `tensorflow.Event` protobuf
//! messages. The three messages used are derived with `prost` here (their
//! field numbers are TensorFlow's `event.proto` and `summary.proto`), so
//! nothing needs `protoc`. A scalar's value is a `oneof` so that 0 is
//! written (proto3 omits a plain field at its default). The reader is
//! TensorBoard's own in the Python tests (`python/tests`); [`read`] here
//! decodes what [`EventWriter`] wrote, checking every checksum.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use prost::Message;

use crate::error::RunError;

/// `tensorflow.Event`, the fields written.
#[derive(Clone, PartialEq, prost::Message)]
struct Event {
    #[prost(double, tag = "1")]
    wall_time: f64,
    #[prost(int64, tag = "2")]
    step: i64,
    #[prost(oneof = "What", tags = "3, 5")]
    what: Option<What>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
enum What {
    #[prost(string, tag = "3")]
    FileVersion(String),
    #[prost(message, tag = "5")]
    Summary(Summary),
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, prost::Message)]
struct Summary {
    #[prost(message, repeated, tag = "1")]
    value: Vec<Value>,
}

/// `tensorflow.Summary.Value`, a scalar.
#[derive(Clone, PartialEq, prost::Message)]
struct Value {
    #[prost(string, tag = "1")]
    tag: String,
    #[prost(oneof = "Kind", tags = "2")]
    kind: Option<Kind>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
enum Kind {
    #[prost(float, tag = "2")]
    SimpleValue(f32),
}

/// TFRecord's masked CRC-32C.
fn masked_crc(bytes: &[u8]) -> u32 {
    let c = crc32c::crc32c(bytes);
    c.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One TFRecord around `data`.
fn record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc(data).to_le_bytes());
    out
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Appends scalar events to one new event file.
#[derive(Debug)]
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl EventWriter {
    /// A new event file in `dir` (each process, and each restart, writes
    /// its own; TensorBoard reads them all as one run).
    pub fn create(dir: &Path) -> Result<Self, RunError> {
        let host = std::fs::read_to_string("/etc/hostname")
            .ok()
            .map(|h| h.trim().to_string())
            .filter(|h| {
                !h.is_empty()
                    && h.chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '.')
            })
            .unwrap_or_else(|| "biped".into());
        let t = now();
        let path = dir.join(format!(
            "events.out.tfevents.{}.{host}.{}",
            t as u64,
            std::process::id()
        ));
        let io = |action, source| RunError::Io {
            action,
            path: path.clone(),
            source,
        };
        let file = OpenOptions::new()
            .create_new(true)
            .append(true)
            .open(&path)
            .map_err(|e| io("create the event file", e))?;
        let mut w = Self {
            path: path.clone(),
            out: BufWriter::new(file),
        };
        w.event(&Event {
            wall_time: t,
            step: 0,
            what: Some(What::FileVersion("brain.Event:2".into())),
        })?;
        w.flush()?;
        Ok(w)
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn event(&mut self, e: &Event) -> Result<(), RunError> {
        self.out
            .write_all(&record(&e.encode_to_vec()))
            .map_err(|source| RunError::Io {
                action: "write the event file",
                path: self.path.clone(),
                source,
            })
    }

    /// One event at `step` holding the scalars `values` (tag, value);
    /// non-finite values are left out (TensorBoard would plot nothing
    /// useful of them).
    pub fn scalars(&mut self, step: u64, values: &[(&str, f64)]) -> Result<(), RunError> {
        let value: Vec<Value> = values
            .iter()
            .filter(|(_, v)| v.is_finite())
            .map(|(tag, v)| Value {
                tag: tag.to_string(),
                kind: Some(Kind::SimpleValue(*v as f32)),
            })
            .collect();
        if value.is_empty() {
            return Ok(());
        }
        self.event(&Event {
            wall_time: now(),
            step: step.min(i64::MAX as u64) as i64,
            what: Some(What::Summary(Summary { value })),
        })
    }

    /// Writes what is buffered to the file.
    pub fn flush(&mut self) -> Result<(), RunError> {
        self.out.flush().map_err(|source| RunError::Io {
            action: "write the event file",
            path: self.path.clone(),
            source,
        })
    }
}

/// One scalar read back: step, tag, value.
pub type Scalar = (i64, String, f32);

/// Reads an event file's scalars, checking each record's checksums; a
/// truncated last record (a process killed mid-write) ends the list.
pub fn read(path: &Path) -> Result<Vec<Scalar>, RunError> {
    let bytes = std::fs::read(path).map_err(|source| RunError::Io {
        action: "read the event file",
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |at: usize, reason: &str| RunError::Parse {
        path: path.to_path_buf(),
        line: None,
        reason: format!("record at byte {at}: {reason}"),
    };
    let mut out = Vec::new();
    let mut at = 0usize;
    while bytes.len() - at >= 12 {
        let len_bytes = &bytes[at..at + 8];
        let crc = u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap_or_default());
        if crc != masked_crc(len_bytes) {
            return Err(bad(at, "the length's checksum does not match"));
        }
        let len = u64::from_le_bytes(len_bytes.try_into().unwrap_or_default());
        let Some(end) = usize::try_from(len)
            .ok()
            .and_then(|l| (at + 12).checked_add(l))
        else {
            return Err(bad(at, "a length past the end"));
        };
        if end + 4 > bytes.len() {
            break;
        }
        let data = &bytes[at + 12..end];
        let crc = u32::from_le_bytes(bytes[end..end + 4].try_into().unwrap_or_default());
        if crc != masked_crc(data) {
            return Err(bad(at, "the data's checksum does not match"));
        }
        let e = Event::decode(data).map_err(|e| bad(at, &e.to_string()))?;
        if let Some(What::Summary(s)) = e.what {
            for v in s.value {
                if let Some(Kind::SimpleValue(x)) = v.kind {
                    out.push((e.step, v.tag, x));
                }
            }
        }
        at = end + 4;
    }
    Ok(out)
}

/// Every scalar of every event file in `dir`, in file-name order (the
/// files of one process, then of its restart).
pub fn read_dir(dir: &Path) -> Result<Vec<Scalar>, RunError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|source| RunError::Io {
            action: "list",
            path: dir.to_path_buf(),
            source,
        })?
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("events.out.tfevents."))
        })
        .collect();
    files.sort();
    let mut out = Vec::new();
    for f in files {
        out.extend(read(&f)?);
    }
    Ok(out)
}

/// What a progress tick shows on the curves; a measure a trainer does not
/// have is `None` and not written.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tick {
    /// Gradients applied per second.
    pub updates_per_s: f64,
    /// Simulated steps per second.
    pub env_steps_per_s: f64,
    /// Mean staleness of recent gradients (versions).
    pub staleness_mean: Option<f64>,
    /// Steps walked at the last judgement.
    pub judged_steps: Option<u64>,
    /// σ of each action at the judge's start state.
    pub sigma: Vec<f64>,
    /// Mean loss terms per step.
    pub losses: Option<proto::Losses>,
    /// Mean reward of recent episodes.
    pub mean_reward: f64,
}

impl From<&proto::Progress> for Tick {
    fn from(p: &proto::Progress) -> Self {
        Self {
            updates_per_s: p.updates_per_s,
            env_steps_per_s: p.steps_per_s,
            staleness_mean: Some(p.staleness_mean),
            judged_steps: p.judged_steps,
            sigma: p.sigma.clone(),
            losses: p.losses,
            mean_reward: p.mean_reward,
        }
    }
}

/// The tags of σ, by action index (the variants' action order).
pub const SIGMA_TAGS: [&str; 3] = ["policy/sigma_vp", "policy/sigma_vk", "policy/sigma_sa"];

/// A run's curves: episodes at their episode number, progress ticks at
/// the episodes counted so far (so that every curve shares its x axis).
#[derive(Debug)]
pub struct Curves {
    w: EventWriter,
}

impl Curves {
    /// A new event file in `dir`.
    pub fn create(dir: &Path) -> Result<Self, RunError> {
        Ok(Self {
            w: EventWriter::create(dir)?,
        })
    }

    /// The event file.
    pub fn path(&self) -> &Path {
        self.w.path()
    }

    /// `episode/reward` and `episode/steps` of a counted episode.
    pub fn episode(&mut self, line: &crate::MetricLine) -> Result<(), RunError> {
        self.w.scalars(
            line.episode,
            &[
                ("episode/reward", line.reward),
                ("episode/steps", line.steps as f64),
            ],
        )
    }

    /// `judge/steps`: what the deterministic policy walked.
    pub fn judged(&mut self, line: &crate::JudgedLine) -> Result<(), RunError> {
        self.w
            .scalars(line.episode, &[("judge/steps", line.steps as f64)])
    }

    /// A progress tick after `episodes` episodes; flushes the file.
    pub fn tick(&mut self, episodes: u64, t: &Tick) -> Result<(), RunError> {
        let mut v: Vec<(&str, f64)> = vec![
            ("train/updates_per_s", t.updates_per_s),
            ("train/env_steps_per_s", t.env_steps_per_s),
            ("train/mean_reward", t.mean_reward),
        ];
        if let Some(s) = t.staleness_mean {
            v.push(("train/staleness", s));
        }
        if let Some(j) = t.judged_steps {
            v.push(("judge/last_steps", j as f64));
        }
        for (tag, s) in SIGMA_TAGS.iter().zip(&t.sigma) {
            v.push((tag, *s));
        }
        if let Some(l) = t.losses {
            v.push(("loss/policy", l.policy as f64));
            v.push(("loss/critic", l.critic as f64));
            v.push(("loss/entropy", l.entropy as f64));
        }
        self.w.scalars(episodes, &v)?;
        self.w.flush()
    }

    /// Writes what is buffered.
    pub fn flush(&mut self) -> Result<(), RunError> {
        self.w.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_is_castagnolis_and_masked_as_tfrecord_masks_it() {
        // the CRC-32C check value, and TensorFlow's masking of it
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
        // ((c >> 15) | (c << 17)) + 0xa282ead8 of it, worked out by hand
        assert_eq!(masked_crc(b"123456789"), 0xC78A_B0E5);
    }

    #[test]
    fn the_protobuf_bytes_are_tensorflows_field_numbers() {
        // Event{step: 3, summary{value{tag: "a", simple_value: 0.0}}}:
        // step is field 2 varint (0x10), summary field 5 bytes (0x2a),
        // value field 1 (0x0a), tag 1 (0x0a), simple_value field 2 fixed32
        // (0x15) — written although it is 0
        let e = Event {
            wall_time: 0.0,
            step: 3,
            what: Some(What::Summary(Summary {
                value: vec![Value {
                    tag: "a".into(),
                    kind: Some(Kind::SimpleValue(0.0)),
                }],
            })),
        };
        assert_eq!(
            e.encode_to_vec(),
            vec![0x10, 3, 0x2a, 10, 0x0a, 8, 0x0a, 1, b'a', 0x15, 0, 0, 0, 0]
        );
    }

    #[test]
    fn what_is_written_reads_back_and_a_flipped_byte_is_caught() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::create(dir.path()).unwrap();
        w.scalars(1, &[("x", 0.0), ("y", -2.5), ("nan", f64::NAN)])
            .unwrap();
        w.scalars(2, &[("x", 1.5)]).unwrap();
        w.flush().unwrap();
        let path = w.path().to_path_buf();
        assert!(path
            .file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .starts_with("events.out.tfevents."));
        let got = read(&path).unwrap();
        assert_eq!(
            got,
            vec![
                (1, "x".into(), 0.0),
                (1, "y".into(), -2.5),
                (2, "x".into(), 1.5)
            ]
        );
        let mut bytes = std::fs::read(&path).unwrap();
        // a truncated last record ends the list
        std::fs::write(&path, &bytes[..bytes.len() - 3]).unwrap();
        assert_eq!(read(&path).unwrap().len(), 2);
        let n = bytes.len();
        bytes[n - 8] ^= 0x40;
        std::fs::write(&path, &bytes).unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(e.contains("checksum does not match"), "{e}");
    }
}
