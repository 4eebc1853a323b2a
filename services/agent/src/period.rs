//! The update period of the paper's eq. (5).

use serde::{Deserialize, Serialize};

/// How long a worker's segment is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UpdatePeriod {
    /// `reward` (eq. 5, experiment A) or `fixed` (experiment B).
    pub mode: PeriodMode,
    /// The base period: 10 in the paper.
    pub base: usize,
    /// The fraction of the target reward past which the period grows: 0.8.
    pub factor: f64,
}

/// Eq. (5) or a fixed period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PeriodMode {
    /// `N = base` while `C_v ≤ factor·T_v`, else `base + C_v − factor·T_v`.
    Reward,
    /// `N = base` always.
    Fixed,
}

impl Default for UpdatePeriod {
    fn default() -> Self {
        Self {
            mode: PeriodMode::Reward,
            base: 10,
            factor: 0.8,
        }
    }
}

impl UpdatePeriod {
    /// The segment length for a worker whose current episode has collected
    /// reward `c_v`, under target reward `t_v`. Rounded up, and at least 1.
    pub fn steps(&self, c_v: f64, t_v: f64) -> usize {
        let base = self.base.max(1);
        match self.mode {
            PeriodMode::Fixed => base,
            PeriodMode::Reward => {
                let knee = self.factor * t_v;
                if c_v <= knee {
                    base
                } else {
                    base + (c_v - knee).ceil() as usize
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq5_at_and_around_the_knee() {
        let p = UpdatePeriod::default();
        // T_v = 150: knee at 120
        assert_eq!(p.steps(0.0, 150.0), 10);
        assert_eq!(p.steps(119.0, 150.0), 10);
        assert_eq!(p.steps(120.0, 150.0), 10);
        assert_eq!(p.steps(121.0, 150.0), 11);
        assert_eq!(p.steps(135.0, 150.0), 25);
        assert_eq!(p.steps(150.0, 150.0), 40);
        // T_v = 250: knee at 200
        assert_eq!(p.steps(200.0, 250.0), 10);
        assert_eq!(p.steps(201.0, 250.0), 11);
        assert_eq!(p.steps(249.0, 250.0), 59);
        // fixed period (experiment B)
        let b = UpdatePeriod {
            mode: PeriodMode::Fixed,
            ..UpdatePeriod::default()
        };
        assert_eq!(b.steps(240.0, 250.0), 10);
        // configurable base and factor
        let c = UpdatePeriod {
            mode: PeriodMode::Reward,
            base: 5,
            factor: 0.5,
        };
        assert_eq!(c.steps(75.0, 150.0), 5);
        assert_eq!(c.steps(80.0, 150.0), 10);
    }
}
