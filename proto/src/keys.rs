//! Key expressions under `biped/<run>/`.

/// The id of the `i`-th worker a supervisor starts (`w0`, `w1`, …): how
/// `biped train` names its worker processes and the in-process driver its
/// worker threads, so that a worker explores the same way in both.
pub fn worker_id(i: usize) -> String {
    format!("w{i}")
}

/// Checks that a run or member id is usable inside a key expression:
/// 1–64 characters of `[A-Za-z0-9_.-]`.
pub fn valid_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= 64
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.')
}

/// `biped/<run>`.
pub fn root(run: &str) -> String {
    format!("biped/{run}")
}

/// `biped/<run>/grad/<worker>`.
pub fn grad(run: &str, worker: &str) -> String {
    format!("biped/{run}/grad/{worker}")
}

/// `biped/<run>/grad/*`.
pub fn grad_all(run: &str) -> String {
    format!("biped/{run}/grad/*")
}

/// `biped/<run>/weights`.
pub fn weights(run: &str) -> String {
    format!("biped/{run}/weights")
}

/// `biped/<run>/episode/<worker>`.
pub fn episode(run: &str, worker: &str) -> String {
    format!("biped/{run}/episode/{worker}")
}

/// `biped/<run>/episode/*`.
pub fn episode_all(run: &str) -> String {
    format!("biped/{run}/episode/*")
}

/// `biped/<run>/progress`.
pub fn progress(run: &str) -> String {
    format!("biped/{run}/progress")
}

/// `biped/<run>/control`.
pub fn control(run: &str) -> String {
    format!("biped/{run}/control")
}

/// `biped/<run>/alive/<role>/<id>`.
pub fn alive(run: &str, role: &str, id: &str) -> String {
    format!("biped/{run}/alive/{role}/{id}")
}

/// `biped/<run>/alive/<role>/*`.
pub fn alive_all(run: &str, role: &str) -> String {
    format!("biped/{run}/alive/{role}/*")
}

/// The last chunk of a key (`…/grad/w3` → `w3`).
pub fn last(key: &str) -> &str {
    key.rsplit('/').next().unwrap_or(key)
}

/// A server incarnation as the last chunk of its liveliness token
/// (`alive/server/<16 hex digits>`).
pub fn incarnation_id(incarnation: u64) -> String {
    format!("{incarnation:016x}")
}

/// The incarnation a token's last chunk names: exactly 16 hex digits.
pub fn parse_incarnation(chunk: &str) -> Option<u64> {
    if chunk.len() != 16 {
        return None;
    }
    u64::from_str_radix(chunk, 16).ok()
}

/// The envelope sender of a server incarnation's messages:
/// `server-<16 hex digits>`.
pub fn server_sender(incarnation: u64) -> String {
    format!("server-{}", incarnation_id(incarnation))
}

/// The incarnation a sender names, if it is a server's.
pub fn parse_server_sender(sender: &str) -> Option<u64> {
    sender.strip_prefix("server-").and_then(parse_incarnation)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_and_keys() {
        assert!(valid_id("run-1.a_b"));
        assert!(!valid_id(""));
        assert!(!valid_id("a/b"));
        assert!(!valid_id("a*"));
        assert!(!valid_id(&"x".repeat(65)));
        assert_eq!(grad("r", "w1"), "biped/r/grad/w1");
        assert_eq!(last(&grad("r", "w1")), "w1");
        assert_eq!(alive("r", "worker", "7"), "biped/r/alive/worker/7");
    }

    #[test]
    fn incarnations_spell_and_parse_one_way() {
        let i = 0x00ab_cdef_0123_4567;
        assert_eq!(incarnation_id(i), "00abcdef01234567");
        assert_eq!(parse_incarnation(&incarnation_id(i)), Some(i));
        assert_eq!(parse_server_sender(&server_sender(i)), Some(i));
        for bad in [
            "",
            "12",
            "server-x",
            "0123456789abcdefg",
            "zzzzzzzzzzzzzzzz",
        ] {
            assert_eq!(parse_incarnation(bad), None, "{bad}");
        }
        assert_eq!(parse_server_sender("evil"), None);
        assert_eq!(parse_server_sender("00abcdef01234567"), None);
    }
}
