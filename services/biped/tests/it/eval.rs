//! `biped eval` on model files: the report, the series and plot, refusals.

use crate::util::{biped, untrained_model};

#[test]
fn eval_reports_steps_and_writes_the_step_time_series() {
    let dir = tempfile::tempdir().unwrap();
    let (p, model) = untrained_model(dir.path());
    let out = dir.path().join("ev");
    let m = model.display().to_string();
    let o = out.display().to_string();
    let r = biped(&[
        "eval", "--model", &m, "--steps", "50", "--json", "--out", &o,
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    let walked = v["steps_walked"].as_u64().unwrap();
    // the same run through the library gives the same count
    let lib = agent::evaluate(&p, &walker::WalkerConfig::default(), 1.25, 50, 0, None).unwrap();
    assert_eq!(walked, lib.steps_walked);
    assert_eq!(v["disturbance"], "none");
    let csv = std::fs::read_to_string(out.join("step_times.csv")).unwrap();
    assert_eq!(csv.lines().count() as u64, walked + 1);
    assert!(std::fs::read_to_string(out.join("step_times.svg"))
        .unwrap()
        .starts_with("<svg"));
}

#[test]
fn eval_refuses_files_that_are_not_models_and_names_them() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.safetensors");
    std::fs::write(&bad, b"not a model").unwrap();
    let b = bad.display().to_string();
    let r = biped(&["eval", "--model", &b]);
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("bad.safetensors") && err.contains("not a usable model"),
        "{err}"
    );
    let r = biped(&["eval", "--model", "/nonexistent/m.safetensors"]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("cannot read the model file"));
    let r = biped(&["eval", "--model", &b, "--disturbance", "extreme"]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("--disturbance"));
}
