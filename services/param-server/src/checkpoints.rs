//! Checkpoint files, loaded newest-valid-first, corrupt ones named and
//! skipped, and the resume from them (the run writer, `runs::RunWriter`,
//! writes them atomically).

use std::fs;
use std::path::PathBuf;

use agent::checkpoint::Checkpoint;
use run_config::RunConfig;
use runs::RunDir;

/// What [`load_newest`] found.
pub type Found = (Option<(PathBuf, Checkpoint)>, Vec<(PathBuf, String)>);

/// The newest checkpoint in `dir` that decodes, with every newer one that
/// did not (path and reason).
pub fn load_newest(dir: &RunDir) -> Found {
    let mut all = dir.checkpoint_files();
    let mut skipped = Vec::new();
    while let Some(p) = all.pop() {
        match fs::read(&p) {
            Ok(bytes) => match Checkpoint::decode(&bytes) {
                Ok(ck) => return (Some((p, ck)), skipped),
                Err(e) => skipped.push((p, e.to_string())),
            },
            Err(e) => skipped.push((p, e.to_string())),
        }
    }
    (None, skipped)
}

/// The newest checkpoint that decodes (corrupt ones named and skipped),
/// after removing what interrupted writes left; a config that changed
/// since is named key by key.
pub fn resume(dir: &RunDir, cfg: &RunConfig) -> Option<Checkpoint> {
    for p in dir.remove_stale_tmp() {
        tracing::info!("removed {}, left by an interrupted write", p.display());
    }
    let (resume, skipped) = load_newest(dir);
    for (p, why) in &skipped {
        tracing::warn!("skipping corrupt checkpoint {}: {why}", p.display());
    }
    let (p, c) = resume?;
    tracing::info!(
        "resuming from {} (version {}, {} episodes)",
        p.display(),
        c.version,
        c.episodes
    );
    if c.config_hash != cfg.hash() {
        // the config is honoured (the optimizer's moments carry over,
        // its settings are the config's); the differences are named
        let diffs = cfg.differences(&c.config);
        if c.config.is_empty() || diffs.is_empty() {
            tracing::warn!(
                "checkpoint {} was written under another config (hash {} vs {}); resuming under this one",
                p.display(),
                c.config_hash,
                cfg.hash()
            );
        } else {
            tracing::warn!(
                "checkpoint {} was written under another config; resuming under this one, which changes {}",
                p.display(),
                diffs.join(", ")
            );
        }
    }
    Some(c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use agent::optim::Optimizer;

    fn save(dir: &RunDir, ck: &Checkpoint, keep: usize) -> PathBuf {
        dir.save_checkpoint(ck.version, &ck.encode().unwrap(), keep)
            .unwrap()
    }

    fn ck(version: u64) -> Checkpoint {
        let cfg = agent::AgentConfig::default();
        let p = agent::Policy::new(&cfg, &walker::WalkerConfig::default(), 1).unwrap();
        let weights = p.net.weights().unwrap();
        let optimizer = Optimizer::new(cfg.optimizer, weights.len(), p.net.actor_len());
        Checkpoint {
            version,
            episodes: version / 2,
            shape: p.net.shape().clone(),
            weights,
            optimizer,
            rng_state: vec![7],
            config_hash: "x".into(),
            learnt: Default::default(),
            config: String::new(),
        }
    }

    #[test]
    fn a_corrupt_newest_checkpoint_is_named_and_the_previous_one_used() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = RunDir::new(tmp.path());
        save(&dir, &ck(10), 5);
        let newest = save(&dir, &ck(20), 5);
        let good = fs::read(&newest).unwrap();
        for (what, bytes) in [
            ("truncated", good[..good.len() / 3].to_vec()),
            ("bit-flipped", {
                let mut b = good.clone();
                let i = b.len() / 2;
                b[i] ^= 0x10;
                b
            }),
            ("emptied", Vec::new()),
        ] {
            fs::write(&newest, &bytes).unwrap();
            let (found, skipped) = load_newest(&dir);
            let (path, c) = found.unwrap_or_else(|| panic!("{what}: nothing loaded"));
            assert_eq!(c.version, 10, "{what}: the previous good one is used");
            assert_ne!(path, newest);
            assert_eq!(skipped.len(), 1, "{what}");
            assert_eq!(skipped[0].0, newest, "{what}: the bad one is named");
            assert!(!skipped[0].1.is_empty());
        }
        // intact again: the newest wins
        fs::write(&newest, &good).unwrap();
        assert_eq!(load_newest(&dir).0.unwrap().1.version, 20);
    }
}
