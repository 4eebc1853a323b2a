//! `biped experiments` and `biped render` on small configs: the table's
//! numbers are the runs' own statistics, runs are reproducible, the
//! animation is well formed, bad input is named.

use std::path::Path;

use crate::util::{biped, untrained_model};

fn small_configs(dir: &Path) {
    for (name, mode) in [("a", "reward"), ("b", "fixed")] {
        std::fs::write(
            dir.join(format!("{name}.toml")),
            format!(
                "[run]\nname = \"{name}\"\n[agent]\ntarget_reward = 6.0\nsigma_init = 0.1\n\
                 [agent.period]\nmode = \"{mode}\"\n[train]\nepisodes = 30\nworkers = 2\n\
                 judge_every = 5\njudge_steps = 40\nstop_when_solved = false\n"
            ),
        )
        .unwrap();
    }
}

fn rewards(run: &Path) -> Vec<f64> {
    runs::RunDir::new(run)
        .read_metrics()
        .unwrap()
        .iter()
        .map(|m| m.reward)
        .collect()
}

#[test]
fn experiments_table4_reports_each_runs_own_statistics() {
    let tmp = tempfile::tempdir().unwrap();
    let cfgs = tmp.path().join("configs");
    std::fs::create_dir_all(&cfgs).unwrap();
    small_configs(&cfgs);
    let out = tmp.path().join("out");
    let (c, o) = (cfgs.display().to_string(), out.display().to_string());
    let args = [
        "experiments",
        "table4",
        "--seeds",
        "2",
        "--configs",
        &c,
        "--out",
        &o,
        "--passage-seeds",
        "3",
        "--passage-cap",
        "60",
        "--json",
    ];
    let r = biped(&args);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    let exps = v.as_array().unwrap();
    assert_eq!(exps.len(), 2);
    for e in exps {
        let seeds = e["seeds"].as_array().unwrap();
        assert_eq!(seeds.len(), 2);
        for s in seeds {
            let run = Path::new(s["report"]["run"].as_str().unwrap());
            let rs = rewards(run);
            assert_eq!(rs.len(), 30);
            // late training from the first reward >= 70 % of 6
            match rs.iter().position(|r| *r >= 4.2) {
                Some(i) => {
                    assert_eq!(s["report"]["late_from"].as_u64(), Some(i as u64 + 1));
                    let m = rs[i..].iter().sum::<f64>() / (rs.len() - i) as f64;
                    let got = s["report"]["late_reward_mean"].as_f64().unwrap();
                    assert!((m - got).abs() < 1e-9, "{m} vs {got}");
                }
                None => assert!(s["report"]["late_from"].is_null()),
            }
            // the evaluation is `biped eval`'s
            let m = run.join("model.safetensors").display().to_string();
            let ev = biped(&["eval", "--model", &m, "--steps", "40", "--json"]);
            let ev: serde_json::Value = serde_json::from_slice(&ev.stdout).unwrap();
            assert_eq!(ev["steps_walked"], s["walked_none"]);
            let ev = biped(&[
                "eval",
                "--model",
                &m,
                "--steps",
                "40",
                "--json",
                "--disturbance",
                "heavy",
            ]);
            let ev: serde_json::Value = serde_json::from_slice(&ev.stdout).unwrap();
            assert_eq!(ev["steps_walked"], s["walked_heavy"]);
        }
        // the best model walked furthest on the heavy selection seeds
        let best = e["best_seed"].as_u64().unwrap();
        let score = |s: &serde_json::Value| s["heavy_score"].as_u64().unwrap();
        let top = e["seeds"]
            .as_array()
            .unwrap()
            .iter()
            .map(score)
            .max()
            .unwrap();
        let chosen = e["seeds"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["seed"] == best)
            .unwrap();
        assert_eq!(score(chosen), top);
        // the best model's first-passage times are `biped eval`'s, seed by seed
        let m = out
            .join(format!(
                "table4/{}-seed{best}/model.safetensors",
                e["name"].as_str().unwrap()
            ))
            .display()
            .to_string();
        let passages = e["passage"].as_array().unwrap();
        assert_eq!(passages.len(), 4);
        for p in passages {
            let d = p["disturbance"].as_str().unwrap();
            let steps = p["steps"].as_array().unwrap();
            assert_eq!(steps.len(), 3);
            for (seed, n) in steps.iter().enumerate() {
                let ev = biped(&[
                    "eval",
                    "--model",
                    &m,
                    "--steps",
                    "60",
                    "--json",
                    "--disturbance",
                    d,
                    "--seed",
                    &seed.to_string(),
                ]);
                let ev: serde_json::Value = serde_json::from_slice(&ev.stdout).unwrap();
                assert_eq!(&ev["steps_walked"], n, "{d} seed {seed}");
            }
            let mean = steps.iter().map(|n| n.as_f64().unwrap()).sum::<f64>() / 3.0;
            assert!((p["mean"].as_f64().unwrap() - mean).abs() < 1e-9);
        }
    }
    let cmp: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("table4/comparisons.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(cmp[0]["a"], "a");
    assert_eq!(cmp[0]["b"], "b");
    let table = std::fs::read_to_string(out.join("table4/table.md")).unwrap();
    assert!(
        table.contains("| A | 6 |") && table.contains("| B | 6 |"),
        "{table}"
    );
    assert!(
        table.contains("(207.42)") && table.contains("(7285.03)"),
        "{table}"
    );
    assert!(std::fs::read_to_string(out.join("table4/curves.svg"))
        .unwrap()
        .starts_with("<svg"));
    // the same seed gives the same run
    let first = rewards(&out.join("table4/a-seed1"));
    let out2 = tmp.path().join("out2");
    let o2 = out2.display().to_string();
    let r = biped(&[
        "experiments",
        "table4",
        "--seeds",
        "1",
        "--configs",
        &c,
        "--out",
        &o2,
        "--passage-seeds",
        "1",
        "--passage-cap",
        "10",
    ]);
    assert!(r.status.success());
    assert_eq!(rewards(&out2.join("table4/a-seed1")), first);
}

#[test]
fn experiments_distributed_run_each_seed_on_real_processes_beside_the_agreement() {
    let tmp = tempfile::tempdir().unwrap();
    let cfgs = tmp.path().join("configs");
    std::fs::create_dir_all(&cfgs).unwrap();
    small_configs(&cfgs);
    let out = tmp.path().join("out");
    let (c, o) = (cfgs.display().to_string(), out.display().to_string());
    let args = |distributed: bool| {
        let mut a = vec![
            "experiments",
            "table4",
            "--seeds",
            "2",
            "--configs",
            &c,
            "--out",
            &o,
            "--passage-seeds",
            "2",
            "--passage-cap",
            "40",
            "--json",
        ];
        if distributed {
            a.push("--distributed");
        }
        a.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let run = |a: Vec<String>| {
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        let r = biped(&a);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        serde_json::from_slice::<serde_json::Value>(&r.stdout).unwrap()
    };
    run(args(false));
    let v = run(args(true));
    for e in v.as_array().unwrap() {
        let seeds = e["seeds"].as_array().unwrap();
        assert_eq!(seeds.len(), 2);
        for s in seeds {
            let dir = runs::RunDir::new(s["report"]["run"].as_str().unwrap());
            assert!(dir.path().starts_with(out.join("table4-distributed")));
            // a param-server's summary, not an in-process one, of the
            // whole cycle, with both workers' processes' logs beside it
            let summary = dir.read_summary().unwrap();
            assert!(!summary.in_process && summary.completed, "{summary:?}");
            assert_eq!(summary.episodes, 30);
            assert_eq!(dir.read_metrics().unwrap().len(), 30);
            for log in ["param-server", "w0", "w1"] {
                assert!(
                    dir.logs().join(format!("{log}.log")).exists(),
                    "no {log} log"
                );
            }
            let workers: std::collections::BTreeSet<String> = dir
                .read_metrics()
                .unwrap()
                .into_iter()
                .map(|m| m.worker)
                .collect();
            // the episodes come from these two processes only; how many
            // each simulated before the 30th is the scheduler's (under load
            // one worker can finish the cycle before the other's first
            // episode), so both are not required
            assert!(!workers.is_empty(), "no worker's episodes");
            for w in &workers {
                assert!(["w0", "w1"].contains(&w.as_str()), "episodes from {w}");
            }
        }
    }
    // each row tested against the in-process table
    let md = std::fs::read_to_string(out.join("table4-distributed").join("agreement.md")).unwrap();
    for row in [
        "| A | late mean reward |",
        "| B | late mean reward |",
        "| A | episode solved |",
    ] {
        assert!(md.contains(row), "no `{row}` in\n{md}");
    }
}

#[test]
fn experiments_name_a_missing_or_bad_config() {
    let tmp = tempfile::tempdir().unwrap();
    let c = tmp.path().display().to_string();
    let args = [
        "experiments",
        "table3",
        "--seeds",
        "1",
        "--configs",
        &c,
        "--out",
        &c,
    ];
    let r = biped(&args);
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("s1.toml"), "{err}");
    std::fs::write(
        tmp.path().join("s1.toml"),
        "[agent]\nsigma_init = \"wide\"\n",
    )
    .unwrap();
    let r = biped(&args);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("s1.toml") && err.contains("sigma_init"),
        "{err}"
    );
    let r = biped(&["experiments", "table5"]);
    assert!(!r.status.success());
}

