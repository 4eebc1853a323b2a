//! Flat vectors, model files and checkpoints: round trips and refusals.

use agent::checkpoint::{Checkpoint, CheckpointError};
use agent::loss::n_step_returns;
use agent::optim::{Optimizer, OptimizerConfig};
use agent::{model, AgentConfig, Policy, Variant};
use walker::WalkerConfig;

fn policy(variant: Variant, seed: u64) -> Policy {
    let cfg = AgentConfig {
        variant,
        ..AgentConfig::default()
    };
    Policy::new(&cfg, &WalkerConfig::default(), seed).unwrap()
}

#[test]
fn n_step_returns_by_hand() {
    // 1 + 0.9·(1 + 0.9·(1 + 0.9·5)) = 1 + 0.9 + 0.81 + 0.729·5
    let r = n_step_returns(&[1.0, 1.0, 1.0], Some(5.0), 0.9);
    assert!((r[2] - (1.0 + 0.9 * 5.0)).abs() < 1e-12);
    assert!((r[1] - (1.0 + 0.9 * 5.5)).abs() < 1e-12);
    assert!((r[0] - (1.0 + 0.9 + 0.81 + 0.729 * 5.0)).abs() < 1e-12);
    // a fall: last reward 0, no bootstrap
    let r = n_step_returns(&[1.0, 1.0, 0.0], None, 0.5);
    assert_eq!(r, vec![1.5, 1.0, 0.0]);
    assert!(n_step_returns(&[], Some(3.0), 0.9).is_empty());
}

#[test]
fn paper_sized_networks_have_the_documented_layout() {
    let p = policy(Variant::S4, 0);
    let shape = p.net.shape();
    // actor 3·300+300 + 300·200+200 + 200·4+4, critic 3·300+300 + 300·200+200 + 200+1
    assert_eq!(p.net.actor_len(), 1200 + 60200 + 804);
    assert_eq!(shape.len(), 1200 + 60200 + 804 + 1200 + 60200 + 201);
    let names: Vec<String> = shape.params().into_iter().map(|(n, _)| n).collect();
    assert_eq!(names[0], "actor.l1.weight");
    assert_eq!(names[5], "actor.head.bias");
    assert_eq!(names[6], "critic.l1.weight");
    assert_eq!(names[11], "critic.v.bias");
}

#[test]
fn flat_weights_round_trip_and_mismatches_are_errors() {
    let a = policy(Variant::S3, 1);
    let b = policy(Variant::S3, 2);
    let wa = a.net.weights().unwrap();
    assert_ne!(wa, b.net.weights().unwrap());
    b.net.set_weights(&wa).unwrap();
    assert_eq!(b.net.weights().unwrap(), wa);
    let obs = [0.1, -0.2, 0.3];
    assert_eq!(a.distribution(&obs).unwrap(), b.distribution(&obs).unwrap());
    // wrong length, NaN: refused, nothing changed
    assert!(b.net.set_weights(&wa[1..]).is_err());
    let mut bad = wa.clone();
    bad[7] = f32::NAN;
    let e = b.net.set_weights(&bad).unwrap_err().to_string();
    assert!(e.contains("index 7"), "{e}");
    assert_eq!(b.net.weights().unwrap(), wa);
    // wrong observation length
    assert!(a.distribution(&[0.0, 0.0]).is_err());
}

#[test]
fn model_file_round_trip() {
    let p = policy(Variant::S2, 4);
    let bytes = model::encode(&p, "abc123").unwrap();
    let (q, meta) = model::decode(&bytes).unwrap();
    assert_eq!(meta.config_hash, "abc123");
    assert_eq!(meta.variant, Variant::S2);
    assert_eq!(q.net.weights().unwrap(), p.net.weights().unwrap());
    assert_eq!(q.ranges, p.ranges);
    assert_eq!(q.obs, p.obs);
    let obs = [0.5, -0.5];
    assert_eq!(q.distribution(&obs).unwrap(), p.distribution(&obs).unwrap());
    // the robot travels with the model
    assert_eq!(q.walker, p.walker);
    assert_eq!(meta.walker(), p.walker);
    assert_eq!(q.walker.hip, walker::Hip::Servo);
}

