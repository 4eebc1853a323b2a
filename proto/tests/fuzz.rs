//! Fuzzing the decoders at scale (proptest): random bytes, and valid
//! messages with bytes overwritten, fields set to extreme values, or cut
//! short. No input may panic a decoder, and no length field may make it
//! allocate without bound: the test binary runs under a capped allocator.
//!
//! `FUZZ_CASES` (default 3,000) sets the cases per property and
//! `FUZZ_SECONDS` (default 60) bounds each property's time; CI runs it with
//! more cases in release mode (`.ci/run`).

use std::alloc::System;

use cap::Cap;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use proptest::prelude::*;
use proto::*;

/// Every allocation of this test binary goes through a capped allocator:
/// a decoder that believed a length field and asked for gigabytes would get
/// a refusal, and the test process would abort.
#[global_allocator]
static ALLOC: Cap<System> = Cap::new(System, LIMIT);

/// The whole test process (proptest and the parallel tests included) stays
/// far below this.
const LIMIT: usize = 256 << 20;

fn env_u64(k: &str, d: u64) -> u64 {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

fn config() -> ProptestConfig {
    ProptestConfig {
        cases: env_u64("FUZZ_CASES", 3000) as u32,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

fn deadline() -> Instant {
    Instant::now() + Duration::from_secs(env_u64("FUZZ_SECONDS", 60))
}

fn envelope() -> Envelope {
    Envelope {
        run: "run1".into(),
        sender: "w0".into(),
    }
}

fn valid_messages() -> Vec<Vec<u8>> {
    let g = Gradient {
        base_version: 7,
        incarnation: 9,
        seq: 3,
        steps: 10,
        period: 10,
        episode_reward: 4.0,
        losses: Default::default(),
        grad: (0..64).map(|i| i as f32 * 0.5).collect(),
        wants_weights: false,
    };
    let w = Weights {
        version: 5,
        incarnation: 9,
        episodes: 11,
        acks: BTreeMap::from([("w0".to_string(), 3u64), ("w1".to_string(), 1)]),
        weights: vec![0.25; 64],
    };
    let rep = EpisodeReport {
        index: 1,
        reward: 3.0,
        steps: 4,
        end: EpisodeEnd::Forward,
        mean_step_time: 0.5,
        distance: 0.9,
        version: 5,
        period: 10,
        dropped: 0,
        fetches_failed: 0,
    };
    vec![
        encode_gradient(&envelope(), &g),
        encode_weights(&envelope(), &w),
        encode_json(&envelope(), &rep),
        encode_json(&envelope(), &Control::Stop),
    ]
}

/// Runs every decoder on `b`; the allocator's cap bounds what they may ask.
fn decode_all(b: &[u8]) -> Result<(), TestCaseError> {
    let _ = decode_gradient(b, "run1", None);
    let _ = decode_gradient(b, "run1", Some(64));
    let _ = decode_weights(b, "run1", None);
    let _ = decode_weights(b, "run1", Some(64));
    let _ = decode_json::<EpisodeReport>(b, "run1");
    let _ = decode_json::<Progress>(b, "run1");
    let _ = decode_json::<Control>(b, "run1");
    prop_assert!(ALLOC.allocated() < LIMIT / 2);
    Ok(())
}

#[test]
fn random_bytes_never_panic_nor_over_allocate() {
    let end = deadline();
    proptest!(config(), |(bytes in proptest::collection::vec(any::<u8>(), 0..2048))| {
        if Instant::now() < end {
            decode_all(&bytes)?;
        }
    });
}

#[test]
fn mutated_messages_never_panic_nor_over_allocate() {
    let end = deadline();
    let msgs = valid_messages();
    let edit = (
        0usize..4,
        0usize..4096,
        any::<u64>(),
        0usize..4,
        0usize..4096,
    );
    proptest!(config(), |((which, pos, val, kind, cut) in edit)| {
        if Instant::now() >= end {
            return Ok(());
        }
        let mut b = msgs[which].clone();
        let p = pos % b.len();
        match kind {
            // one byte
            0 => b[p] = val as u8,
            // a 4- or 8-byte field set to an extreme value (length fields)
            1 => {
                let v = (val as u32).to_le_bytes();
                for (i, x) in v.iter().enumerate() {
                    if let Some(t) = b.get_mut(p + i) { *t = *x; }
                }
            }
            2 => {
                for (i, x) in val.to_le_bytes().iter().enumerate() {
                    if let Some(t) = b.get_mut(p + i) { *t = *x; }
                }
            }
            // cut short
            _ => b.truncate(cut % b.len()),
        }
        decode_all(&b)?;
    });
}

/// A gradient of `n` floats, framed as the real ones are.
fn big_gradient(n: usize) -> Vec<u8> {
    let g = Gradient {
        base_version: 1,
        incarnation: 2,
        seq: 3,
        steps: 10,
        period: 10,
        episode_reward: 1.0,
        losses: Default::default(),
        grad: vec![0.5; n],
        wants_weights: false,
    };
    encode_gradient(&envelope(), &g)
}

/// JSON nested `depth` deep around a long array: the shapes that make a
/// parser allocate or recurse the most for its size.
fn json_body(depth: usize, width: usize, item: &str) -> String {
    let mut s = String::new();
    for _ in 0..depth {
        s.push('[');
    }
    s.push_str(&vec![item; width].join(","));
    for _ in 0..depth {
        s.push(']');
    }
    s
}

#[test]
fn structure_aware_inputs_up_to_1_mib_never_panic_nor_over_allocate() {
    // fewer cases: each input is up to 1 MiB
    let cfg = ProptestConfig {
        cases: (config().cases / 20).max(50),
        ..config()
    };
    let end = deadline();
    let kinds = (0usize..5, 1usize..(1 << 20), 0usize..300, any::<u64>());
    proptest!(cfg, |((kind, size, depth, val) in kinds)| {
        if Instant::now() >= end {
            return Ok(());
        }
        let b: Vec<u8> = match kind {
            // a real gradient of up to 1 MiB with one length field overwritten
            0 => {
                let mut b = big_gradient(size / 4);
                let at = (val as usize) % b.len();
                for (i, x) in (val as u32).to_le_bytes().iter().enumerate() {
                    if let Some(t) = b.get_mut(at + i) { *t = *x; }
                }
                b
            }
            // a real header followed by random bytes
            1 => {
                let mut b = big_gradient(16);
                b.truncate(24.min(b.len()));
                let mut x = val;
                b.extend((0..size).map(|_| {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    (x >> 56) as u8
                }));
                b
            }
            // the envelope of a JSON message around a deep or long body
            2 | 3 => {
                let item = if kind == 2 { "0" } else { "{\"a\":[]}" };
                let width = (size / (item.len() + 1)).max(1);
                format!(
                    "{{\"magic\":\"BA3C\",\"protocol\":1,\"run\":\"run1\",\"sender\":\"w0\",\"body\":{}}}",
                    json_body(depth, width, item)
                )
                .into_bytes()
            }
            // a string field of up to 1 MiB
            _ => format!(
                "{{\"magic\":\"BA3C\",\"protocol\":1,\"run\":\"{}\",\"sender\":\"w0\",\"body\":{{\"command\":\"stop\"}}}}",
                "r".repeat(size)
            )
            .into_bytes(),
        };
        decode_all(&b)?;
    });
}

#[test]
fn the_cap_refuses_what_a_trusted_length_field_would_ask() {
    // the negative control: a 4 GB request (a u32 length taken at its
    // word) is refused instead of allocated
    let mut v: Vec<u8> = Vec::new();
    assert!(v.try_reserve(u32::MAX as usize).is_err());
    assert!(ALLOC.allocated() < LIMIT);
}
