//! The update period of the paper's eq. (5): how long a worker's segment
//! is, from the reward its current episode has collected. The
//! `[agent.period]` table that sets it (`UpdatePeriod`) is
//! `run_config::agent`'s.

pub use run_config::agent::{PeriodMode, UpdatePeriod};

/// The segment length for a worker whose current episode has collected
/// reward `c_v`, under target reward `t_v`: `N = base` while
/// `C_v ≤ factor · T_v`, else `base + C_v − factor · T_v` (eq. 5; always
/// `base` for [`PeriodMode::Fixed`]). Rounded up, and at least 1.
pub fn steps(p: &UpdatePeriod, c_v: f64, t_v: f64) -> usize {
    let base = p.base.max(1);
    match p.mode {
        PeriodMode::Fixed => base,
        PeriodMode::Reward => {
            let knee = p.factor * t_v;
            if c_v <= knee {
                base
            } else {
                base + (c_v - knee).ceil() as usize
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
        assert_eq!(steps(&p, 0.0, 150.0), 10);
        assert_eq!(steps(&p, 119.0, 150.0), 10);
        assert_eq!(steps(&p, 120.0, 150.0), 10);
        assert_eq!(steps(&p, 121.0, 150.0), 11);
        assert_eq!(steps(&p, 135.0, 150.0), 25);
        assert_eq!(steps(&p, 150.0, 150.0), 40);
        // T_v = 250: knee at 200
        assert_eq!(steps(&p, 200.0, 250.0), 10);
        assert_eq!(steps(&p, 201.0, 250.0), 11);
        assert_eq!(steps(&p, 249.0, 250.0), 59);
        // fixed period (experiment B)
        let b = UpdatePeriod {
            mode: PeriodMode::Fixed,
            ..UpdatePeriod::default()
        };
        assert_eq!(steps(&b, 240.0, 250.0), 10);
        // configurable base and factor
        let c = UpdatePeriod {
            mode: PeriodMode::Reward,
            base: 5,
            factor: 0.5,
        };
        assert_eq!(steps(&c, 75.0, 150.0), 5);
        assert_eq!(steps(&c, 80.0, 150.0), 10);
    }
}
