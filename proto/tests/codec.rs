//! The codec: round trips, and every kind of bad input refused without a panic.

use proptest::prelude::*;
use proto::*;

fn env() -> Envelope {
    Envelope {
        run: "run1".into(),
        sender: "w0".into(),
    }
}

fn grad(n: usize) -> Gradient {
    Gradient {
        base_version: 7,
        incarnation: 99,
        seq: 4,
        steps: 10,
        period: 10,
        episode_reward: 3.0,
        losses: Default::default(),
        grad: (0..n).map(|i| i as f32 * 0.5 - 1.0).collect(),
        wants_weights: false,
    }
}

#[test]
fn binary_round_trips() {
    let g = grad(1000);
    let bytes = encode_gradient(&env(), &g);
    let (e, back) = decode_gradient(&bytes, "run1", Some(1000)).unwrap();
    assert_eq!(e, env());
    assert_eq!(back, g);
    // sized exactly: one allocation, no regrowth (a short reserve used to
    // copy the whole message a second time)
    assert_eq!(bytes.capacity(), bytes.len());
    // in two parts, the vector held apart: the same bytes
    let meta = Gradient {
        grad: Vec::new(),
        ..g.clone()
    };
    let mut parts = gradient_header(&env(), &meta, g.grad.len(), Dtype::F32);
    parts.extend_from_slice(vector_bytes(&g.grad, Dtype::F32, &mut Vec::new()));
    assert_eq!(parts, bytes);
    let w = Weights {
        version: 3,
        incarnation: 5,
        episodes: 12,
        acks: [("w0".to_string(), 3u64)].into_iter().collect(),
        weights: vec![1.0, -2.0, 3.5],
    };
    let bytes = encode_weights(&env(), &w);
    assert_eq!(decode_weights(&bytes, "run1", None).unwrap().1, w);
    let meta = Weights {
        weights: Vec::new(),
        ..w.clone()
    };
    assert_eq!(
        encode_weights_from(&env(), &meta, &w.weights, Dtype::F32),
        bytes
    );
    let mut parts = weights_header(&env(), &meta, w.weights.len(), Dtype::F32);
    parts.extend_from_slice(vector_bytes(&w.weights, Dtype::F32, &mut Vec::new()));
    assert_eq!(parts, bytes);
    // a weights message is not a gradient
    assert!(matches!(
        decode_gradient(&bytes, "run1", None),
        Err(DecodeError::WrongKind { .. })
    ));
}

