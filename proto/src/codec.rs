//! Envelope and codec.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::messages::{Gradient, Weights};

/// First bytes of every binary message, and the `magic` field of JSON ones.
pub const MAGIC: &[u8; 4] = b"BA3C";
/// Bumped on any incompatible change.
pub const PROTOCOL_VERSION: u16 = 1;
/// Nothing larger is decoded (a 300-200 network is ~0.5 MB).
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

/// A JSON message (episode report, progress, control) is at most this long.
pub const MAX_JSON_BYTES: usize = 1 << 20;
/// A binary message's bincode body is at most this long.
pub const MAX_BODY_BYTES: usize = 1 << 16;
/// A weights message acknowledges at most this many workers, so that its
/// body fits [`MAX_BODY_BYTES`] by design: each ack is at most 1 + 64
/// (a [`crate::keys::valid_id`]) + 10 bytes, 512 of them under 39 KiB.
pub const MAX_ACKS: usize = 512;

/// The longest a binary message (gradient or weights) with `n` floats can
/// be: its header (magic, version, kind, run and sender ids, lengths), the
/// largest body, and the vector. A receiver can refuse anything longer
/// before copying it.
pub fn max_binary_len(n: usize) -> usize {
    // magic 4, version 2, kind 1, two u8-prefixed strings, two u32 lengths
    let header = 4 + 2 + 1 + 2 * (1 + 255) + 2 * 4;
    (header + MAX_BODY_BYTES + 4 * n).min(MAX_MESSAGE_BYTES)
}

const KIND_GRADIENT: u8 = 1;
const KIND_WEIGHTS: u8 = 2;
/// The kind byte's high nibble: how the vector's numbers are written
/// ([`Dtype`]); its low three bits are the kind of message.
const DTYPE_SHIFT: u8 = 4;
/// The kind byte's bit 3, on a gradient: its sender wants the weights that
/// include it ([`Gradient::wants_weights`]).
const WANTS_WEIGHTS: u8 = 0x08;
/// The kind byte's bits that name the kind of message.
const KIND_BITS: u8 = 0x07;

/// How a binary message writes its vector's numbers. The receiver reads
/// either: the kind byte says which (an f32 message is byte for byte what
/// it was before bf16 existed).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Dtype {
    /// IEEE single precision, little-endian: exact.
    #[default]
    F32,
    /// bfloat16 (the upper half of an f32, rounded to nearest, ties to
    /// even), little-endian: half the bytes, 8 bits of mantissa.
    Bf16,
}

impl Dtype {
    /// Bytes per number.
    pub fn size(self) -> usize {
        match self {
            Self::F32 => 4,
            Self::Bf16 => 2,
        }
    }

    fn code(self) -> u8 {
        match self {
            Self::F32 => 0,
            Self::Bf16 => 1,
        }
    }

    fn from_code(c: u8) -> Option<Self> {
        match c {
            0 => Some(Self::F32),
            1 => Some(Self::Bf16),
            _ => None,
        }
    }
}

/// `x` rounded to the nearest bfloat16 (ties to even), as its bits. A
/// finite `x` beyond bf16's range rounds to an infinity, which a receiver
/// refuses as it refuses any non-finite number; a NaN stays a NaN.
#[inline]
pub fn bf16_bits(x: f32) -> u16 {
    let b = x.to_bits();
    let rounded = b.wrapping_add(0x7FFF + ((b >> 16) & 1));
    // a NaN stays a quiet NaN, whatever its payload (rounding could carry
    // it to an infinity); a select, not a branch, so that it vectorizes
    let nan = (b & 0x7FFF_FFFF) > 0x7F80_0000;
    let out = if nan { b | 0x0040_0000 } else { rounded };
    (out >> 16) as u16
}

/// The f32 of bfloat16 bits (exact).
#[inline]
pub fn bf16_value(bits: u16) -> f32 {
    f32::from_bits(u32::from(bits) << 16)
}

