//! The spring model (`walker.hip = "spring"`) against the paper's equations, conservation laws and the
//! behaviours docs/MODEL.md describes.

use walker::dynamics::{double_support, impact, strike_gap, Swing};
use walker::ode::{self, State, Tolerance};
use walker::{Action, FallKind, StepOutcome, Walker, WalkerConfig};

fn cfg() -> WalkerConfig {
    WalkerConfig::spring()
}

/// The walker's `(θ̈, φ̈)` satisfy equations (1) and (2) exactly as the paper
/// prints them (with the spring `k(φ − Sa)` on the right of (2)).
#[test]
fn rhs_satisfies_equations_1_and_2() {
    let c = cfg();
    let (big_m, m, l, g) = (c.hip_mass, c.foot_mass, c.leg_length, c.gravity);
    let b = m / big_m;
    for &(k, sa) in &[(0.0, 0.0), (0.5, 0.3), (2.7, 1.0)] {
        let field = Swing::new(&c, k, sa);
        for &(th, thd, ph, phd) in &[
            (-0.26, 1.25, -0.52, 0.17),
            (0.1, 0.4, 0.3, 2.0),
            (0.4, -0.3, 1.1, -1.5),
        ] {
            let y = State::new(th, thd, ph, phd);
            let d = field.rhs(&y);
            let (thdd, phdd) = (d[1], d[3]);
            let eq1 = (1.0 + 2.0 * b * (1.0 - ph.cos())) * thdd - b * (1.0 - ph.cos()) * phdd
                + 2.0 * b * phd * thd * ph.sin()
                - b * phd * phd * ph.sin()
                + b * g / l * ((th - ph).sin() - th.sin())
                - g / l * th.sin();
            let eq2 = (ph.cos() - 1.0) * thdd + phdd - thd * thd * ph.sin()
                + g / l * (ph - th).sin()
                + k * (ph - sa) / (m * l * l);
            assert!(eq1.abs() < 1e-12, "eq. (1) residual {eq1}");
            assert!(eq2.abs() < 1e-12, "eq. (2) residual {eq2}");
            assert_eq!(d[0], thd);
            assert_eq!(d[2], phd);
        }
    }
}

/// With no impact, the total mechanical energy (kinetic, gravity and the
/// spring's) is constant to a relative 1e-7 over 2 s of swing (at an
/// integrator tolerance of 1e-10, so that what is measured is the field, not
/// the truncation error of the default 1e-8).
#[test]
fn energy_is_conserved_during_swing() {
    let c = cfg();
    let tol = Tolerance {
        rtol: 1e-10,
        atol: 1e-11,
    };
    let l = c.leg_length;
    for &(vk, sa) in &[(0.0, 0.0), (1.5, 0.0), (3.0, 0.4), (5.0, 1.0), (7.0, 0.2)] {
        let k = c.foot_mass * l * l * vk * vk;
        let field = Swing::new(&c, k, sa);
        let y0 = double_support(-0.26, 1.3);
        let e0 = field.energy(&y0);
        let mut worst: f64 = 0.0;
        let mut t_end = 0.0;
        let f = |y: &State| field.rhs(y);
        ode::integrate(&f, 0.0, y0, 0.01, 0.05, tol, |s| {
            // check the accepted points and the dense output between them
            for frac in [0.25, 0.5, 1.0] {
                let y = s.dense(s.t0 + frac * s.h);
                worst = worst.max(((field.energy(&y) - e0) / e0).abs());
            }
            t_end = s.t1();
            s.t1() < 2.0
        })
        .expect("integration succeeds");
        assert!(t_end >= 2.0);
        assert!(
            worst < 1e-7,
            "V_k={vk}, Sa={sa}: relative energy drift {worst:e}"
        );
    }
}

/// The energy test would catch a wrong field: a 1 % error in one term shows.
#[test]
fn energy_check_detects_a_wrong_field() {
    let c = cfg();
    let mut wrong = c.clone();
    wrong.gravity *= 1.01; // field and energy now disagree on g
    let field_true = Swing::new(&c, 0.5, 0.0);
    let field_wrong = Swing::new(&wrong, 0.5, 0.0);
    let tol = Tolerance {
        rtol: 1e-10,
        atol: 1e-12,
    };
    let y0 = double_support(-0.26, 1.3);
    let e0 = field_true.energy(&y0);
    let mut last = y0;
    let f = |y: &State| field_wrong.rhs(y);
    ode::integrate(&f, 0.0, y0, 0.01, 0.05, tol, |s| {
        last = s.y1;
        s.t1() < 1.0
    })
    .unwrap();
    assert!(((field_true.energy(&last) - e0) / e0).abs() > 1e-5);
}

