//! The paper's four state/action variants (its Table 2).

use serde::{Deserialize, Serialize};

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
