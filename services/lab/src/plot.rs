//! Line plots as SVG (a browser shows them; no font files needed).

use std::path::Path;

use anyhow::{anyhow, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

/// One named series of `(x, y)` points.
pub type Series<'a> = (&'a str, &'a [(f64, f64)]);

const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// Writes an SVG line plot of `series` to `path`.
pub fn lines(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<()> {
    let pts = series.iter().flat_map(|(_, s)| s.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in pts {
        if x.is_finite() && y.is_finite() {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if x1 - x0 < 1e-12 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(1e-9);
    let root = SVGBackend::new(path, (900, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("plot: {e}"))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(65)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
        .map_err(|e| anyhow!("plot: {e}"))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .draw()
        .map_err(|e| anyhow!("plot: {e}"))?;
    for (i, (name, s)) in series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        chart
            .draw_series(LineSeries::new(s.iter().copied(), color.stroke_width(2)))
            .map_err(|e| anyhow!("plot: {e}"))?
            .label(*name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    if series.len() > 1 {
        legend(&mut chart)?;
    }
    root.present().map_err(|e| anyhow!("plot: {e}"))?;
    Ok(())
}

/// The series' legend, boxed, in the chart's corner.
fn legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow!("plot: {e}"))
}

/// A learned policy's `(θ̇, V_p, V_k)` at the step starts it visited.
pub type Visited<'a> = (String, Vec<(f64, f64, f64)>);

/// Writes an SVG of a table policy against `θ̇`, three panels: `V_p`,
/// `V_k` and `log₁₀` of the mean first passage from each cell (`cells`:
/// centre, `V_p`, `V_k`, passage). The table is drawn where its passage is
/// positive (elsewhere every action falls); each learned policy's visited
/// actions are dots beside it.
pub fn policies(path: &Path, title: &str, cells: &[[f64; 4]], learned: &[Visited]) -> Result<()> {
    let root = SVGBackend::new(path, (900, 960)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("plot: {e}"))?;
    let root = root
        .titled(title, ("sans-serif", 22))
        .map_err(|e| anyhow!("plot: {e}"))?;
    let (x0, x1) = cells
        .iter()
        .filter(|c| c[3] > 0.0)
        .map(|c| c[0])
        .chain(learned.iter().flat_map(|(_, v)| v.iter().map(|p| p.0)))
        .fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(x), b.max(x)));
    let xs = if x0 < x1 {
        (x0 - 0.05)..(x1 + 0.05)
    } else {
        0.0..5.0
    };
    let panels = root.split_evenly((3, 1));
    for (area, (k, label)) in panels.iter().zip([
        (1, "V_p [m/s]"),
        (2, "V_k [rad/s]"),
        (3, "log10 mean first passage"),
    ]) {
        policy_panel(area, xs.clone(), (k, label), cells, learned)?;
    }
    root.present().map_err(|e| anyhow!("plot: {e}"))?;
    Ok(())
}

/// One panel of [`policies`]: column `k` of the cells (1 `V_p`, 2 `V_k`, 3
/// the passage, as log₁₀) against `θ̇`, and for `k < 3` the learned dots.
fn policy_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    xs: std::ops::Range<f64>,
    (k, label): (usize, &str),
    cells: &[[f64; 4]],
    learned: &[Visited],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    // an unbounded passage is drawn at 1e12, where the DP reports it as such
    let col = |c: &[f64; 4]| {
        if k == 3 {
            c[3].clamp(1.0, 1e12).log10()
        } else {
            c[k]
        }
    };
    let dot = |p: &(f64, f64, f64)| if k == 1 { p.1 } else { p.2 };
    let walks = cells.iter().filter(|c| c[3] > 0.0);
    let dots = learned
        .iter()
        .flat_map(|(_, v)| v.iter().map(dot))
        .filter(|_| k < 3);
    let (y0, y1) = walks
        .clone()
        .map(col)
        .chain(dots)
        .filter(|y| y.is_finite())
        .fold((f64::MAX, f64::MIN), |(a, b), y| (a.min(y), b.max(y)));
    let (y0, y1) = if y0 <= y1 { (y0, y1) } else { (0.0, 1.0) };
    let pad = ((y1 - y0) * 0.05).max(1e-3);
    let mut chart = ChartBuilder::on(area)
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(65)
        .build_cartesian_2d(xs, (y0 - pad)..(y1 + pad))
        .map_err(|e| anyhow!("plot: {e}"))?;
    chart
        .configure_mesh()
        .x_desc("θ̇ at the step start [rad/s]")
        .y_desc(label)
        .draw()
        .map_err(|e| anyhow!("plot: {e}"))?;
    // the table, in runs of consecutive walking cells
    let mut runs: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
    for c in cells {
        match runs.last_mut() {
            Some(run) if c[3] > 0.0 => run.push((c[0], col(c))),
            Some(run) if !run.is_empty() => runs.push(Vec::new()),
            _ => {}
        }
    }
    for (n, r) in runs.into_iter().enumerate() {
        let s = chart
            .draw_series(LineSeries::new(r, COLORS[0].stroke_width(2)))
            .map_err(|e| anyhow!("plot: {e}"))?;
        if n == 0 {
            s.label("optimum (DP)").legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], COLORS[0].stroke_width(2))
            });
        }
    }
    if k < 3 {
        for (m, (name, pts)) in learned.iter().enumerate() {
            let color = COLORS[(m + 1) % COLORS.len()];
            chart
                .draw_series(
                    pts.iter()
                        .map(|p| Circle::new((p.0, dot(p)), 2, color.filled())),
                )
                .map_err(|e| anyhow!("plot: {e}"))?
                .label(name.as_str())
                .legend(move |(x, y)| Circle::new((x + 10, y), 3, color.filled()));
        }
    }
    legend(&mut chart)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_an_svg_with_the_title_and_the_data() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("p.svg");
        let a: Vec<(f64, f64)> = (0..50)
            .map(|i| (i as f64, (i as f64 / 5.0).sin()))
            .collect();
        let b: Vec<(f64, f64)> = (0..50).map(|i| (i as f64, 0.5)).collect();
        lines(&p, "Step time", "step", "T_s [s]", &[("a", &a), ("b", &b)]).unwrap();
        let svg = std::fs::read_to_string(&p).unwrap();
        assert!(svg.starts_with("<svg"));
        assert!(svg.contains("Step time") && svg.contains("T_s [s]"));
        assert!(svg.matches("<polyline").count() >= 2, "two series drawn");
    }

    #[test]
    fn a_policy_plot_draws_the_table_and_the_dots_and_survives_an_unbounded_passage() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("policy.svg");
        // cells 0–1 fall (passage 0), 2–9 walk, one of them unbounded
        let cells: Vec<[f64; 4]> = (0..10)
            .map(|i| {
                let v = match i {
                    0 | 1 => 0.0,
                    5 => f64::INFINITY,
                    _ => 1000.0 + i as f64,
                };
                [1.0 + 0.1 * i as f64, 0.5 - 0.05 * i as f64, 7.0, v]
            })
            .collect();
        let dots = vec![("m".to_string(), vec![(1.3, 0.3, 6.5), (1.5, 0.2, 6.8)])];
        policies(&p, "Optimum", &cells, &dots).unwrap();
        let svg = std::fs::read_to_string(&p).unwrap();
        assert!(svg.contains("Optimum") && svg.contains("V_p [m/s]"));
        assert!(
            svg.matches("<polyline").count() >= 3,
            "the table in each panel"
        );
        assert!(
            svg.matches("<circle").count() >= 4,
            "two dots in two panels"
        );
    }
}
