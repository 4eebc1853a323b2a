//! Checkpoint files: written atomically (write, fsync, rename, fsync the
//! directory), loaded newest-valid-first, corrupt ones named and skipped.

use std::fs;
use std::path::PathBuf;

use agent::checkpoint::Checkpoint;
use anyhow::{Context, Result};
use runs::RunDir;

/// Writes `ck` into the run's `checkpoints/` atomically and keeps the
/// newest `keep` files.
pub fn save(dir: &RunDir, ck: &Checkpoint, keep: usize) -> Result<PathBuf> {
    let bytes = ck.encode().context("cannot encode checkpoint")?;
    Ok(dir.save_checkpoint(ck.version, &bytes, keep)?)
}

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

#[cfg(test)]
mod tests {
    use super::*;
    use agent::optim::Optimizer;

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
        save(&dir, &ck(10), 5).unwrap();
        let newest = save(&dir, &ck(20), 5).unwrap();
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
