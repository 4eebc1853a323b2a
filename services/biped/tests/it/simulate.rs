//! `biped simulate` as a user runs it.

use crate::util::biped;

#[test]
fn json_lines_have_exactly_the_documented_keys() {
    for hip in ["servo", "spring"] {
        json_lines(hip);
    }
}

fn json_lines(hip: &str) {
    let out = biped(&[
        "simulate", "--vp", "0.06", "--vk", "3", "--steps", "12", "--json", "--hip", hip,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<_> = text.lines().collect();
    assert_eq!(lines.len(), 12);
    for (i, line) in lines.iter().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let obj = v.as_object().unwrap();
        let mut keys: Vec<_> = obj.keys().map(String::as_str).collect();
        keys.sort_unstable();
        assert_eq!(
            keys,
            [
                "hip_work_j",
                "interleg_deg",
                "peak_torque_nm",
                "speed_kmh",
                "step",
                "step_time_s",
                "theta_impact_rad",
                "thetadot_plus"
            ]
        );
        assert_eq!(obj["step"].as_u64(), Some(i as u64 + 1));
        let th = obj["theta_impact_rad"].as_f64().unwrap();
        let deg = obj["interleg_deg"].as_f64().unwrap();
        assert!((deg - (2.0 * th).to_degrees()).abs() < 1e-9);
        let ts = obj["step_time_s"].as_f64().unwrap();
        let kmh = obj["speed_kmh"].as_f64().unwrap();
        assert!((kmh - 2.0 * 0.52 * th.sin() / ts * 3.6).abs() < 1e-9);
        if hip == "servo" {
            // the fixed strike angle α = π/6
            assert!((deg - 30.0).abs() < 1e-9, "{deg}");
            assert!(obj["peak_torque_nm"].as_f64().unwrap() > 0.0);
        }
    }
}

/// The servo walks like the independent simulator of docs/MODEL.md ("The servo hip") and the
/// paper's robot: (0.15, 2.0) settles at 0.635 s and 1.53 km/h.
#[test]
fn the_default_robot_is_the_servo() {
    let out = biped(&[
        "simulate", "--vp", "0.15", "--vk", "2", "--steps", "60", "--json",
    ]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let last: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!(last["step"], 60);
    assert!((last["step_time_s"].as_f64().unwrap() - 0.635).abs() < 0.003);
    assert!((last["speed_kmh"].as_f64().unwrap() - 1.53).abs() < 0.01);
    // the same action on the spring model is another walker
    let out = biped(&[
        "simulate", "--vp", "0.15", "--vk", "2", "--steps", "60", "--json", "--hip", "spring",
    ]);
    assert_ne!(String::from_utf8(out.stdout).unwrap(), text);
    // --sa is the servo's strike angle: 40° here
    let out = biped(&[
        "simulate",
        "--vp",
        "0.15",
        "--vk",
        "4",
        "--steps",
        "3",
        "--json",
        "--sa",
        "0.6981317",
    ]);
    let text = String::from_utf8(out.stdout).unwrap();
    let first: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    assert!(
        (first["interleg_deg"].as_f64().unwrap() - 40.0).abs() < 1e-5,
        "{text}"
    );
    // and outside its range it is refused before any step
    let out = biped(&["simulate", "--vp", "0.1", "--vk", "3", "--sa", "0.1"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("servo") && err.contains("`sa`"), "{err}");
    assert!(out.stdout.is_empty());
}

#[test]
fn a_fall_ends_with_a_fall_object_and_exit_zero() {
    let out = biped(&[
        "simulate", "--vp", "0.6", "--vk", "3", "--steps", "50", "--json",
    ]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let last: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!(last["fell"], "stumble");
    let n = text.lines().count() as u64;
    assert_eq!(last["step"].as_u64(), Some(n));
    assert_eq!(last.as_object().unwrap().len(), 2);
    let out = biped(&[
        "simulate", "--vp", "0.6", "--vk", "3", "--steps", "50", "--json", "--hip", "spring",
    ]);
    let text = String::from_utf8(out.stdout).unwrap();
    let last: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!(last["fell"], "forward");

    let out = biped(&[
        "simulate",
        "--vp",
        "0.1",
        "--vk",
        "3",
        "--theta-dot0",
        "0.3",
        "--json",
    ]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.trim(), r#"{"fell":"backward","step":1}"#);
}

#[test]
fn bad_arguments_name_the_argument_and_its_range() {
    for (args, name, range) in [
        (vec!["--vp", "0.7", "--vk", "3"], "--vp", "[0, 0.6]"),
        (vec!["--vp", "0.1", "--vk", "NaN"], "--vk", "[0, 7]"),
        (
            vec!["--vp", "0.1", "--vk", "3", "--sa", "2"],
            "--sa",
            "[0, 1.04",
        ),
        (
            vec!["--vp", "0.1", "--vk", "3", "--theta-dot0", "inf"],
            "--theta-dot0",
            "[0, 10]",
        ),
        (vec!["--vp=-1e-3", "--vk", "3"], "--vp", "[0, 0.6]"),
    ] {
        let mut a = vec!["simulate"];
        a.extend(args);
        let out = biped(&a);
        assert!(!out.status.success(), "{a:?} should fail");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(name) && err.contains(range), "{a:?}: {err}");
    }
}