/// A model file from before the servo model has no walker entry: it is a
/// spring model, with the file's action ranges; a walker entry that does not
/// validate is refused.
#[test]
fn a_model_without_a_walker_is_a_spring_model() {
    let p = policy(Variant::S4, 4);
    let bytes = model::encode(&p, "h").unwrap();
    let rewrite = |edit: &dyn Fn(&mut serde_json::Value)| {
        let (_, hdr) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let mut info = hdr.metadata().clone().unwrap();
        let mut meta: serde_json::Value = serde_json::from_str(&info["biped"]).unwrap();
        edit(&mut meta);
        info.insert("biped".into(), meta.to_string());
        let tensors: Vec<(String, safetensors::tensor::TensorView)> = st.tensors();
        safetensors::serialize(tensors, Some(info)).unwrap()
    };
    let old = rewrite(&|m| {
        let o = m.as_object_mut().unwrap();
        o.remove("walker");
        o["ranges"].as_object_mut().unwrap().remove("sa_absent");
    });
    let (q, meta) = model::decode(&old).unwrap();
    assert!(meta.walker.is_none());
    assert_eq!(q.walker.hip, walker::Hip::Spring);
    assert_eq!(q.walker.vp, p.ranges.vp);
    assert_eq!(q.walker.sa_range(), p.ranges.sa);
    assert_eq!(q.ranges.sa_absent, 0.0);
    let bad = rewrite(&|m| m["walker"]["hip_accel"] = serde_json::json!(-1.0));
    let e = model::decode(&bad).unwrap_err().to_string();
    assert!(e.contains("hip_accel"), "{e}");
}

#[test]
fn bad_model_files_are_refused_with_a_reason() {
    let p = policy(Variant::S4, 4);
    let bytes = model::encode(&p, "h").unwrap();
    // truncated
    let e = model::decode(&bytes[..bytes.len() / 2])
        .unwrap_err()
        .to_string();
    assert!(e.contains("safetensors"), "{e}");
    // garbage
    assert!(model::decode(b"hello world, not a model").is_err());
    // a safetensors file without our metadata
    let data = vec![0u8; 16];
    let view =
        safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![4], &data).unwrap();
    let foreign = safetensors::serialize(vec![("x", view)], None).unwrap();
    let e = model::decode(&foreign).unwrap_err().to_string();
    assert!(e.contains("metadata"), "{e}");
    // metadata that disagrees with the tensors (claims S1 sizes)
    let other = policy(Variant::S1, 0);
    let s1 = model::encode(&other, "h").unwrap();
    let (_, meta_s1) = model::decode(&s1).unwrap();
    let (_, hdr) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut info = hdr.metadata().clone().unwrap();
    info.insert("biped".into(), serde_json::to_string(&meta_s1).unwrap());
    let tensors: Vec<(String, safetensors::tensor::TensorView)> = st.tensors();
    let lying = safetensors::serialize(tensors, Some(info)).unwrap();
    let e = model::decode(&lying).unwrap_err().to_string();
    assert!(e.contains("shape") || e.contains("missing"), "{e}");
    // a tiny file whose metadata claims huge networks is refused by size,
    // before anything of that size is reserved
    let (_, mut huge) = model::decode(&bytes).unwrap();
    huge.shape.hidden = vec![65536, 65536];
    let mut info = hdr.metadata().clone().unwrap();
    info.insert("biped".into(), serde_json::to_string(&huge).unwrap());
    let tiny = safetensors::serialize(
        Vec::<(String, safetensors::tensor::TensorView)>::new(),
        Some(info),
    )
    .unwrap();
    let e = model::decode(&tiny).unwrap_err().to_string();
    assert!(
        e.contains("the metadata claims") && e.contains("parameters"),
        "{e}"
    );
    assert!(tiny.len() < 4096, "{}", tiny.len());
}

