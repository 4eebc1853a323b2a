//! The servo model (`walker.hip = "servo"`, docs/MODEL.md, "The servo hip") against eq. (1),
//! the servo's closed-form profile, the work–energy theorem, and the
//! behaviours it describes.

use walker::ode::{self, Tolerance};
use walker::servo::{self, energy, Profile, ServoEnd, ServoField, ServoState};
use walker::{Action, FallKind, Hip, StepOutcome, Walker, WalkerConfig};

fn cfg() -> WalkerConfig {
    WalkerConfig::default()
}

fn tight() -> WalkerConfig {
    WalkerConfig {
        rtol: 1e-12,
        atol: 1e-13,
        ..cfg()
    }
}

const ALPHA: f64 = std::f64::consts::FRAC_PI_6;

/// Runs one servo swing and keeps every accepted integrator step.
fn swing_steps(
    c: &WalkerConfig,
    theta: f64,
    theta_dot: f64,
    target: f64,
    vk: f64,
) -> (servo::ServoSwing, Vec<ode::Step<5>>) {
    let mut steps = Vec::new();
    let sw = servo::swing(c, theta, theta_dot, target, vk, |s| steps.push(s.clone()))
        .expect("integration succeeds");
    (sw, steps)
}

/// The state at `t`: one exact integrator step from the start of the
/// accepted step that holds `t` (on the field of `t`'s piece).
fn at(c: &WalkerConfig, p: &Profile, steps: &[ode::Step<5>], t: f64) -> ServoState {
    let s = steps
        .iter()
        .find(|s| t >= s.t0 && t <= s.t1())
        .expect("t inside the swing");
    let field = ServoField::new(c, p.at(0.5 * (s.t0 + s.t1())).2);
    let tol = Tolerance {
        rtol: c.rtol,
        atol: c.atol,
    };
    ode::step(
        &|y: &ServoState| field.rhs(y),
        s.t0,
        s.rcont_start(),
        &s.f0,
        t - s.t0,
        tol,
    )
    .y1
}

#[test]
fn default_is_the_servo() {
    let c = cfg();
    assert_eq!(c.hip, Hip::Servo);
    assert_eq!(c.hip_accel, 60.0);
    assert_eq!(c.sa_absent(), ALPHA);
    let sa = c.sa_range();
    assert!((sa.lo - std::f64::consts::PI / 12.0).abs() < 1e-15);
    assert!((sa.hi - std::f64::consts::FRAC_PI_3).abs() < 1e-15);
}

