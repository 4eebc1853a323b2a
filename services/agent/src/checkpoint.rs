//! Parameter-server checkpoints as bytes: a header (magic, format version,
//! payload length, CRC-32) and a bincode payload. Writing them atomically is
//! the server's job; this module only guarantees that a truncated or
//! bit-flipped checkpoint is detected and named.

use serde::{Deserialize, Serialize};

use crate::error::AgentError;
use crate::networks::NetShape;
use crate::optim::Optimizer;

const MAGIC: &[u8; 4] = b"BPCK";
const FORMAT: u32 = 1;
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
        if format != FORMAT {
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
        let (ck, used): (Checkpoint, usize) =
            bincode::serde::decode_from_slice(payload, bincode::config::standard())
                .map_err(|e| CheckpointError::Payload(e.to_string()))?;
        if used != payload.len() {
            return Err(CheckpointError::Payload("trailing bytes".into()));
        }
        let n = ck.shape.len();
        if ck.weights.len() != n || ck.optimizer.len() != n {
            return Err(CheckpointError::Payload(format!(
                "weights ({}) or optimizer ({}) do not fit the shape ({n})",
                ck.weights.len(),
                ck.optimizer.len()
            )));
        }
        if ck.weights.iter().any(|x| !x.is_finite()) {
            return Err(CheckpointError::Payload("non-finite weight".into()));
        }
        Ok(ck)
    }
}
