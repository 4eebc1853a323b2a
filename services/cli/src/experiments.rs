//! `biped experiments table3|table4`: the paper's experiment suites, K seeds
//! each, with the late-training statistics beside the paper's figures.
//!
//! Every run is an in-process training (the same rollout and learner code as
//! the distributed services, with a round-robin learner, so a seed gives the
//! same run twice) into `<out>/<table>/<experiment>-seed<k>/`, reported with
//! `biped report`'s statistics, and its model evaluated with no disturbance
//! and with `light`.

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;

use crate::eval::{self, Disturbance, EvalOpts};
use crate::report::{self, RunReport};

/// Which of the paper's tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Table {
    /// Table 3: S1–S4 (state and action sets), target 150.
    Table3,
    /// Table 4: A (eq. 5) against B (fixed period 10), target 250.
    Table4,
}

/// The paper's late-training figures: (mean reward, var reward, mean steps,
/// var steps).
pub type PaperRow = (f64, f64, f64, f64);

impl Table {
    /// The experiments of the table, with the paper's figures.
    pub fn experiments(self) -> &'static [(&'static str, PaperRow)] {
        match self {
            Table::Table3 => &[
                ("s1", (120.86, 94.18, 123.37, 1904.26)),
                ("s2", (122.16, 158.85, 126.61, 1851.47)),
                ("s3", (122.95, 236.29, 125.01, 1858.27)),
                ("s4", (135.92, 98.10, 136.15, 1174.95)),
            ],
            Table::Table4 => &[
                ("a", (207.42, 6354.71, 208.73, 6354.71)),
                ("b", (204.53, 7285.03, 202.19, 7285.03)),
            ],
        }
    }

    fn name(self) -> &'static str {
        match self {
            Table::Table3 => "table3",
            Table::Table4 => "table4",
        }
    }
}

/// Options of `biped experiments`.
#[derive(Debug, Clone)]
pub struct ExperimentOpts {
    /// The table.
    pub table: Table,
    /// Seeds per experiment (1..=seeds).
    pub seeds: u64,
    /// Directory of the experiment configs (`<name>.toml`).
    pub configs: PathBuf,
    /// Parent of the runs; the table goes to `<out>/<table>/`.
    pub out: PathBuf,
}

/// One seed of one experiment.
#[derive(Debug, Clone, Serialize)]
pub struct SeedResult {
    /// The seed.
    pub seed: u64,
    /// `biped report`'s statistics of the run.
    pub report: RunReport,
    /// Episodes counted when a judged policy first walked `judge_steps`.
    pub solved_at: Option<u64>,
    /// Steps the model walked with no disturbance (cap `judge_steps`).
    pub walked_none: u64,
    /// Steps the model walked under `light` (disturbance seed 0).
    pub walked_light: u64,
    /// The model file.
    pub model: String,
}

/// One experiment over all seeds.
#[derive(Debug, Clone, Serialize)]
pub struct ExperimentResult {
    /// Experiment name (`s1`, …, `a`, `b`).
    pub name: String,
    /// Target reward.
    pub target_reward: f64,
    /// Steps asked of the evaluations.
    pub eval_steps: u64,
    /// The paper's (mean reward, var reward, mean steps, var steps).
    pub paper: PaperRow,
    /// Every seed.
    pub seeds: Vec<SeedResult>,
    /// The seed whose model walked furthest (light, then none, then the
    /// late mean reward): the experiment's trained model.
    pub best_seed: u64,
}

/// Mean and sample standard deviation.
fn mean_sd(xs: &[f64]) -> Option<(f64, f64)> {
    if xs.is_empty() {
        return None;
    }
    let (m, var) = report::mean_var(xs);
    Some((m, var.sqrt()))
}

impl ExperimentResult {
    fn stat(&self, f: impl Fn(&RunReport) -> Option<f64>) -> Option<(f64, f64)> {
        let xs: Vec<f64> = self.seeds.iter().filter_map(|s| f(&s.report)).collect();
        mean_sd(&xs)
    }