/// Dense output agrees with an exact step to the interpolant's order.
#[test]
fn dense_output_matches_exact_steps() {
    let c = cfg();
    let field = Swing::new(&c, 1.0, 0.2);
    let f = |y: &State| field.rhs(y);
    let tol = Tolerance {
        rtol: 1e-10,
        atol: 1e-12,
    };
    let y0 = double_support(-0.26, 1.3);
    let f0 = f(&y0);
    let big = ode::step(&f, 0.0, &y0, &f0, 0.02, tol);
    for frac in [0.1, 0.37, 0.5, 0.81] {
        let exact = ode::step(&f, 0.0, &y0, &f0, 0.02 * frac, tol).y1;
        let dense = big.dense(0.02 * frac);
        assert!(
            (exact - dense).norm() < 1e-8,
            "frac {frac}: {:e}",
            (exact - dense).norm()
        );
    }
}

/// Eq. (4) as corrected in docs/MODEL.md ("The impact"), and its P = 0 limit, the simplest
/// walking model's θ̇⁺ = θ̇⁻ cos 2θ⁻.
#[test]
fn impact_map_is_equation_4_corrected() {
    let c = cfg();
    for &(th, thd, p) in &[(0.26, 0.9, 0.0), (0.2, 1.1, 0.3), (0.31, 0.7, 2.5)] {
        let y = impact(&c, th, thd, p);
        let a: f64 = 2.0 * th;
        let thd_plus = thd * a.cos() + p / (c.hip_mass * c.leg_length) * a.sin();
        assert_eq!(y[0], -th);
        assert!((y[1] - thd_plus).abs() < 1e-15);
        assert_eq!(y[2], -2.0 * th);
        assert!((y[3] - thd_plus * (1.0 - a.cos())).abs() < 1e-15);
        if p == 0.0 {
            assert!((y[1] - thd * (2.0 * th).cos()).abs() < 1e-15);
        }
        // the new step starts in double support: φ = 2θ
        assert!(strike_gap(&y).abs() < 1e-15);
    }
    // Through the walker: V_p = 0 gives the simplest walking model's map.
    let mut w = Walker::new(c).unwrap();
    w.reset(0, 1.25).unwrap();
    match w
        .step(Action {
            vp: 0.0,
            vk: 3.0,
            sa: 0.0,
        })
        .unwrap()
    {
        StepOutcome::Walked(r) => {
            let expect = r.theta_dot_minus * (2.0 * r.theta_minus).cos();
            assert!((r.next.theta_dot - expect).abs() < 1e-14);
            assert_eq!(r.next.theta, -r.theta_minus);
        }
        other => panic!("expected a step, got {other:?}"),
    }
}

fn first_step(c: WalkerConfig, a: Action) -> StepOutcome {
    let mut w = Walker::new(c).unwrap();
    w.reset(0, 1.25).unwrap();
    w.step(a).unwrap()
}

/// At the reported instant |φ − 2θ| < 1e-9, θ⁻ > θ_min, and the instant is
/// within 1e-9 s of the root of a tight-tolerance run.
#[test]
fn heel_strike_root_is_located() {
    let mut tight = cfg();
    tight.rtol = 1e-13;
    tight.atol = 1e-14;
    let mut fine = cfg();
    fine.rtol = 1e-10;
    fine.atol = 1e-11;
    for &(vp, vk, sa) in &[
        (0.06, 3.0, 0.0),
        (0.04, 1.0, 0.0),
        (0.1, 2.0, 0.3),
        (0.0, 4.0, 0.6),
    ] {
        let a = Action { vp, vk, sa };
        let StepOutcome::Walked(r) = first_step(cfg(), a) else {
            panic!("{a:?} should complete its first step");
        };
        assert!(r.strike_gap.abs() < 1e-9, "gap {:e}", r.strike_gap);
        assert!(r.theta_minus > cfg().theta_min);
        let StepOutcome::Walked(rt) = first_step(tight.clone(), a) else {
            panic!()
        };
        let StepOutcome::Walked(rf) = first_step(fine.clone(), a) else {
            panic!()
        };
        assert!(
            (rf.step_time - rt.step_time).abs() < 1e-9,
            "{:e}",
            rf.step_time - rt.step_time
        );
        assert!(
            (r.step_time - rt.step_time).abs() < 1e-7,
            "{:e}",
            r.step_time - rt.step_time
        );
    }
}

