//! `biped eval`: run a model file deterministically: a network's, or a
//! table policy (`biped optimum`'s).

use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::Serialize;

/// Disturbance presets of `biped eval` (docs/MODEL.md, "Disturbances": a normal deviate
/// added to θ̇⁺ at each impact, and a relative one on the push P), each
/// calibrated per hip model with `cargo run --release -p walker --example
/// probe` over 169 constant actions × 3 seeds from θ̇₀ = 1.25.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Disturbance {
    /// None, as in the paper.
    None,
    /// Servo: σ 0.05 rad/s on θ̇⁺, 10 % on P; spring: 0.005 rad/s, 5 %.
    /// The best constant actions still walk 5,500 steps.
    Light,
    /// Servo: σ 0.1 rad/s on θ̇⁺, 20 % on P; spring: 0.01 rad/s, 20 %. No
    /// constant action walks 5,500 steps.
    Heavy,
    /// 1.5 × heavy: servo σ 0.15 rad/s on θ̇⁺, 30 % on P; spring 0.015
    /// rad/s, 30 %.
    Harsh,
}

impl Disturbance {
    /// `(velocity_noise, push_noise)` for the hip model.
    pub fn noise(self, hip: walker::Hip) -> (f64, f64) {
        match (self, hip) {
            (Disturbance::None, _) => (0.0, 0.0),
            (Disturbance::Light, walker::Hip::Servo) => (0.05, 0.10),
            (Disturbance::Heavy, walker::Hip::Servo) => (0.10, 0.20),
            (Disturbance::Light, walker::Hip::Spring) => (0.005, 0.05),
            (Disturbance::Heavy, walker::Hip::Spring) => (0.01, 0.20),
            (Disturbance::Harsh, walker::Hip::Servo) => (0.15, 0.30),
            (Disturbance::Harsh, walker::Hip::Spring) => (0.015, 0.30),
        }
    }
}

/// The JSON `biped eval --json` prints.
#[derive(Debug, Serialize)]
pub struct EvalReport {
    /// The model file.
    pub model: String,
    /// The disturbance preset.
    pub disturbance: Disturbance,
    /// Seed of the disturbances.
    pub seed: u64,
    /// The step-time series (CSV) and its plot (SVG), the paper's Fig. 12.
    pub series: Option<[String; 2]>,
    /// Variant of the model.
    pub variant: String,
    /// The robot it ran on (`servo` or `spring`).
    pub hip: &'static str,
    /// Completed steps before a fall (or the cap).
    pub steps_walked: u64,
    /// The cap.
    pub steps_asked: u64,
    /// How it fell, if it did.
    pub fell: Option<&'static str>,
    /// Mean step time (s).
    pub step_time_mean: f64,
    /// Shortest step (s).
    pub step_time_min: f64,
    /// Longest step (s).
    pub step_time_max: f64,
    /// Mean speed (km/h).
    pub speed_kmh: f64,
}

/// Options of `biped eval`.
#[derive(Debug, Clone)]
pub struct EvalOpts {
    /// Most steps.
    pub steps: u64,
    /// Reset θ̇₀.
    pub theta_dot0: f64,
    /// Disturbances.
    pub disturbance: Disturbance,
    /// Their seed.
    pub seed: u64,
    /// Where to write the series and plot (None: do not write).
    pub out: Option<std::path::PathBuf>,
}

/// Loads a model file with the robot it was trained on (its metadata's
/// walker, without the training's disturbances; a file without one is a
/// spring model).
pub fn load_model(
    model: &Path,
) -> Result<(agent::Policy, agent::model::ModelMeta, walker::WalkerConfig)> {
    let bytes = std::fs::read(model)
        .with_context(|| format!("cannot read the model file {}", model.display()))?;
    let (policy, meta) = agent::model::decode(&bytes)
        .with_context(|| format!("{} is not a usable model", model.display()))?;
    let mut w = policy.walker.clone();
    w.velocity_noise = 0.0;
    w.push_noise = 0.0;
    Ok((policy, meta, w))
}

/// What a model file holds: a network's policy or a table policy
/// (`biped optimum`'s).
#[derive(Debug)]
pub enum Controller {
    /// A network, with its metadata.
    Net(Box<agent::Policy>, Box<agent::model::ModelMeta>),
    /// One action per cell of `θ̇`.
    Table(Box<agent::table::TablePolicy>),
}

impl Controller {
    /// Loads a model file of either kind, with the robot it runs on
    /// (without the training's disturbances).
    pub fn load(model: &Path) -> Result<(Self, walker::WalkerConfig)> {
        let bytes = std::fs::read(model)
            .with_context(|| format!("cannot read the model file {}", model.display()))?;
        let table = agent::table::table_meta(&bytes)
            .with_context(|| format!("{} is not a usable model", model.display()))?;
        if table.is_some() {
            let t = agent::table::TablePolicy::decode(&bytes)
                .with_context(|| format!("{} is not a usable table policy", model.display()))?;
            let w = t.walker.clone();
            return Ok((Controller::Table(Box::new(t)), w));
        }
        let (policy, meta, w) = load_model(model)?;
        Ok((Controller::Net(Box::new(policy), Box::new(meta)), w))
    }

