//! The walker as a decision process: the paper's state/action variants
//! (its Table 2), the observation scaling and the map from `[−1, 1]` units
//! to a physical [`Action`]. The learner (`agent`) and the Gymnasium
//! package (`python/`) both see the walker through these, so an algorithm
//! trained on either sees the same observations and actions.

use serde::{Deserialize, Serialize};

use crate::env::{Action, StepStart};
use crate::params::{Range, WalkerConfig};

/// Which state the networks see and which actions they choose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// `(θ, θ̇) → (V_p, V_k)`
    S1,
    /// `(θ, θ̇) → (V_p, V_k, Sa)`
    S2,
    /// `(θ, θ̇, T_s) → (V_p, V_k, Sa)`
    S3,
    /// `(θ, θ̇, T_s) → (V_p, V_k)`
    S4,
}

impl Variant {
    /// Whether the previous step time `T_s` is part of the state.
    pub fn uses_step_time(self) -> bool {
        matches!(self, Variant::S3 | Variant::S4)
    }

    /// Whether the target hip angle `Sa` is an action.
    pub fn has_sa(self) -> bool {
        matches!(self, Variant::S2 | Variant::S3)
    }

    /// Length of the observation vector.
    pub fn obs_dim(self) -> usize {
        if self.uses_step_time() {
            3
        } else {
            2
        }
    }

    /// Length of the action vector.
    pub fn act_dim(self) -> usize {
        if self.has_sa() {
            3
        } else {
            2
        }
    }

    /// Lower-case name.
    pub fn as_str(self) -> &'static str {
        match self {
            Variant::S1 => "s1",
            Variant::S2 => "s2",
            Variant::S3 => "s3",
            Variant::S4 => "s4",
        }
    }

    /// Parses a lower-case name.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "s1" => Some(Variant::S1),
            "s2" => Some(Variant::S2),
            "s3" => Some(Variant::S3),
            "s4" => Some(Variant::S4),
            _ => None,
        }
    }
}

/// Observation scaling: each input is `(x − center) / scale`, so that the
/// states a walking biped visits land in roughly `[−1, 1]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObsScaling {
    /// Center of `θ` at a step start (rad).
    pub theta_center: f64,
    /// Scale of `θ` (rad).
    pub theta_scale: f64,
    /// Center of `θ̇` at a step start (rad/s).
    pub theta_dot_center: f64,
    /// Scale of `θ̇` (rad/s).
    pub theta_dot_scale: f64,
    /// Center of the previous step time `T_s` (s).
    pub step_time_center: f64,
    /// Scale of `T_s` (s).
    pub step_time_scale: f64,
}

impl Default for ObsScaling {
    fn default() -> Self {
        Self {
            theta_center: -0.2,
            theta_scale: 0.1,
            theta_dot_center: 1.0,
            theta_dot_scale: 0.5,
            step_time_center: 0.7,
            step_time_scale: 0.2,
        }
    }
}

/// Physical ranges of the actions; `[−1, 1]` maps linearly onto each.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActionRanges {
    /// `V_p` (m/s).
    pub vp: Range,
    /// `V_k` (rad/s).
    pub vk: Range,
    /// `Sa` (rad).
    pub sa: Range,
    /// The `Sa` an action carries when the variant has none: the servo's
    /// `α`, the spring's 0 (model files from before the servo lack it: 0).
    #[serde(default)]
    pub sa_absent: f64,
}

impl ActionRanges {
    /// The walker's ranges.
    pub fn of(w: &WalkerConfig) -> Self {
        Self {
            vp: w.vp,
            vk: w.vk,
            sa: w.sa_range(),
            sa_absent: w.sa_absent(),
        }
    }
}

impl ActionRanges {
    /// Maps `[−1, 1]` units (each clipped) to a physical action; `Sa` is
    /// [`ActionRanges::sa_absent`] when `variant` has none. `u` holds at
    /// least `variant.act_dim()` numbers.
    pub fn to_action(&self, variant: Variant, u: &[f64]) -> Action {
        Action {
            vp: self.vp.from_unit(u[0]),
            vk: self.vk.from_unit(u[1]),
            sa: if variant.has_sa() {
                self.sa.from_unit(u[2])
            } else {
                self.sa_absent
            },
        }
    }
}

impl ObsScaling {
    /// The scaled observation of a step start, given the previous step time
    /// `T_s`, written into `out` (`variant.obs_dim()` numbers).
    pub fn observe_into(
        &self,
        variant: Variant,
        s: StepStart,
        last_step_time: f64,
        out: &mut [f64],
    ) {
        out[0] = (s.theta - self.theta_center) / self.theta_scale;
        out[1] = (s.theta_dot - self.theta_dot_center) / self.theta_dot_scale;
        if variant.uses_step_time() {
            out[2] = (last_step_time - self.step_time_center) / self.step_time_scale;
        }
    }

    /// [`ObsScaling::observe_into`] into a new vector.
    pub fn observe(&self, variant: Variant, s: StepStart, last_step_time: f64) -> Vec<f64> {
        let mut v = vec![0.0; variant.obs_dim()];
        self.observe_into(variant, s, last_step_time, &mut v);
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Hip;

    #[test]
    fn unit_actions_map_onto_the_ranges_and_clip() {
        let w = WalkerConfig::default();
        let r = ActionRanges::of(&w);
        let lo = r.to_action(Variant::S2, &[-1.0, -1.0, -1.0]);
        let hi = r.to_action(Variant::S2, &[1.0, 1.0, 1.0]);
        assert_eq!((lo.vp, lo.vk, lo.sa), (w.vp.lo, w.vk.lo, w.sa_range().lo));
        assert_eq!((hi.vp, hi.vk, hi.sa), (w.vp.hi, w.vk.hi, w.sa_range().hi));
        // beyond the box: clipped, as the learner's samples are
        let clipped = r.to_action(Variant::S2, &[7.0, -3.0, 2.0]);
        assert_eq!((clipped.vp, clipped.vk, clipped.sa), (hi.vp, lo.vk, hi.sa));
        let mid = r.to_action(Variant::S1, &[0.0, 0.0]);
        assert_eq!(mid.vp, 0.5 * (w.vp.lo + w.vp.hi));
        assert_eq!(mid.sa, w.sa_absent());
        let spring = WalkerConfig {
            hip: Hip::Spring,
            ..WalkerConfig::default()
        };
        assert_eq!(
            ActionRanges::of(&spring)
                .to_action(Variant::S4, &[0.0, 0.0])
                .sa,
            0.0
        );
    }

    #[test]
    fn observations_are_centred_and_scaled() {
        let o = ObsScaling::default();
        let s = StepStart {
            theta: -0.3,
            theta_dot: 1.5,
        };
        let v = o.observe(Variant::S3, s, 0.9);
        assert_eq!(v.len(), 3);
        assert!((v[0] - (-0.3 + 0.2) / 0.1).abs() < 1e-15);
        assert!((v[1] - (1.5 - 1.0) / 0.5).abs() < 1e-15);
        assert!((v[2] - (0.9 - 0.7) / 0.2).abs() < 1e-15);
        assert_eq!(o.observe(Variant::S1, s, 0.9).len(), 2);
    }
}