/// `v` as the little-endian bytes a message of `dtype` carries: the f32s
/// themselves (borrowed, on a little-endian host), or their bf16 roundings
/// written into `scratch` (overwritten; keep it to save an allocation and a clearing).
pub fn vector_bytes<'a>(v: &'a [f32], dtype: Dtype, scratch: &'a mut Vec<u8>) -> &'a [u8] {
    match dtype {
        Dtype::F32 if cfg!(target_endian = "little") => bytemuck::cast_slice(v),
        Dtype::F32 => {
            scratch.clear();
            scratch.extend(v.iter().flat_map(|x| x.to_le_bytes()));
            scratch
        }
        Dtype::Bf16 => {
            // every byte is written below: a kept buffer of the right
            // length is not cleared first
            if scratch.len() != 2 * v.len() {
                scratch.clear();
                scratch.resize(2 * v.len(), 0);
            }
            // a plain loop over fixed-size chunks: it vectorizes
            for (out, x) in scratch.as_chunks_mut::<2>().0.iter_mut().zip(v) {
                *out = bf16_bits(*x).to_le_bytes();
            }
            scratch
        }
    }
}

/// Who sent a message, for which run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Envelope {
    /// Run id.
    pub run: String,
    /// Sender id.
    pub sender: String,
}

/// Why a message was dropped.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum DecodeError {
    /// Shorter than its fields say, or not decodable.
    #[error("malformed message: {0}")]
    Malformed(String),
    /// Over [`MAX_MESSAGE_BYTES`].
    #[error("message of {0} bytes is over the limit")]
    Oversized(usize),
    /// Not our magic.
    #[error("not a biped-a3c message (bad magic)")]
    BadMagic,
    /// Another protocol version.
    #[error("protocol version {got}, expected {PROTOCOL_VERSION}")]
    WrongVersion {
        /// The version in the message.
        got: u16,
    },
    /// Another kind of message than expected on this key.
    #[error("message kind {got}, expected {expected}")]
    WrongKind {
        /// Kind found.
        got: u8,
        /// Kind expected.
        expected: u8,
    },
    /// Another run.
    #[error("message for run `{got}`, expected `{expected}`")]
    ForeignRun {
        /// Run in the message.
        got: String,
        /// This run.
        expected: String,
    },
    /// A vector of the wrong length.
    #[error("vector of {got} numbers, expected {expected}")]
    WrongLength {
        /// Length found.
        got: usize,
        /// Length expected.
        expected: usize,
    },
    /// A NaN or infinity.
    #[error("non-finite number in {0}")]
    NonFinite(&'static str),
}

fn bincode_cfg() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_BODY_BYTES>()
}

fn put_str(out: &mut Vec<u8>, s: &str) {
    let b = s.as_bytes();
    let n = b.len().min(255);
    out.push(n as u8);
    out.extend_from_slice(&b[..n]);
}

fn encode_binary<T: Serialize>(
    kind: u8,
    env: &Envelope,
    meta: &T,
    vec: &[f32],
    dtype: Dtype,
) -> Vec<u8> {
    let mut out = Vec::new();
    let mut scratch = Vec::new();
    let bytes = vector_bytes(vec, dtype, &mut scratch);
    header_into(&mut out, kind, dtype, env, meta, vec.len(), bytes.len());
    out.extend_from_slice(bytes);
    out
}

/// Everything of a binary message before its vector's bytes, into `out`
/// (cleared first, with room for `room` more bytes after it).
#[allow(clippy::too_many_arguments)]
fn header_into<T: Serialize>(
    out: &mut Vec<u8>,
    kind: u8,
    dtype: Dtype,
    env: &Envelope,
    meta: &T,
    vec_len: usize,
    room: usize,
) {
    let body = bincode::serde::encode_to_vec(meta, bincode_cfg()).unwrap_or_default();
    out.clear();
    // exactly the message's length (one allocation, no regrowth copy):
    // magic, version, kind, two length-prefixed strings, body length,
    // body, vector length, vector
    let run = env.run.len().min(255);
    let sender = env.sender.len().min(255);
    out.reserve_exact(MAGIC.len() + 2 + 1 + (1 + run) + (1 + sender) + 4 + body.len() + 4 + room);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    out.push(kind | (dtype.code() << DTYPE_SHIFT));
    put_str(out, &env.run);
    put_str(out, &env.sender);
    out.extend_from_slice(&(body.len() as u32).to_le_bytes());
    out.extend_from_slice(&body);
    out.extend_from_slice(&(vec_len as u32).to_le_bytes());
}

