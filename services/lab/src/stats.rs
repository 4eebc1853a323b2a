//! Statistics over seeds: confidence intervals of a mean and Welch's t-test
//! (Student's t from `statrs`).

use statrs::distribution::{ContinuousCDF, StudentsT};

/// Mean and sample variance (0 for one value).
pub fn mean_var(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let v = if xs.len() > 1 {
        xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (m, v)
}

/// The mean and the half-width of its 95 % confidence interval
/// (`t₀.₉₇₅,ₙ₋₁ · s/√n`); `None` for fewer than two values.
pub fn ci95(xs: &[f64]) -> Option<(f64, f64)> {
    if xs.len() < 2 {
        return None;
    }
    let (m, v) = mean_var(xs);
    let n = xs.len() as f64;
    let t = StudentsT::new(0.0, 1.0, n - 1.0).ok()?.inverse_cdf(0.975);
    Some((m, t * (v / n).sqrt()))
}

/// Welch's unequal-variance t-test of `mean(a) = mean(b)`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Welch {
    /// `t = (mean a − mean b) / √(s²a/na + s²b/nb)`.
    pub t: f64,
    /// Welch–Satterthwaite degrees of freedom.
    pub df: f64,
    /// Two-sided p-value.
    pub p: f64,
}

/// Welch's test; `None` when either sample has fewer than two values or
/// both have no spread.
pub fn welch(a: &[f64], b: &[f64]) -> Option<Welch> {
    if a.len() < 2 || b.len() < 2 {
        return None;
    }
    let (ma, va) = mean_var(a);
    let (mb, vb) = mean_var(b);
    let (qa, qb) = (va / a.len() as f64, vb / b.len() as f64);
    let se2 = qa + qb;
    if se2 <= 0.0 {
        return None;
    }
    let t = (ma - mb) / se2.sqrt();
    let df = se2 * se2 / (qa * qa / (a.len() as f64 - 1.0) + qb * qb / (b.len() as f64 - 1.0));
    let p = 2.0 * (1.0 - StudentsT::new(0.0, 1.0, df).ok()?.cdf(t.abs()));
    Some(Welch { t, df, p })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against scipy 1.x: `scipy.stats.ttest_ind(a, b, equal_var=False)` and
    /// `scipy.stats.t.ppf(0.975, n-1)`.
    #[test]
    fn welch_and_ci_match_scipy() {
        let a = [1.0, 2.0, 3.0, 4.0, 5.0];
        let b = [2.0, 4.0, 6.0, 8.0, 10.0];
        let w = welch(&a, &b).unwrap();
        assert!((w.t - -1.8973665961010275).abs() < 1e-12, "{w:?}");
        assert!((w.df - 5.882352941176471).abs() < 1e-9, "{w:?}");
        assert!((w.p - SCIPY_P).abs() < 1e-6, "{w:?}");
        let (m, h) = ci95(&a).unwrap();
        assert_eq!(m, 3.0);
        // t.ppf(0.975, 4) = 2.7764451051977934, s/√n = √(2.5/5)
        assert!((h - 2.7764451051977934 * 0.5f64.sqrt()).abs() < 1e-9, "{h}");
        assert_eq!(ci95(&[1.0]), None);
        assert_eq!(welch(&[1.0], &b), None);
        assert_eq!(welch(&[1.0, 1.0], &[1.0, 1.0]), None);
    }

    const SCIPY_P: f64 = 0.10753119493062728;
}
