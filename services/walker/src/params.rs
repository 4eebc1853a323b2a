//! Model parameters (the paper's Table 1 as defaults), action ranges, the
//! ends of a step and the integrator's accuracy.

use serde::{Deserialize, Serialize};

use crate::error::WalkerError;

/// A closed interval `[lo, hi]` of a physical action.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Range {
    /// Lower end.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

impl Range {
    /// `[lo, hi]`.
    pub const fn new(lo: f64, hi: f64) -> Self {
        Self { lo, hi }
    }

    /// Maps `u ∈ [−1, 1]` linearly onto `[lo, hi]` (clipping `u` first).
    pub fn from_unit(&self, u: f64) -> f64 {
        let u = u.clamp(-1.0, 1.0);
        self.lo + (u + 1.0) * 0.5 * (self.hi - self.lo)
    }

    /// Inverse of [`Range::from_unit`].
    pub fn to_unit(&self, x: f64) -> f64 {
        2.0 * (x - self.lo) / (self.hi - self.lo) - 1.0
    }

    /// Whether `x` is finite and inside the interval.
    pub fn contains(&self, x: f64) -> bool {
        x.is_finite() && x >= self.lo && x <= self.hi
    }
}

/// The hip drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Hip {
    /// The paper's robot (docs/MODEL.md, "The servo hip"): a position servo moves the swing
    /// leg rest-to-rest onto a fixed strike angle; the knee keeps the foot
    /// clear until then.
    #[default]
    Servo,
    /// The paper's eqs. (1)–(2) with a hip spring (docs/MODEL.md, "The spring hip").
    Spring,
}

impl Hip {
    /// Lower-case name, as in the TOML.
    pub fn as_str(&self) -> &'static str {
        match self {
            Hip::Servo => "servo",
            Hip::Spring => "spring",
        }
    }
}

/// The `Sa` range of the servo model when the config gives none: target
/// inter-leg angles `[π/12, π/3]`.
pub const SERVO_SA: Range = Range::new(
    std::f64::consts::FRAC_PI_3 / 4.0,
    std::f64::consts::FRAC_PI_3,
);
/// The `Sa` range of the spring model when the config gives none: rest
/// angles `[0, π/3]`.
pub const SPRING_SA: Range = Range::new(0.0, std::f64::consts::FRAC_PI_3);

/// Everything the simulator needs. Defaults are the paper's Table 1 and
/// docs/MODEL.md.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WalkerConfig {
    /// The hip drive: `servo` (the paper's robot, the default) or `spring`
    /// (the paper's eqs. 1–2).
    pub hip: Hip,
    /// The servo's acceleration bound `A` (rad/s²); servo only.
    pub hip_accel: f64,
    /// Leg length `l` in m.
    pub leg_length: f64,
    /// Hip mass `M` in kg.
    pub hip_mass: f64,
    /// Swing-foot mass `m` in kg.
    pub foot_mass: f64,
    /// Inter-leg angle `α` at reset in rad (the reset puts `θ = −α/2`); the
    /// servo's strike angle when the action has no `Sa`.
    pub alpha: f64,
    /// Gravity `g` in m/s².
    pub gravity: f64,
    /// A heel strike counts only while `θ > theta_min` (rad); earlier
    /// crossings of `φ = 2θ` are the mid-stance foot scuff. Spring only.
    pub theta_min: f64,
    /// Forward fall when `θ ≥ theta_fall` (rad). Spring only.
    pub theta_fall: f64,
    /// Timeout fall when a step lasts longer than this (s).
    pub max_step_time: f64,
    /// Push speed `V_p` of the stance knee in m/s; impulse `P = M·V_p`.
    pub vp: Range,
    /// Hip drive `V_k` in rad/s: the servo's rate bound, or the spring
    /// `k = m l² V_k²`.
    pub vk: Range,
    /// `Sa` in rad: the servo's strike angle (default `[π/12, π/3]`) or the
    /// spring's rest angle (default `[0, π/3]`); see [`WalkerConfig::sa_range`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sa: Option<Range>,
    /// Std-dev (rad/s) of a normal deviate added to `θ̇⁺` at each impact.
    pub velocity_noise: f64,
    /// Relative std-dev of a normal deviate on the push `P` at each impact.
    pub push_noise: f64,
    /// Relative tolerance of the integrator.
    pub rtol: f64,
    /// Absolute tolerance of the integrator.
    pub atol: f64,
}