fn checkpoint() -> Checkpoint {
    let p = policy(Variant::S4, 9);
    let weights = p.net.weights().unwrap();
    let mut optimizer =
        Optimizer::new(OptimizerConfig::default(), weights.len(), p.net.actor_len());
    let mut w = weights.clone();
    let g: Vec<f32> = (0..w.len()).map(|i| (i % 7) as f32 * 1e-3).collect();
    optimizer.apply(&mut w, &g).unwrap();
    Checkpoint {
        version: 41,
        episodes: 17,
        shape: p.net.shape().clone(),
        weights: w,
        optimizer,
        rng_state: vec![1, 2, 3],
        config_hash: "cafe".into(),
        learnt: agent::checkpoint::Learnt {
            best_reward: 3.5,
            first_at_target: Some(2),
            judged_steps: Some(100),
            best: Some((100, weights.clone())),
            solved_at: None,
        },
        config: "[train]\nepisodes = 3\n".into(),
    }
}

#[test]
fn checkpoint_round_trip() {
    let ck = checkpoint();
    let bytes = ck.encode().unwrap();
    assert_eq!(Checkpoint::decode(&bytes).unwrap(), ck);
}

#[test]
fn corrupt_checkpoints_are_detected_and_named() {
    let bytes = checkpoint().encode().unwrap();
    assert!(matches!(
        Checkpoint::decode(&bytes[..bytes.len() - 10]),
        Err(CheckpointError::Truncated { .. })
    ));
    assert!(matches!(
        Checkpoint::decode(&bytes[..8]),
        Err(CheckpointError::Truncated { .. })
    ));
    for pos in [30, bytes.len() / 2, bytes.len() - 1] {
        let mut flipped = bytes.clone();
        flipped[pos] ^= 0x10;
        assert!(
            matches!(
                Checkpoint::decode(&flipped),
                Err(CheckpointError::Checksum { .. })
            ),
            "bit flip at {pos} not detected"
        );
    }
    let mut magic = bytes.clone();
    magic[0] = b'X';
    assert_eq!(Checkpoint::decode(&magic), Err(CheckpointError::BadMagic));
    let mut huge = bytes.clone();
    huge[8..16].copy_from_slice(&u64::MAX.to_le_bytes());
    assert!(matches!(
        Checkpoint::decode(&huge),
        Err(CheckpointError::Payload(_))
    ));
}

/// The plain f32 actor that acting uses is the candle actor, and follows
/// weight loads.
#[test]
fn fast_acting_path_matches_candle_and_follows_new_weights() {
    for v in [Variant::S1, Variant::S2, Variant::S4] {
        let p = policy(v, 11);
        let other = policy(v, 12);
        let od = v.obs_dim();
        for k in 0..20 {
            let obs: Vec<f64> = (0..od)
                .map(|i| ((k * 7 + i * 3) % 11) as f64 / 5.0 - 1.0)
                .collect();
            let (m1, s1) = p.distribution(&obs).unwrap();
            let (m2, s2) = p.distribution_fast(&obs).unwrap();
            for j in 0..m1.len() {
                assert!((m1[j] - m2[j]).abs() < 1e-5 && (s1[j] - s2[j]).abs() < 1e-5);
            }
        }
        let obs = vec![0.3; od];
        let before = p.distribution_fast(&obs).unwrap();
        p.net.set_weights(&other.net.weights().unwrap()).unwrap();
        let after = p.distribution_fast(&obs).unwrap();
        assert_ne!(before, after);
        let (m, _) = other.distribution(&obs).unwrap();
        assert!((after.0[0] - m[0]).abs() < 1e-5);
        assert!(p.distribution_fast(&vec![0.0; od + 1]).is_err());
    }
}

