//! `biped experiments table3|table4`: the paper's experiment suites, K seeds
//! each, with the late-training statistics beside the paper's figures.
//!
//! Every run is an in-process training (the same rollout and learner code as
//! the distributed services, with a round-robin learner, so a seed gives the
//! same run twice) into `<out>/<table>/<experiment>-seed<k>/`, reported with
//! `biped report`'s statistics, and its model evaluated with no disturbance,
//! `light` and `heavy`. Seeds run two at a time (one per core). The best
//! model of each experiment gets its mean first-passage time (steps walked
//! before a fall, capped) over [`PASSAGE_SEEDS`] disturbance seeds for each
//! preset; the table adds 95 % confidence intervals over seeds, Welch tests
//! of the paper's comparisons, and the paper's running reward.

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;

use crate::eval::{self, Disturbance, EvalOpts};
use crate::report::{self, RunReport};
use crate::stats::{self, Welch};

/// Disturbance seeds of a first-passage time, by default.
pub const PASSAGE_SEEDS: u64 = 20;
/// Cap of a first-passage time (steps), by default.
pub const PASSAGE_CAP: u64 = 100_000;
/// Disturbance seeds on which the best model is chosen: `heavy` with seeds
/// `SELECT_FROM..SELECT_FROM + SELECT_SEEDS`, apart from the first-passage
/// seeds `0..passage_seeds`, so that the choice does not flatter the figure.
pub const SELECT_SEEDS: u64 = 10;
/// First selection seed.
pub const SELECT_FROM: u64 = 1000;
/// Cap of a selection run (steps): high enough that good models differ.
pub const SELECT_CAP: u64 = 20_000;

/// Which of the paper's tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Table {
    /// Table 3: S1–S4 (state and action sets), target 150.
    Table3,
    /// Table 4: A (eq. 5) against B (fixed period 10), target 250.
    Table4,
    /// Beyond the paper: A trained under the `heavy` disturbances
    /// (`configs/a-heavy.toml`), beside the paper's A.
    Robust,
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
            Table::Robust => &[("a-heavy", (207.42, 6354.71, 208.73, 6354.71))],
        }
    }

    fn name(self) -> &'static str {
        match self {
            Table::Table3 => "table3",
            Table::Table4 => "table4",
            Table::Robust => "robust",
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
    /// Disturbance seeds of the best models' first-passage times.
    pub passage_seeds: u64,
    /// Their cap (steps).
    pub passage_cap: u64,
    /// Run each seed on real processes instead of in process: a
    /// param-server and `train.workers` workers of this executable (`biped`),
    /// over zenoh on loopback. The table then goes to
    /// `<out>/<table>-distributed/`, beside an `agreement.md` that tests
    /// each row against the in-process table of `<out>/<table>/`, when it
    /// is there.
    pub distributed: Option<PathBuf>,
}

impl ExperimentOpts {
    /// Where the table and its runs go.
    pub fn root(&self) -> PathBuf {
        match self.distributed {
            Some(_) => self.out.join(format!("{}-distributed", self.table.name())),
            None => self.out.join(self.table.name()),
        }
    }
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
    /// Steps the model walked under `heavy` (disturbance seed 0).
    pub walked_heavy: u64,
    /// Steps walked over [`SELECT_SEEDS`] `heavy` runs (seeds from
    /// [`SELECT_FROM`], each capped at [`SELECT_CAP`]): what picks the
    /// experiment's best model.
    pub heavy_score: u64,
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
    /// The seed whose model walked furthest under `heavy` on the selection
    /// seeds (then seed 0's heavy, light, none, then the late mean reward):
    /// the experiment's trained model.
    pub best_seed: u64,
    /// The best model's first-passage times.
    pub passage: Vec<Passage>,
    /// Their cap.
    pub passage_cap: u64,
}

/// Steps a model walks before a fall under one disturbance preset, over
/// disturbance seeds (by default [`PASSAGE_SEEDS`]), capped (by default at
/// [`PASSAGE_CAP`]): Byl & Tedrake's metastability measure.
#[derive(Debug, Clone, Serialize)]
pub struct Passage {
    /// The preset.
    pub disturbance: Disturbance,
    /// Mean steps before a fall (a capped run counts as the cap).
    pub mean: f64,
    /// Runs that reached the cap.
    pub capped: u64,
    /// Runs that walked at least 5,500 steps.
    pub walked_5500: u64,
    /// Steps of each seed (0, 1, …).
    pub steps: Vec<u64>,
}

