//! Parameter-server checkpoints as bytes: a header (magic, format version,
//! payload length, CRC-32) and a bincode payload. Writing them atomically is
//! the server's job; this module only guarantees that a truncated or
//! bit-flipped checkpoint is detected and named.

use serde::{Deserialize, Serialize};

use crate::error::AgentError;
use crate::networks::NetShape;
use crate::optim::Optimizer;

const MAGIC: &[u8; 4] = b"BPCK";
/// Format 2 added [`Checkpoint::learnt`]; format 1 files are still read.
const FORMAT: u32 = 2;
const HEADER: usize = 4 + 4 + 8 + 4;
/// Refuse payloads above this size (a corrupt length field must not make
/// the decoder allocate gigabytes).
const MAX_PAYLOAD: u64 = 1 << 30;

/// Everything the parameter server needs to continue a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Weights version (gradients applied).
    pub version: u64,
    /// Episodes counted.
    pub episodes: u64,
    /// Network sizes.
    pub shape: NetShape,
    /// Flat weights.
    pub weights: Vec<f32>,
    /// Optimizer with its moments.
    pub optimizer: Optimizer,
    /// The server's random state, opaque here.
    pub rng_state: Vec<u8>,
    /// Hash of the run's resolved config.
    pub config_hash: String,
    /// What the run has learnt by the judging rule: the best judged weights
    /// and the counters, so that a restart forgets none of them.
    pub learnt: Learnt,
    /// The run's resolved config (TOML) when it was written, so that a
    /// resume under another one can name the differences (empty in format 1).
    pub config: String,
}

/// The judging record's state ([`crate::Record`] without its rule).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Learnt {
    /// Best episode reward.
    pub best_reward: f64,
    /// First episode whose reward reached the target.
    pub first_at_target: Option<u64>,
    /// Steps walked at the latest judgement.
    pub judged_steps: Option<u64>,
    /// Best judged weights (steps walked, weights).
    pub best: Option<(u64, Vec<f32>)>,
    /// Episodes counted when a judged policy first walked the goal.
    pub solved_at: Option<u64>,
}

/// Format 1: a checkpoint without [`Learnt`].
#[derive(Deserialize)]
#[cfg_attr(test, derive(Serialize))]
struct CheckpointV1 {
    version: u64,
    episodes: u64,
    shape: NetShape,
    weights: Vec<f32>,
    optimizer: Optimizer,
    rng_state: Vec<u8>,
    config_hash: String,
}

/// Why a checkpoint could not be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CheckpointError {
    /// Shorter than its header or than the length it declares.
    #[error("truncated: {got} bytes, expected {expected}")]
    Truncated {
        /// Bytes present.
        got: usize,
        /// Bytes needed.
        expected: usize,
    },
    /// Not a checkpoint.
    #[error("not a biped-a3c checkpoint (bad magic)")]
    BadMagic,
    /// A format this build cannot read.
    #[error("checkpoint format {0} is not supported (expected {FORMAT})")]
    Format(u32),
    /// The checksum does not match: the file is corrupt.
    #[error("checksum mismatch: stored {stored:08x}, computed {computed:08x}")]
    Checksum {
        /// CRC in the header.
        stored: u32,
        /// CRC of the payload.
        computed: u32,
    },
    /// The payload does not decode or is inconsistent.
    #[error("bad payload: {0}")]
    Payload(String),
}

impl From<CheckpointError> for AgentError {
    fn from(e: CheckpointError) -> Self {
        AgentError::File(format!("checkpoint: {e}"))
    }
}

impl Checkpoint {
    /// Encodes to bytes.
    pub fn encode(&self) -> Result<Vec<u8>, CheckpointError> {
        let payload = bincode::serde::encode_to_vec(self, bincode::config::standard())
            .map_err(|e| CheckpointError::Payload(e.to_string()))?;
        let mut out = Vec::with_capacity(HEADER + payload.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT.to_le_bytes());
        out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
        out.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
        out.extend_from_slice(&payload);
        Ok(out)
    }

    /// Decodes and checks a checkpoint.
    pub fn decode(bytes: &[u8]) -> Result<Self, CheckpointError> {
        if bytes.len() < HEADER {
            return Err(CheckpointError::Truncated {
                got: bytes.len(),
                expected: HEADER,
            });
        }
        if &bytes[..4] != MAGIC {
            return Err(CheckpointError::BadMagic);
        }
        let format = u32::from_le_bytes(bytes[4..8].try_into().expect("4 bytes"));
        if format != FORMAT && format != 1 {
            return Err(CheckpointError::Format(format));
        }
        let len = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes"));
        if len > MAX_PAYLOAD {
            return Err(CheckpointError::Payload(format!(
                "declared length {len} is too large"
            )));
        }
        let stored = u32::from_le_bytes(bytes[16..20].try_into().expect("4 bytes"));
        let len = len as usize;
        if bytes.len() != HEADER + len {
            return Err(CheckpointError::Truncated {
                got: bytes.len(),
                expected: HEADER + len,
            });
        }
        let payload = &bytes[HEADER..];
        let computed = crc32fast::hash(payload);
        if computed != stored {
            return Err(CheckpointError::Checksum { stored, computed });
        }
        // nothing in a payload may claim more than the payload holds
        let cfg = bincode::config::standard().with_limit::<{ MAX_PAYLOAD as usize }>();
        let bad = |e: bincode::error::DecodeError| CheckpointError::Payload(e.to_string());
        let (ck, used): (Checkpoint, usize) = if format == 1 {
            let (v1, used): (CheckpointV1, usize) =
                bincode::serde::decode_from_slice(payload, cfg).map_err(bad)?;
            let ck = Checkpoint {
                version: v1.version,
                episodes: v1.episodes,
                shape: v1.shape,
                weights: v1.weights,
                optimizer: v1.optimizer,
                rng_state: v1.rng_state,
                config_hash: v1.config_hash,
                learnt: Learnt::default(),
                config: String::new(),
            };
            (ck, used)
        } else {
            bincode::serde::decode_from_slice(payload, cfg).map_err(bad)?
        };
        if used != payload.len() {
            return Err(CheckpointError::Payload("trailing bytes".into()));
        }
        ck.validate()?;
        Ok(ck)
    }