/// Crossings of φ = 2θ with θ ≤ θ_min are foot scuffs, not heel strikes.
#[test]
fn scuffs_below_theta_min_are_not_heel_strikes() {
    let a = Action {
        vp: 0.06,
        vk: 3.0,
        sa: 0.0,
    };
    let StepOutcome::Walked(r) = first_step(cfg(), a) else {
        panic!()
    };
    let mut c = cfg();
    c.theta_min = r.theta_minus + 0.02; // the real strike is now a "scuff"
    match first_step(c.clone(), a) {
        StepOutcome::Walked(r2) => {
            assert!(r2.theta_minus > c.theta_min);
            assert!(r2.step_time > r.step_time);
        }
        StepOutcome::Fell { time, .. } => assert!(time > r.step_time),
    }
}

/// A backward fall from a tiny θ̇₀.
#[test]
fn tiny_start_falls_backward() {
    let mut w = Walker::new(cfg()).unwrap();
    w.reset(0, 0.3).unwrap();
    let out = w
        .step(Action {
            vp: 0.1,
            vk: 3.0,
            sa: 0.0,
        })
        .unwrap();
    assert!(
        matches!(
            out,
            StepOutcome::Fell {
                kind: FallKind::Backward,
                ..
            }
        ),
        "{out:?}"
    );
    assert!(w.fallen());
    assert!(w
        .step(Action {
            vp: 0.1,
            vk: 3.0,
            sa: 0.0
        })
        .is_err());
}

/// A full push throws the body over the swing leg: forward fall.
#[test]
fn full_push_falls_forward() {
    let mut w = Walker::new(cfg()).unwrap();
    w.reset(0, 1.25).unwrap();
    let a = Action {
        vp: 0.6,
        vk: 3.0,
        sa: 0.0,
    };
    let mut kind = None;
    for _ in 0..5 {
        if let StepOutcome::Fell { kind: k, .. } = w.step(a).unwrap() {
            kind = Some(k);
            break;
        }
    }
    assert_eq!(kind, Some(FallKind::Forward));
}

/// A constant action well inside the box settles on a periodic gait: the
/// step time changes by less than 1e-6 s per step, within 0.5–0.9 s.
#[test]
fn constant_action_settles_on_a_periodic_gait() {
    let mut w = Walker::new(cfg()).unwrap();
    w.reset(0, 1.25).unwrap();
    let a = Action {
        vp: 0.06,
        vk: 3.0,
        sa: 0.0,
    };
    let mut times = Vec::new();
    for _ in 0..300 {
        match w.step(a).unwrap() {
            StepOutcome::Walked(r) => times.push(r.step_time),
            other => panic!("fell after {} steps: {other:?}", times.len()),
        }
    }
    let n = times.len();
    let change = (times[n - 1] - times[n - 2]).abs();
    assert!(change < 1e-6, "step time still changes by {change:e}");
    assert!((0.5..0.9).contains(&times[n - 1]), "T_s = {}", times[n - 1]);
    // it was not periodic from the start: the check is not vacuous
    assert!((times[1] - times[0]).abs() > 1e-6);
}

fn walk(c: &WalkerConfig, seed: u64, n: usize) -> Vec<(u64, u64, u64)> {
    let mut w = Walker::new(c.clone()).unwrap();
    w.reset(seed, 1.25).unwrap();
    let mut out = Vec::new();
    for _ in 0..n {
        match w
            .step(Action {
                vp: 0.06,
                vk: 3.0,
                sa: 0.0,
            })
            .unwrap()
        {
            StepOutcome::Walked(r) => out.push((
                r.step_time.to_bits(),
                r.next.theta.to_bits(),
                r.next.theta_dot.to_bits(),
            )),
            StepOutcome::Fell { time, .. } => {
                out.push((time.to_bits(), 0, 0));
                break;
            }
        }
    }
    out
}

