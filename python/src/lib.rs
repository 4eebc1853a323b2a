//! `biped_a3c._native`: the walker crate's step-level simulator for
//! Python, as one episode ([`Walker`]) or N of them stepped in one call
//! ([`VecWalker`]). The Gymnasium classes (`biped_a3c/envs.py`) wrap
//! these; everything physical stays in the `walker` crate, and the
//! observation and the action map are `walker::mdp`'s, the learner's own.
//!
//! Bad input (a wrong shape, a NaN, an unknown option) raises `ValueError`
//! naming it; nothing here panics on what Python passes.

use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyUntypedArrayMethods,
};
use plotters::prelude::*;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use walker::dynamics::double_support;
use walker::{
    pose, Action, ActionRanges, FallKind, Hip, ObsScaling, Range, StepOutcome, StepReport, Variant,
    Walker as Sim, WalkerConfig,
};

/// The learner's defaults (`agent::AgentConfig::default()`): `T_s` shown at
/// an episode's start, and where training resets draw `θ̇₀` from.
const NOMINAL_STEP_TIME: f64 = 0.7;
const RESET_THETA_DOT: (f64, f64) = (1.25, 1.5);

fn bad(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

/// The `[walker]` keys given as JSON (`biped_a3c` passes its `walker`
/// dict so), over the defaults: the Rust config's own keys and types; an
/// unknown key or a wrong value raises `ValueError` naming it.
fn walker_keys(json: Option<&str>) -> PyResult<WalkerConfig> {
    let Some(json) = json else {
        return Ok(WalkerConfig::default());
    };
    let de = &mut serde_json::Deserializer::from_str(json);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        bad(format!("walker: `{key}` {}", e.inner()))
    })
}

/// Everything that configures an episode, checked once.
#[derive(Debug, Clone)]
struct Opts {
    cfg: WalkerConfig,
    variant: Variant,
    obs: ObsScaling,
    ranges: ActionRanges,
    max_steps: u64,
    reset_theta_dot: Range,
}

impl Opts {
    fn new(
        hip: &str,
        variant: &str,
        max_steps: u64,
        velocity_noise: f64,
        push_noise: f64,
        reset_theta_dot: (f64, f64),
        walker: Option<&str>,
    ) -> PyResult<Self> {
        let base = walker_keys(walker)?;
        let hip = match hip {
            "servo" => Hip::Servo,
            "spring" => Hip::Spring,
            other => {
                return Err(bad(format!(
                    "hip must be \"servo\" or \"spring\", got {other:?}"
                )))
            }
        };
        let variant = Variant::parse(&variant.to_ascii_lowercase()).ok_or_else(|| {
            bad(format!(
                "variant must be one of \"s1\", \"s2\", \"s3\", \"s4\", got {variant:?}"
            ))
        })?;
        if max_steps == 0 {
            return Err(bad("max_steps must be at least 1"));
        }
        for (name, v) in [
            ("velocity_noise", velocity_noise),
            ("push_noise", push_noise),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(format!("{name} must be a finite number >= 0, got {v}")));
            }
        }
        let (lo, hi) = reset_theta_dot;
        if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi && hi <= 10.0) {
            return Err(bad(format!(
                "reset_theta_dot must be (lo, hi) with 0 <= lo <= hi <= 10 rad/s, got ({lo}, {hi})"
            )));
        }
        let cfg = WalkerConfig {
            hip,
            velocity_noise,
            push_noise,
            ..base
        };
        cfg.validate().map_err(|e| bad(e.to_string()))?;
        Ok(Self {
            ranges: ActionRanges::of(&cfg),
            cfg,
            variant,
            obs: ObsScaling::default(),
            max_steps,
            reset_theta_dot: Range::new(lo, hi),
        })
    }
}

/// What the last step did, for `info` and for drawing.
#[derive(Debug, Clone, Copy)]
enum Last {
    Reset,
    Walked(StepReport, Action),
    Fell(FallKind, f64, Action),
}