/// The numbers of a message's vector, its bytes spread over `parts` from
/// byte `skip` of their concatenation on (little-endian, of `dtype`, a whole
/// number of them, any part boundary), into `v`, resized to `n`: one
/// copy of f32s on a little-endian host, one widening pass of bf16s, and
/// no joining of the parts first.
fn get_vector(parts: &[&[u8]], mut skip: usize, dtype: Dtype, n: usize, v: &mut Vec<f32>) {
    v.resize(n, 0.0);
    let pieces = parts.iter().filter_map(|p| {
        let take = skip.min(p.len());
        skip -= take;
        (take < p.len()).then(|| &p[take..])
    });
    match dtype {
        Dtype::F32 => {
            let out: &mut [u8] = bytemuck::cast_slice_mut(v);
            let mut at = 0;
            for p in pieces {
                let m = p.len().min(out.len() - at);
                out[at..at + m].copy_from_slice(&p[..m]);
                at += m;
            }
            if cfg!(target_endian = "big") {
                for x in v.iter_mut() {
                    *x = f32::from_bits(u32::from_le(x.to_bits()));
                }
            }
        }
        Dtype::Bf16 => {
            let mut at = 0;
            // a number whose two bytes lie in two parts
            let mut carry: Option<u8> = None;
            for mut p in pieces {
                if let (Some(lo), Some((&hi, rest))) = (carry, p.split_first()) {
                    if at < n {
                        v[at] = bf16_value(u16::from_le_bytes([lo, hi]));
                        at += 1;
                    }
                    p = rest;
                }
                let (pairs, tail) = p.as_chunks::<2>();
                let m = pairs.len().min(n - at);
                for (x, c) in v[at..at + m].iter_mut().zip(pairs) {
                    *x = bf16_value(u16::from_le_bytes(*c));
                }
                at += m;
                carry = tail.first().copied();
            }
        }
    }
}

/// Whether every entry is finite: blockwise, without an early exit inside a
/// block, so that it vectorizes (a plain `any` scans one entry at a time).
pub fn all_finite(v: &[f32]) -> bool {
    v.chunks(1024)
        .all(|c| c.iter().fold(true, |ok, x| ok & x.is_finite()))
}

struct Reader<'a> {
    b: &'a [u8],
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], DecodeError> {
        if self.b.len() < n {
            return Err(DecodeError::Malformed(format!("truncated in {what}")));
        }
        let (head, tail) = self.b.split_at(n);
        self.b = tail;
        Ok(head)
    }

    fn u8(&mut self, what: &str) -> Result<u8, DecodeError> {
        Ok(self.take(1, what)?[0])
    }

    fn u32(&mut self, what: &str) -> Result<u32, DecodeError> {
        let s = self.take(4, what)?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }

    fn string(&mut self, what: &str) -> Result<String, DecodeError> {
        let n = self.u8(what)? as usize;
        let s = self.take(n, what)?;
        String::from_utf8(s.to_vec())
            .map_err(|_| DecodeError::Malformed(format!("{what} is not UTF-8")))
    }
}

/// The longest a binary message's header (everything before its
/// vector) can be.
const MAX_HEADER: usize = 4 + 2 + 1 + 2 * (1 + 255) + 4 + MAX_BODY_BYTES + 4;

/// The first bytes of a message held in `parts` (as zenoh delivers a large
/// one: in fragments), contiguous: enough to hold any header. Borrowed
/// from the first part when it holds them (always, for a message in one
/// part), else joined into `scratch`.
fn prefix<'a>(parts: &[&'a [u8]], scratch: &'a mut Vec<u8>) -> &'a [u8] {
    let total: usize = parts.iter().map(|p| p.len()).sum();
    let want = total.min(MAX_HEADER);
    match parts.first() {
        Some(p) if p.len() >= want => p,
        _ => {
            scratch.clear();
            for p in parts {
                let take = (want - scratch.len()).min(p.len());
                scratch.extend_from_slice(&p[..take]);
            }
            scratch
        }
    }
}

/// A binary message's header, framed but not decoded.
struct Frame<'a> {
    run: String,
    sender: String,
    body: &'a [u8],
    /// How the vector's numbers are written.
    dtype: Dtype,
    /// The kind byte's [`WANTS_WEIGHTS`] flag.
    wants: bool,
    /// The vector's length.
    n: usize,
    /// Where the vector starts.
    vector_at: usize,
}

