//! Checkpoint files: written atomically (write, fsync, rename, fsync the
//! directory), loaded newest-valid-first, corrupt ones named and skipped.

use std::fs;
use std::path::{Path, PathBuf};

use agent::checkpoint::Checkpoint;
use anyhow::{Context, Result};

fn name(version: u64) -> String {
    format!("ckpt-{version:012}.bin")
}

/// Writes `ck` into `dir` atomically and keeps the newest `keep` files.
pub fn save(dir: &Path, ck: &Checkpoint, keep: usize) -> Result<PathBuf> {
    fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let bytes = ck.encode().context("cannot encode checkpoint")?;
    let path = dir.join(name(ck.version));
    runs::write_atomic(&path, &bytes)?;
    let mut all = list(dir);
    all.sort();
    while all.len() > keep {
        let old = all.remove(0);
        let _ = fs::remove_file(old);
    }
    Ok(path)
}

fn list(dir: &Path) -> Vec<PathBuf> {
    let Ok(rd) = fs::read_dir(dir) else {
        return Vec::new();
    };
    rd.flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("ckpt-") && n.ends_with(".bin"))
        })
        .collect()
}

/// What [`load_newest`] found.
pub type Found = (Option<(PathBuf, Checkpoint)>, Vec<(PathBuf, String)>);

/// The newest checkpoint in `dir` that decodes, with every newer one that
/// did not (path and reason).
pub fn load_newest(dir: &Path) -> Found {
    let mut all = list(dir);
    all.sort();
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
        let dir = tempfile::tempdir().unwrap();
        save(dir.path(), &ck(10), 5).unwrap();
        let newest = save(dir.path(), &ck(20), 5).unwrap();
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
            let (found, skipped) = load_newest(dir.path());
            let (path, c) = found.unwrap_or_else(|| panic!("{what}: nothing loaded"));
            assert_eq!(c.version, 10, "{what}: the previous good one is used");
            assert_ne!(path, newest);
            assert_eq!(skipped.len(), 1, "{what}");
            assert_eq!(skipped[0].0, newest, "{what}: the bad one is named");
            assert!(!skipped[0].1.is_empty());
        }
        // intact again: the newest wins
        fs::write(&newest, &good).unwrap();
        assert_eq!(load_newest(dir.path()).0.unwrap().1.version, 20);
    }
}
