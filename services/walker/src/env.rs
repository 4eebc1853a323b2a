//! The step-level environment: reset, step with an action, outcome.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::dynamics::{double_support, impact, strike_gap, strike_gap_rate, Swing};
use crate::error::WalkerError;
use crate::ode::{self, State, Tolerance};
use crate::params::{Hip, WalkerConfig};
use crate::servo::{self, ServoEnd};

/// Largest integrator step (s): small enough that neither the mid-stance
/// scuff nor the heel strike can be stepped over inside one step.
const H_MAX: f64 = 0.05;
/// First trial step (s).
const H0: f64 = 0.01;
/// The heel strike is refined until `|φ − 2θ|` is below this.
const GAP_TOL: f64 = 1e-13;

/// One step's action in physical units, held for the whole step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Action {
    /// Push speed of the stance knee (m/s); the push `P = M·V_p` acts at the
    /// heel strike that ends the step.
    pub vp: f64,
    /// Hip drive (rad/s): the servo's rate bound, or the spring
    /// `k = m l² V_k²` during the swing.
    pub vk: f64,
    /// `Sa` (rad): the servo's strike angle (`α` when the controller has no
    /// `Sa`), or the spring's rest angle (0 when it has none); see
    /// [`WalkerConfig::sa_absent`].
    pub sa: f64,
}

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FallKind {
    /// `θ̇ ≤ 0` while `θ < 0`: the body fell back.
    Backward,
    /// `θ ≥ θ_fall`: the swing leg did not catch the body (spring).
    Forward,
    /// The body reached the strike angle before the servo brought the leg
    /// there (servo).
    Stumble,
    /// At a step's start `l θ̇² > g cos θ`: the stance foot would leave the
    /// ground (servo).
    Liftoff,
    /// The step lasted longer than `max_step_time`.
    Timeout,
}

impl FallKind {
    /// Lower-case name, as in the JSON output.
    pub fn as_str(&self) -> &'static str {
        match self {
            FallKind::Backward => "backward",
            FallKind::Forward => "forward",
            FallKind::Stumble => "stumble",
            FallKind::Liftoff => "liftoff",
            FallKind::Timeout => "timeout",
        }
    }
}

/// The state the controller sees at the start of a step (both feet down).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepStart {
    /// Stance angle `θ` (rad), negative at a step start.
    pub theta: f64,
    /// Stance angular velocity `θ̇` (rad/s).
    pub theta_dot: f64,
}

/// A completed step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepReport {
    /// Time from the step start to the heel strike (s).
    pub step_time: f64,
    /// `θ⁻` at the heel strike (rad).
    pub theta_minus: f64,
    /// `θ̇⁻` at the heel strike (rad/s).
    pub theta_dot_minus: f64,
    /// The next step's start, after the impact with push-off.
    pub next: StepStart,
    /// `2 l sin θ⁻` (m).
    pub step_length: f64,
    /// Step length over step time (m/s).
    pub speed: f64,
    /// The strike condition's residual at the reported instant: `φ − 2θ`
    /// (spring) or `θ − φ_T/2` (servo).
    pub strike_gap: f64,
    /// Work done by the hip over the step (J): `∫ τ φ̇ dt` for the servo,
    /// the spring's loss of potential energy for the spring.
    pub hip_work: f64,
    /// Largest hip torque `|τ|` at the integrator's points (N·m).
    pub peak_torque: f64,
    /// Right-hand-side evaluations spent on the step.
    pub evals: u64,
}

/// What a step led to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum StepOutcome {
    /// A heel strike: reward 1.
    Walked(StepReport),
    /// A fall: reward 0, the episode is over.
    Fell {
        /// Which fall.
        kind: FallKind,
        /// Time into the step (s).
        time: f64,
    },
}

impl StepOutcome {
    /// The paper's reward: 1 for a completed step, 0 for a fall.
    pub fn reward(&self) -> f64 {
        match self {
            StepOutcome::Walked(_) => 1.0,
            StepOutcome::Fell { .. } => 0.0,
        }
    }
}

/// How a swing phase ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SwingEnd {
    /// Heel strike at time `t` with state `y`.
    Strike {
        /// Time into the step.
        t: f64,
        /// State at the strike.
        y: State,
    },
    /// A fall at time `t`.
    Fall {
        /// Which fall.
        kind: FallKind,
        /// Time into the step.
        t: f64,
    },
}