/// Rest to rest, `|φ̈| ≤ A`, `|φ̇| ≤ V_k`, continuous `φ` and `φ̇`, `φ̇` the
/// derivative of `φ` and `φ̈` that of `φ̇`, arrival at `T_a` from the closed
/// form, in the triangle and the trapezoid cases, and no faster move is
/// possible under the bounds.
#[test]
fn profile_is_the_time_optimal_rest_to_rest_move() {
    let a = 60.0;
    // (φ₀, φ_T, V_k): trapezoids (V_k²/A < D) and triangles (V_k²/A ≥ D).
    for &(phi0, target, vk, triangle) in &[
        (-ALPHA, ALPHA, 2.0, false),
        (-ALPHA, ALPHA, 3.0, false),
        (-ALPHA, ALPHA, 7.0, false),
        (-0.3, 0.3, 7.0, true),
        (-0.3, 0.9, 5.0, false),
        (-1.0, 0.3, 12.0, true),
        (0.4, -0.2, 3.0, false),
    ] {
        let p = Profile::new(phi0, target, a, vk);
        let d = (target - phi0).abs();
        assert_eq!(vk * vk / a >= d, triangle, "case ({phi0}, {target}, {vk})");
        let expected = if triangle {
            2.0 * (d / a).sqrt()
        } else {
            vk / a + d / vk
        };
        assert!(
            (p.arrive - expected).abs() < 1e-14,
            "T_a {} vs {expected}",
            p.arrive
        );
        // no move under the bounds is faster
        assert!(p.arrive >= 2.0 * (d / a).sqrt() - 1e-14 && p.arrive >= d / vk - 1e-14);
        let (f0, v0, _) = p.at(0.0);
        assert_eq!((f0, v0), (phi0, 0.0));
        let (f1, v1, a1) = p.at(p.arrive);
        assert!((f1 - target).abs() < 1e-15 && v1 == 0.0 && a1 == 0.0);
        let (f2, v2, _) = p.at(p.arrive + 1.0);
        assert_eq!((f2, v2), (target, 0.0));
        let n = 20_000;
        let dt = p.arrive / n as f64;
        let sign = (target - phi0).signum();
        let mut prev = p.at(0.0);
        for i in 1..=n {
            let t = i as f64 * dt;
            let cur = p.at(t);
            assert!(cur.2.abs() <= a + 1e-12, "|φ̈| > A at {t}");
            assert!(cur.1.abs() <= vk + 1e-12, "|φ̇| > V_k at {t}");
            assert!(sign * cur.1 >= -1e-12, "φ̇ reverses at {t}");
            // continuity, and the derivatives by the trapezoid rule (exact
            // for a quadratic φ inside a piece)
            let dphi = 0.5 * (prev.1 + cur.1) * dt;
            let inside = [p.t1, p.t2, p.arrive].iter().all(|&b| (t - b).abs() > dt);
            if inside {
                assert!(
                    (cur.0 - prev.0 - dphi).abs() < 1e-12,
                    "φ̇ is not dφ/dt at {t}"
                );
                let dv = 0.5 * (prev.2 + cur.2) * dt;
                assert!((cur.1 - prev.1 - dv).abs() < 1e-12, "φ̈ is not dφ̇/dt at {t}");
            } else {
                assert!(
                    (cur.0 - prev.0 - dphi).abs() <= a * dt * dt,
                    "φ jumps at {t}"
                );
                assert!((cur.1 - prev.1).abs() <= a * dt + 1e-12, "φ̇ jumps at {t}");
            }
            prev = cur;
        }
        // the bound that shapes the move is reached
        let peak = (0..=n)
            .map(|i| p.at(i as f64 * dt).1.abs())
            .fold(0.0, f64::max);
        if triangle {
            assert!((peak - (a * d).sqrt()).abs() < a * dt + 1e-12);
        } else {
            assert!((peak - vk).abs() < 1e-12);
        }
    }
    // V_k = 0: the leg never moves.
    let p = Profile::new(-ALPHA, ALPHA, a, 0.0);
    assert!(p.arrive.is_infinite());
    assert_eq!(p.at(10.0), (-ALPHA, 0.0, 0.0));
}