/// Frames a binary message of `total` bytes from its first bytes `head`
/// (all of it, or at least [`MAX_HEADER`]): size, magic, version, kind,
/// run, and lengths that add up to the message's size. O(header): neither
/// the body nor the vector is decoded.
fn frame<'a>(
    head: &'a [u8],
    total: usize,
    kind: u8,
    run: &str,
    expected_len: Option<usize>,
) -> Result<Frame<'a>, DecodeError> {
    if total > MAX_MESSAGE_BYTES {
        return Err(DecodeError::Oversized(total));
    }
    let mut r = Reader { b: head };
    if r.take(4, "magic").map_err(|_| DecodeError::BadMagic)? != MAGIC {
        return Err(DecodeError::BadMagic);
    }
    let v = r.take(2, "version")?;
    let version = u16::from_le_bytes([v[0], v[1]]);
    if version != PROTOCOL_VERSION {
        return Err(DecodeError::WrongVersion { got: version });
    }
    let k = r.u8("kind")?;
    let dtype = Dtype::from_code(k >> DTYPE_SHIFT);
    // the flag belongs to gradients only
    let flag_ok = k & WANTS_WEIGHTS == 0 || kind == KIND_GRADIENT;
    let Some(dtype) = dtype.filter(|_| k & KIND_BITS == kind && flag_ok) else {
        return Err(DecodeError::WrongKind {
            got: k,
            expected: kind,
        });
    };
    let msg_run = r.string("run id")?;
    if msg_run != run {
        return Err(DecodeError::ForeignRun {
            got: msg_run,
            expected: run.to_string(),
        });
    }
    let sender = r.string("sender")?;
    let body_len = r.u32("body length")? as usize;
    if body_len > MAX_BODY_BYTES {
        return Err(DecodeError::Malformed(format!(
            "a body of {body_len} bytes is over the limit of {MAX_BODY_BYTES}"
        )));
    }
    let body = r.take(body_len, "body")?;
    let n = r.u32("vector length")? as usize;
    if let Some(expected) = expected_len {
        if n != expected {
            return Err(DecodeError::WrongLength { got: n, expected });
        }
    }
    let vector_at = head.len() - r.b.len();
    let vector = n
        .checked_mul(dtype.size())
        .ok_or_else(|| DecodeError::Malformed("length overflow".into()))?;
    let left = total - vector_at;
    if left < vector {
        return Err(DecodeError::Malformed("truncated in vector".into()));
    }
    if left > vector {
        return Err(DecodeError::Malformed(format!(
            "{} trailing bytes",
            left - vector
        )));
    }
    Ok(Frame {
        run: msg_run,
        sender,
        body,
        dtype,
        wants: k & WANTS_WEIGHTS != 0,
        n,
        vector_at,
    })
}

/// Checks a weights message's frame without decoding its body or vector
/// (see [`frame`]): for a subscriber callback that must stay cheap. A
/// message that passes can still fail a full decode (a bad body, a NaN).
pub fn check_weights_frame(
    bytes: &[u8],
    run: &str,
    expected_len: Option<usize>,
) -> Result<(), DecodeError> {
    check_weights_frame_parts(&[bytes], run, expected_len)
}

/// [`check_weights_frame`] of a message in parts (joined only where its
/// header straddles them).
pub fn check_weights_frame_parts(
    parts: &[&[u8]],
    run: &str,
    expected_len: Option<usize>,
) -> Result<(), DecodeError> {
    let total = parts.iter().map(|p| p.len()).sum();
    let mut scratch = Vec::new();
    frame(
        prefix(parts, &mut scratch),
        total,
        KIND_WEIGHTS,
        run,
        expected_len,
    )
    .map(|_| ())
}

fn decode_binary<T: DeserializeOwned>(
    parts: &[&[u8]],
    kind: u8,
    run: &str,
    expected_len: Option<usize>,
) -> Result<(Envelope, T, Vec<f32>), DecodeError> {
    let mut vec = Vec::new();
    let (env, meta, _) = decode_binary_into(parts, kind, run, expected_len, &mut vec, true)?;
    Ok((env, meta, vec))
}