/// One walker as an episode: reset, step with `[−1, 1]` units, the scaled
/// observation, the step limit.
#[derive(Debug, Clone)]
struct Episode {
    opts: Opts,
    sim: Sim,
    /// Draws `θ̇₀` and the simulator's disturbance seed at each reset.
    rng: ChaCha8Rng,
    last_step_time: f64,
    steps: u64,
    done: bool,
    /// The stance foot's x (m), for drawing.
    x0: f64,
    last: Last,
}

/// A step's result.
#[derive(Debug, Clone, Copy)]
struct Stepped {
    reward: f64,
    terminated: bool,
    truncated: bool,
}

impl Episode {
    fn new(opts: Opts) -> PyResult<Self> {
        let sim = Sim::new(opts.cfg.clone()).map_err(|e| bad(e.to_string()))?;
        Ok(Self {
            opts,
            sim,
            rng: ChaCha8Rng::seed_from_u64(0),
            last_step_time: NOMINAL_STEP_TIME,
            steps: 0,
            done: true,
            x0: 0.0,
            last: Last::Reset,
        })
    }

    fn seed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// A new episode from `θ = −α/2` and `θ̇₀` (drawn from
    /// `reset_theta_dot` when not given); the simulator's disturbances are
    /// seeded from the episode generator.
    fn reset(&mut self, theta_dot0: Option<f64>) -> PyResult<()> {
        let r = self.opts.reset_theta_dot;
        let drawn: f64 = self.rng.random_range(0.0..=1.0);
        let sim_seed: u64 = self.rng.random();
        let thd = theta_dot0.unwrap_or(r.lo + drawn * (r.hi - r.lo));
        self.sim
            .reset(sim_seed, thd)
            .map_err(|e| bad(format!("theta_dot0: {e}")))?;
        self.last_step_time = NOMINAL_STEP_TIME;
        self.steps = 0;
        self.done = false;
        self.x0 = 0.0;
        self.last = Last::Reset;
        Ok(())
    }

    fn observe_into(&self, out: &mut [f64]) {
        self.opts.obs.observe_into(
            self.opts.variant,
            self.sim.state(),
            self.last_step_time,
            out,
        );
    }

    /// Checks `u` (length, finiteness) without stepping.
    fn check(&self, u: &[f64]) -> Result<(), String> {
        let n = self.opts.variant.act_dim();
        if u.len() != n {
            return Err(format!(
                "the action must have {n} numbers for variant {}, got {}",
                self.opts.variant.as_str(),
                u.len()
            ));
        }
        if let Some(i) = u.iter().position(|x| !x.is_finite()) {
            return Err(format!(
                "action[{i}] is {}: actions must be finite numbers in [-1, 1]",
                u[i]
            ));
        }
        if self.done {
            return Err("the episode is over (or was never started): call reset() first".into());
        }
        Ok(())
    }

    fn step(&mut self, u: &[f64]) -> PyResult<Stepped> {
        self.check(u).map_err(bad)?;
        self.step_checked(u)
    }