/// The integrated stance angle obeys eq. (1) as the paper prints it, with
/// `(φ, φ̇, φ̈)` from the profile and `θ̈` by central differences of the
/// integrated `θ̇`; the same check rejects a trajectory of the wrong mass
/// ratio.
#[test]
fn stance_satisfies_equation_1_along_the_trajectory() {
    let c = tight();
    let (big_m, m, l, g) = (c.hip_mass, c.foot_mass, c.leg_length, c.gravity);
    for &(thd0, target, vk) in &[(1.25, ALPHA, 3.0), (1.4, 0.8, 5.0), (1.3, 0.4, 7.0)] {
        let (sw, steps) = swing_steps(&c, -ALPHA / 2.0, thd0, target, vk);
        let t_end = match sw.end {
            ServoEnd::Strike { t, .. } => t,
            other => panic!("({thd0}, {target}, {vk}) ended {other:?}"),
        };
        let p = sw.profile;
        let residual = |beta: f64| {
            let h = 2e-4;
            let mut worst: f64 = 0.0;
            let mut checked = 0;
            let mut t = 2.0 * h;
            let y = |t| at(&c, &p, &steps, t);
            while t < t_end - 2.0 * h {
                // stay inside one integrator step and one piece
                let near = [p.t1, p.t2, p.arrive]
                    .iter()
                    .chain(steps.iter().map(|s| &s.t0))
                    .any(|&b| (t - b).abs() < 2.0 * h);
                if !near {
                    let thdd = (-y(t + 2.0 * h)[1] + 8.0 * y(t + h)[1] - 8.0 * y(t - h)[1]
                        + y(t - 2.0 * h)[1])
                        / (12.0 * h);
                    let y = y(t);
                    let (th, thd) = (y[0], y[1]);
                    let (ph, phd, phdd) = p.at(t);
                    let one_c = 1.0 - ph.cos();
                    let lhs = (1.0 + 2.0 * beta * one_c) * thdd - beta * one_c * phdd;
                    let rhs = -2.0 * beta * phd * thd * ph.sin() + beta * phd * phd * ph.sin()
                        - beta * g / l * ((th - ph).sin() - th.sin())
                        + g / l * th.sin();
                    worst = worst.max((lhs - rhs).abs());
                    checked += 1;
                    assert!((y[2] - ph).abs() < 1e-10, "φ left the profile at {t}");
                }
                t += 0.003;
            }
            assert!(checked > 50, "only {checked} points checked");
            worst
        };
        let r = residual(m / big_m);
        assert!(r < 1e-6, "eq. (1) residual {r:e}");
        let wrong = residual(2.0 * m / big_m);
        assert!(wrong > 1e-3, "a wrong β went unnoticed: {wrong:e}");
    }
}

/// Kinetic plus gravitational energy changes by exactly the hip work
/// `∫ τ φ̇ dt` with `τ` from eq. (2), to 1e-8 of the energy, through every
/// piece of the profile; the same comparison with the torque of a field of
/// 1 % wrong gravity fails.
#[test]
fn energy_changes_by_the_hip_work() {
    let c = WalkerConfig {
        rtol: 1e-11,
        atol: 1e-12,
        ..cfg()
    };
    let mut wrong = c.clone();
    wrong.gravity *= 1.01;
    for &(thd0, target, vk) in &[
        (1.25, ALPHA, 2.0),
        (1.25, ALPHA, 3.0),
        (1.4, 0.9, 5.0),
        (1.3, 0.3, 7.0),
    ] {
        let check = |field_cfg: &WalkerConfig| {
            let (sw, steps) = swing_steps(field_cfg, -ALPHA / 2.0, thd0, target, vk);
            assert!(matches!(sw.end, ServoEnd::Strike { .. }), "{:?}", sw.end);
            let y0 = steps[0].rcont_start();
            let e0 = energy(&c, y0[0], y0[1], y0[2], y0[3]);
            let (mut worst, mut work): (f64, f64) = (0.0, 0.0);
            for s in &steps {
                for frac in [0.3, 0.7, 1.0] {
                    let y = s.dense(s.t0 + frac * s.h);
                    let de = energy(&c, y[0], y[1], y[2], y[3]) - e0;
                    worst = worst.max(((de - y[4]) / e0).abs());
                    work = work.max(y[4].abs());
                }
            }
            (worst, work)
        };
        let (worst, work) = check(&c);
        assert!(work > 1e-3, "the hip did no work: {work}");
        assert!(worst < 1e-8, "V_k={vk}: |ΔE − W|/E = {worst:e}");
        let (bad, _) = check(&wrong);
        assert!(bad > 1e-5, "a wrong field went unnoticed: {bad:e}");
    }
}