    /// How many seeds reached late training (a reward ≥ 70 % of the target).
    pub fn reached_late(&self) -> usize {
        self.seeds
            .iter()
            .filter(|s| s.report.late_from.is_some())
            .count()
    }
}

fn pm(x: Option<(f64, f64)>) -> String {
    match x {
        Some((m, sd)) => format!("{m:.1} ± {sd:.1}"),
        None => "–".into(),
    }
}

/// The markdown table: ours (mean ± sd over the seeds that reached late
/// training) beside the paper's, then how the models walk.
pub fn markdown(rs: &[ExperimentResult]) -> String {
    let mut s = String::from(
        "| exp | T_v | seeds in late training | mean reward (paper) | var reward (paper) | mean steps (paper) | var steps (paper) | late from | first at T_v |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rs {
        let (pr, pv, ps, psv) = r.paper;
        s.push_str(&format!(
            "| {} | {} | {}/{} | {} ({pr:.2}) | {} ({pv:.2}) | {} ({ps:.2}) | {} ({psv:.2}) | {} | {} |\n",
            r.name.to_uppercase(),
            r.target_reward,
            r.reached_late(),
            r.seeds.len(),
            pm(r.stat(|x| x.late_reward_mean)),
            pm(r.stat(|x| x.late_reward_var)),
            pm(r.stat(|x| x.late_steps_mean)),
            pm(r.stat(|x| x.late_steps_var)),
            pm(r.stat(|x| x.late_from.map(|e| e as f64))),
            pm(r.stat(|x| x.first_at_target.map(|e| e as f64))),
        ));
    }
    s.push_str(
        "\n| exp | judged policy walked 5,500 (episode) | models walking ≥ eval steps, none | …, light | best seed | its steps none / light |\n|---|---|---|---|---|---|\n",
    );
    for r in rs {
        let solved: Vec<f64> = r
            .seeds
            .iter()
            .filter_map(|s| s.solved_at.map(|e| e as f64))
            .collect();
        let n = r.seeds.len();
        let ok =
            |f: fn(&SeedResult) -> u64| r.seeds.iter().filter(|s| f(s) >= r.eval_steps).count();
        let best = r.seeds.iter().find(|s| s.seed == r.best_seed);
        s.push_str(&format!(
            "| {} | {}/{n} ({}) | {}/{n} | {}/{n} | {} | {} |\n",
            r.name.to_uppercase(),
            solved.len(),
            pm(mean_sd(&solved)),
            ok(|s| s.walked_none),
            ok(|s| s.walked_light),
            r.best_seed,
            best.map(|b| format!("{} / {}", b.walked_none, b.walked_light))
                .unwrap_or_default(),
        ));
    }
    s
}

