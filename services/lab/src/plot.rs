//! Line plots as SVG (a browser shows them; no font files needed).

use std::path::Path;

use anyhow::{anyhow, Result};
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
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| anyhow!("plot: {e}"))?;
    }
    root.present().map_err(|e| anyhow!("plot: {e}"))?;
    Ok(())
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
    let panels = root.split_evenly((3, 1));
    let walks: Vec<&[f64; 4]> = cells.iter().filter(|c| c[3] > 0.0).collect();
    let (x0, x1) = walks
        .iter()
        .map(|c| c[0])
        .chain(learned.iter().flat_map(|(_, v)| v.iter().map(|p| p.0)))
        .fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(x), b.max(x)));
    let (x0, x1) = if x0 < x1 {
        (x0 - 0.05, x1 + 0.05)
    } else {
        (0.0, 5.0)
    };
    // an unbounded passage is drawn at 1e12, where the DP reports it as such
    let col = |c: &[f64; 4], k: usize| {
        if k == 3 {
            c[3].clamp(1.0, 1e12).log10()
        } else {
            c[k]
        }
    };
    for (panel, (k, label)) in panels.iter().zip([
        (1, "V_p [m/s]"),
        (2, "V_k [rad/s]"),
        (3, "log10 mean first passage"),
    ]) {
        let ys = walks.iter().map(|c| col(c, k)).chain(
            learned
                .iter()
                .flat_map(|(_, v)| v.iter().map(move |p| if k == 1 { p.1 } else { p.2 }))
                .filter(|_| k < 3),
        );
        let (y0, y1) = ys
            .filter(|y| y.is_finite())
            .fold((f64::MAX, f64::MIN), |(a, b), y| (a.min(y), b.max(y)));
        let (y0, y1) = if y0 <= y1 { (y0, y1) } else { (0.0, 1.0) };
        let pad = ((y1 - y0) * 0.05).max(1e-3);
        let mut chart = ChartBuilder::on(panel)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(65)
            .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
            .map_err(|e| anyhow!("plot: {e}"))?;
        chart
            .configure_mesh()
            .x_desc("θ̇ at the step start [rad/s]")
            .y_desc(label)
            .draw()
            .map_err(|e| anyhow!("plot: {e}"))?;
        // the table, in runs of consecutive walking cells
        let mut run: Vec<(f64, f64)> = Vec::new();
        let mut runs = Vec::new();
        for c in cells {
            if c[3] > 0.0 {
                run.push((c[0], col(c, k)));
            } else if !run.is_empty() {
                runs.push(std::mem::take(&mut run));
            }
        }
        runs.push(run);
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
                    .draw_series(pts.iter().map(|p| {
                        Circle::new((p.0, if k == 1 { p.1 } else { p.2 }), 2, color.filled())
                    }))
                    .map_err(|e| anyhow!("plot: {e}"))?
                    .label(name.as_str())
                    .legend(move |(x, y)| Circle::new((x + 10, y), 3, color.filled()));
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| anyhow!("plot: {e}"))?;
    }
    root.present().map_err(|e| anyhow!("plot: {e}"))?;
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
}