/// As [`decode_binary`], the vector written into `vec` (resized; left
/// alone without `vector`): a buffer the caller keeps saves an allocation
/// per message. Also the kind byte's [`WANTS_WEIGHTS`] flag.
fn decode_binary_into<T: DeserializeOwned>(
    parts: &[&[u8]],
    kind: u8,
    run: &str,
    expected_len: Option<usize>,
    vec: &mut Vec<f32>,
    vector: bool,
) -> Result<(Envelope, T, bool), DecodeError> {
    let total = parts.iter().map(|p| p.len()).sum();
    let mut scratch = Vec::new();
    let f = frame(prefix(parts, &mut scratch), total, kind, run, expected_len)?;
    let (meta, used): (T, usize) = bincode::serde::decode_from_slice(f.body, bincode_cfg())
        .map_err(|e| DecodeError::Malformed(format!("body: {e}")))?;
    if used != f.body.len() {
        return Err(DecodeError::Malformed("trailing bytes in body".into()));
    }
    if vector {
        get_vector(parts, f.vector_at, f.dtype, f.n, vec);
        if !all_finite(vec) {
            return Err(DecodeError::NonFinite("vector"));
        }
    }
    Ok((
        Envelope {
            run: f.run,
            sender: f.sender,
        },
        meta,
        f.wants,
    ))
}

/// A gradient's kind byte before its [`Dtype`]: the kind and its flag.
fn gradient_kind(g: &Gradient) -> u8 {
    KIND_GRADIENT | if g.wants_weights { WANTS_WEIGHTS } else { 0 }
}

/// Encodes a gradient, its vector as f32.
pub fn encode_gradient(env: &Envelope, g: &Gradient) -> Vec<u8> {
    encode_gradient_as(env, g, Dtype::F32)
}

/// Encodes a gradient, its vector as `dtype`.
pub fn encode_gradient_as(env: &Envelope, g: &Gradient, dtype: Dtype) -> Vec<u8> {
    encode_binary(gradient_kind(g), env, g, &g.grad, dtype)
}

/// The first part of [`encode_gradient_as`] of `g` with a vector of
/// `grad_len` entries (`g.grad` is ignored): the message is these bytes
/// followed by [`vector_bytes`] of the vector in the same `dtype`. A
/// sender that writes both straight into its outgoing buffer copies the
/// vector once.
pub fn gradient_header(env: &Envelope, g: &Gradient, grad_len: usize, dtype: Dtype) -> Vec<u8> {
    let mut out = Vec::new();
    header_into(&mut out, gradient_kind(g), dtype, env, g, grad_len, 0);
    out
}

/// Decodes a gradient for `run`; with `expected_len`, a vector of another
/// length is refused.
pub fn decode_gradient(
    bytes: &[u8],
    run: &str,
    expected_len: Option<usize>,
) -> Result<(Envelope, Gradient), DecodeError> {
    let mut vec = Vec::new();
    let (env, mut g) = decode_gradient_into(&[bytes], run, expected_len, &mut vec)?;
    g.grad = vec;
    Ok((env, g))
}

/// Decodes a gradient held in `parts` (one buffer, or the fragments a
/// transport delivered, never joined) as [`decode_gradient`] does, its
/// vector written into `grad` (resized; the returned `Gradient::grad` is
/// empty): the server keeps one buffer for every gradient it decodes.
pub fn decode_gradient_into(
    parts: &[&[u8]],
    run: &str,
    expected_len: Option<usize>,
    grad: &mut Vec<f32>,
) -> Result<(Envelope, Gradient), DecodeError> {
    let (env, mut g, wants): (Envelope, Gradient, bool) =
        decode_binary_into(parts, KIND_GRADIENT, run, expected_len, grad, true)?;
    g.wants_weights = wants;
    if !g.episode_reward.is_finite() {
        return Err(DecodeError::NonFinite("episode_reward"));
    }
    if !g.losses.is_finite() {
        return Err(DecodeError::NonFinite("losses"));
    }
    Ok((env, g))
}

/// Encodes weights, their vector as f32.
pub fn encode_weights(env: &Envelope, w: &Weights) -> Vec<u8> {
    encode_binary(KIND_WEIGHTS, env, w, &w.weights, Dtype::F32)
}

