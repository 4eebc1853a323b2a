//! `biped report RUN_DIR...`: the paper's late-training statistics and the
//! reward/steps curves (its Figs. 7–11) of finished runs.

use std::path::Path;

use anyhow::{Context, Result};
use runs::RunDir;
use serde::Serialize;

/// One run's statistics.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RunReport {
    /// The run directory.
    pub run: String,
    /// Target reward `T_v` of the run.
    pub target_reward: f64,
    /// Episodes in `metrics.jsonl`.
    pub episodes: u64,
    /// First episode whose reward reached 70 % of the target (the start of
    /// "late training" in the paper's Table 3 note 1).
    pub late_from: Option<u64>,
    /// Mean reward of late training.
    pub late_reward_mean: Option<f64>,
    /// Variance of the reward in late training.
    pub late_reward_var: Option<f64>,
    /// Mean steps of late training.
    pub late_steps_mean: Option<f64>,
    /// Variance of the steps in late training.
    pub late_steps_var: Option<f64>,
    /// Mean of the running reward `r̄ ← 0.9 r̄ + 0.1 r` (from `r̄ = r₁`)
    /// over late training: the smoothed curve A3C implementations print,
    /// which the paper's small reward variances point to.
    pub late_running_mean: Option<f64>,
    /// Variance of the running reward over late training.
    pub late_running_var: Option<f64>,
    /// First episode at the target reward.
    pub first_at_target: Option<u64>,
    /// The plot.
    pub plot: String,
    /// The judged policy's steps over the run (`judged.jsonl`), plotted,
    /// when the run judged.
    pub judged_plot: Option<String>,
}

pub use crate::stats::mean_var;

/// The running reward `r̄ₖ = 0.9 r̄ₖ₋₁ + 0.1 rₖ`, starting at `r̄₁ = r₁`.
pub fn running(rewards: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(rewards.len());
    let mut r = None;
    for &x in rewards {
        let next = match r {
            None => x,
            Some(prev) => 0.9 * prev + 0.1 * x,
        };
        r = Some(next);
        out.push(next);
    }
    out
}

/// The statistics of one run directory; writes `report/curves.svg` and
/// `report/report.json` into it.
pub fn of_run(dir: &Path) -> Result<RunReport> {
    let run = RunDir::new(dir);
    let cfg = run.read_config()?;
    let t_v = cfg.agent.target_reward;
    let rows: Vec<(u64, f64, f64)> = run
        .read_metrics()?
        .iter()
        .map(|m| (m.episode, m.reward, m.steps as f64))
        .collect();
    let late_from = rows.iter().find(|r| r.1 >= 0.7 * t_v).map(|r| r.0);
    let late: Vec<&(u64, f64, f64)> = match late_from {
        Some(e) => rows.iter().filter(|r| r.0 >= e).collect(),
        None => Vec::new(),
    };
    let smooth = running(&rows.iter().map(|r| r.1).collect::<Vec<_>>());
    let (rm, rv, sm, sv, qm, qv) = if late.is_empty() {
        (None, None, None, None, None, None)
    } else {
        let (rm, rv) = mean_var(&late.iter().map(|r| r.1).collect::<Vec<_>>());
        let (sm, sv) = mean_var(&late.iter().map(|r| r.2).collect::<Vec<_>>());
        let skip = rows.len() - late.len();
        let (qm, qv) = mean_var(&smooth[skip..]);
        (Some(rm), Some(rv), Some(sm), Some(sv), Some(qm), Some(qv))
    };
    let out = dir.join("report");
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let reward: Vec<(f64, f64)> = rows.iter().map(|r| (r.0 as f64, r.1)).collect();
    let steps: Vec<(f64, f64)> = rows.iter().map(|r| (r.0 as f64, r.2)).collect();
    let plot = out.join("curves.svg");
    crate::plot::lines(
        &plot,
        &format!(
            "{}: reward and steps per episode (target {t_v})",
            dir.display()
        ),
        "episode",
        "reward / steps",
        &[("reward", &reward), ("steps", &steps)],
    )?;
    let judged_plot = judged_curve(&run, &out)?;
    let r = RunReport {
        run: dir.display().to_string(),
        target_reward: t_v,
        episodes: rows.len() as u64,
        late_from,
        late_reward_mean: rm,
        late_reward_var: rv,
        late_steps_mean: sm,
        late_steps_var: sv,
        late_running_mean: qm,
        late_running_var: qv,
        first_at_target: rows.iter().find(|r| r.1 >= t_v).map(|r| r.0),
        plot: plot.display().to_string(),
        judged_plot,
    };
    std::fs::write(out.join("report.json"), serde_json::to_string_pretty(&r)?)?;
    Ok(r)
}