/// A comparison of the paper's (`a` above `b`), by Welch's test on the
/// seeds' late mean rewards.
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    /// The experiment the paper ranks higher.
    pub a: String,
    /// The one it ranks lower.
    pub b: String,
    /// Whether our means are in the paper's order (raw late mean reward).
    pub holds: bool,
    /// Welch's test on the raw late mean rewards.
    pub raw: Option<Welch>,
    /// Welch's test on the late running rewards.
    pub running: Option<Welch>,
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

    fn values(&self, f: impl Fn(&RunReport) -> Option<f64>) -> Vec<f64> {
        self.seeds.iter().filter_map(|s| f(&s.report)).collect()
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

fn ci(xs: &[f64]) -> String {
    match stats::ci95(xs) {
        Some((m, h)) => format!("{m:.1} [{:.1}, {:.1}]", m - h, m + h),
        None => xs.first().map(|m| format!("{m:.1}")).unwrap_or("–".into()),
    }
}

/// The paper's orderings among the table's experiments.
fn orderings(table: Table) -> &'static [(&'static str, &'static str)] {
    match table {
        Table::Table3 => &[("s4", "s1"), ("s3", "s2"), ("s1", "s2"), ("s4", "s3")],
        Table::Table4 => &[("a", "b")],
        Table::Robust => &[],
    }
}

/// Welch tests of the paper's orderings.
pub fn comparisons(table: Table, rs: &[ExperimentResult]) -> Vec<Comparison> {
    let find = |n: &str| rs.iter().find(|r| r.name == n);
    orderings(table)
        .iter()
        .filter_map(|&(a, b)| {
            let (ra, rb) = (find(a)?, find(b)?);
            let raw = |r: &ExperimentResult| r.values(|x| x.late_reward_mean);
            let run = |r: &ExperimentResult| r.values(|x| x.late_running_mean);
            let mean = |xs: &[f64]| xs.iter().sum::<f64>() / xs.len().max(1) as f64;
            Some(Comparison {
                a: a.into(),
                b: b.into(),
                holds: mean(&raw(ra)) > mean(&raw(rb)),
                raw: stats::welch(&raw(ra), &raw(rb)),
                running: stats::welch(&run(ra), &run(rb)),
            })
        })
        .collect()
}

/// The markdown tables: ours (mean and 95 % confidence interval over the
/// seeds that reached late training) beside the paper's, the paper's
/// comparisons, then how the models walk.
pub fn markdown(table: Table, rs: &[ExperimentResult]) -> String {
    let mut s = late_table(rs);
    s.push_str(&comparisons_table(&comparisons(table, rs)));
    s.push_str(&walking_table(rs));
    s.push_str(&passage_table(rs));
    s
}

/// Ours beside the paper's, late in training.
fn late_table(rs: &[ExperimentResult]) -> String {
    let mut s = String::from(
        "| exp | T_v | seeds in late training | late mean reward [95 % CI] (paper) | late running reward [95 % CI] | var reward (paper) | var running reward | mean steps (paper) | var steps (paper) | late from | first at T_v |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rs {
        let (pr, pv, ps, psv) = r.paper;
        s.push_str(&format!(
            "| {} | {} | {}/{} | {} ({pr:.2}) | {} | {} ({pv:.2}) | {} | {} ({ps:.2}) | {} ({psv:.2}) | {} | {} |\n",
            r.name.to_uppercase(),
            r.target_reward,
            r.reached_late(),
            r.seeds.len(),
            ci(&r.values(|x| x.late_reward_mean)),
            ci(&r.values(|x| x.late_running_mean)),
            pm(r.stat(|x| x.late_reward_var)),
            pm(r.stat(|x| x.late_running_var)),
            pm(r.stat(|x| x.late_steps_mean)),
            pm(r.stat(|x| x.late_steps_var)),
            pm(r.stat(|x| x.late_from.map(|e| e as f64))),
            pm(r.stat(|x| x.first_at_target.map(|e| e as f64))),
        ));
    }
    s
}