/// Integrates one swing phase from `y0` until the heel strike (docs/MODEL.md, "The spring hip":
/// the first crossing of `φ − 2θ` from positive to non-positive while
/// `θ > θ_min`) or a fall. `observe` sees every accepted integrator step.
/// Returns the end and the number of right-hand-side evaluations.
pub fn swing(
    cfg: &WalkerConfig,
    field: &Swing,
    y0: State,
    mut observe: impl FnMut(&ode::Step),
) -> Result<(SwingEnd, u64), WalkerError> {
    let tol = Tolerance {
        rtol: cfg.rtol,
        atol: cfg.atol,
    };
    let f = |y: &State| field.rhs(y);
    let mut end = None;
    let mut extra = 0u64;
    let mut last_t = 0.0;
    let evals = ode::integrate(&f, 0.0, y0, H0, H_MAX, tol, |s| {
        last_t = s.t1();
        let ya = s.rcont_start();
        let (ga, gb) = (strike_gap(ya), strike_gap(&s.y1));
        if ga > 0.0 && gb <= 0.0 {
            let (t, y, n) = refine_strike(&f, s, tol);
            extra += n;
            if y[0] > cfg.theta_min {
                observe(s);
                end = Some(if y[0] >= cfg.theta_fall {
                    SwingEnd::Fall {
                        kind: FallKind::Forward,
                        t,
                    }
                } else {
                    SwingEnd::Strike { t, y }
                });
                return false;
            }
        }
        observe(s);
        let y = &s.y1;
        let kind = if y[0] >= cfg.theta_fall {
            Some(FallKind::Forward)
        } else if y[0] < 0.0 && y[1] <= 0.0 {
            Some(FallKind::Backward)
        } else if s.t1() > cfg.max_step_time {
            Some(FallKind::Timeout)
        } else {
            None
        };
        if let Some(kind) = kind {
            end = Some(SwingEnd::Fall { kind, t: s.t1() });
            return false;
        }
        true
    });
    match (evals, end) {
        (Some(n), Some(end)) => Ok((end, n + extra)),
        _ => Err(WalkerError::Integration { t: last_t }),
    }
}

/// Locates the root of `φ − 2θ` inside an accepted step (see
/// [`ode::locate`]).
fn refine_strike<F>(f: &F, s: &ode::Step, tol: Tolerance) -> (f64, State, u64)
where
    F: Fn(&State) -> State,
{
    ode::locate(f, s, tol, 4, strike_gap, strike_gap_rate, GAP_TOL)
}

/// One simulated biped, stepped at the step level.
#[derive(Debug, Clone)]
pub struct Walker {
    cfg: WalkerConfig,
    rng: ChaCha8Rng,
    start: StepStart,
    fallen: bool,
}

