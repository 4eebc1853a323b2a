//! `biped optimum`: the optimal controller of the servo robot with a fixed
//! strike angle under a disturbance preset, by dynamic programming over a
//! grid of `θ̇` (`lab::optimum`), its grid convergence, the table policy
//! as a model file, and the simulator's check of its figure.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use lab::eval::{Controller, Disturbance};
use lab::optimum::{self, Level, Noise, Solved};
use serde::Serialize;
use walker::{Variant, WalkerConfig};

/// Arguments of `biped optimum`.
#[derive(Debug, Clone, clap::Args)]
pub struct OptimumArgs {
    /// Disturbances: light, heavy or harsh (1.5 × heavy), as `biped eval`'s.
    #[arg(long, value_enum, default_value_t = Disturbance::Heavy)]
    pub disturbance: Disturbance,
    /// The controller's variant: s1 or s4 (the same optimum: the robot's
    /// state at a step start is θ̇ alone); s2 and s3 choose the strike
    /// angle, whose two-state optimum this command does not compute.
    #[arg(long, default_value = "s4", value_parser = parse_variant)]
    pub variant: Variant,
    /// The reset θ̇₀ of every passage (rad/s).
    #[arg(long = "theta-dot0", value_parser = crate::args::theta_dot0, default_value_t = 1.25)]
    pub theta_dot0: f64,
    /// Cap of the capped passage, the DP's and the simulator's.
    #[arg(long, value_parser = crate::args::count, default_value_t = 1_000_000)]
    pub cap: u64,
    /// Disturbance seeds of the simulator's check and of the compared
    /// models (first-seed..first-seed + seeds; 0: none).
    #[arg(long, default_value_t = 20)]
    pub seeds: u64,
    /// The first of those seeds.
    #[arg(long, default_value_t = 0)]
    pub first_seed: u64,
    /// Stop refining when the figure moves by less than this (relative).
    #[arg(long, default_value_t = 0.02)]
    pub tolerance: f64,
    /// The first grid level (50 · 2^level cells of θ̇, V_k every 1/2^level
    /// rad/s, V_p every 0.1/2^level m/s).
    #[arg(long, default_value_t = 0)]
    pub first_level: u32,
    /// The last grid level tried (heavy converges at 5, in about 10 s).
    #[arg(long, default_value_t = 5)]
    pub max_level: u32,
    /// Model files whose deterministic actions are plotted beside the
    /// optimum's and whose passages are measured on the same seeds.
    #[arg(long)]
    pub compare: Vec<PathBuf>,
    /// Output directory (default runs/optimum/<disturbance>).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Steps of each compared model's walk (seed 0) whose actions are drawn.
const PLOTTED_STEPS: u64 = 500;

fn parse_variant(s: &str) -> Result<Variant, String> {
    match Variant::parse(s) {
        Some(v @ (Variant::S1 | Variant::S4)) => Ok(v),
        Some(_) => Err(format!(
            "{s} chooses the strike angle: its step start is (θ, θ̇), a two-state optimum that `biped optimum` does not compute; use s1 or s4"
        )),
        None => Err(format!("unknown variant `{s}`: use s1 or s4")),
    }
}

/// One model's passages on the check's seeds.
#[derive(Debug, Clone, Serialize)]
pub struct Passages {
    /// The model file.
    pub model: String,
    /// Steps before a fall, capped, per seed.
    pub steps: Vec<u64>,
    /// Their mean.
    pub mean: f64,
    /// The 95 % confidence interval's half-width (Student's t).
    pub ci95: Option<f64>,
    /// Seeds that reached the cap.
    pub capped: usize,
    /// The mean over the DP's capped mean.
    pub ratio: f64,
    /// The chain's exact figure of the model on the optimum's grid, for a
    /// controller of θ̇ alone (S1, a table); `None` for one that also sees
    /// `T_s` or chooses the strike angle.
    pub chain: Option<optimum::ChainFigure>,
    /// Its capped mean over the DP's.
    pub chain_ratio: Option<f64>,
    /// Why there is no chain figure, where there is none.
    pub chain_refused: Option<String>,
}

/// What `optimum.json` holds.
#[derive(Debug, Serialize)]
pub struct Report {
    /// The disturbance preset.
    pub disturbance: Disturbance,
    /// `σ_v` (rad/s) and `σ_p`.
    pub noise: Noise,
    /// The variant of the controller.
    pub variant: &'static str,
    /// The robot.
    pub walker: WalkerConfig,
    /// The reset θ̇₀.
    pub theta_dot0: f64,
    /// Every level solved, the last is the figure's.
    pub levels: Vec<Level>,
    /// Whether the figure moved by less than the tolerance.
    pub converged: bool,
    /// The tolerance.
    pub tolerance: f64,
    /// The table policy.
    pub policy: String,
    /// Per cell: centre θ̇, V_p, V_k, mean first passage from there.
    pub cells: Vec<[f64; 4]>,
    /// The first disturbance seed of the check and the comparisons.
    pub first_seed: u64,
    /// The simulator's check: the table policy over the seeds.
    pub check: Option<Passages>,
    /// How the check's passages compare with the DP's capped mean.
    pub agreement: Option<optimum::Agreement>,
    /// The compared models on the same seeds.
    pub compared: Vec<Passages>,
    /// The plot of the policies.
    pub plot: String,
}

fn bar(len: u64, what: &str) -> ProgressBar {
    let b = ProgressBar::new(len);
    b.set_style(
        ProgressStyle::with_template(
            "{spinner} {msg} [{bar:30}] {pos}/{len} {elapsed} (ETA {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    b.set_message(what.to_string());
    b
}

/// Refuses what the command does not compute, with why, and loads the
/// compared models (one that cannot be walked is refused before the solve,
/// not after).
fn check_args(a: &OptimumArgs) -> Result<Vec<(PathBuf, Controller)>> {
    if a.disturbance == Disturbance::None {
        bail!("--disturbance none: without disturbances a walking policy never falls and the first passage is infinite; use light, heavy or harsh");
    }
    if !(a.tolerance > 0.0 && a.tolerance < 1.0) {
        bail!("--tolerance must lie in (0, 1), got {}", a.tolerance);
    }
    if a.first_level > a.max_level || a.max_level > 6 {
        bail!(
            "--first-level {} and --max-level {}: need first ≤ max ≤ 6 (level 6 is 3,200 cells)",
            a.first_level,
            a.max_level
        );
    }
    a.compare
        .iter()
        .map(|m| Ok((m.clone(), Controller::load(m)?.0)))
        .collect()
}

/// The levels, a line each as they end, behind a spinner.
fn solve(a: &OptimumArgs, w: &WalkerConfig, noise: Noise) -> Result<(Vec<Level>, Solved)> {
    let spin = ProgressBar::new_spinner();
    spin.enable_steady_tick(std::time::Duration::from_millis(200));
    spin.set_message(format!("level {}: tabulating and solving", a.first_level));
    let solved = optimum::converge(
        w,
        noise,
        a.theta_dot0,
        a.cap,
        (a.first_level, a.max_level),
        a.tolerance,
        |l| {
            if spin.is_hidden() {
                println!("{}", level_line(l));
            } else {
                spin.println(level_line(l));
            }
            spin.set_message(format!("level {}: tabulating and solving", l.level + 1));
        },
    )?;
    spin.finish_and_clear();
    Ok(solved)
}

/// The passages of `controller` (the model at `path`) on `noisy` over the
/// command's seeds, beside the DP's capped mean `dp`.
fn passages_of(
    a: &OptimumArgs,
    noisy: &WalkerConfig,
    (path, controller): (&Path, &Controller),
    dp: f64,
) -> Result<Passages> {
    let b = bar(
        a.seeds,
        &format!("{} under {:?}", path.display(), a.disturbance),
    );
    let seeds = a.first_seed..a.first_seed.saturating_add(a.seeds);
    let steps = optimum::passages(controller, noisy, a.theta_dot0, a.cap, seeds, &|| b.inc(1))?;
    b.finish_and_clear();
    let xs: Vec<f64> = steps.iter().map(|&s| s as f64).collect();
    let mean = xs.iter().sum::<f64>() / xs.len().max(1) as f64;
    Ok(Passages {
        chain: None,
        chain_ratio: None,
        chain_refused: None,
        model: path.display().to_string(),
        mean,
        ci95: lab::stats::ci95(&xs).map(|c| c.1),
        capped: steps.iter().filter(|&&s| s >= a.cap).count(),
        ratio: if dp > 0.0 { mean / dp } else { 0.0 },
        steps,
    })
}

impl Passages {
    /// Adds the chain's figure of `controller` on `noisy` (its noise
    /// `noise`) at the optimum's grid level, beside the DP's capped mean
    /// `fig`; or why there is none.
    fn with_chain(
        mut self,
        a: &OptimumArgs,
        (noisy, noise): (&WalkerConfig, Noise),
        controller: &Controller,
        fig: &Level,
    ) -> Self {
        let chain =
            optimum::controller_figure(noisy, noise, fig.level, a.theta_dot0, a.cap, |thd| {
                controller.action_of_theta_dot(noisy, thd)
            });
        match chain {
            Ok(f) => {
                let dp = fig.capped_mean;
                self.chain_ratio = Some(if dp > 0.0 { f.capped_mean / dp } else { 0.0 });
                self.chain = Some(f);
            }
            Err(e) => self.chain_refused = Some(format!("{e:#}")),
        }
        self
    }
}

/// Each cell's centre, `V_p`, `V_k` and passage.
fn cells_of(solved: &Solved) -> Vec<[f64; 4]> {
    let g = &solved.chain.table.grid;
    (0..g.cells)
        .map(|i| {
            let (k, p) = g.split(solved.solution.policy[i]);
            [g.center(i), g.vp[p], g.vk[k], solved.solution.value[i]]
        })
        .collect()
}

/// The plot of the optimum's actions beside the compared models', at the
/// step starts of a walk of [`PLOTTED_STEPS`] (seed 0).
fn plot(
    a: &OptimumArgs,
    noisy: &WalkerConfig,
    (cells, compared): (&[[f64; 4]], &[(PathBuf, Controller)]),
    path: &Path,
) -> Result<()> {
    let mut learned = Vec::new();
    for (m, c) in compared {
        let mut pts = Vec::new();
        c.walk_seen(noisy, a.theta_dot0, PLOTTED_STEPS, 0, |s, act| {
            pts.push((s.theta_dot, act.vp, act.vk))
        })?;
        learned.push((short_name(m), pts));
    }
    let title = format!(
        "The optimum under {} beside learned policies",
        format!("{:?}", a.disturbance).to_lowercase()
    );
    lab::plot::policies(path, &title, cells, &learned)
}

/// Solves, writes, checks and prints.
pub fn run(a: OptimumArgs) -> Result<()> {
    let models = check_args(&a)?;
    let name = format!("{:?}", a.disturbance).to_lowercase();
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs/optimum").join(&name));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let w = WalkerConfig::default();
    let (velocity, push) = a.disturbance.noise(w.hip);
    let noise = Noise { velocity, push };
    let (levels, solved) = solve(&a, &w, noise)?;
    let converged = levels
        .last()
        .and_then(|l| l.change)
        .is_some_and(|c| c < a.tolerance);
    let note = format!(
        "biped optimum --disturbance {name} --variant {} (level {})",
        a.variant.as_str(),
        solved.level.level
    );
    let policy_path = out.join("policy.safetensors");
    std::fs::write(&policy_path, solved.table_policy(&w, &note).encode()?)
        .with_context(|| format!("cannot write {}", policy_path.display()))?;
    let mut noisy = w.clone();
    (noisy.velocity_noise, noisy.push_noise) = (velocity, push);
    let fig = &solved.level;
    let check = if a.seeds > 0 {
        // through the file, as `biped eval` walks it
        let (table, _) = Controller::load(&policy_path)?;
        Some(passages_of(
            &a,
            &noisy,
            (&policy_path, &table),
            fig.capped_mean,
        )?)
    } else {
        None
    };
    let agreement = check.as_ref().map(|c| {
        let xs: Vec<f64> = c.steps.iter().map(|&s| s as f64).collect();
        optimum::agreement(fig.capped_mean, fig.capped_sd, &xs)
    });
    let compared = models
        .iter()
        .map(|(m, c)| {
            Ok(
                passages_of(&a, &noisy, (m, c), fig.capped_mean)?.with_chain(
                    &a,
                    (&noisy, noise),
                    c,
                    fig,
                ),
            )
        })
        .collect::<Result<Vec<_>>>()?;
    let cells = cells_of(&solved);
    let plot_path = out.join("policy.svg");
    plot(&a, &noisy, (&cells, &models), &plot_path)?;
    let report = Report {
        disturbance: a.disturbance,
        noise,
        variant: a.variant.as_str(),
        walker: w,
        theta_dot0: a.theta_dot0,
        levels,
        converged,
        tolerance: a.tolerance,
        policy: policy_path.display().to_string(),
        cells,
        first_seed: a.first_seed,
        check,
        agreement,
        compared,
        plot: plot_path.display().to_string(),
    };
    let json = out.join("optimum.json");
    std::fs::write(&json, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("cannot write {}", json.display()))?;
    print_summary(&report, &json);
    Ok(())
}

/// A model's label in the plot: its run directory's name for a run's
/// `model.safetensors`, else the file's own stem (`ppo-seed1`).
fn short_name(m: &Path) -> String {
    let stem = m.file_stem().map(|n| n.to_string_lossy().into_owned());
    if stem.as_deref().is_some_and(|s| s != "model") {
        return stem.unwrap_or_default();
    }
    m.parent()
        .and_then(|p| p.file_name())
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| m.display().to_string())
}

fn passage(x: f64) -> String {
    if x.is_infinite() {
        format!("> {:.0e}", optimum::UNBOUNDED)
    } else {
        format!("{x:.1}")
    }
}

fn level_line(l: &Level) -> String {
    format!(
        "level {}: {} cells, {} V_k × {} V_p; mean first passage {} (capped at {}: {:.1} ± {:.1}); {} policy evaluations{}; {:.1} s{}",
        l.level,
        l.cells,
        l.vk_nodes,
        l.vp_nodes,
        passage(l.mean_first_passage),
        l.cap,
        l.capped_mean,
        l.capped_sd,
        l.iterations,
        if l.stable { "" } else { " (not stable)" },
        l.seconds,
        l.change
            .map(|c| format!("; moved {:.2} %", 100.0 * c))
            .unwrap_or_default()
    )
}

fn print_summary(r: &Report, json: &Path) {
    let Some(last) = r.levels.last() else { return };
    println!(
        "optimum under {:?} (σ_v {} rad/s, σ_p {}): mean first passage {} from θ̇₀ = {}, capped at {}: {:.1}; grid {}",
        r.disturbance,
        r.noise.velocity,
        r.noise.push,
        passage(last.mean_first_passage),
        r.theta_dot0,
        last.cap,
        last.capped_mean,
        if r.converged {
            format!("converged (moved < {} %)", 100.0 * r.tolerance)
        } else {
            "NOT converged within the levels tried".to_string()
        }
    );
    if let (Some(c), Some(ag)) = (&r.check, r.agreement) {
        println!(
            "simulator: the table policy over {} seeds walks {:.1} (95 % CI ± {}; {} capped): {} the DP's {:.1}; {:+.2} of the DP's standard errors of a {}-seed mean",
            c.steps.len(),
            c.mean,
            c.ci95.map(|h| format!("{h:.1}")).unwrap_or_else(|| "–".into()),
            c.capped,
            if ag.within_ci {
                "its interval holds"
            } else {
                "its interval DOES NOT hold"
            },
            last.capped_mean,
            ag.z,
            c.steps.len()
        );
    }
    for c in &r.compared {
        let chain = match (&c.chain, c.chain_ratio, &c.chain_refused) {
            (Some(f), Some(ratio), _) => format!(
                "; the chain (level {}): {} uncapped, {:.1} capped, {:.1} % of the optimum",
                f.level,
                passage(f.mean_first_passage),
                f.capped_mean,
                100.0 * ratio
            ),
            (_, _, Some(why)) => format!("; no chain figure: {why}"),
            _ => String::new(),
        };
        if c.steps.is_empty() {
            println!("{}: no seeds walked (--seeds 0){chain}", c.model);
            continue;
        }
        println!(
            "{}: {:.1} ({} of {} capped): {:.1} % of the optimum{chain}",
            c.model,
            c.mean,
            c.capped,
            c.steps.len(),
            100.0 * c.ratio
        );
    }
    println!(
        "policy: {}; plot: {}; figures: {}",
        r.policy,
        r.plot,
        json.display()
    );
}