/// `report/judged.svg`: steps the deterministic policy walked at each
/// judgement, from `judged.jsonl` (absent: `None`).
fn judged_curve(run: &RunDir, out: &Path) -> Result<Option<String>> {
    let Some(lines) = run.read_judged()? else {
        return Ok(None);
    };
    let dir = run.path();
    let pts: Vec<(f64, f64)> = lines
        .iter()
        .map(|j| (j.episode as f64, j.steps as f64))
        .collect();
    let plot = out.join("judged.svg");
    crate::plot::lines(
        &plot,
        &format!(
            "{}: steps the judged deterministic policy walked",
            dir.display()
        ),
        "episode",
        "steps walked",
        &[("judged", &pts)],
    )?;
    Ok(Some(plot.display().to_string()))
}

fn cell(x: Option<f64>) -> String {
    x.map(|v| format!("{v:.2}")).unwrap_or_else(|| "–".into())
}

/// A markdown table of several runs, side by side.
pub fn table(rs: &[RunReport]) -> String {
    let mut s = String::from(
        "| run | T_v | episodes | late from | mean reward | var reward | mean steps | var steps | running reward: mean | var | first at T_v |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rs {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.run,
            r.target_reward,
            r.episodes,
            r.late_from
                .map(|e| e.to_string())
                .unwrap_or_else(|| "–".into()),
            cell(r.late_reward_mean),
            cell(r.late_reward_var),
            cell(r.late_steps_mean),
            cell(r.late_steps_var),
            cell(r.late_running_mean),
            cell(r.late_running_var),
            r.first_at_target
                .map(|e| e.to_string())
                .unwrap_or_else(|| "–".into()),
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn late_training_statistics_by_hand() {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = run_config::RunConfig::default();
        cfg.agent.target_reward = 10.0;
        std::fs::write(dir.path().join("config.toml"), cfg.to_toml()).unwrap();
        // rewards 1, 3, 7 (= 70 % of 10: late training starts here), 5, 10
        let rows = [(1, 1.0), (2, 3.0), (3, 7.0), (4, 5.0), (5, 10.0)];
        let lines: Vec<runs::MetricLine> = rows
            .iter()
            .map(|&(episode, reward)| runs::MetricLine {
                episode,
                worker: "w0".into(),
                reward,
                steps: reward as u64 + 1,
                end: proto::EpisodeEnd::Backward,
                mean_step_time: 0.6,
                version: episode,
                period: 10,
                t: 0.0,
            })
            .collect();
        let run = RunDir::new(dir.path());
        run.write_lines(&lines, &[]).unwrap();
        std::fs::remove_file(run.judged_path()).unwrap();
        let r = of_run(dir.path()).unwrap();
        assert_eq!(r.late_from, Some(3));
        assert_eq!(r.first_at_target, Some(5));
        // late rewards 7, 5, 10: mean 22/3, sample variance ((−1/3)² + (−7/3)² + (8/3)²)/2 = 19/3
        assert!((r.late_reward_mean.unwrap() - 22.0 / 3.0).abs() < 1e-12);
        assert!((r.late_reward_var.unwrap() - 19.0 / 3.0).abs() < 1e-12);
        assert!((r.late_steps_mean.unwrap() - 25.0 / 3.0).abs() < 1e-12);
        // running reward 1, 1.2, 1.78, 2.102, 2.8918: late part 1.78, 2.102, 2.8918
        let q = [1.78, 2.102, 2.8918];
        let qm = q.iter().sum::<f64>() / 3.0;
        let qv = q.iter().map(|x| (x - qm) * (x - qm)).sum::<f64>() / 2.0;
        assert!((r.late_running_mean.unwrap() - qm).abs() < 1e-12);
        assert!((r.late_running_var.unwrap() - qv).abs() < 1e-12);
        assert!(std::path::Path::new(&r.plot).exists());
        assert_eq!(r.judged_plot, None);
        std::fs::write(
            dir.path().join("judged.jsonl"),
            "{\"episode\":5,\"version\":9,\"steps\":40}\n{\"episode\":10,\"version\":20,\"steps\":5500}\n",
        )
        .unwrap();
        let j = of_run(dir.path())
            .unwrap()
            .judged_plot
            .expect("a judged plot");
        assert!(std::fs::read_to_string(j).unwrap().starts_with("<svg"));
        std::fs::write(dir.path().join("judged.jsonl"), "{\"episode\":5}\n").unwrap();
        let e = format!("{:#}", of_run(dir.path()).unwrap_err());
        assert!(e.contains("judged.jsonl line 1"), "{e}");
        std::fs::remove_file(dir.path().join("judged.jsonl")).unwrap();
        let t = table(&[r]);
        assert!(t.contains("| 7.33 | 6.33 |"), "{t}");
        assert!(t.contains(&format!("| {qm:.2} | {qv:.2} |")), "{t}");
        // a corrupt metrics line is named
        std::fs::write(dir.path().join("metrics.jsonl"), "{\"episode\":1}\n").unwrap();
        let e = format!("{:#}", of_run(dir.path()).unwrap_err());
        assert!(e.contains("line 1") && e.contains("missing field"), "{e}");
    }
}