    /// The variant's name (`table` for a table policy).
    pub fn variant(&self) -> &'static str {
        match self {
            Controller::Net(_, meta) => meta.variant.as_str(),
            Controller::Table(_) => "table",
        }
    }

    /// The deterministic action at a step start `s`, after a step of
    /// `last_step_time` (a network's `T_s`; a table sees `θ̇` alone).
    pub fn action(
        &self,
        s: walker::StepStart,
        last_step_time: f64,
    ) -> Result<walker::Action, agent::AgentError> {
        Ok(match self {
            Controller::Net(policy, _) => {
                let o = policy.observe(s, last_step_time);
                policy.act::<rand_chacha::ChaCha8Rng>(&o, None)?.action
            }
            Controller::Table(t) => t.action(s),
        })
    }

    /// The action `(V_p, V_k)` at a step start `(−α/2, θ̇)` of the servo
    /// robot `w` with a fixed strike angle, for a controller whose action
    /// depends on `θ̇` alone there (a table, an S1 network): what
    /// `lab::optimum::controller_figure` evaluates exactly. An error for a
    /// controller that also sees `T_s` or chooses the strike angle (S2–S4).
    pub fn action_of_theta_dot(
        &self,
        w: &walker::WalkerConfig,
        theta_dot: f64,
    ) -> Result<(f64, f64)> {
        if let Controller::Net(_, meta) = self {
            if meta.variant != walker::Variant::S1 {
                bail!(
                    "a {} network also sees T_s or chooses the strike angle, so its step-to-step map is not a chain on θ̇ alone; only S1 networks and table policies get the chain's figure",
                    meta.variant.as_str()
                );
            }
        }
        let s = walker::StepStart {
            theta: -w.alpha / 2.0,
            theta_dot,
        };
        let a = self.action(s, 0.0)?;
        Ok((a.vp, a.vk))
    }

    /// The `T_s` shown before the first step.
    fn first_step_time(&self) -> f64 {
        match self {
            Controller::Net(policy, _) => policy.nominal_step_time,
            Controller::Table(_) => 0.0,
        }
    }

    /// Walks at most `steps` on `w` from `θ̇₀` with disturbance seed `seed`,
    /// with the deterministic action.
    pub fn walk(
        &self,
        w: &walker::WalkerConfig,
        theta_dot0: f64,
        steps: u64,
        seed: u64,
    ) -> Result<agent::EvalResult> {
        self.walk_seen(w, theta_dot0, steps, seed, |_, _| {})
    }

    /// [`Controller::walk`], with `seen` called with each step start and the
    /// action taken there.
    pub fn walk_seen(
        &self,
        w: &walker::WalkerConfig,
        theta_dot0: f64,
        steps: u64,
        seed: u64,
        mut seen: impl FnMut(walker::StepStart, walker::Action),
    ) -> Result<agent::EvalResult> {
        let first = self.first_step_time();
        Ok(agent::walk(
            w,
            theta_dot0,
            steps,
            seed,
            first,
            |s, last| {
                let a = self.action(s, last)?;
                seen(s, a);
                Ok(a)
            },
        )?)
    }
}

/// Loads and runs a model (a network's or a table) on its own robot.
pub fn run(model: &Path, o: &EvalOpts) -> Result<EvalReport> {
    let (steps, theta_dot0) = (o.steps, o.theta_dot0);
    let (controller, mut w) = Controller::load(model)?;
    (w.velocity_noise, w.push_noise) = o.disturbance.noise(w.hip);
    let r = controller.walk(&w, theta_dot0, steps, o.seed)?;
    let series = match &o.out {
        Some(dir) => Some(write_series(dir, &r.step_times, model, o)?),
        None => None,
    };
    let times = &r.step_times;
    let n = times.len().max(1) as f64;
    Ok(EvalReport {
        model: model.display().to_string(),
        disturbance: o.disturbance,
        seed: o.seed,
        series,
        variant: controller.variant().to_string(),
        hip: w.hip.as_str(),
        steps_walked: r.steps_walked,
        steps_asked: steps,
        fell: r.fell.map(|k| k.as_str()),
        step_time_mean: times.iter().sum::<f64>() / n,
        step_time_min: if times.is_empty() {
            0.0
        } else {
            times.iter().copied().fold(f64::INFINITY, f64::min)
        },
        step_time_max: times.iter().copied().fold(0.0, f64::max),
        speed_kmh: r.speed_kmh(),
    })
}

fn write_series(dir: &Path, times: &[f64], model: &Path, o: &EvalOpts) -> Result<[String; 2]> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let csv = dir.join("step_times.csv");
    let mut text = String::from("step,step_time_s\n");
    for (i, t) in times.iter().enumerate() {
        text.push_str(&format!("{},{t}\n", i + 1));
    }
    std::fs::write(&csv, text).with_context(|| format!("cannot write {}", csv.display()))?;
    let svg = dir.join("step_times.svg");
    let pts: Vec<(f64, f64)> = times
        .iter()
        .enumerate()
        .map(|(i, &t)| ((i + 1) as f64, t * 1e3))
        .collect();
    let name = model
        .parent()
        .and_then(|p| p.file_name())
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| model.display().to_string());
    let title = format!(
        "Step time per step (cf. Fig. 12): {name}, {} steps, disturbance {:?}",
        times.len(),
        o.disturbance
    );
    crate::plot::lines(&svg, &title, "step", "step time [ms]", &[("T_s", &pts)])?;
    Ok([csv.display().to_string(), svg.display().to_string()])
}