#[test]
fn render_writes_an_animation_with_one_value_per_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let (_, model) = untrained_model(tmp.path());
    let svg = tmp.path().join("gait.svg");
    let (m, s) = (model.display().to_string(), svg.display().to_string());
    let r = biped(&["render", "--model", &m, "--steps", "5", "--out", &s]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let text = std::fs::read_to_string(&svg).unwrap();
    let stdout = String::from_utf8_lossy(&r.stdout);
    let frames: usize = stdout
        .split(": ")
        .nth(1)
        .unwrap()
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(frames > 1);
    let animated: Vec<&str> = text.split("values=\"").skip(1).collect();
    // the camera, 4 coordinates of each leg, 2 of the hip
    assert_eq!(animated.len(), 1 + 8 + 2);
    for a in animated {
        assert_eq!(a[..a.find('"').unwrap()].split(';').count(), frames);
    }
    // refusals name the problem
    let gif = tmp.path().join("gait.gif").display().to_string();
    let r = biped(&["render", "--model", &m, "--out", &gif]);
    assert!(String::from_utf8_lossy(&r.stderr).contains("only .svg"));
    let r = biped(&["render", "--model", &m, "--fps", "0", "--out", &s]);
    assert!(String::from_utf8_lossy(&r.stderr).contains("--fps"));
}
