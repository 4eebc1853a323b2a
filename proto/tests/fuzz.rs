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
        grad: (0..64).map(|i| i as f32 * 0.5).collect(),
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

#[test]
fn the_cap_refuses_what_a_trusted_length_field_would_ask() {
    // the negative control: a 4 GB request (a u32 length taken at its
    // word) is refused instead of allocated
    let mut v: Vec<u8> = Vec::new();
    assert!(v.try_reserve(u32::MAX as usize).is_err());
    assert!(ALLOC.allocated() < LIMIT);
}