#[test]
fn bad_binary_messages_are_typed_errors() {
    let bytes = encode_gradient(&env(), &grad(50));
    assert!(matches!(
        decode_gradient(&bytes, "other", None),
        Err(DecodeError::ForeignRun { .. })
    ));
    assert!(matches!(
        decode_gradient(&bytes, "run1", Some(51)),
        Err(DecodeError::WrongLength {
            got: 50,
            expected: 51
        })
    ));
    let mut v = bytes.clone();
    v[4] = 9;
    assert!(matches!(
        decode_gradient(&v, "run1", None),
        Err(DecodeError::WrongVersion { got: 9 })
    ));
    let mut m = bytes.clone();
    m[0] = b'X';
    assert_eq!(
        decode_gradient(&m, "run1", None),
        Err(DecodeError::BadMagic)
    );
    assert_eq!(
        decode_gradient(b"", "run1", None),
        Err(DecodeError::BadMagic)
    );
    let mut nan = grad(50);
    nan.grad[13] = f32::NAN;
    assert_eq!(
        decode_gradient(&encode_gradient(&env(), &nan), "run1", None),
        Err(DecodeError::NonFinite("vector"))
    );
    let mut inf = grad(5);
    inf.episode_reward = f64::INFINITY;
    assert!(matches!(
        decode_gradient(&encode_gradient(&env(), &inf), "run1", None),
        Err(DecodeError::NonFinite(_))
    ));
    let mut nan_loss = grad(5);
    nan_loss.losses.critic = f32::NAN;
    let mut into = Vec::new();
    assert_eq!(
        proto::decode_gradient_into(
            &[&encode_gradient(&env(), &nan_loss)],
            "run1",
            None,
            &mut into
        )
        .map(|_| ()),
        Err(DecodeError::NonFinite("losses"))
    );
    // the losses travel
    let mut with_loss = grad(5);
    with_loss.losses = proto::Losses {
        policy: -0.5,
        critic: 0.25,
        entropy: 1.5,
    };
    let back = decode_gradient(&encode_gradient(&env(), &with_loss), "run1", None).unwrap();
    assert_eq!(back.1.losses, with_loss.losses);
    // every truncation is refused
    for cut in 0..bytes.len() {
        assert!(
            decode_gradient(&bytes[..cut], "run1", None).is_err(),
            "cut at {cut}"
        );
    }
    // trailing garbage is refused
    let mut long = bytes.clone();
    long.push(0);
    assert!(decode_gradient(&long, "run1", None).is_err());
    // a length field claiming 4 GB allocates nothing and is refused
    let mut huge = bytes.clone();
    let vec_len_at = bytes.len() - 4 * 50 - 4;
    huge[vec_len_at..vec_len_at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(matches!(
        decode_gradient(&huge, "run1", None),
        Err(DecodeError::Malformed(_))
    ));
    let big = vec![0u8; MAX_MESSAGE_BYTES + 1];
    assert!(matches!(
        decode_gradient(&big, "run1", None),
        Err(DecodeError::Oversized(_))
    ));
    // a JSON array of zeros just over the JSON limit is refused unparsed
    // (parsed, 1 MiB of `0,` would be half a million values)
    let mut arr = b"[".to_vec();
    while arr.len() < MAX_JSON_BYTES {
        arr.extend_from_slice(b"0,");
    }
    arr.extend_from_slice(b"0]");
    assert!(matches!(
        decode_json::<EpisodeReport>(&arr, "run1"),
        Err(DecodeError::Oversized(n)) if n == arr.len()
    ));
    // the same bytes under the limit are parsed, and refused as no message
    assert!(matches!(
        decode_json::<EpisodeReport>(&arr[arr.len() - MAX_JSON_BYTES + 1..], "run1"),
        Err(DecodeError::Malformed(_))
    ));
}

#[test]
fn json_messages_round_trip_and_refuse_foreign_ones() {
    let rep = EpisodeReport {
        index: 4,
        reward: 12.0,
        steps: 13,
        end: EpisodeEnd::Forward,
        mean_step_time: 0.66,
        distance: 2.0,
        version: 40,
        period: 10,
        dropped: 2,
        fetches_failed: 3,
    };
    let bytes = encode_json(&env(), &rep);
    let text = std::str::from_utf8(&bytes).unwrap();
    assert!(
        text.contains(r#""magic":"BA3C""#) && text.contains(r#""end":"forward""#),
        "{text}"
    );
    let (e, back): (Envelope, EpisodeReport) = decode_json(&bytes, "run1").unwrap();
    assert_eq!(e.sender, "w0");
    assert_eq!(back, rep);
    assert!(matches!(
        decode_json::<EpisodeReport>(&bytes, "x"),
        Err(DecodeError::ForeignRun { .. })
    ));
    let other = text.replace(r#""protocol":1"#, r#""protocol":2"#);
    assert!(matches!(
        decode_json::<EpisodeReport>(other.as_bytes(), "run1"),
        Err(DecodeError::WrongVersion { got: 2 })
    ));
    assert_eq!(
        decode_json::<EpisodeReport>(b"{}", "run1"),
        Err(DecodeError::BadMagic)
    );
    assert!(matches!(
        decode_json::<EpisodeReport>(b"\xff\x00garbage", "run1"),
        Err(DecodeError::Malformed(_))
    ));
    // NaN cannot travel: it is encoded as null and refused
    let mut nan = rep.clone();
    nan.reward = f64::NAN;
    assert!(decode_json::<EpisodeReport>(&encode_json(&env(), &nan), "run1").is_err());
    let stop = encode_json(&env(), &Control::Stop);
    assert_eq!(
        decode_json::<Control>(&stop, "run1").unwrap().1,
        Control::Stop
    );
}

#[test]
fn the_weights_frame_check_agrees_with_the_decoder_on_framing() {
    let w = Weights {
        version: 3,
        incarnation: 1,
        episodes: 2,
        acks: Default::default(),
        weights: vec![0.5; 40],
    };
    let good = encode_weights(&env(), &w);
    assert!(check_weights_frame(&good, "run1", Some(40)).is_ok());
    assert!(matches!(
        check_weights_frame(&good, "run1", Some(41)),
        Err(DecodeError::WrongLength { .. })
    ));
    assert!(matches!(
        check_weights_frame(&good, "other", None),
        Err(DecodeError::ForeignRun { .. })
    ));
    assert!(matches!(
        check_weights_frame(b"garbage", "run1", None),
        Err(DecodeError::BadMagic)
    ));
    // a gradient is not weights
    assert!(check_weights_frame(&encode_gradient(&env(), &grad(40)), "run1", None).is_err());
    // every truncation and one extra byte break the frame
    for cut in 0..good.len() {
        assert!(
            check_weights_frame(&good[..cut], "run1", None).is_err(),
            "cut {cut}"
        );
    }
    let mut long = good.clone();
    long.push(0);
    assert!(check_weights_frame(&long, "run1", None).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]
    #[test]
    fn decoders_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = decode_gradient(&bytes, "run1", None);
        let _ = decode_weights(&bytes, "run1", Some(10));
        // whatever passes the full decoder passes the frame check
        if decode_weights(&bytes, "run1", None).is_ok() {
            prop_assert!(check_weights_frame(&bytes, "run1", None).is_ok());
        }
        let _ = decode_json::<EpisodeReport>(&bytes, "run1");
        let _ = decode_json::<Progress>(&bytes, "run1");
        let _ = decode_json::<Control>(&bytes, "run1");
    }

    #[test]
    fn mutated_gradients_never_panic(pos in 0usize..300, val in any::<u8>()) {
        let mut bytes = encode_gradient(&env(), &grad(60));
        let p = pos % bytes.len();
        bytes[p] = val;
        let _ = decode_gradient(&bytes, "run1", Some(60));
    }
}

#[test]
fn the_weights_header_fits_by_design_and_max_binary_len_bounds_every_message() {
    // the largest acks a server sends: MAX_ACKS ids of 64 characters, each
    // at the widest sequence number
    let acks = (0..proto::MAX_ACKS)
        .map(|i| (format!("{i:0>64}"), u64::MAX))
        .collect();
    let w = Weights {
        version: u64::MAX,
        incarnation: u64::MAX,
        episodes: u64::MAX,
        acks,
        weights: vec![0.5; 1000],
    };
    let long = Envelope {
        run: "r".repeat(255),
        sender: "s".repeat(255),
    };
    let bytes = encode_weights(&long, &w);
    assert!(
        bytes.len() <= proto::max_binary_len(1000),
        "{}",
        bytes.len()
    );
    let (_, back) = decode_weights(&bytes, &long.run, Some(1000)).unwrap();
    assert_eq!(back.acks.len(), proto::MAX_ACKS);
    assert_eq!(back, w);
    // one ack more than 2×MAX_ACKS no longer fits the body limit: the bound is
    // what keeps the header decodable
    let too_many = Weights {
        acks: (0..2 * proto::MAX_ACKS)
            .map(|i| (format!("{i:0>64}"), u64::MAX))
            .collect(),
        ..w.clone()
    };
    assert!(decode_weights(&encode_weights(&long, &too_many), &long.run, Some(1000)).is_err());
    let g = grad(1000);
    assert!(encode_gradient(&long, &g).len() <= proto::max_binary_len(1000));
}

/// The bf16 rounding of `x` by the `half` crate's reference conversion.
fn half_bits(x: f32) -> u16 {
    half::bf16::from_f32(x).to_bits()
}

#[test]
fn bf16_rounds_to_nearest_even_as_the_half_crate_does() {
    // every f32 whose low 16 bits sit at the rounding's edges, over every
    // high half: ties (0x8000), just below and above, and the extremes
    for hi in 0..=u16::MAX {
        for lo in [0u32, 1, 0x7FFF, 0x8000, 0x8001, 0xFFFF] {
            let x = f32::from_bits((u32::from(hi) << 16) | lo);
            let (ours, theirs) = (bf16_bits(x), half_bits(x));
            if x.is_nan() {
                assert!(bf16_value(ours).is_nan(), "{x:e}: {ours:#06x}");
            } else {
                assert_eq!(ours, theirs, "{x:e} ({:#010x})", x.to_bits());
            }
        }
    }
    // exact where bf16 holds the number; half an ulp at most elsewhere
    assert_eq!(bf16_value(bf16_bits(1.5)), 1.5);
    assert_eq!(bf16_value(bf16_bits(-0.0)).to_bits(), (-0.0f32).to_bits());
    // f32::MAX rounds beyond bf16's range: an infinity, refused on receipt
    assert!(bf16_value(bf16_bits(f32::MAX)).is_infinite());
}

/// `bytes` cut into parts at `cuts` (sorted, within the length).
fn split<'a>(bytes: &'a [u8], cuts: &[usize]) -> Vec<&'a [u8]> {
    let mut parts = Vec::new();
    let mut at = 0;
    for &c in cuts {
        parts.push(&bytes[at..c]);
        at = c;
    }
    parts.push(&bytes[at..]);
    parts
}