/// Encodes weights whose vector lives elsewhere (`w.weights` is ignored),
/// as `dtype`, saving a copy of the vector.
pub fn encode_weights_from(env: &Envelope, w: &Weights, weights: &[f32], dtype: Dtype) -> Vec<u8> {
    encode_binary(KIND_WEIGHTS, env, w, weights, dtype)
}

/// Decodes a weights message's header only (version, incarnation,
/// episodes, acks; `weights` left empty), checking the frame and the
/// vector's length but not decoding it: what a receiver reads to decide
/// whether the message is worth decoding. The message may be in parts.
pub fn decode_weights_header(
    parts: &[&[u8]],
    run: &str,
    expected_len: Option<usize>,
) -> Result<(Envelope, Weights), DecodeError> {
    let (env, w, _) = decode_binary_into(
        parts,
        KIND_WEIGHTS,
        run,
        expected_len,
        &mut Vec::new(),
        false,
    )?;
    Ok((env, w))
}

/// The first part of [`encode_weights_from`] of `w` with a vector of
/// `len` entries: the message is these bytes followed by [`vector_bytes`]
/// of the vector in the same `dtype` (as [`gradient_header`]).
pub fn weights_header(env: &Envelope, w: &Weights, len: usize, dtype: Dtype) -> Vec<u8> {
    let mut out = Vec::new();
    header_into(&mut out, KIND_WEIGHTS, dtype, env, w, len, 0);
    out
}

/// Decodes weights for `run`.
pub fn decode_weights(
    bytes: &[u8],
    run: &str,
    expected_len: Option<usize>,
) -> Result<(Envelope, Weights), DecodeError> {
    decode_weights_parts(&[bytes], run, expected_len)
}

/// Decodes weights held in `parts` (one buffer, or the fragments a
/// transport delivered, never joined).
pub fn decode_weights_parts(
    parts: &[&[u8]],
    run: &str,
    expected_len: Option<usize>,
) -> Result<(Envelope, Weights), DecodeError> {
    let (env, mut w, vec): (Envelope, Weights, Vec<f32>) =
        decode_binary(parts, KIND_WEIGHTS, run, expected_len)?;
    w.weights = vec;
    Ok((env, w))
}

/// A JSON message: the envelope's fields and the body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JsonMessage<T> {
    /// `"BA3C"`.
    pub magic: String,
    /// [`PROTOCOL_VERSION`].
    pub protocol: u16,
    /// Run id.
    pub run: String,
    /// Sender id.
    pub sender: String,
    /// The message.
    pub body: T,
}

/// Encodes a JSON message.
pub fn encode_json<T: Serialize>(env: &Envelope, body: &T) -> Vec<u8> {
    let msg = JsonMessage {
        magic: "BA3C".to_string(),
        protocol: PROTOCOL_VERSION,
        run: env.run.clone(),
        sender: env.sender.clone(),
        body,
    };
    serde_json::to_vec(&msg).unwrap_or_default()
}

/// Decodes a JSON message for `run`.
pub fn decode_json<T: DeserializeOwned>(
    bytes: &[u8],
    run: &str,
) -> Result<(Envelope, T), DecodeError> {
    // checked before parsing: a JSON value takes many times its text's size
    if bytes.len() > MAX_JSON_BYTES {
        return Err(DecodeError::Oversized(bytes.len()));
    }
    let v: serde_json::Value =
        serde_json::from_slice(bytes).map_err(|e| DecodeError::Malformed(format!("JSON: {e}")))?;
    if v.get("magic").and_then(|m| m.as_str()) != Some("BA3C") {
        return Err(DecodeError::BadMagic);
    }
    let version = v.get("protocol").and_then(|p| p.as_u64()).unwrap_or(0);
    if version != PROTOCOL_VERSION as u64 {
        return Err(DecodeError::WrongVersion {
            got: version.min(u16::MAX as u64) as u16,
        });
    }
    let msg: JsonMessage<T> =
        serde_json::from_value(v).map_err(|e| DecodeError::Malformed(format!("JSON: {e}")))?;
    if msg.run != run {
        return Err(DecodeError::ForeignRun {
            got: msg.run,
            expected: run.to_string(),
        });
    }
    Ok((
        Envelope {
            run: msg.run,
            sender: msg.sender,
        },
        msg.body,
    ))
}