/// The step reports the hip work as the change of mechanical energy from
/// step start to strike, and eq. (4)'s impact with `α = φ_T` and sign `+`.
#[test]
fn step_reports_hip_work_and_the_impact() {
    let c = WalkerConfig {
        rtol: 1e-11,
        atol: 1e-12,
        ..cfg()
    };
    let mut w = Walker::new(c.clone()).unwrap();
    let start = w.reset(0, 1.3).unwrap();
    let (vp, target) = (0.12, 0.6);
    let out = w
        .step(Action {
            vp,
            vk: 4.0,
            sa: target,
        })
        .unwrap();
    let StepOutcome::Walked(r) = out else {
        panic!("fell: {out:?}")
    };
    let e0 = energy(&c, start.theta, start.theta_dot, 2.0 * start.theta, 0.0);
    let e1 = energy(&c, r.theta_minus, r.theta_dot_minus, target, 0.0);
    assert!(
        ((e1 - e0) - r.hip_work).abs() < 1e-8 * e0,
        "{} vs {}",
        e1 - e0,
        r.hip_work
    );
    assert!(r.peak_torque > 0.0 && r.peak_torque.is_finite());
    assert!((r.theta_minus - target / 2.0).abs() < 1e-12);
    assert_eq!(r.next.theta, -target / 2.0);
    let l = c.leg_length;
    let expected = r.theta_dot_minus * target.cos() + vp / l * target.sin();
    assert!((r.next.theta_dot - expected).abs() < 1e-15);
    assert!((r.step_length - 2.0 * l * (target / 2.0).sin()).abs() < 1e-12);
    // the next step's swing leg starts at rest at −φ_T: a move of 2 φ_T
    let (sw, _) = swing_steps(&c, r.next.theta, r.next.theta_dot, target, 4.0);
    assert_eq!(sw.profile.phi0, -target);
}

/// The strike is located on the integrated trajectory (`|θ − φ_T/2|` below
/// 1e-12) and its time agrees with a much tighter run to 1e-9 s.
#[test]
fn heel_strike_is_located_to_1e_9_s() {
    let mut c = cfg();
    c.rtol = 1e-10;
    c.atol = 1e-11;
    let mut t = c.clone();
    t.rtol = 1e-13;
    t.atol = 1e-14;
    for &(vp, vk, sa) in &[
        (0.1, 3.0, ALPHA),
        (0.15, 2.0, ALPHA),
        (0.2, 6.0, 0.7),
        (0.2, 7.0, 0.4),
    ] {
        let run = |c: &WalkerConfig| {
            let mut w = Walker::new(c.clone()).unwrap();
            w.reset(0, 1.25).unwrap();
            let mut out = Vec::new();
            for _ in 0..10 {
                match w.step(Action { vp, vk, sa }).unwrap() {
                    StepOutcome::Walked(r) => {
                        assert!(r.strike_gap.abs() < 1e-12, "gap {}", r.strike_gap);
                        out.push(r.step_time);
                    }
                    StepOutcome::Fell { kind, .. } => panic!("({vp}, {vk}, {sa}) fell {kind:?}"),
                }
            }
            out
        };
        for (a, b) in run(&c).iter().zip(run(&t)) {
            assert!((a - b).abs() < 1e-9, "({vp}, {vk}, {sa}): {a} vs {b}");
        }
    }
}

fn first_fall(c: &WalkerConfig, theta_dot0: f64, a: Action) -> Option<FallKind> {
    let mut w = Walker::new(c.clone()).unwrap();
    w.reset(0, theta_dot0).unwrap();
    for _ in 0..50 {
        if let StepOutcome::Fell { kind, .. } = w.step(a).unwrap() {
            return Some(kind);
        }
    }
    None
}