/// Runs the table's suite; writes `<out>/<table>/{table.md, results.json,
/// curves.svg}` and returns the results.
pub fn run(o: &ExperimentOpts) -> Result<Vec<ExperimentResult>> {
    if o.seeds == 0 {
        anyhow::bail!("--seeds must be at least 1");
    }
    let root = o.out.join(o.table.name());
    fs::create_dir_all(&root).with_context(|| format!("cannot create {}", root.display()))?;
    let mut cfgs = Vec::new();
    for (name, paper) in o.table.experiments() {
        let path = o.configs.join(format!("{name}.toml"));
        let cfg = param_server::cli::load_config(&path)?;
        cfgs.push((*name, *paper, cfg));
    }
    let total: u64 = cfgs.iter().map(|c| c.2.train.episodes).sum::<u64>() * o.seeds;
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30.cyan/blue} {pos}/{len} episodes  {elapsed} ETA {eta}  {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut results = Vec::new();
    let mut done = 0u64;
    for (name, paper, base) in cfgs {
        let mut seeds = Vec::new();
        for seed in 1..=o.seeds {
            let mut cfg = base.clone();
            cfg.run.seed = seed;
            cfg.run.name = format!("{name}-seed{seed}");
            cfg.run.dir = root.display().to_string();
            let dir = root.join(&cfg.run.name);
            bar.set_message(format!("{name} seed {seed}"));
            let out = crate::train::learn(&cfg, &dir, |r| bar.set_position(done + r.episode))?;
            done += cfg.train.episodes;
            bar.set_position(done);
            let report = report::one(&dir)?;
            let model = dir.join("model.safetensors");
            let walked = |d: Disturbance| -> Result<u64> {
                let opts = EvalOpts {
                    steps: cfg.train.judge_steps,
                    theta_dot0: cfg.train.judge_theta_dot0,
                    disturbance: d,
                    seed: 0,
                    out: None,
                };
                Ok(eval::run(&model, &opts)?.steps_walked)
            };
            seeds.push(SeedResult {
                seed,
                report,
                solved_at: out.solved_at,
                walked_none: walked(Disturbance::None)?,
                walked_light: walked(Disturbance::Light)?,
                model: model.display().to_string(),
            });
        }
        let best_seed = seeds
            .iter()
            .max_by(|a, b| {
                let key = |s: &SeedResult| (s.walked_light, s.walked_none);
                key(a).cmp(&key(b)).then(
                    a.report
                        .late_reward_mean
                        .unwrap_or(0.0)
                        .total_cmp(&b.report.late_reward_mean.unwrap_or(0.0)),
                )
            })
            .map(|s| s.seed)
            .unwrap_or(1);
        results.push(ExperimentResult {
            name: name.to_string(),
            target_reward: base.agent.target_reward,
            eval_steps: base.train.judge_steps,
            paper,
            seeds,
            best_seed,
        });
    }
    bar.finish_and_clear();
    let md = markdown(&results);
    fs::write(root.join("table.md"), &md)?;
    fs::write(
        root.join("results.json"),
        serde_json::to_string_pretty(&results)?,
    )?;
    curves(&root, o.table, &results)?;
    Ok(results)
}

/// Mean reward per episode over the seeds, smoothed over 10 episodes, one
/// line per experiment (the paper's Figs. 7–11 side by side).
fn curves(root: &Path, table: Table, rs: &[ExperimentResult]) -> Result<()> {
    let mut series: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for r in rs {
        let mut per_seed: Vec<Vec<f64>> = Vec::new();
        for s in &r.seeds {
            let text = fs::read_to_string(Path::new(&s.report.run).join("metrics.jsonl"))?;
            let rewards: Vec<f64> = text
                .lines()
                .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
                .filter_map(|v| v["reward"].as_f64())
                .collect();
            per_seed.push(rewards);
        }
        let n = per_seed.iter().map(Vec::len).min().unwrap_or(0);
        let mean: Vec<f64> = (0..n)
            .map(|i| per_seed.iter().map(|s| s[i]).sum::<f64>() / per_seed.len() as f64)
            .collect();
        let smooth: Vec<(f64, f64)> = (0..n)
            .map(|i| {
                let lo = i.saturating_sub(9);
                let w = &mean[lo..=i];
                ((i + 1) as f64, w.iter().sum::<f64>() / w.len() as f64)
            })
            .collect();
        series.push((r.name.to_uppercase(), smooth));
    }
    let refs: Vec<crate::plot::Series> = series
        .iter()
        .map(|(n, s)| (n.as_str(), s.as_slice()))
        .collect();
    crate::plot::lines(
        &root.join("curves.svg"),
        &format!(
            "{}: reward per episode, mean over {} seeds, 10-episode moving average",
            table.name(),
            rs.first().map(|r| r.seeds.len()).unwrap_or(0)
        ),
        "episode",
        "reward",
        &refs,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_sample_sd() {
        assert_eq!(mean_sd(&[]), None);
        assert_eq!(mean_sd(&[4.0]), Some((4.0, 0.0)));
        let (m, sd) = mean_sd(&[1.0, 2.0, 6.0]).unwrap();
        assert!((m - 3.0).abs() < 1e-12);
        assert!((sd - 7f64.sqrt()).abs() < 1e-12);
    }
}
