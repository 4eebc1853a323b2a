//! Wire messages, key expressions and the codec of biped-a3c. No I/O.
//!
//! Every message travels in an envelope: magic `BA3C`, protocol version,
//! run id, sender. Gradients and weights are binary (a header, a bincode 2
//! body and the f32 vector as raw little-endian bytes); episode reports,
//! progress and control are JSON objects with the envelope fields inline, so
//! that any zenoh client can follow a run.
//!
//! Decoding is total: malformed bytes, another run or protocol version, a
//! wrong length or a non-finite number give a [`DecodeError`], never a panic.

mod codec;
pub mod keys;
mod messages;

pub use codec::{
    all_finite, check_weights_frame, decode_gradient, decode_gradient_into, decode_json,
    decode_weights, decode_weights_header, encode_gradient, encode_json, encode_weights,
    encode_weights_from, f32_bytes, gradient_header, max_binary_len, weights_header, DecodeError,
    Envelope, JsonMessage, MAGIC, MAX_ACKS, MAX_BODY_BYTES, MAX_JSON_BYTES, MAX_MESSAGE_BYTES,
    PROTOCOL_VERSION,
};
pub use messages::{
    Control, EpisodeEnd, EpisodeReport, Gradient, Losses, LossesMean, Progress, Rejections, Weights,
};