proptest! {
    #[test]
    fn bf16_messages_round_trip_to_the_rounded_vector_in_any_parts(
        v in proptest::collection::vec(-1e30f32..1e30, 0..300),
        mut cuts in proptest::collection::vec(0usize..2000, 0..6),
        bf16 in any::<bool>(),
    ) {
        let dtype = if bf16 { Dtype::Bf16 } else { Dtype::F32 };
        let g = Gradient { grad: v.clone(), ..grad(0) };
        let bytes = encode_gradient_as(&env(), &g, dtype);
        // the header, then 2 or 4 bytes a number
        let header = gradient_header(&env(), &Gradient { grad: Vec::new(), ..g.clone() }, v.len(), dtype);
        prop_assert_eq!(bytes.len(), header.len() + dtype.size() * v.len());
        let expected: Vec<f32> = match dtype {
            Dtype::F32 => v.clone(),
            Dtype::Bf16 => v.iter().map(|&x| bf16_value(bf16_bits(x))).collect(),
        };
        for cut in cuts.iter_mut() {
            *cut = (*cut).min(bytes.len());
        }
        cuts.sort_unstable();
        let parts = split(&bytes, &cuts);
        let mut into = vec![7.0; 3];
        let (e, back) = decode_gradient_into(&parts, "run1", Some(v.len()), &mut into).unwrap();
        prop_assert_eq!(e, env());
        prop_assert_eq!(back.seq, g.seq);
        prop_assert_eq!(&into, &expected);
        // within half a bf16 ulp of the f32 (8 bits of mantissa)
        for (a, b) in v.iter().zip(&into) {
            prop_assert!((a - b).abs() <= a.abs() * (1.0 / 256.0), "{a} {b}");
        }
        // weights alike, and the header alone
        let w = Weights { version: 3, incarnation: 5, episodes: 1, acks: Default::default(), weights: Vec::new() };
        let wb = encode_weights_from(&env(), &w, &v, dtype);
        let wparts = split(&wb, &cuts.iter().map(|&c| c.min(wb.len())).collect::<Vec<_>>());
        prop_assert_eq!(decode_weights_parts(&wparts, "run1", None).unwrap().1.weights, expected);
        prop_assert_eq!(decode_weights_header(&wparts, "run1", None).unwrap().1.version, 3);
        prop_assert!(check_weights_frame_parts(&wparts, "run1", Some(v.len())).is_ok());
        // every truncation of the parts is refused
        let cut = bytes.len() / 2;
        prop_assert!(decode_gradient_into(&split(&bytes[..cut], &cuts.iter().map(|&c| c.min(cut)).collect::<Vec<_>>()), "run1", None, &mut into).is_err());
    }
}

