//! Bad command lines: every subcommand refuses out-of-range, wrongly typed,
//! unknown and missing arguments with a non-zero exit and a message that
//! names the argument (or the file and key).

use crate::util::biped;

fn refuses(args: &[&str], names: &[&str]) {
    let out = biped(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{args:?} was accepted: {err}");
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    for n in names {
        assert!(err.contains(n), "{args:?}: `{n}` not named in: {err}");
    }
}

#[test]
fn every_subcommand_names_its_bad_argument() {
    let tmp = tempfile::tempdir().unwrap();
    let bad_cfg = tmp.path().join("bad.toml");
    std::fs::write(&bad_cfg, "[train]\nworkers = \"three\"\n").unwrap();
    let unknown_cfg = tmp.path().join("unknown.toml");
    std::fs::write(&unknown_cfg, "[agent]\ngama = 0.9\n").unwrap();
    let good_cfg = tmp.path().join("good.toml");
    std::fs::write(&good_cfg, "").unwrap();
    let (bad, unknown) = (
        bad_cfg.display().to_string(),
        unknown_cfg.display().to_string(),
    );
    let good = good_cfg.display().to_string();
    let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (vec!["train", "--workers", "0"], vec!["--workers"]),
        (vec!["train", "--workers", "many"], vec!["--workers"]),
        (
            vec!["train", "--config", &bad],
            vec!["bad.toml", "train.workers"],
        ),
        (
            vec!["train", "--config", &unknown],
            vec!["unknown.toml", "gama"],
        ),
        (
            vec!["train", "--config", "/nonexistent.toml"],
            vec!["/nonexistent.toml"],
        ),
        (vec!["train", "--frobnicate"], vec!["--frobnicate"]),
        (
            vec!["train", "--run", "a/b", "--in-process"],
            vec!["run.name"],
        ),
        (vec!["watch", "--idle-timeout=-1"], vec!["--idle-timeout"]),
        (
            vec!["watch", "--idle-timeout", "NaN"],
            vec!["--idle-timeout"],
        ),
        (vec!["eval"], vec!["--model"]),
        (
            vec!["eval", "--model", "m", "--steps", "0"],
            vec!["--steps"],
        ),
        (
            vec!["eval", "--model", "m", "--theta-dot0", "11"],
            vec!["--theta-dot0"],
        ),
        (vec!["eval", "--model", "m", "--seed=-3"], vec!["--seed"]),
        (vec!["report"], vec!["RUNS"]),
        (vec!["report", "/nonexistent-run"], vec!["/nonexistent-run"]),
        (vec!["experiments", "table9"], vec!["table9"]),
        (
            vec!["experiments", "table3", "--seeds", "0"],
            vec!["--seeds"],
        ),
        (
            vec!["render", "--model", "m", "--fps", "1000"],
            vec!["--fps"],
        ),
        (
            vec!["render", "--model", "m", "--steps", "x"],
            vec!["--steps"],
        ),
        (vec!["simulate", "--vp", "0.7", "--vk", "3"], vec!["--vp"]),
        (vec!["simulate", "--vp", "0.1"], vec!["--vk"]),
        (vec!["soak", "--minutes", "0"], vec!["--minutes"]),
        (vec!["soak", "--kill-every", "0.1"], vec!["--kill-every"]),
        (vec!["soak", "--workers", "0"], vec!["--workers"]),
        (vec!["health", "--timeout", "0"], vec!["--timeout"]),
        (vec!["health", "--role", "king"], vec!["--role"]),
        (vec!["bench-server", "--seconds=-1"], vec!["--seconds"]),
        (
            vec!["param-server", "--config", &bad],
            vec!["bad.toml", "train.workers"],
        ),
        (
            vec!["worker", "--config", &unknown],
            vec!["unknown.toml", "gama"],
        ),
        (
            vec!["worker", "--id", "a b", "--config", &good],
            vec!["--id", "a b"],
        ),
        (
            vec!["param-server", "--config", &good, "--run", "../x"],
            vec!["run.name"],
        ),
    ];
    for (args, names) in &cases {
        refuses(args, names);
    }
}

#[test]
fn a_user_error_is_one_error_line_with_causes_even_with_rust_backtrace_set() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_biped"))
        .args(["eval", "--model", "missing.safetensors"])
        .env("RUST_BACKTRACE", "1")
        .env_remove("BIPED_BACKTRACE")
        .output()
        .expect("biped runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(err.contains("missing.safetensors"), "{err}");
    assert!(!err.to_lowercase().contains("backtrace"), "{err}");
    // on request, the backtrace follows
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_biped"))
        .args(["eval", "--model", "missing.safetensors"])
        .env("BIPED_BACKTRACE", "1")
        .output()
        .expect("biped runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.starts_with("error: ") && err.lines().count() > 3,
        "{err}"
    );
}