    /// [`Episode::step`] for an action [`Episode::check`] has passed.
    fn step_checked(&mut self, u: &[f64]) -> PyResult<Stepped> {
        let action = self.opts.ranges.to_action(self.opts.variant, u);
        let out = self
            .sim
            .step(action)
            .map_err(|e| PyRuntimeError::new_err(format!("the simulator failed: {e}")))?;
        self.steps += 1;
        let terminated = match out {
            StepOutcome::Walked(r) => {
                self.last_step_time = r.step_time;
                self.x0 += r.step_length;
                self.last = Last::Walked(r, action);
                false
            }
            StepOutcome::Fell { kind, time } => {
                self.last = Last::Fell(kind, time, action);
                true
            }
        };
        let truncated = !terminated && self.steps >= self.opts.max_steps;
        self.done = terminated || truncated;
        Ok(Stepped {
            reward: out.reward(),
            terminated,
            truncated,
        })
    }

    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let s = self.sim.state();
        d.set_item("theta", s.theta)?;
        d.set_item("theta_dot", s.theta_dot)?;
        d.set_item("steps", self.steps)?;
        let action = match self.last {
            Last::Reset => None,
            Last::Walked(r, a) => {
                d.set_item("step_time", r.step_time)?;
                d.set_item("theta_minus", r.theta_minus)?;
                d.set_item("theta_dot_minus", r.theta_dot_minus)?;
                d.set_item("theta_dot_plus", r.next.theta_dot)?;
                d.set_item("step_length", r.step_length)?;
                d.set_item("speed", r.speed)?;
                d.set_item("hip_work", r.hip_work)?;
                d.set_item("peak_torque", r.peak_torque)?;
                Some(a)
            }
            Last::Fell(kind, time, a) => {
                d.set_item("fell", kind.as_str())?;
                d.set_item("fall_time", time)?;
                Some(a)
            }
        };
        if let Some(a) = action {
            d.set_item("vp", a.vp)?;
            d.set_item("vk", a.vk)?;
            d.set_item("sa", a.sa)?;
        }
        Ok(d)
    }

    /// The robot at the current step start (both feet down), the camera on
    /// the hip, as `height × width × 3` RGB bytes: one leg blue, the other
    /// orange (the blue one is the stance leg at the start and after every
    /// even number of steps), both red after a fall; ground ticks every
    /// 10 cm, which move back as the robot walks.
    fn draw(&self, width: u32, height: u32) -> PyResult<Vec<u8>> {
        if !(16..=4096).contains(&width) || !(16..=4096).contains(&height) {
            return Err(bad(format!(
                "render size must be 16..=4096 pixels each way, got {width}×{height}"
            )));
        }
        let l = self.opts.cfg.leg_length;
        let s = self.sim.state();
        let p = pose(l, self.x0, &double_support(s.theta, s.theta_dot));
        let mut buf = vec![255u8; width as usize * height as usize * 3];
        let failed = |e: String| PyRuntimeError::new_err(format!("drawing failed: {e}"));
        {
            let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
            // a leg and a half above the ground fills the height
            let scale = height as f64 / (1.6 * l);
            let ground = height as f64 * 0.85;
            let (cx, hx) = (width as f64 / 2.0, p.hip.0);
            let px =
                |(x, y): (f64, f64)| ((cx + (x - hx) * scale) as i32, (ground - y * scale) as i32);
            let grey = RGBColor(120, 120, 120);
            root.draw(&PathElement::new(
                vec![(0, ground as i32), (width as i32, ground as i32)],
                grey.stroke_width(2),
            ))
            .map_err(|e| failed(e.to_string()))?;
            let half = cx / scale;
            let first = ((hx - half) / 0.1).floor() as i64;
            let last = ((hx + half) / 0.1).ceil() as i64;
            for k in first..=last {
                let (x, y) = px((k as f64 * 0.1, 0.0));
                root.draw(&PathElement::new(
                    vec![(x, y), (x, y + 8)],
                    grey.stroke_width(1),
                ))
                .map_err(|e| failed(e.to_string()))?;
            }
            let fell = matches!(self.last, Last::Fell(..));
            // each leg keeps its colour: they swap roles at every strike
            let (blue, orange) = (RGBColor(31, 119, 180), RGBColor(255, 127, 14));
            let (stance, swing) = if fell {
                (RGBColor(200, 30, 30), RGBColor(200, 30, 30))
            } else if self.steps.is_multiple_of(2) {
                (blue, orange)
            } else {
                (orange, blue)
            };
            let w = (height / 60).max(2);
            root.draw(&PathElement::new(
                vec![px(p.stance_foot), px(p.hip)],
                stance.stroke_width(w),
            ))
            .map_err(|e| failed(e.to_string()))?;
            root.draw(&PathElement::new(
                vec![px(p.hip), px(p.swing_foot)],
                swing.stroke_width(w),
            ))
            .map_err(|e| failed(e.to_string()))?;
            root.draw(&Circle::new(
                px(p.hip),
                (height / 30).max(3),
                BLACK.filled(),
            ))
            .map_err(|e| failed(e.to_string()))?;
            root.present().map_err(|e| failed(e.to_string()))?;
        }
        Ok(buf)
    }
}