    /// Every vector against the shape, every number finite.
    fn validate(&self) -> Result<(), CheckpointError> {
        let bad = CheckpointError::Payload;
        let n = self.shape.len();
        if self.weights.len() != n {
            return Err(bad(format!(
                "{} weights do not fit the shape ({n})",
                self.weights.len()
            )));
        }
        if self.weights.iter().any(|x| !x.is_finite()) {
            return Err(bad("non-finite weight".into()));
        }
        self.optimizer.validate(n).map_err(bad)?;
        let l = &self.learnt;
        if !l.best_reward.is_finite() {
            return Err(bad("non-finite best reward".into()));
        }
        if let Some((_, w)) = &l.best {
            if w.len() != n || w.iter().any(|x| !x.is_finite()) {
                return Err(bad(format!(
                    "the best judged weights ({} values) do not fit the shape ({n}) or are not finite",
                    w.len()
                )));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optim::OptimizerConfig;

    fn ck() -> Checkpoint {
        let shape = NetShape {
            obs_dim: 2,
            act_dim: 1,
            hidden: vec![3],
        };
        let n = shape.len();
        Checkpoint {
            version: 9,
            episodes: 4,
            weights: vec![0.25; n],
            optimizer: Optimizer::new(OptimizerConfig::default(), n, 3),
            shape,
            rng_state: vec![1],
            config_hash: "h".into(),
            learnt: Learnt {
                best_reward: 12.5,
                first_at_target: Some(3),
                judged_steps: Some(40),
                best: Some((40, vec![0.5; n])),
                solved_at: None,
            },
            config: "[run]\nname = \"r\"\n".into(),
        }
    }

    /// A file of `format` around an arbitrary payload, with a valid CRC.
    fn file(format: u32, payload: &[u8]) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&format.to_le_bytes());
        out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
        out.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
        out.extend_from_slice(payload);
        out
    }

    fn payload<T: Serialize>(t: &T) -> Vec<u8> {
        bincode::serde::encode_to_vec(t, bincode::config::standard()).unwrap()
    }

    #[test]
    fn what_was_learnt_survives_the_round_trip() {
        let c = ck();
        assert_eq!(Checkpoint::decode(&c.encode().unwrap()).unwrap(), c);
    }

    #[test]
    fn a_format_1_checkpoint_is_still_read_with_nothing_learnt() {
        let c = ck();
        let v1 = CheckpointV1 {
            version: c.version,
            episodes: c.episodes,
            shape: c.shape.clone(),
            weights: c.weights.clone(),
            optimizer: c.optimizer.clone(),
            rng_state: c.rng_state.clone(),
            config_hash: c.config_hash.clone(),
        };
        let back = Checkpoint::decode(&file(1, &payload(&v1))).unwrap();
        assert_eq!(back.learnt, Learnt::default());
        assert_eq!((back.version, &back.weights), (c.version, &c.weights));
        assert!(matches!(
            Checkpoint::decode(&file(3, &payload(&c))),
            Err(CheckpointError::Format(3))
        ));
    }

    #[test]
    fn crafted_checkpoints_with_a_valid_crc_give_named_errors() {
        let named = |c: &Checkpoint, what: &str| {
            let e = Checkpoint::decode(&file(FORMAT, &payload(c))).unwrap_err();
            assert!(e.to_string().contains(what), "{what}: {e}");
        };
        let mut c = ck();
        c.optimizer.m.truncate(2);
        named(&c, "optimizer moments of 2");
        let mut c = ck();
        c.optimizer.v[0] = f32::INFINITY;
        named(&c, "second moment at 0");
        let mut c = ck();
        c.optimizer.split = 1000;
        named(&c, "split 1000");
        let mut c = ck();
        c.weights.push(0.0);
        named(&c, "do not fit the shape");
        let mut c = ck();
        c.learnt.best = Some((40, vec![0.5; 3]));
        named(&c, "best judged weights (3 values)");
        let mut c = ck();
        c.learnt.best_reward = f64::NAN;
        named(&c, "best reward");
        // a length claim far beyond the payload is refused, not allocated
        let mut p = payload(&ck());
        // version 9 and episodes 4 are one byte each, then the shape's
        // obs_dim, act_dim and hidden (its length, then 3), then the
        // weights' length
        let at = 2 + 3 + 1;
        assert_eq!(p[at], ck().weights.len() as u8);
        p.splice(
            at..at + 1,
            [0xfd, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x0f],
        );
        assert!(matches!(
            Checkpoint::decode(&file(FORMAT, &p)),
            Err(CheckpointError::Payload(_))
        ));
    }
}
