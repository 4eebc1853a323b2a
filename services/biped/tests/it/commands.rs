//! Subcommands called as functions, without the binary: argument
//! overrides, and `train --in-process` leaving a typed run directory that
//! `report` reads.

use biped::{Cli, Command};
use clap::Parser;
use runs::RunDir;

fn small_config(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("small.toml");
    std::fs::write(
        &path,
        format!(
            "[run]\nname = \"small\"\nseed = 2\ndir = \"{}\"\n\n[train]\nepisodes = 30\nworkers = 2\nwalkers_per_worker = 8\njudge_every = 5\njudge_steps = 40\nstop_when_solved = false\n",
            dir.display()
        ),
    )
    .unwrap();
    path
}

fn train_args(args: &[&str]) -> biped::train::TrainArgs {
    let mut v = vec!["biped", "train"];
    v.extend_from_slice(args);
    match Cli::try_parse_from(v).unwrap().command {
        Command::Train(a) => a,
        other => panic!("parsed as {other:?}"),
    }
}

#[test]
fn train_arguments_override_the_config_file() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = small_config(tmp.path());
    let c = train_args(&[
        "--config",
        cfg.to_str().unwrap(),
        "--workers",
        "5",
        "--run",
        "other",
        "--listen",
        "tcp/127.0.0.1:1",
    ])
    .config()
    .unwrap();
    assert_eq!(c.train.workers, 5);
    assert_eq!(c.run.name, "other");
    assert_eq!(
        (c.net.listen.as_str(), c.net.connect.as_str()),
        ("tcp/127.0.0.1:1", "tcp/127.0.0.1:1")
    );
    assert_eq!(c.train.episodes, 30, "the file's own keys stay");
    let e = format!(
        "{:#}",
        train_args(&["--config", cfg.to_str().unwrap(), "--run", "a/b"])
            .config()
            .unwrap_err()
    );
    assert!(e.contains("run.name"), "{e}");
}

#[test]
fn train_in_process_leaves_a_typed_run_directory_that_report_reads() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = small_config(tmp.path());
    biped::train::run(train_args(&[
        "--config",
        cfg.to_str().unwrap(),
        "--in-process",
    ]))
    .unwrap();
    let dir = RunDir::new(tmp.path().join("small"));
    let s = dir.read_summary().unwrap();
    assert!(s.in_process && s.completed, "{s:?}");
    assert_eq!(s.run, "small");
    assert_eq!(s.episodes, 30);
    let metrics = dir.read_metrics().unwrap();
    assert_eq!(metrics.len() as u64, s.episodes);
    assert!(metrics
        .iter()
        .enumerate()
        .all(|(i, m)| m.episode == i as u64 + 1));
    assert!(metrics
        .iter()
        .all(|m| m.period >= 10 && (m.worker == "w0" || m.worker == "w1")));
    let judged = dir.read_judged().unwrap().expect("judged.jsonl");
    // judged every 5 episodes: a round of 8 walkers that makes several
    // judgements due makes one, after it (as the server does); the last
    // at the end of the cycle
    let at: Vec<u64> = judged.iter().map(|j| j.episode).collect();
    // (a multiple of 5 passed since the one before, none twice)
    assert!(!at.is_empty() && at[0] >= 5, "{at:?}");
    assert!(at.windows(2).all(|w| w[1] / 5 > w[0] / 5), "{at:?}");
    assert_eq!(at.last(), Some(&30), "{at:?}");
    assert_eq!(
        s.model_judged_steps,
        judged.iter().map(|j| j.steps).max(),
        "the model is the best judged policy"
    );
    assert_eq!(dir.read_config().unwrap().train.episodes, 30);
    assert!(dir.model_path().exists());
    // the curves: every episode, the judgements, a tick at least at the end
    let scalars = runs::tensorboard::read_dir(dir.path()).unwrap();
    let of = |tag: &str| -> Vec<(i64, f32)> {
        scalars
            .iter()
            .filter(|(_, t, _)| t == tag)
            .map(|(s, _, v)| (*s, *v))
            .collect()
    };
    let steps: Vec<(i64, f32)> = metrics
        .iter()
        .map(|m| (m.episode as i64, m.steps as f32))
        .collect();
    assert_eq!(of("episode/steps"), steps);
    let judged_curve: Vec<(i64, f32)> = judged
        .iter()
        .map(|j| (j.episode as i64, j.steps as f32))
        .collect();
    assert_eq!(of("judge/steps"), judged_curve);
    let sigma = of("policy/sigma_vp");
    assert!(
        !sigma.is_empty() && sigma.iter().all(|(_, s)| *s >= 0.01),
        "{sigma:?}"
    );
    assert!(!of("loss/critic").is_empty() && !of("train/env_steps_per_s").is_empty());
    // in process too the server's state counts each gradient's staleness
    assert!(!of("train/staleness").is_empty());
    biped::report::run(biped::report::ReportArgs {
        runs: vec![dir.path().to_path_buf()],
        json: true,
    })
    .unwrap();
    assert!(dir.path().join("report/curves.svg").exists());
}

#[test]
fn a_routers_login_file_is_one_user_password_line_and_a_bad_one_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let good = tmp.path().join("router.user");
    std::fs::write(&good, "router:abc123\n").unwrap();
    assert_eq!(
        biped::router::read_login(&good).unwrap(),
        ("router".to_string(), "abc123".to_string())
    );
    for (name, text) in [
        ("empty", ""),
        ("no-colon", "router"),
        ("no-password", "router:\n"),
    ] {
        let p = tmp.path().join(name);
        std::fs::write(&p, text).unwrap();
        let e = format!("{:#}", biped::router::read_login(&p).unwrap_err());
        assert!(
            e.contains(&p.display().to_string()) && e.contains("user:password"),
            "{name}: {e}"
        );
    }
    let missing = tmp.path().join("absent.user");
    let e = format!("{:#}", biped::router::read_login(&missing).unwrap_err());
    assert!(e.contains("absent.user"), "{e}");
    // the login reaches the router's zenoh config
    let a = match Cli::try_parse_from([
        "biped",
        "router",
        "--connect",
        "quic/127.0.0.1:7447",
        "--login-file",
        good.to_str().unwrap(),
    ])
    .unwrap()
    .command
    {
        Command::Router(a) => a,
        other => panic!("parsed as {other:?}"),
    };
    let c = biped::router::config(&a).unwrap();
    assert_eq!(
        c.get_json("transport/auth/usrpwd/user").unwrap(),
        "\"router\""
    );
    assert_eq!(
        c.get_json("listen/endpoints").unwrap(),
        "[\"tcp/127.0.0.1:7448\"]"
    );
}