/// One walker (see the module doc). Arguments: `hip` ("servo" or
/// "spring"), `variant` ("s1".."s4"), `max_steps`, `velocity_noise`
/// (rad/s), `push_noise` (relative), `reset_theta_dot` ((lo, hi) rad/s).
#[pyclass(module = "biped_a3c._native")]
#[derive(Debug)]
struct Walker {
    ep: Episode,
}

#[pymethods]
impl Walker {
    #[new]
    #[pyo3(signature = (hip="servo", variant="s4", max_steps=150, velocity_noise=0.0, push_noise=0.0, reset_theta_dot=RESET_THETA_DOT, walker=None))]
    fn new(
        hip: &str,
        variant: &str,
        max_steps: u64,
        velocity_noise: f64,
        push_noise: f64,
        reset_theta_dot: (f64, f64),
        walker: Option<&str>,
    ) -> PyResult<Self> {
        let opts = Opts::new(
            hip,
            variant,
            max_steps,
            velocity_noise,
            push_noise,
            reset_theta_dot,
            walker,
        )?;
        Ok(Self {
            ep: Episode::new(opts)?,
        })
    }

    /// Length of the observation.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.ep.opts.variant.obs_dim()
    }

    /// Length of the action.
    #[getter]
    fn act_dim(&self) -> usize {
        self.ep.opts.variant.act_dim()
    }

    /// Reseeds the episode generator (θ̇₀ and the disturbances' seed).
    fn seed(&mut self, seed: u64) {
        self.ep.seed(seed);
    }

    /// Starts an episode; returns the observation.
    #[pyo3(signature = (theta_dot0=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        theta_dot0: Option<f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.ep.reset(theta_dot0)?;
        let mut o = vec![0.0; self.ep.opts.variant.obs_dim()];
        self.ep.observe_into(&mut o);
        Ok(o.into_pyarray(py))
    }

    /// One step with `action` (float64, `[−1, 1]` units, clipped): returns
    /// `(observation, reward, terminated, truncated, info)`.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f64>>,
        f64,
        bool,
        bool,
        Bound<'py, PyDict>,
    )> {
        let u = action
            .as_slice()
            .map_err(|_| bad("the action must be a contiguous 1-D float64 array"))?;
        let s = self.ep.step(u)?;
        let mut o = vec![0.0; self.ep.opts.variant.obs_dim()];
        self.ep.observe_into(&mut o);
        Ok((
            o.into_pyarray(py),
            s.reward,
            s.terminated,
            s.truncated,
            self.ep.info(py)?,
        ))
    }

    /// The info dict of the last reset or step.
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.ep.info(py)
    }

    /// A drawn frame: `height × width × 3` RGB bytes.
    #[pyo3(signature = (width=480, height=320))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        width: u32,
        height: u32,
    ) -> PyResult<Bound<'py, PyBytes>> {
        Ok(PyBytes::new(py, &self.ep.draw(width, height)?))
    }
}

/// N walkers stepped in one call, with Gymnasium's next-step autoreset: a
/// walker whose episode ended is reset by the following `step` (its
/// action ignored; reward 0, not terminated, not truncated), from its own
/// episode generator, exactly as a single `Walker` reset without a seed.
#[pyclass(module = "biped_a3c._native")]
#[derive(Debug)]
struct VecWalker {
    eps: Vec<Episode>,
}