#[test]
fn a_bf16_message_is_half_the_bytes_and_refuses_what_f32_refuses() {
    let g = grad(1000);
    let f = encode_gradient(&env(), &g);
    let b = encode_gradient_as(&env(), &g, Dtype::Bf16);
    assert_eq!(f.len() - b.len(), 2 * 1000);
    // the kind byte says how the numbers are written; a weights decoder
    // refuses a bf16 gradient as it refuses an f32 one
    assert_ne!(f[6], b[6]);
    assert!(matches!(
        decode_weights(&b, "run1", None),
        Err(DecodeError::WrongKind { .. })
    ));
    // an unknown number format is refused
    let mut odd = b.clone();
    odd[6] = (odd[6] & 0x0F) | 0x70;
    assert!(matches!(
        decode_gradient(&odd, "run1", None),
        Err(DecodeError::WrongKind { .. })
    ));
    // a number beyond bf16's range arrives as an infinity: refused
    let mut big = grad(4);
    big.grad[2] = f32::MAX;
    assert_eq!(
        decode_gradient(&encode_gradient_as(&env(), &big, Dtype::Bf16), "run1", None),
        Err(DecodeError::NonFinite("vector"))
    );
    // the wants-weights flag travels in the kind byte, for gradients only
    let wants = Gradient {
        wants_weights: true,
        ..grad(3)
    };
    let wb = encode_gradient_as(&env(), &wants, Dtype::Bf16);
    assert!(decode_gradient(&wb, "run1", None).unwrap().1.wants_weights);
    assert!(!decode_gradient(&b, "run1", None).unwrap().1.wants_weights);
    let mut flagged = encode_weights(
        &env(),
        &Weights {
            version: 1,
            incarnation: 1,
            episodes: 0,
            acks: Default::default(),
            weights: vec![1.0],
        },
    );
    flagged[6] |= 0x08;
    assert!(matches!(
        decode_weights(&flagged, "run1", None),
        Err(DecodeError::WrongKind { .. })
    ));
    // and a NaN stays one
    big.grad[2] = f32::NAN;
    assert_eq!(
        decode_gradient(&encode_gradient_as(&env(), &big, Dtype::Bf16), "run1", None),
        Err(DecodeError::NonFinite("vector"))
    );
    // every truncation of a bf16 message is refused
    for cut in 0..b.len() {
        assert!(
            decode_gradient(&b[..cut], "run1", None).is_err(),
            "cut at {cut}"
        );
    }
}
