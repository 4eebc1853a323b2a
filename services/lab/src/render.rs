//! `biped render`: an animated SVG of the walker under a model (SMIL
//! animation, which every browser plays; no script, no fonts needed).
//!
//! The camera follows the hip; ground ticks every 10 cm show the motion.
//! The servo robot's swing leg is drawn retracted by its knee (shorter, its
//! foot up to [`LIFT`] of a leg above the ground) until it strikes; the
//! spring model's legs are rigid.
//! The two legs keep their colours across heel strikes (stance and swing
//! swap at each one).

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{bail, Context, Result};
use walker::{pose, servo_pose, Hip, Pose, StepOutcome, Walker};

/// One frame: time (s) and the pose, with the legs in fixed order
/// (`legs[0]` is the stance leg on even steps).
#[derive(Debug, Clone, Copy)]
pub struct Frame {
    /// Time since the start (s).
    pub t: f64,
    /// The pose.
    pub pose: Pose,
    /// Index of the step this frame belongs to (from 0).
    pub step: u64,
}

/// The frames of a walk and how it ended.
#[derive(Debug, Clone)]
pub struct Gait {
    /// The frames, `1/fps` s apart within a step, plus each step's end.
    pub frames: Vec<Frame>,
    /// Completed steps.
    pub steps_walked: u64,
    /// How it fell, if it did.
    pub fell: Option<&'static str>,
    /// Time of each completed step (s).
    pub step_times: Vec<f64>,
}

/// Walks `steps` steps with the deterministic policy from `θ̇₀`, sampling
/// the swing at `fps` frames per second.
pub fn gait(
    policy: &agent::Policy,
    w: &walker::WalkerConfig,
    theta_dot0: f64,
    steps: u64,
    fps: f64,
) -> Result<Gait> {
    if !(fps.is_finite() && fps > 0.0) {
        bail!("--fps must be a positive number, got {fps}");
    }
    let mut walker = Walker::new(w.clone())?;
    walker.reset(0, theta_dot0)?;
    let mut last_t = policy.nominal_step_time;
    let (mut x0, mut t0) = (0.0, 0.0);
    let mut frames = Vec::new();
    let mut out = Gait {
        frames: Vec::new(),
        steps_walked: 0,
        fell: None,
        step_times: Vec::new(),
    };
    let mut trace = Vec::new();
    while out.steps_walked < steps {
        let o = policy.observe(walker.state(), last_t);
        let action = policy.act::<rand_chacha::ChaCha8Rng>(&o, None)?.action;
        trace.clear();
        let r = walker.step_traced(action, 1.0 / fps, &mut trace)?;
        let t_end = match r {
            StepOutcome::Walked(rep) => rep.step_time,
            StepOutcome::Fell { time, .. } => time,
        };
        let l = w.leg_length;
        for (t, y) in &trace {
            let pose = match w.hip {
                Hip::Spring => pose(l, x0, y),
                Hip::Servo => {
                    let lift = (std::f64::consts::PI * (t / t_end).clamp(0.0, 1.0)).sin();
                    servo_pose(l, x0, y, LIFT * l * lift)
                }
            };
            frames.push(Frame {
                t: t0 + t,
                pose,
                step: out.steps_walked,
            });
        }
        match r {
            StepOutcome::Walked(rep) => {
                out.steps_walked += 1;
                x0 += rep.step_length;
                t0 += rep.step_time;
                last_t = rep.step_time;
                out.step_times.push(rep.step_time);
            }
            StepOutcome::Fell { kind, .. } => {
                out.fell = Some(kind.as_str());
                break;
            }
        }
    }
    out.frames = frames;
    Ok(out)
}

/// Highest lift of the servo's swing foot, in leg lengths (mid-step).
pub const LIFT: f64 = 0.05;

const PX: f64 = 400.0; // pixels per metre
const W: f64 = 800.0;
const H: f64 = 360.0;
const GROUND: f64 = 300.0; // y pixel of the ground

/// `f` of every frame, `;`-separated, with `digits` decimals (a SMIL
/// `values` or `keyTimes` list).
fn list(frames: &[Frame], digits: usize, f: impl Fn(&Frame) -> f64) -> String {
    let mut s = String::new();
    for (i, fr) in frames.iter().enumerate() {
        if i > 0 {
            s.push(';');
        }
        let _ = write!(s, "{:.*}", digits, f(fr));
    }
    s
}