#[pymethods]
impl VecWalker {
    #[new]
    #[pyo3(signature = (num_envs, hip="servo", variant="s4", max_steps=150, velocity_noise=0.0, push_noise=0.0, reset_theta_dot=RESET_THETA_DOT, walker=None))]
    // the keyword arguments Python passes, one each
    #[allow(clippy::too_many_arguments)]
    fn new(
        num_envs: usize,
        hip: &str,
        variant: &str,
        max_steps: u64,
        velocity_noise: f64,
        push_noise: f64,
        reset_theta_dot: (f64, f64),
        walker: Option<&str>,
    ) -> PyResult<Self> {
        if !(1..=1 << 20).contains(&num_envs) {
            return Err(bad(format!(
                "num_envs must be in 1..=1048576, got {num_envs}"
            )));
        }
        let opts = Opts::new(
            hip,
            variant,
            max_steps,
            velocity_noise,
            push_noise,
            reset_theta_dot,
            walker,
        )?;
        let one = Episode::new(opts)?;
        Ok(Self {
            eps: vec![one; num_envs],
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.eps.len()
    }

    /// Reseeds each walker's episode generator.
    fn seed(&mut self, seeds: Vec<u64>) -> PyResult<()> {
        if seeds.len() != self.eps.len() {
            return Err(bad(format!(
                "{} seeds for {} walkers",
                seeds.len(),
                self.eps.len()
            )));
        }
        for (e, s) in self.eps.iter_mut().zip(seeds) {
            e.seed(s);
        }
        Ok(())
    }

    /// Starts every walker's episode; returns the `(N, obs_dim)` observations.
    #[pyo3(signature = (theta_dot0=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        theta_dot0: Option<f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        for e in &mut self.eps {
            e.reset(theta_dot0)?;
        }
        self.observations(py)
    }

    /// One step of every walker with `actions` (`(N, act_dim)` float64):
    /// returns `(observations, rewards, terminated, truncated)`. Bad input
    /// is refused before any walker moves.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
    )> {
        let n = self.eps.len();
        let d = self.eps[0].opts.variant.act_dim();
        let shape = actions.shape();
        if shape != [n, d] {
            return Err(bad(format!(
                "actions must have shape ({n}, {d}), got {shape:?}"
            )));
        }
        let u = actions
            .as_slice()
            .map_err(|_| bad("actions must be a C-contiguous float64 array"))?;
        for (i, (e, a)) in self.eps.iter().zip(u.chunks_exact(d)).enumerate() {
            if !e.done {
                e.check(a)
                    .map_err(|err| bad(format!("walker {i}: {err}")))?;
            }
        }
        let (mut rew, mut term, mut trunc) = (vec![0.0; n], vec![false; n], vec![false; n]);
        for (i, (e, a)) in self.eps.iter_mut().zip(u.chunks_exact(d)).enumerate() {
            if e.done {
                e.reset(None)?;
            } else {
                let s = e.step_checked(a)?;
                (rew[i], term[i], trunc[i]) = (s.reward, s.terminated, s.truncated);
            }
        }
        Ok((
            self.observations(py)?,
            rew.into_pyarray(py),
            term.into_pyarray(py),
            trunc.into_pyarray(py),
        ))
    }

    /// The info dict of walker `i`'s last reset or step.
    fn info<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyDict>> {
        self.eps
            .get(i)
            .ok_or_else(|| bad(format!("walker {i} of {}", self.eps.len())))?
            .info(py)
    }

    /// Walker `i`'s frame: `height × width × 3` RGB bytes.
    #[pyo3(signature = (i, width=480, height=320))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        i: usize,
        width: u32,
        height: u32,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let e = self
            .eps
            .get(i)
            .ok_or_else(|| bad(format!("walker {i} of {}", self.eps.len())))?;
        Ok(PyBytes::new(py, &e.draw(width, height)?))
    }
}

impl VecWalker {
    fn observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let d = self.eps[0].opts.variant.obs_dim();
        let mut o = vec![0.0; self.eps.len() * d];
        for (e, out) in self.eps.iter().zip(o.chunks_exact_mut(d)) {
            e.observe_into(out);
        }
        o.into_pyarray(py).reshape([self.eps.len(), d])
    }
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Walker>()?;
    m.add_class::<VecWalker>()?;
    Ok(())
}