/// Acting on the same weights past `PACK_AFTER` acts (the packed actor)
/// gives the bits of the first acts (the unpacked one), and a weight load
/// after that is followed at once, packed again once it has served as many.
#[test]
fn the_packed_actor_gives_the_same_acts_and_follows_new_weights() {
    let p = policy(Variant::S4, 21);
    let other = policy(Variant::S4, 22);
    let od = Variant::S4.obs_dim();
    let obs = |k: usize| -> Vec<f64> {
        (0..od)
            .map(|i| ((k * 5 + i * 3) % 13) as f64 / 6.0 - 1.0)
            .collect()
    };
    let n = 3 * agent::policy::PACK_AFTER as usize;
    let first: Vec<_> = (0..n)
        .map(|k| {
            assert_eq!(
                p.acting_is_packed(),
                k > agent::policy::PACK_AFTER as usize,
                "act {k}"
            );
            p.distribution_fast(&obs(k)).unwrap()
        })
        .collect();
    // the same observations again: all of them packed now
    for (k, f) in first.iter().enumerate() {
        assert_eq!(&p.distribution_fast(&obs(k)).unwrap(), f, "act {k}");
    }
    p.net.set_weights(&other.net.weights().unwrap()).unwrap();
    assert!(!p.acting_is_packed(), "packed for the old weights");
    for (k, old) in first.iter().enumerate() {
        let now = p.distribution_fast(&obs(k)).unwrap();
        assert_eq!(
            now,
            other.distribution_fast(&obs(k)).unwrap(),
            "act {k} after the load"
        );
        assert_ne!(&now, old, "act {k}: old weights");
    }
    assert!(p.acting_is_packed());
}

/// The policy's distribution travels with the model, so a squashed model
/// acts on `tanh m` and a clipped one on `clip(m)` wherever it is loaded; a
/// file without the entry (from before the squashed policy) is the paper's
/// Gaussian.
#[test]
fn the_policy_kind_travels_with_the_model_file() {
    use agent::config::PolicyKind;
    for kind in [
        PolicyKind::Gaussian,
        PolicyKind::Squashed,
        PolicyKind::Clipped,
    ] {
        let cfg = AgentConfig {
            variant: Variant::S4,
            policy: kind,
            // a head far from 0, where tanh m and m differ
            mu_init_scale: 30.0,
            ..AgentConfig::default()
        };
        let p = Policy::new(&cfg, &WalkerConfig::default(), 3).unwrap();
        let (q, meta) = model::decode(&model::encode(&p, "h").unwrap()).unwrap();
        assert_eq!(meta.policy, kind);
        assert_eq!(q.net.policy(), kind);
        let obs = [0.2, -0.1, 0.4];
        let none: Option<&mut rand_chacha::ChaCha8Rng> = None;
        let a = p.act(&obs, none).unwrap();
        let none: Option<&mut rand_chacha::ChaCha8Rng> = None;
        assert_eq!(q.act(&obs, none).unwrap(), a);
        let (m, _) = p.distribution_fast(&obs).unwrap();
        // the deterministic action is tanh m for the paper's Gaussian and
        // the squashed one, clip(m) for the clipped one
        let u: Vec<f64> = match kind {
            PolicyKind::Gaussian => m.clone(),
            PolicyKind::Squashed => m.iter().map(|x| x.tanh()).collect(),
            PolicyKind::Clipped => m.iter().map(|x| x.clamp(-1.0, 1.0)).collect(),
        };
        assert_eq!(a.action, p.to_action(&u));
        if kind != PolicyKind::Gaussian {
            assert!(m.iter().any(|x| x.abs() > 1.0), "{m:?}: a vacuous check");
        }
    }
    // a file whose metadata has no `policy` (a squashed model's entry
    // blanked in the header, whose length stays): read as the Gaussian
    let p = policy(Variant::S4, 1);
    assert_eq!(p.net.policy(), PolicyKind::Squashed, "the default");
    let mut bytes = model::encode(&p, "h").unwrap();
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = String::from_utf8(bytes[8..8 + header_len].to_vec()).unwrap();
    let entry = r#",\"policy\":\"squashed\""#;
    assert!(header.contains(entry), "{header}");
    let blank = header.replacen(entry, &" ".repeat(entry.len()), 1);
    bytes[8..8 + header_len].copy_from_slice(blank.as_bytes());
    let (q, meta) = model::decode(&bytes).unwrap();
    assert_eq!(meta.policy, PolicyKind::Gaussian);
    assert_eq!(q.net.policy(), PolicyKind::Gaussian);
    assert_eq!(q.net.weights().unwrap(), p.net.weights().unwrap());
}