/// The paper's orderings and whether ours hold them (empty without any).
fn comparisons_table(cmp: &[Comparison]) -> String {
    let mut s = String::new();
    if !cmp.is_empty() {
        s.push_str("\n| paper's ordering | ours holds | Welch t, df, p (raw late reward) | Welch t, df, p (running reward) |\n|---|---|---|---|\n");
        let w = |x: &Option<Welch>| {
            x.map(|w| format!("t = {:.2}, df = {:.1}, p = {:.3}", w.t, w.df, w.p))
                .unwrap_or_else(|| "–".into())
        };
        for c in cmp {
            s.push_str(&format!(
                "| {} > {} | {} | {} | {} |\n",
                c.a.to_uppercase(),
                c.b.to_uppercase(),
                if c.holds { "yes" } else { "no" },
                w(&c.raw),
                w(&c.running)
            ));
        }
    }
    s
}

/// How the models walk: judged, evaluated under the presets, the best seed.
fn walking_table(rs: &[ExperimentResult]) -> String {
    let mut s = String::new();
    s.push_str(
        "\n| exp | judged policy walked 5,500 (episode) | models walking ≥ eval steps: none | light | heavy | best seed | its steps none / light / heavy | its mean steps on the heavy selection seeds |\n|---|---|---|---|---|---|---|---|\n",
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
            "| {} | {}/{n} ({}) | {}/{n} | {}/{n} | {}/{n} | {} | {} | {} |\n",
            r.name.to_uppercase(),
            solved.len(),
            pm(mean_sd(&solved)),
            ok(|s| s.walked_none),
            ok(|s| s.walked_light),
            ok(|s| s.walked_heavy),
            r.best_seed,
            best.map(|b| format!(
                "{} / {} / {}",
                b.walked_none, b.walked_light, b.walked_heavy
            ))
            .unwrap_or_default(),
            best.map(|b| format!("{:.0}", b.heavy_score as f64 / SELECT_SEEDS as f64))
                .unwrap_or_default(),
        ));
    }
    s
}

/// The best models' first-passage times under each disturbance.
fn passage_table(rs: &[ExperimentResult]) -> String {
    let mut s = String::new();
    s.push_str(
        "\n| exp (best model) | mean first passage, none | light | heavy | harsh (1.5 × heavy) | seeds walking 5,500: none / light / heavy / harsh |\n|---|---|---|---|---|---|\n",
    );
    for r in rs {
        let cell = |d: Disturbance| {
            r.passage
                .iter()
                .find(|p| p.disturbance == d)
                .map(|p| {
                    format!(
                        "{:.0} ({}/{} capped at {})",
                        p.mean,
                        p.capped,
                        p.steps.len(),
                        r.passage_cap
                    )
                })
                .unwrap_or_else(|| "–".into())
        };
        let five = |d: Disturbance| {
            r.passage
                .iter()
                .find(|p| p.disturbance == d)
                .map(|p| format!("{}/{}", p.walked_5500, p.steps.len()))
                .unwrap_or_else(|| "–".into())
        };
        s.push_str(&format!(
            "| {} (seed {}) | {} | {} | {} | {} | {} / {} / {} / {} |\n",
            r.name.to_uppercase(),
            r.best_seed,
            cell(Disturbance::None),
            cell(Disturbance::Light),
            cell(Disturbance::Heavy),
            cell(Disturbance::Harsh),
            five(Disturbance::None),
            five(Disturbance::Light),
            five(Disturbance::Heavy),
            five(Disturbance::Harsh),
        ));
    }
    s
}

/// Steps the model at `model` walks before a fall under `d`, for each of
/// `seeds` disturbance seeds, capped at `cap`.
pub fn passage(
    model: &Path,
    d: Disturbance,
    seeds: u64,
    cap: u64,
    theta_dot0: f64,
) -> Result<Passage> {
    let mut steps = Vec::new();
    for seed in 0..seeds {
        let opts = EvalOpts {
            steps: cap,
            theta_dot0,
            disturbance: d,
            seed,
            out: None,
        };
        steps.push(eval::run(model, &opts)?.steps_walked);
    }
    Ok(Passage {
        disturbance: d,
        mean: steps.iter().sum::<u64>() as f64 / steps.len().max(1) as f64,
        capped: steps.iter().filter(|&&n| n >= cap).count() as u64,
        walked_5500: steps.iter().filter(|&&n| n >= 5500).count() as u64,
        steps,
    })
}