impl Walker {
    /// A walker at the default reset (`θ = −α/2`, `θ̇ = 1.25`, seed 0).
    pub fn new(cfg: WalkerConfig) -> Result<Self, WalkerError> {
        cfg.validate()?;
        let start = StepStart {
            theta: -cfg.alpha / 2.0,
            theta_dot: 1.25,
        };
        Ok(Self {
            cfg,
            rng: ChaCha8Rng::seed_from_u64(0),
            start,
            fallen: false,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &WalkerConfig {
        &self.cfg
    }

    /// Resets to `θ = −α/2`, `θ̇ = θ̇₀` and reseeds the disturbance generator.
    pub fn reset(&mut self, seed: u64, theta_dot0: f64) -> Result<StepStart, WalkerError> {
        self.reset_at(seed, -self.cfg.alpha / 2.0, theta_dot0)
    }

    /// Resets to any double-support state with `θ < 0`.
    pub fn reset_at(
        &mut self,
        seed: u64,
        theta: f64,
        theta_dot: f64,
    ) -> Result<StepStart, WalkerError> {
        if !(theta.is_finite() && theta < 0.0 && theta > -std::f64::consts::FRAC_PI_2) {
            return Err(WalkerError::State(format!(
                "reset θ must be finite and in (−π/2, 0), got {theta}"
            )));
        }
        if !(theta_dot.is_finite() && theta_dot.abs() <= 100.0) {
            return Err(WalkerError::State(format!(
                "reset θ̇ must be finite and |θ̇| ≤ 100 rad/s, got {theta_dot}"
            )));
        }
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.start = StepStart { theta, theta_dot };
        self.fallen = false;
        Ok(self.start)
    }

    /// The current step start.
    pub fn state(&self) -> StepStart {
        self.start
    }

    /// Whether the episode has ended in a fall.
    pub fn fallen(&self) -> bool {
        self.fallen
    }

    /// Checks an action against the configured ranges.
    pub fn check_action(&self, a: &Action) -> Result<(), WalkerError> {
        for (name, v, r) in [
            ("vp", a.vp, self.cfg.vp),
            ("vk", a.vk, self.cfg.vk),
            ("sa", a.sa, self.cfg.sa_range()),
        ] {
            if !r.contains(v) {
                return Err(WalkerError::ActionOutOfRange {
                    name,
                    value: v,
                    lo: r.lo,
                    hi: r.hi,
                });
            }
        }
        Ok(())
    }

    /// Whether a step with `action` may be taken: not fallen, action in range.
    fn ready(&self, action: &Action) -> Result<(), WalkerError> {
        if self.fallen {
            return Err(WalkerError::Fallen);
        }
        self.check_action(action)
    }

    /// Walks one step with `action`.
    pub fn step(&mut self, action: Action) -> Result<StepOutcome, WalkerError> {
        self.step_observed(action, |_| {})
    }

    /// Walks one step and samples the swing every `dt` seconds (and at its
    /// end), for animation and plots.
    pub fn step_traced(
        &mut self,
        action: Action,
        dt: f64,
        trace: &mut Vec<(f64, State)>,
    ) -> Result<StepOutcome, WalkerError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(WalkerError::State(format!(
                "trace dt must be > 0, got {dt}"
            )));
        }
        let mut springs: Vec<ode::Step> = Vec::new();
        let mut servos: Vec<ode::Step<5>> = Vec::new();
        let out = match self.cfg.hip {
            Hip::Spring => self.step_spring(action, |s| springs.push(s.clone()))?,
            Hip::Servo => self.step_servo(action, |s| servos.push(s.clone()))?,
        };
        let t_end = match out {
            StepOutcome::Walked(r) => r.step_time,
            StepOutcome::Fell { time, .. } => time,
        };
        sample(&springs, dt, t_end, |y| y, trace);
        sample(
            &servos,
            dt,
            t_end,
            |y| State::new(y[0], y[1], y[2], y[3]),
            trace,
        );
        Ok(out)
    }

    fn step_observed(
        &mut self,
        action: Action,
        observe: impl FnMut(&ode::Step),
    ) -> Result<StepOutcome, WalkerError> {
        match self.cfg.hip {
            Hip::Spring => self.step_spring(action, observe),
            Hip::Servo => self.step_servo(action, |_| {}),
        }
    }

    fn step_servo(
        &mut self,
        action: Action,
        observe: impl FnMut(&ode::Step<5>),
    ) -> Result<StepOutcome, WalkerError> {
        self.ready(&action)?;
        let cfg = &self.cfg;
        let l = cfg.leg_length;
        let StepStart { theta, theta_dot } = self.start;
        if l * theta_dot * theta_dot > cfg.gravity * theta.cos() {
            return Ok(self.fall(FallKind::Liftoff, 0.0));
        }
        let target = action.sa;
        let sw = servo::swing(cfg, theta, theta_dot, target, action.vk, observe)
            .ok_or(WalkerError::Integration { t: 0.0 })?;
        let (t, y) = match sw.end {
            ServoEnd::Strike { t, y } => (t, y),
            ServoEnd::Stumble { t } => return Ok(self.fall(FallKind::Stumble, t)),
            ServoEnd::Backward { t } => return Ok(self.fall(FallKind::Backward, t)),
            ServoEnd::Timeout { t } => return Ok(self.fall(FallKind::Timeout, t)),
        };
        let push = self.push(action.vp);
        let (s, c) = target.sin_cos();
        let thd_plus = y[1] * c + push / (self.cfg.hip_mass * l) * s;
        Ok(self.land(
            t,
            (y[0], y[1]),
            StepStart {
                theta: -0.5 * target,
                theta_dot: thd_plus,
            },
            y[0] - 0.5 * target,
            y[4],
            sw.peak_torque,
            sw.evals,
        ))
    }

    /// Ends the episode in a fall of `kind`, `time` into the step.
    fn fall(&mut self, kind: FallKind, time: f64) -> StepOutcome {
        self.fallen = true;
        StepOutcome::Fell { kind, time }
    }

    /// Completes a step that struck at `t` in `(θ⁻, θ̇⁻)`: adds the
    /// velocity noise to the impact's `next` start, moves there and reports.
    #[allow(clippy::too_many_arguments)]
    fn land(
        &mut self,
        t: f64,
        (theta_minus, theta_dot_minus): (f64, f64),
        mut next: StepStart,
        strike_gap: f64,
        hip_work: f64,
        peak_torque: f64,
        evals: u64,
    ) -> StepOutcome {
        if self.cfg.velocity_noise > 0.0 {
            let z: f64 = StandardNormal.sample(&mut self.rng);
            next.theta_dot += self.cfg.velocity_noise * z;
        }
        let step_length = 2.0 * self.cfg.leg_length * theta_minus.sin();
        self.start = next;
        StepOutcome::Walked(StepReport {
            step_time: t,
            theta_minus,
            theta_dot_minus,
            next,
            step_length,
            speed: step_length / t,
            strike_gap,
            hip_work,
            peak_torque,
            evals,
        })
    }

    /// The push `P = M·V_p`, with its noise (clamped at 0: a knee cannot
    /// pull).
    fn push(&mut self, vp: f64) -> f64 {
        let mut push = self.cfg.hip_mass * vp;
        if self.cfg.push_noise > 0.0 {
            let z: f64 = StandardNormal.sample(&mut self.rng);
            push = (push * (1.0 + self.cfg.push_noise * z)).max(0.0);
        }
        push
    }

    fn step_spring(
        &mut self,
        action: Action,
        mut observe: impl FnMut(&ode::Step),
    ) -> Result<StepOutcome, WalkerError> {
        self.ready(&action)?;
        let cfg = &self.cfg;
        let l = cfg.leg_length;
        let k = cfg.foot_mass * l * l * action.vk * action.vk;
        let field = Swing::new(cfg, k, action.sa);
        let y0 = double_support(self.start.theta, self.start.theta_dot);
        let mut peak_torque: f64 = (k * (y0[2] - action.sa)).abs();
        let (end, evals) = swing(cfg, &field, y0, |s| {
            peak_torque = peak_torque.max((k * (s.y1[2] - action.sa)).abs());
            observe(s)
        })?;
        match end {
            SwingEnd::Fall { kind, t } => Ok(self.fall(kind, t)),
            SwingEnd::Strike { t, y } => {
                let push = self.push(action.vp);
                let post = impact(&self.cfg, y[0], y[1], push);
                let next = StepStart {
                    theta: post[0],
                    theta_dot: post[1],
                };
                let hip_work = 0.5 * k * ((y0[2] - action.sa).powi(2) - (y[2] - action.sa).powi(2));
                Ok(self.land(
                    t,
                    (y[0], y[1]),
                    next,
                    strike_gap(&y),
                    hip_work,
                    peak_torque,
                    evals,
                ))
            }
        }
    }
}

/// Samples accepted integrator steps every `dt` (and at `t_end`) into
/// `trace`, as `(θ, θ̇, φ, φ̇)`.
fn sample<const N: usize>(
    steps: &[ode::Step<N>],
    dt: f64,
    t_end: f64,
    to_state: impl Fn(ode::Vector<N>) -> State,
    trace: &mut Vec<(f64, State)>,
) {
    let mut k = 0u64;
    for s in steps {
        loop {
            let t = k as f64 * dt;
            if t > s.t1() || t > t_end {
                break;
            }
            trace.push((t, to_state(s.dense(t))));
            k += 1;
        }
    }
    if let Some(s) = steps.last() {
        trace.push((t_end, to_state(s.dense(t_end.min(s.t1())))));
    }
}