/// Same seed, same trajectory bit for bit; different seeds differ once
/// disturbances are on.
#[test]
fn determinism_and_seeded_disturbances() {
    let mut c = cfg();
    c.velocity_noise = 0.01;
    c.push_noise = 0.05;
    let a = walk(&c, 42, 50);
    let b = walk(&c, 42, 50);
    assert_eq!(a, b);
    let other = walk(&c, 43, 50);
    assert_ne!(a, other);
    // without disturbances the seed does not matter
    let quiet = cfg();
    assert_eq!(walk(&quiet, 1, 30), walk(&quiet, 2, 30));
}

#[test]
fn bad_config_and_actions_are_refused_with_the_name() {
    let mut c = cfg();
    c.leg_length = f64::NAN;
    let e = Walker::new(c).unwrap_err().to_string();
    assert!(e.contains("leg_length"), "{e}");
    let mut w = Walker::new(cfg()).unwrap();
    let e = w
        .step(Action {
            vp: 0.7,
            vk: 3.0,
            sa: 0.0,
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("vp") && e.contains("0.6"), "{e}");
    let e = w
        .step(Action {
            vp: 0.1,
            vk: f64::INFINITY,
            sa: 0.0,
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("vk"), "{e}");
    assert!(w.reset(0, f64::NAN).is_err());
}

mod props {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        /// No panic and no NaN for any finite in-range action and state.
        #[test]
        fn any_in_range_action_and_state_is_finite(
            theta in -1.2f64..-1e-3,
            theta_dot in -3.0f64..6.0,
            vp in 0.0f64..=0.6,
            vk in 0.0f64..=7.0,
            sa in 0.0f64..=std::f64::consts::FRAC_PI_3,
            vnoise in 0.0f64..0.2,
            seed in any::<u64>(),
        ) {
            let c = WalkerConfig {
                velocity_noise: vnoise,
                push_noise: vnoise,
                ..WalkerConfig::spring()
            };
            let mut w = Walker::new(c.clone()).unwrap();
            w.reset_at(seed, theta, theta_dot).unwrap();
            for _ in 0..3 {
                match w.step(Action { vp, vk, sa }).unwrap() {
                    StepOutcome::Walked(r) => {
                        prop_assert!(r.step_time.is_finite() && r.step_time > 0.0);
                        prop_assert!(r.step_time <= c.max_step_time);
                        prop_assert!(r.next.theta.is_finite() && r.next.theta_dot.is_finite());
                        prop_assert!(r.speed.is_finite());
                        prop_assert!(r.theta_minus > c.theta_min);
                        prop_assert!(r.strike_gap.abs() < 1e-9);
                    }
                    StepOutcome::Fell { time, .. } => {
                        prop_assert!(time.is_finite());
                        break;
                    }
                }
            }
        }
    }
}

/// The spring model is bit for bit what it was before the servo model was
/// added: FNV-1a over the bits of (step time, θ⁻, θ̇⁺) of 300 steps of three
/// gaits with seeded disturbances, against the fingerprints the code of
/// commit 0fa642d printed for the same runs.
#[test]
fn spring_trajectories_are_unchanged_bit_for_bit() {
    let mut c = cfg();
    c.velocity_noise = 0.0005;
    c.push_noise = 0.02;
    let expected = [
        ((0.06, 3.0, 0.0), 0xe90891ef8215e293u64),
        ((0.08, 2.0, 0.0), 0xaf019746ca563557),
        ((0.05, 4.0, 0.1), 0xa1e258721bf80bdb),
    ];
    for ((vp, vk, sa), want) in expected {
        let mut w = Walker::new(c.clone()).unwrap();
        w.reset(11, 1.25).unwrap();
        let mut h: u64 = 0xcbf29ce484222325;
        let mut n = 0;
        for _ in 0..300 {
            match w.step(Action { vp, vk, sa }).unwrap() {
                StepOutcome::Walked(r) => {
                    for b in [r.step_time, r.theta_minus, r.next.theta_dot] {
                        h ^= b.to_bits();
                        h = h.wrapping_mul(0x100000001b3);
                    }
                    n += 1;
                }
                StepOutcome::Fell { .. } => break,
            }
        }
        assert_eq!(n, 300, "({vp}, {vk}, {sa}) fell");
        assert_eq!(h, want, "({vp}, {vk}, {sa}): spring trajectory changed");
    }
}