#[test]
fn each_fall_kind_from_a_constructed_case() {
    let c = cfg();
    let act = |vp, vk| Action { vp, vk, sa: ALPHA };
    // too slow a start: the body falls back before mid-stance
    assert_eq!(first_fall(&c, 0.5, act(0.1, 3.0)), Some(FallKind::Backward));
    // a slow leg: the body reaches α/2 before the leg reaches α
    assert_eq!(first_fall(&c, 1.25, act(0.1, 1.0)), Some(FallKind::Stumble));
    // the leg never moves
    assert_eq!(first_fall(&c, 2.0, act(0.1, 0.0)), Some(FallKind::Stumble));
    // too much push for the leg: the next step stumbles
    assert_eq!(first_fall(&c, 1.25, act(0.6, 3.0)), Some(FallKind::Stumble));
    // l θ̇² > g cos θ at the start: the stance foot would leave the ground
    let lift = (c.gravity * (ALPHA / 2.0).cos() / c.leg_length).sqrt();
    assert_eq!(
        first_fall(&c, lift * 1.01, act(0.1, 3.0)),
        Some(FallKind::Liftoff)
    );
    assert_ne!(
        first_fall(&c, lift * 0.99, act(0.0, 7.0)),
        Some(FallKind::Liftoff)
    );
    // a start just fast enough to pass over the top lingers there: bisect
    // θ̇₀ between a backward fall and a walk until a step outlasts 3 s
    let (mut lo, mut hi) = (0.5, 1.25);
    let mut timeout = false;
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        let mut w = Walker::new(c.clone()).unwrap();
        w.reset(0, mid).unwrap();
        match w.step(act(0.0, 7.0)).unwrap() {
            StepOutcome::Fell {
                kind: FallKind::Timeout,
                time,
            } => {
                assert!(time > c.max_step_time);
                timeout = true;
                break;
            }
            StepOutcome::Fell {
                kind: FallKind::Backward,
                ..
            } => lo = mid,
            StepOutcome::Walked(_) => hi = mid,
            other => panic!("unexpected {other:?}"),
        }
    }
    assert!(timeout, "no timeout between θ̇₀ = {lo} and {hi}");
    // a fallen walker refuses to step until reset
    let mut w = Walker::new(c.clone()).unwrap();
    w.reset(0, 0.5).unwrap();
    assert!(matches!(
        w.step(act(0.1, 3.0)).unwrap(),
        StepOutcome::Fell { .. }
    ));
    assert!(w.step(act(0.1, 3.0)).is_err());
}

/// The independent simulator of docs/MODEL.md ("The servo hip") (scipy DOP853, rtol 1e-12)
/// settles (0.15, 2.0) at 0.635 s and 1.53 km/h and (0.1, 3.0) at 0.60 s
/// and 1.63 km/h.
#[test]
fn constant_actions_settle_where_the_independent_simulator_does() {
    for &(vp, vk, ts, kmh) in &[(0.15, 2.0, 0.635, 1.53), (0.1, 3.0, 0.60, 1.63)] {
        let mut w = Walker::new(cfg()).unwrap();
        w.reset(0, 1.25).unwrap();
        let mut times = Vec::new();
        let mut speed = 0.0;
        for _ in 0..200 {
            match w.step(Action { vp, vk, sa: ALPHA }).unwrap() {
                StepOutcome::Walked(r) => {
                    times.push(r.step_time);
                    speed = r.speed * 3.6;
                }
                StepOutcome::Fell { kind, .. } => panic!("({vp}, {vk}) fell {kind:?}"),
            }
        }
        let n = times.len();
        assert!((times[n - 1] - times[n - 2]).abs() < 1e-9, "not periodic");
        assert!(
            (times[n - 1] - ts).abs() < 0.006,
            "({vp}, {vk}): {} s",
            times[n - 1]
        );
        assert!((speed - kmh).abs() < 0.006, "({vp}, {vk}): {speed} km/h");
    }
}

fn trajectory(c: &WalkerConfig, seed: u64) -> Vec<u64> {
    let mut w = Walker::new(c.clone()).unwrap();
    w.reset(seed, 1.3).unwrap();
    let mut bits = Vec::new();
    for _ in 0..200 {
        match w
            .step(Action {
                vp: 0.1,
                vk: 3.0,
                sa: ALPHA,
            })
            .unwrap()
        {
            StepOutcome::Walked(r) => {
                bits.extend([
                    r.step_time.to_bits(),
                    r.next.theta_dot.to_bits(),
                    r.hip_work.to_bits(),
                ]);
            }
            StepOutcome::Fell { .. } => break,
        }
    }
    bits
}

