//! Wire messages, key expressions and the codec of biped-a3c. No I/O.
//!
//! Every message travels in an envelope: magic `BA3C`, protocol version,
//! run id, sender. Gradients and weights are binary (a header, a bincode 2
//! body and the vector as raw little-endian f32 or bfloat16, which the
//! kind byte names); episode reports,
//! progress and control are JSON objects with the envelope fields inline, so
//! that any zenoh client can follow a run.
//!
//! Decoding is total: malformed bytes, another run or protocol version, a
//! wrong length or a non-finite number give a [`DecodeError`], never a panic.

mod codec;
pub mod keys;
mod messages;

pub use codec::{
    all_finite, bf16_bits, bf16_value, check_weights_frame, check_weights_frame_parts,
    decode_gradient, decode_gradient_into, decode_json, decode_weights, decode_weights_header,
    decode_weights_parts, encode_gradient, encode_gradient_as, encode_json, encode_weights,
    encode_weights_from, gradient_header, max_binary_len, vector_bytes, weights_header,
    DecodeError, Dtype, Envelope, JsonMessage, MAGIC, MAX_ACKS, MAX_BODY_BYTES, MAX_JSON_BYTES,
    MAX_MESSAGE_BYTES, PROTOCOL_VERSION,
};
pub use messages::{
    Control, EpisodeEnd, EpisodeReport, Gradient, Losses, LossesMean, Progress, Rejections, Weights,
};