/// Pixel coordinates of every frame.
fn values(frames: &[Frame], f: impl Fn(&Frame) -> f64) -> String {
    list(frames, 1, f)
}

/// The animated SVG of a gait, with `caption` under the picture.
pub fn svg(g: &Gait, caption: &str) -> String {
    let fr = &g.frames;
    let dur = fr.last().map(|f| f.t).unwrap_or(0.0).max(1e-3);
    let key_times = list(fr, 5, |f| (f.t / dur).clamp(0.0, 1.0));
    let x = |p: (f64, f64)| p.0 * PX;
    let y = |p: (f64, f64)| GROUND - p.1 * PX;
    // the legs in fixed order: leg 0 is the stance leg on even steps
    let foot = |f: &Frame, leg: usize| {
        if f.step.is_multiple_of(2) == (leg == 0) {
            f.pose.stance_foot
        } else {
            f.pose.swing_foot
        }
    };
    let anim = |attr: &str, v: String| {
        format!(
            r#"<animate attributeName="{attr}" dur="{dur:.3}s" repeatCount="indefinite" calcMode="linear" keyTimes="{key_times}" values="{v}"/>"#
        )
    };
    let mut s = String::new();
    let _ = write!(
        s,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}">
<rect width="{W}" height="{H}" fill="white"/>
<text x="10" y="{:.0}" font-family="sans-serif" font-size="14" fill="#333">{}</text>
"##,
        H - 12.0,
        xml_escape(caption)
    );
    // camera: keep the hip at a third of the width
    let cam: Vec<String> = fr
        .iter()
        .map(|f| format!("{:.1},0", W / 3.0 - x(f.pose.hip)))
        .collect();
    let _ = writeln!(
        s,
        r#"<g transform="translate({})"><animateTransform attributeName="transform" type="translate" dur="{dur:.3}s" repeatCount="indefinite" calcMode="linear" keyTimes="{key_times}" values="{}"/>"#,
        cam.first().map(String::as_str).unwrap_or("0,0"),
        cam.join(";")
    );
    ground(&mut s, fr);
    // the first frame as the static attributes (what a viewer without
    // animation shows), the whole walk as the animation
    let f0 = fr.first().copied();
    for (leg, colour) in [(0usize, "#1f77b4"), (1, "#d62728")] {
        let (h, p) = f0
            .map(|f| (f.pose.hip, foot(&f, leg)))
            .unwrap_or(((0.0, 0.0), (0.0, 0.0)));
        let _ = writeln!(
            s,
            r#"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{colour}" stroke-width="6" stroke-linecap="round">{}{}{}{}</line>"#,
            x(h),
            y(h),
            x(p),
            y(p),
            anim("x1", values(fr, |f| x(f.pose.hip))),
            anim("y1", values(fr, |f| y(f.pose.hip))),
            anim("x2", values(fr, |f| x(foot(f, leg)))),
            anim("y2", values(fr, |f| y(foot(f, leg)))),
        );
    }
    let h0 = f0.map(|f| f.pose.hip).unwrap_or((0.0, 0.0));
    let _ = writeln!(
        s,
        r##"<circle cx="{:.1}" cy="{:.1}" r="12" fill="#333">{}{}</circle>"##,
        x(h0),
        y(h0),
        anim("cx", values(fr, |f| x(f.pose.hip))),
        anim("cy", values(fr, |f| y(f.pose.hip))),
    );
    s.push_str("</g>\n</svg>\n");
    s
}

/// The ground line and its ticks every 10 cm, to past the last hip.
fn ground(s: &mut String, fr: &[Frame]) {
    let x_max = fr.iter().map(|f| f.pose.hip.0).fold(0.0, f64::max) + 2.0;
    let _ = writeln!(
        s,
        r##"<line x1="-400" y1="{GROUND}" x2="{:.0}" y2="{GROUND}" stroke="#555" stroke-width="2"/>"##,
        x_max * PX
    );
    let mut tick = -1.0;
    while tick < x_max {
        let _ = writeln!(
            s,
            r##"<line x1="{0:.1}" y1="{GROUND}" x2="{0:.1}" y2="{1}" stroke="#999" stroke-width="1"/>"##,
            tick * PX,
            GROUND + 8.0
        );
        tick += 0.1;
    }
}