#[test]
fn seeds_give_bit_identical_trajectories() {
    let mut c = cfg();
    c.velocity_noise = 0.03;
    c.push_noise = 0.2;
    let a = trajectory(&c, 5);
    assert!(a.len() > 30, "walked only {} steps", a.len() / 3);
    assert_eq!(a, trajectory(&c, 5));
    assert_ne!(a, trajectory(&c, 6));
}

#[test]
fn bad_config_names_the_field() {
    for (c, field) in [
        (
            WalkerConfig {
                hip_accel: 0.0,
                ..cfg()
            },
            "hip_accel",
        ),
        (
            WalkerConfig {
                hip_accel: -5.0,
                ..cfg()
            },
            "hip_accel",
        ),
        (
            WalkerConfig {
                hip_accel: f64::NAN,
                ..cfg()
            },
            "hip_accel",
        ),
        (
            WalkerConfig {
                sa: Some(walker::Range::new(0.0, 1.0)),
                ..cfg()
            },
            "sa",
        ),
    ] {
        let e = Walker::new(c).unwrap_err().to_string();
        assert!(e.contains(&format!("`{field}`")), "{e}");
    }
    // the spring keeps its [0, π/3] rest angles
    assert!(Walker::new(WalkerConfig {
        sa: Some(walker::Range::new(0.0, 1.0)),
        ..WalkerConfig::spring()
    })
    .is_ok());
    let mut w = Walker::new(cfg()).unwrap();
    let e = w
        .step(Action {
            vp: 0.1,
            vk: 3.0,
            sa: 0.1,
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("`sa`"), "{e}");
}

#[test]
fn torque_field_matches_equation_2() {
    let c = cfg();
    let (m, l, g) = (c.foot_mass, c.leg_length, c.gravity);
    for &(th, thd, ph, phd, a) in &[
        (-0.26, 1.25, -0.52, 0.0, 60.0),
        (0.1, 0.9, 0.2, 3.0, 0.0),
        (0.2, 1.1, 0.5, 1.0, -60.0),
    ] {
        let field = ServoField::new(&c, a);
        let y = ServoState::from([th, thd, ph, phd, 0.0]);
        let (thdd, tau) = field.accel_and_torque(&y);
        let eq2 = (ph.cos() - 1.0) * thdd + a - thd * thd * ph.sin() + g / l * (ph - th).sin()
            - tau / (m * l * l);
        assert!(eq2.abs() < 1e-12, "eq. (2) residual {eq2}");
        let d = field.rhs(&y);
        assert_eq!((d[0], d[2], d[3]), (thd, phd, a));
        assert!((d[4] - tau * phd).abs() < 1e-15);
    }
}

mod props {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        /// Any action in the box, from any start a reset allows, ends the
        /// step in a strike or a fall, never an error or a panic.
        #[test]
        fn every_action_ends_a_step(
            vp in 0.0..=0.6f64,
            vk in 0.0..=7.0f64,
            sa in (std::f64::consts::PI / 12.0)..=std::f64::consts::FRAC_PI_3,
            thd0 in -3.0..6.0f64,
            theta in -1.2..-0.01f64,
            steps in 1usize..6,
        ) {
            let mut w = Walker::new(cfg()).unwrap();
            w.reset_at(3, theta, thd0).unwrap();
            for _ in 0..steps {
                match w.step(Action { vp, vk, sa }) {
                    Ok(StepOutcome::Walked(r)) => {
                        prop_assert!(r.step_time > 0.0 && r.step_time <= 3.0 + 0.1);
                        prop_assert!(r.next.theta_dot.is_finite() && r.hip_work.is_finite());
                    }
                    Ok(StepOutcome::Fell { time, .. }) => {
                        prop_assert!((0.0..=3.2).contains(&time));
                        break;
                    }
                    Err(e) => prop_assert!(false, "error {e}"),
                }
            }
        }
    }
}