/// Runs the table's suite; writes `<out>/<table>/{table.md, results.json,
/// curves.svg}` and returns the results.
pub fn run(o: &ExperimentOpts) -> Result<Vec<ExperimentResult>> {
    if o.seeds == 0 {
        anyhow::bail!("--seeds must be at least 1");
    }
    let root = o.root();
    fs::create_dir_all(&root).with_context(|| format!("cannot create {}", root.display()))?;
    let mut cfgs = Vec::new();
    for (name, paper) in o.table.experiments() {
        let path = o.configs.join(format!("{name}.toml"));
        let cfg = runs::load_config(&path)?;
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
    let done = std::sync::atomic::AtomicU64::new(0);
    for (name, paper, base) in cfgs {
        let seeds = all_seeds(o, &root, name, &base, &bar, &done)?;
        let best_seed = best_seed(&seeds);
        bar.set_message(format!("{name}: first-passage times of seed {best_seed}"));
        let model = root
            .join(format!("{name}-seed{best_seed}"))
            .join("model.safetensors");
        let mut passages = Vec::new();
        for d in [
            Disturbance::None,
            Disturbance::Light,
            Disturbance::Heavy,
            Disturbance::Harsh,
        ] {
            passages.push(passage(
                &model,
                d,
                o.passage_seeds,
                o.passage_cap,
                base.train.judge_theta_dot0,
            )?);
        }
        results.push(ExperimentResult {
            name: name.to_string(),
            target_reward: base.agent.target_reward,
            eval_steps: base.train.judge_steps,
            paper,
            seeds,
            best_seed,
            passage: passages,
            passage_cap: o.passage_cap,
        });
    }
    bar.finish_and_clear();
    write_results(o, &root, &results)?;
    Ok(results)
}

/// Every seed of experiment `name`, in order: in process, two at a time
/// (one per core); distributed, one (its server and workers are
/// processes of their own).
fn all_seeds(
    o: &ExperimentOpts,
    root: &Path,
    name: &str,
    base: &run_config::RunConfig,
    bar: &indicatif::ProgressBar,
    done: &std::sync::atomic::AtomicU64,
) -> Result<Vec<SeedResult>> {
    let threads = match o.distributed {
        Some(_) => 1,
        None => std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .clamp(1, 2),
    };
    let next = std::sync::atomic::AtomicU64::new(1);
    let seeds = std::sync::Mutex::new(Vec::new());
    let panicked = || anyhow::anyhow!("a seed thread panicked");
    std::thread::scope(|scope| -> Result<()> {
        let mut handles = Vec::new();
        for _ in 0..threads {
            handles.push(scope.spawn(|| -> Result<()> {
                loop {
                    let seed = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    if seed > o.seeds {
                        return Ok(());
                    }
                    let r = one_seed(root, name, base, seed, bar, done, o.distributed.as_deref())?;
                    seeds.lock().map_err(|_| panicked())?.push(r);
                }
            }));
        }
        for h in handles {
            h.join().map_err(|_| panicked())??;
        }
        Ok(())
    })?;
    let mut seeds = seeds.into_inner().map_err(|_| panicked())?;
    seeds.sort_by_key(|s| s.seed);
    Ok(seeds)
}

/// The seed whose model walks best: the heavy selection score, then the
/// presets' steps, then the late mean reward.
fn best_seed(seeds: &[SeedResult]) -> u64 {
    seeds
        .iter()
        .max_by(|a, b| {
            let key =
                |s: &SeedResult| (s.heavy_score, s.walked_heavy, s.walked_light, s.walked_none);
            key(a).cmp(&key(b)).then(
                a.report
                    .late_reward_mean
                    .unwrap_or(0.0)
                    .total_cmp(&b.report.late_reward_mean.unwrap_or(0.0)),
            )
        })
        .map(|s| s.seed)
        .unwrap_or(1)
}

/// `table.md`, `results.json`, `comparisons.json` and the curves into
/// `root`; distributed, also `agreement.md` against the in-process results
/// when they are there.
fn write_results(o: &ExperimentOpts, root: &Path, results: &[ExperimentResult]) -> Result<()> {
    let md = markdown(o.table, results);
    fs::write(root.join("table.md"), &md)?;
    fs::write(
        root.join("results.json"),
        serde_json::to_string_pretty(&results)?,
    )?;
    fs::write(
        root.join("comparisons.json"),
        serde_json::to_string_pretty(&comparisons(o.table, results))?,
    )?;
    curves(root, o.table, results)?;
    if o.distributed.is_some() {
        let local = o.out.join(o.table.name()).join("results.json");
        if let Ok(text) = fs::read_to_string(&local) {
            let theirs: Vec<ExperimentResult> = serde_json::from_str::<serde_json::Value>(&text)
                .map(|v| of_json(&v))
                .with_context(|| format!("cannot read {}", local.display()))?;
            fs::write(root.join("agreement.md"), agreement(&theirs, results))?;
        }
    }
    Ok(())
}

/// A per-seed statistic of [`agreement`]'s rows.
type Statistic = fn(&SeedResult) -> Option<f64>;

/// The per-seed statistics [`agreement`] reads, from a `results.json`.
fn of_json(v: &serde_json::Value) -> Vec<ExperimentResult> {
    let f = |x: &serde_json::Value, k: &str| x.get(k).and_then(serde_json::Value::as_f64);
    v.as_array()
        .into_iter()
        .flatten()
        .map(|e| ExperimentResult {
            name: e["name"].as_str().unwrap_or_default().to_string(),
            target_reward: f(e, "target_reward").unwrap_or(0.0),
            eval_steps: 0,
            paper: (0.0, 0.0, 0.0, 0.0),
            seeds: e["seeds"]
                .as_array()
                .into_iter()
                .flatten()
                .map(|s| SeedResult {
                    seed: s["seed"].as_u64().unwrap_or(0),
                    report: RunReport {
                        late_reward_mean: f(&s["report"], "late_reward_mean"),
                        late_running_mean: f(&s["report"], "late_running_mean"),
                        ..RunReport::default()
                    },
                    solved_at: s["solved_at"].as_u64(),
                    walked_none: 0,
                    walked_light: 0,
                    walked_heavy: 0,
                    heavy_score: 0,
                    model: String::new(),
                })
                .collect(),
            best_seed: 0,
            passage: Vec::new(),
            passage_cap: 0,
        })
        .collect()
}

/// Each experiment in process (`local`) against on real processes
/// (`served`): per row, the late mean reward, the late mean of the running
/// reward and the episode at which a judged policy first walked, with
/// Welch's test of equal means. A small p says the two ways differ.
pub fn agreement(local: &[ExperimentResult], served: &[ExperimentResult]) -> String {
    let mut md = String::from(
        "| experiment | statistic | in process | real processes | Welch t | df | p |\n|---|---|---|---|---|---|---|\n",
    );
    for s in served {
        let Some(l) = local.iter().find(|l| l.name == s.name) else {
            continue;
        };
        let rows: [(&str, Statistic); 3] = [
            ("late mean reward", |x| x.report.late_reward_mean),
            ("late running reward", |x| x.report.late_running_mean),
            ("episode solved", |x| x.solved_at.map(|e| e as f64)),
        ];
        for (what, f) in rows {
            let a: Vec<f64> = l.seeds.iter().filter_map(f).collect();
            let b: Vec<f64> = s.seeds.iter().filter_map(f).collect();
            let cell = |xs: &[f64]| match mean_sd(xs) {
                Some((m, sd)) => format!("{m:.1} ± {sd:.1} (n {})", xs.len()),
                None => "–".into(),
            };
            let w = match stats::welch(&a, &b) {
                Some(w) => format!("{:.2} | {:.1} | {:.3}", w.t, w.df, w.p),
                None => "– | – | –".into(),
            };
            md.push_str(&format!(
                "| {} | {what} | {} | {} | {w} |\n",
                s.name.to_uppercase(),
                cell(&a),
                cell(&b)
            ));
        }
    }
    md
}

/// Trains, reports and evaluates one seed of one experiment.
fn one_seed(
    root: &Path,
    name: &str,
    base: &run_config::RunConfig,
    seed: u64,
    bar: &indicatif::ProgressBar,
    done: &std::sync::atomic::AtomicU64,
    distributed: Option<&Path>,
) -> Result<SeedResult> {
    use std::sync::atomic::Ordering;
    let mut cfg = base.clone();
    cfg.run.seed = seed;
    cfg.run.name = format!("{name}-seed{seed}");
    cfg.run.dir = root.display().to_string();
    let run = runs::RunDir::of(&cfg);
    let dir = run.path().to_path_buf();
    bar.set_message(format!("{name} seed {seed}"));
    let summary = match distributed {
        None => {
            crate::learn::learn(&cfg, &run, |_| {
                bar.set_position(done.fetch_add(1, Ordering::SeqCst) + 1);
            })?
            .summary
        }
        Some(exe) => on_processes(exe, &mut cfg, &run, |n| {
            bar.set_position(done.load(Ordering::SeqCst) + n);
        })?,
    };
    // a run that stopped early still counts its whole budget
    let counted = if distributed.is_some() {
        cfg.train.episodes
    } else {
        cfg.train.episodes.saturating_sub(summary.episodes)
    };
    bar.set_position(done.fetch_add(counted, Ordering::SeqCst) + counted);
    let out = summary;
    let report = report::of_run(&dir)?;
    let model = run.model_path();
    let walked_seed = |d: Disturbance, seed: u64, steps: u64| -> Result<u64> {
        let opts = EvalOpts {
            steps,
            theta_dot0: cfg.train.judge_theta_dot0,
            disturbance: d,
            seed,
            out: None,
        };
        Ok(eval::run(&model, &opts)?.steps_walked)
    };
    let walked = |d: Disturbance| walked_seed(d, 0, cfg.train.judge_steps);
    let mut heavy_score = 0;
    for seed in SELECT_FROM..SELECT_FROM + SELECT_SEEDS {
        heavy_score += walked_seed(Disturbance::Heavy, seed, SELECT_CAP)?;
    }
    Ok(SeedResult {
        seed,
        report,
        solved_at: out.solved_at,
        walked_none: walked(Disturbance::None)?,
        walked_light: walked(Disturbance::Light)?,
        walked_heavy: walked(Disturbance::Heavy)?,
        heavy_score,
        model: model.display().to_string(),
    })
}

/// Runs `cfg` on real processes: a param-server and `train.workers`
/// workers of `exe` (`biped`) on a free loopback port, until the server
/// ends the cycle (at most an hour). `progress` sees the episodes counted
/// so far. Returns the server's summary.
fn on_processes(
    exe: &Path,
    cfg: &mut run_config::RunConfig,
    run: &runs::RunDir,
    progress: impl Fn(u64),
) -> Result<runs::Summary> {
    use std::time::{Duration, Instant};
    cluster::on_free_port(cfg)?;
    // the first weights go out once every worker is alive
    cfg.train.wait_for_workers = cfg.train.workers;
    cfg.validate().context("invalid config")?;
    if run.path().exists() {
        // a seed starts afresh (a run directory with checkpoints resumes)
        fs::remove_dir_all(run.path())
            .with_context(|| format!("cannot remove {}", run.path().display()))?;
    }
    run.write_config(cfg)?;
    let sup = cluster::Supervisor::new(exe, run.clone());
    let mut server = sup.server("param-server", &[])?;
    let mut workers = sup.workers(cfg.train.workers)?;
    let t0 = Instant::now();
    while server.running() && t0.elapsed() < Duration::from_secs(3600) {
        progress(run.count_metrics());
        std::thread::sleep(Duration::from_millis(200));
    }
    if server.running() {
        server.terminate();
    }
    server.wait_or_kill(Duration::from_secs(20));
    for w in &mut workers {
        // told to stop by the server; any that did not (it joined after the
        // stop) is stopped here
        w.stop_after(Duration::from_secs(1), Duration::from_secs(10));
    }
    let s = run
        .read_summary()
        .with_context(|| format!("the server left no summary: see {}", server.log.display()))?;
    anyhow::ensure!(
        s.completed,
        "the run did not complete its {} episodes within an hour: see {}",
        cfg.train.episodes,
        server.log.display()
    );
    Ok(s)
}

/// Mean reward per episode over the seeds, smoothed over 10 episodes, one
/// line per experiment (the paper's Figs. 7–11 side by side).
fn curves(root: &Path, table: Table, rs: &[ExperimentResult]) -> Result<()> {
    let mut series: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for r in rs {
        let mut per_seed: Vec<Vec<f64>> = Vec::new();
        for s in &r.seeds {
            let rewards: Vec<f64> = runs::RunDir::new(&s.report.run)
                .read_metrics()?
                .iter()
                .map(|m| m.reward)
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