fn xml_escape(t: &str) -> String {
    t.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// `biped render`: loads the model, walks, writes the SVG; returns the gait.
pub fn run(model: &Path, steps: u64, theta_dot0: f64, fps: f64, out: &Path) -> Result<Gait> {
    if out.extension().and_then(|e| e.to_str()) != Some("svg") {
        bail!(
            "--out {}: only .svg is written (an animated SVG that a browser plays)",
            out.display()
        );
    }
    let (policy, _, w) = crate::eval::load_model(model)?;
    let g = gait(&policy, &w, theta_dot0, steps, fps)?;
    let mean_step = g.step_times.iter().sum::<f64>() / g.step_times.len().max(1) as f64;
    let caption = format!(
        "{} ({} hip): {} steps walked{}, mean step {:.0} ms",
        model.display(),
        w.hip.as_str(),
        g.steps_walked,
        g.fell
            .map(|k| format!(", then a {k} fall"))
            .unwrap_or_default(),
        mean_step * 1e3
    );
    std::fs::write(out, svg(&g, &caption))
        .with_context(|| format!("cannot write {}", out.display()))?;
    Ok(g)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dist(a: (f64, f64), b: (f64, f64)) -> f64 {
        ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
    }

    /// A constant-action policy is not at hand, so use an untrained one and
    /// check the geometry whatever it does: rigid legs, the stance foot on
    /// the ground, heel strikes on the ground, the new stance foot where
    /// the swing foot struck, the hip continuous across impacts.
    #[test]
    fn the_spring_gait_keeps_the_models_geometry() {
        geometry(walker::WalkerConfig::spring());
    }

    /// The servo's stance leg is rigid, its swing leg never longer than `l`,
    /// retracted between strikes so that its foot stays above the ground, at
    /// full length and on the ground at each strike.
    #[test]
    fn the_servo_gait_retracts_the_swing_leg() {
        let g = geometry(walker::WalkerConfig::default());
        let l = walker::WalkerConfig::default().leg_length;
        let mut shortest = l;
        for f in &g.frames {
            let swing = dist(f.pose.hip, f.pose.swing_foot);
            assert!(swing <= l + 1e-12);
            assert!(f.pose.swing_foot.1 >= -1e-12, "{:?}", f.pose);
            shortest = shortest.min(swing);
        }
        assert!(shortest < 0.99 * l, "the swing leg never retracted");
    }

    fn geometry(w: walker::WalkerConfig) -> Gait {
        let cfg = agent::AgentConfig::default();
        let mut best = None;
        for seed in 0..40 {
            let p = agent::Policy::new(&cfg, &w, seed).unwrap();
            let g = gait(&p, &w, 1.3, 6, 60.0).unwrap();
            if g.steps_walked >= 2 {
                best = Some(g);
                break;
            }
        }
        let g = best.expect("some untrained policy completes 2 steps");
        let l = w.leg_length;
        for f in &g.frames {
            assert!((dist(f.pose.hip, f.pose.stance_foot) - l).abs() < 1e-12);
            if w.hip == walker::Hip::Spring {
                assert!((dist(f.pose.hip, f.pose.swing_foot) - l).abs() < 1e-12);
            }
            assert_eq!(f.pose.stance_foot.1, 0.0);
        }
        let mut strikes = 0;
        for p in g.frames.windows(2) {
            if p[1].step != p[0].step {
                strikes += 1;
                // the last frame of a step is its heel strike, at full length
                assert!(p[0].pose.swing_foot.1.abs() < 1e-8, "{:?}", p[0].pose);
                assert!((dist(p[0].pose.hip, p[0].pose.swing_foot) - l).abs() < 1e-8);
                assert!((p[1].pose.stance_foot.0 - p[0].pose.swing_foot.0).abs() < 1e-8);
                assert!(dist(p[1].pose.hip, p[0].pose.hip) < 0.02);
                assert!(p[1].t >= p[0].t);
            }
        }
        assert_eq!(strikes, g.steps_walked.min(g.frames.last().unwrap().step));
        let s = svg(&g, "a <test> & more");
        assert!(s.starts_with("<svg") && s.trim_end().ends_with("</svg>"));
        assert!(s.contains("a &lt;test&gt; &amp; more"));
        // every animated attribute has one value per frame
        let n = g.frames.len();
        for cap in s.split("values=\"").skip(1) {
            let v = &cap[..cap.find('"').unwrap()];
            assert_eq!(v.split(';').count(), n);
        }
        g
    }
}
