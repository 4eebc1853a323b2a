//! `biped optimum` as a user runs it: a small grid, the table policy it
//! writes walked by `biped eval`, the compared model, the refusals.

use crate::util::{biped, untrained_model};

#[test]
fn optimum_writes_a_table_policy_that_eval_walks_to_the_same_steps() {
    let dir = tempfile::tempdir().unwrap();
    let (_, model) = untrained_model(dir.path());
    let out = dir.path().join("opt");
    let (o, m) = (out.display().to_string(), model.display().to_string());
    let r = optimum_harsh_level_1(&o, "3", &m);
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(
        stdout.contains("level 0:") && stdout.contains("level 1:"),
        "{stdout}"
    );
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("optimum.json")).unwrap()).unwrap();
    let levels = rep["levels"].as_array().unwrap();
    assert_eq!(levels.len(), 2);
    assert_eq!(levels[1]["cells"], 100);
    assert!(levels[1]["capped_mean"].as_f64().unwrap() > 100.0);
    assert_eq!(rep["cells"].as_array().unwrap().len(), 100);
    let check = rep["check"]["steps"].as_array().unwrap();
    assert_eq!(check.len(), 3);
    assert_eq!(rep["compared"][0]["steps"].as_array().unwrap().len(), 3);
    assert!(std::fs::read_to_string(out.join("policy.svg"))
        .unwrap()
        .starts_with("<svg"));
    // the written table, walked by `biped eval`, gives the check's steps
    let policy = out.join("policy.safetensors").display().to_string();
    for (seed, want) in check.iter().enumerate() {
        let s = seed.to_string();
        let e = biped(&[
            "eval",
            "--model",
            &policy,
            "--disturbance",
            "harsh",
            "--seed",
            &s,
            "--steps",
            "3000",
            "--json",
            "--out",
            &o,
        ]);
        assert!(e.status.success(), "{}", String::from_utf8_lossy(&e.stderr));
        let v: serde_json::Value = serde_json::from_slice(&e.stdout).unwrap();
        assert_eq!(v["variant"], "table");
        assert_eq!(&v["steps_walked"], want);
    }
    // the S4 model gets no chain figure, and says why
    let why = rep["compared"][0]["chain_refused"].as_str().unwrap();
    assert!(why.contains("not a chain on θ̇ alone"), "{why}");
    // the table, compared on the same grid, gets the chain's figure: the DP's
    let again = dir.path().join("again").display().to_string();
    let r = optimum_harsh_level_1(&again, "0", &policy);
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(stdout.contains("no seeds walked"), "{stdout}");
    let chain = rep_of(&dir.path().join("again"))["compared"][0]["chain"].clone();
    let dp = levels[1]["capped_mean"].as_f64().unwrap();
    let got = chain["capped_mean"].as_f64().unwrap();
    assert!((got - dp).abs() < 1e-9 * dp, "chain {got}, DP {dp}");
    assert_eq!(chain["level"], 1);
}

/// `biped optimum` under harsh up to level 1, capped at 3,000, over
/// `seeds` seeds, with one compared model.
fn optimum_harsh_level_1(out: &str, seeds: &str, compare: &str) -> std::process::Output {
    biped(&[
        "optimum",
        "--disturbance",
        "harsh",
        "--max-level",
        "1",
        "--seeds",
        seeds,
        "--cap",
        "3000",
        "--out",
        out,
        "--compare",
        compare,
    ])
}

fn rep_of(out: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("optimum.json")).unwrap()).unwrap()
}

#[test]
fn optimum_refuses_what_it_does_not_compute_and_says_why() {
    let r = biped(&["optimum", "--variant", "s3"]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("two-state optimum"));
    let r = biped(&["optimum", "--disturbance", "none"]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("infinite"));
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.safetensors");
    std::fs::write(&bad, b"not a model").unwrap();
    let out = dir.path().join("opt");
    let (b, o) = (bad.display().to_string(), out.display().to_string());
    let r = biped(&["optimum", "--compare", &b, "--out", &o]);
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("bad.safetensors") && err.contains("not a usable model"),
        "{err}"
    );
    assert!(
        !out.join("policy.safetensors").exists(),
        "refused before the solve"
    );
    let r = biped(&["optimum", "--max-level", "9"]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("--max-level"));
}