impl Default for WalkerConfig {
    fn default() -> Self {
        Self {
            hip: Hip::Servo,
            hip_accel: 60.0,
            leg_length: 0.52,
            hip_mass: 5.0,
            foot_mass: 0.4,
            alpha: std::f64::consts::FRAC_PI_6,
            gravity: 9.81,
            theta_min: 0.1,
            theta_fall: 1.2,
            max_step_time: 3.0,
            vp: Range::new(0.0, 0.6),
            vk: Range::new(0.0, 7.0),
            sa: None,
            velocity_noise: 0.0,
            push_noise: 0.0,
            rtol: 1e-8,
            atol: 1e-9,
        }
    }
}

impl WalkerConfig {
    /// The spring model with every other parameter at its default.
    pub fn spring() -> Self {
        Self {
            hip: Hip::Spring,
            ..Self::default()
        }
    }

    /// The `Sa` range in force: the configured one, or the hip's default.
    pub fn sa_range(&self) -> Range {
        self.sa.unwrap_or(match self.hip {
            Hip::Servo => SERVO_SA,
            Hip::Spring => SPRING_SA,
        })
    }

    /// The `Sa` an action carries when the controller has none: the servo
    /// strikes at `α`, the spring rests at 0.
    pub fn sa_absent(&self) -> f64 {
        match self.hip {
            Hip::Servo => self.alpha,
            Hip::Spring => 0.0,
        }
    }

    /// `β = m/M`.
    pub fn beta(&self) -> f64 {
        self.foot_mass / self.hip_mass
    }

    /// Checks every field; the error names the field and what it must be.
    pub fn validate(&self) -> Result<(), WalkerError> {
        let positive = [
            ("leg_length", self.leg_length),
            ("hip_mass", self.hip_mass),
            ("foot_mass", self.foot_mass),
            ("alpha", self.alpha),
            ("gravity", self.gravity),
            ("theta_fall", self.theta_fall),
            ("max_step_time", self.max_step_time),
            ("hip_accel", self.hip_accel),
            ("rtol", self.rtol),
            ("atol", self.atol),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(WalkerError::Config {
                    field: name,
                    reason: format!("must be a finite number > 0, got {v}"),
                });
            }
        }
        for (name, v) in [
            ("theta_min", self.theta_min),
            ("velocity_noise", self.velocity_noise),
            ("push_noise", self.push_noise),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(WalkerError::Config {
                    field: name,
                    reason: format!("must be a finite number >= 0, got {v}"),
                });
            }
        }
        if self.alpha >= std::f64::consts::PI {
            return Err(WalkerError::Config {
                field: "alpha",
                reason: format!("must be below π, got {}", self.alpha),
            });
        }
        if self.theta_min >= self.theta_fall {
            return Err(WalkerError::Config {
                field: "theta_min",
                reason: format!(
                    "must be below theta_fall ({}), got {}",
                    self.theta_fall, self.theta_min
                ),
            });
        }
        if self.rtol > 1e-3 {
            return Err(WalkerError::Config {
                field: "rtol",
                reason: format!(
                    "must be at most 1e-3 for a meaningful heel strike, got {}",
                    self.rtol
                ),
            });
        }
        self.check_ranges()
    }

    /// The action ranges, and the servo's strike angle and acceleration.
    fn check_ranges(&self) -> Result<(), WalkerError> {
        for (name, r) in [("vp", self.vp), ("vk", self.vk), ("sa", self.sa_range())] {
            if !(r.lo.is_finite() && r.hi.is_finite() && r.lo >= 0.0 && r.hi > r.lo) {
                return Err(WalkerError::Config {
                    field: name,
                    reason: format!(
                        "must be a range 0 <= lo < hi with finite ends, got [{}, {}]",
                        r.lo, r.hi
                    ),
                });
            }
        }
        if self.hip == Hip::Servo {
            let sa = self.sa_range();
            if !(sa.lo > 0.0 && sa.hi < std::f64::consts::PI) {
                return Err(WalkerError::Config {
                    field: "sa",
                    reason: format!(
                        "of the servo is a strike angle and must lie in (0, π), got [{}, {}]",
                        sa.lo, sa.hi
                    ),
                });
            }
            if self.hip_accel > 1e6 {
                return Err(WalkerError::Config {
                    field: "hip_accel",
                    reason: format!("must be at most 1e6 rad/s², got {}", self.hip_accel),
                });
            }
        }
        Ok(())
    }
}
