//! The optimal controller of the servo robot with a fixed strike angle
//! under disturbance, by dynamic programming over a grid of `θ̇`
//! (docs/MODEL.md, "The optimum"; Byl and Tedrake's metastable walking).
//!
//! Every step of that robot starts at `θ = −α/2`, so its state at a step
//! start is `θ̇` alone. The action `(V_p, V_k)` is held for the step. The
//! swing is deterministic and does not depend on `V_p`: from `θ̇` under
//! `V_k` it strikes with `θ̇⁻`, or falls (stumble, backward, timeout). The
//! impact gives `θ̇⁺ = cos α · θ̇⁻ + (sin α / l) · max(0, V_p (1 + σ_p z₁))
//! + σ_v z₂` with independent standard normals `z₁, z₂`, which is the
//! walker's disturbance model. A next `θ̇` at or below 0 falls backward at
//! the next step, one above `√(g cos(α/2) / l)` lifts off: both are falls.
//!
//! So the step-to-step map is a Markov chain on `θ̇`, and the mean number
//! of steps before a fall (the mean first-passage time) under the best
//! stationary policy solves `V(θ̇) = max_a 1{walks}(1 + E[V(θ̇⁺)])`.
//!
//! - [`tabulate`] takes the deterministic step with the walker itself
//!   ([`walker::Walker::step`], noise off) from each cell's centre for each
//!   `V_k` of the grid.
//! - [`Kernel`] gives the law of `θ̇⁺` in closed form: the push's clamp at 0
//!   is the bivariate normal CDF (`owens-t`), the rest normal CDFs; the
//!   mass of a cell is the difference of the CDF at its edges.
//! - [`policy_iteration`] solves the chain: each policy exactly, by the
//!   absorbing chain's linear solve `(I − Q) V = w`; each improvement over
//!   the whole action grid, ranked by an interpolated expectation and then
//!   decided exactly among the best candidates and the current action, so
//!   that no iteration makes the policy worse.
//! - [`capped`] gives the mean and standard deviation of `min(T, cap)`, the
//!   figure `biped eval` measures with a cap, by doubling powers of `Q`.
//!
//! The approximation is the grid: the chain sees each `θ̇` as its cell's
//! centre. [`converge`] halves every spacing (state and actions) until the
//! figure moves by less than a tolerance, and `biped optimum` has the
//! simulator walk the table the DP chose, which is the check that matters.

use std::time::Instant;

use anyhow::{bail, Context, Result};
use nalgebra::{DMatrix, DVector};
use owens_t::{biv_norm_inner, BivNormArg, BivNormRho};
use serde::Serialize;
use statrs::function::erf::erfc;
use walker::{Action, FallKind, StepOutcome, Walker, WalkerConfig};

/// Cells of the `θ̇` grid at level 0; each level doubles them.
pub const BASE_CELLS: usize = 50;
/// Spacing of the `V_k` grid at level 0 (rad/s); each level halves it.
pub const BASE_VK_STEP: f64 = 1.0;
/// Spacing of the `V_p` grid at level 0 (m/s); each level halves it.
pub const BASE_VP_STEP: f64 = 0.1;
/// The kernel's band: cells farther than this many standard deviations
/// from the mean of `θ̇⁺` get no mass (each tail below `Φ(−9) ≈ 1e-19`).
const BAND_SD: f64 = 9.0;
/// Candidates of each state's improvement that are decided exactly.
const CANDIDATES: usize = 6;
/// The interpolated expectation's nodes per cell width.
const NODES_PER_CELL: usize = 4;
/// Above this the mean first passage is reported as unbounded: the
/// condition of `(I − Q)` is about the passage itself, so f64's 1e-16 leaves
/// the solve no accurate digit much beyond 1e12.
pub const UNBOUNDED: f64 = 1e12;

/// The `θ̇` at or above which a step start lifts off: `l θ̇² = g cos(α/2)`.
pub fn liftoff(w: &WalkerConfig) -> f64 {
    (w.gravity * (0.5 * w.alpha).cos() / w.leg_length).sqrt()
}

/// The grids of one level: `cells` cells of `θ̇` on `[0, θ̇_liftoff)`,
/// and the nodes of `V_k` and `V_p` over their whole ranges.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Grid {
    /// The level: spacings are level 0's over `2^level`.
    pub level: u32,
    /// Cells of `θ̇`.
    pub cells: usize,
    /// Lower end of `θ̇` (rad/s): 0.
    pub lo: f64,
    /// Upper end (rad/s): the liftoff speed.
    pub hi: f64,
    /// `V_k` nodes (rad/s).
    pub vk: Vec<f64>,
    /// `V_p` nodes (m/s).
    pub vp: Vec<f64>,
}

fn nodes(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let n = ((hi - lo) / step).round().max(1.0) as usize;
    (0..=n)
        .map(|i| lo + (hi - lo) * i as f64 / n as f64)
        .collect()
}

impl Grid {
    /// The grids of `level` for the robot `w`.
    pub fn at_level(w: &WalkerConfig, level: u32) -> Self {
        let f = f64::from(1u32 << level.min(20));
        Self {
            level,
            cells: BASE_CELLS << level.min(20),
            lo: 0.0,
            hi: liftoff(w),
            vk: nodes(w.vk.lo, w.vk.hi, BASE_VK_STEP / f),
            vp: nodes(w.vp.lo, w.vp.hi, BASE_VP_STEP / f),
        }
    }

    /// A cell's width (rad/s).
    pub fn width(&self) -> f64 {
        (self.hi - self.lo) / self.cells as f64
    }

    /// The centre of cell `i`.
    pub fn center(&self, i: usize) -> f64 {
        self.lo + (i as f64 + 0.5) * self.width()
    }

    /// Edge `j` (`0..=cells`).
    pub fn edge(&self, j: usize) -> f64 {
        self.lo + j as f64 * self.width()
    }

    /// Actions: `V_k` nodes × `V_p` nodes; action `k · vp.len() + p`.
    pub fn actions(&self) -> usize {
        self.vk.len() * self.vp.len()
    }

    /// The `(V_k, V_p)` node indices of an action.
    pub fn split(&self, a: usize) -> (usize, usize) {
        (a / self.vp.len(), a % self.vp.len())
    }
}

/// The deterministic step from a step start.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Step {
    /// A heel strike with this `θ̇⁻` (rad/s).
    Strike(f64),
    /// A fall.
    Fall(FallKind),
}

impl Step {
    /// As a chain's row sees it: walks with probability 1 and strikes at
    /// `θ̇⁻`, or walks with probability 0.
    pub fn walk(self) -> (f64, Option<f64>) {
        match self {
            Step::Strike(t) => (1.0, Some(t)),
            Step::Fall(_) => (0.0, None),
        }
    }
}

/// The walker's step from `θ = −α/2`, `θ̇`, under `V_k` (`V_p` at the low
/// end of its range: it does not change the swing), disturbances off.
pub fn step(w: &WalkerConfig, theta_dot: f64, vk: f64) -> Result<Step> {
    let quiet = WalkerConfig {
        velocity_noise: 0.0,
        push_noise: 0.0,
        ..w.clone()
    };
    let mut walker = Walker::new(quiet)?;
    walker.reset(0, theta_dot)?;
    let action = Action {
        vp: w.vp.lo,
        vk,
        sa: w.sa_absent(),
    };
    Ok(match walker.step(action)? {
        StepOutcome::Walked(r) => Step::Strike(r.theta_dot_minus),
        StepOutcome::Fell { kind, .. } => Step::Fall(kind),
    })
}

/// A cell's step under one `V_k`, as the chain sees it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CellStep {
    /// The fraction of the cell from which the step walks: 1 when it walks
    /// from both edges and the centre, the part up to the fall's boundary
    /// (found by bisection) when one edge falls, 0 when both do or when
    /// only the centre does. The next start's `θ̇` lands nearly uniformly
    /// inside a cell (its spread is many cells wide), so this is the
    /// probability that the step walks from the cell.
    pub walk: f64,
    /// `θ̇⁻` of the step from the middle of the part that walks.
    pub theta_dot_minus: Option<f64>,
}

/// Bisections that locate a fall's boundary inside a cell (to 2⁻⁴⁰ of it).
const BISECTIONS: u32 = 40;

/// The deterministic steps of a grid: from each cell's centre and each
/// edge, and from the reset `θ̇₀`, under each `V_k` node.
#[derive(Debug, Clone, Serialize)]
pub struct StepTable {
    /// The grid.
    pub grid: Grid,
    /// `cells[i · vk.len() + k]`: cell `i` under `V_k` node `k`.
    pub cells: Vec<CellStep>,
    /// `centers[i · vk.len() + k]`: from cell `i`'s centre under `V_k` node `k`.
    pub centers: Vec<Step>,
    /// `edges[j · vk.len() + k]`: from edge `j` under `V_k` node `k`.
    pub edges: Vec<Step>,
    /// The reset `θ̇₀` (rad/s).
    pub theta_dot0: f64,
    /// From `θ̇₀` under each `V_k` node.
    pub start: Vec<Step>,
}

impl StepTable {
    /// Cell `i` under `V_k` node `k`.
    pub fn at(&self, i: usize, k: usize) -> CellStep {
        self.cells[i * self.grid.vk.len() + k]
    }
}

/// The cell between edges `a` and `b` under `V_k` from its centre's and
/// edges' steps: a fall's boundary between the edges is located by
/// bisection.
fn cell_step(
    w: &WalkerConfig,
    (a, b): (f64, f64),
    vk: f64,
    (lo, center, hi): (Step, Step, Step),
) -> Result<CellStep> {
    let strikes = |s: &Step| matches!(s, Step::Strike(_));
    let fell = CellStep {
        walk: 0.0,
        theta_dot_minus: None,
    };
    let (walking, falling) = match (strikes(&lo), strikes(&hi)) {
        (true, true) => {
            return Ok(match center {
                Step::Strike(t) => CellStep {
                    walk: 1.0,
                    theta_dot_minus: Some(t),
                },
                Step::Fall(_) => fell,
            })
        }
        (false, false) => return Ok(fell),
        (true, false) => (a, b),
        (false, true) => (b, a),
    };
    let (mut yes, mut no) = (walking, falling);
    for _ in 0..BISECTIONS {
        let mid = 0.5 * (yes + no);
        if strikes(&step(w, mid, vk)?) {
            yes = mid;
        } else {
            no = mid;
        }
    }
    let part = (yes - walking).abs() / (b - a);
    Ok(match step(w, 0.5 * (walking + yes), vk)? {
        Step::Strike(t) if part > 0.0 => CellStep {
            walk: part.min(1.0),
            theta_dot_minus: Some(t),
        },
        _ => fell,
    })
}

/// Runs `f` over `0..n` on every core, in order of the result. Not rayon's
/// pool: `biped` keeps that at one thread for candle
/// (`process::one_compute_thread`).
fn par_map<T: Send>(n: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let threads = std::thread::available_parallelism()
        .map(|t| t.get())
        .unwrap_or(1)
        .clamp(1, 16);
    let chunk = n.div_ceil(threads).max(1);
    std::thread::scope(|s| {
        let f = &f;
        let handles: Vec<_> = (0..n)
            .step_by(chunk)
            .map(|lo| s.spawn(move || (lo..(lo + chunk).min(n)).map(f).collect::<Vec<T>>()))
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    })
}

/// Tabulates the deterministic step on `grid` for the robot `w`.
pub fn tabulate(w: &WalkerConfig, grid: &Grid, theta_dot0: f64) -> Result<StepTable> {
    let kn = grid.vk.len();
    let at = |n: usize, x: &(dyn Fn(usize) -> f64 + Sync)| {
        par_map(n * kn, |ik| step(w, x(ik / kn), grid.vk[ik % kn]))
            .into_iter()
            .collect::<Result<Vec<_>>>()
    };
    let centers = at(grid.cells, &|i| grid.center(i))?;
    let edges = at(grid.cells + 1, &|j| grid.edge(j))?;
    let cells = par_map(grid.cells * kn, |ik| {
        let (i, k) = (ik / kn, ik % kn);
        let three = (edges[i * kn + k], centers[ik], edges[(i + 1) * kn + k]);
        cell_step(w, (grid.edge(i), grid.edge(i + 1)), grid.vk[k], three)
    })
    .into_iter()
    .collect::<Result<Vec<_>>>()?;
    let start = grid
        .vk
        .iter()
        .map(|&vk| step(w, theta_dot0, vk))
        .collect::<Result<Vec<_>>>()?;
    Ok(StepTable {
        grid: grid.clone(),
        cells,
        centers,
        edges,
        theta_dot0,
        start,
    })
}

/// The disturbances at each impact: `σ_v` (rad/s) on `θ̇⁺`, `σ_p` relative
/// on the push.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Noise {
    /// `σ_v` (rad/s), > 0.
    pub velocity: f64,
    /// `σ_p`, ≥ 0.
    pub push: f64,
}

/// Refuses a noise the chain cannot use.
fn check_noise(noise: Noise) -> Result<()> {
    if !(noise.velocity.is_finite() && noise.velocity > 0.0) {
        bail!(
            "the optimum needs a velocity noise > 0 (got {}): without it the chain is deterministic and a walking policy's first passage is infinite",
            noise.velocity
        );
    }
    if !(noise.push.is_finite() && noise.push >= 0.0) {
        bail!("the push noise must be >= 0, got {}", noise.push);
    }
    Ok(())
}

/// `Φ(x)`.
fn phi(x: f64) -> f64 {
    0.5 * erfc(-x * std::f64::consts::FRAC_1_SQRT_2)
}

/// The law of `D = θ̇⁺ − cos α · θ̇⁻` for one `V_p`: `D = b V_p max(0, 1 +
/// σ_p z₁) + σ_v z₂`, `b = sin α / l`.
#[derive(Debug, Clone, Copy)]
pub struct Spread {
    /// `b V_p`, the push's mean contribution (rad/s).
    pub mean: f64,
    /// `√(σ_v² + (b V_p σ_p)²)`.
    pub sd: f64,
    sv: f64,
    /// `P(1 + σ_p z₁ < 0)`: the push clamped at 0.
    clamped: f64,
    h: BivNormArg,
    rho: BivNormRho,
}

impl Spread {
    /// The spread of `V_p` under `noise` for the robot `w`.
    pub fn new(w: &WalkerConfig, noise: Noise, vp: f64) -> Self {
        let b = w.alpha.sin() / w.leg_length;
        let m = b * vp;
        let spush = m * noise.push;
        let sd = (noise.velocity * noise.velocity + spush * spush).sqrt();
        let (clamped, h) = if spush > 0.0 {
            (phi(-1.0 / noise.push), 1.0 / noise.push)
        } else {
            (0.0, f64::INFINITY)
        };
        Self {
            mean: m,
            sd,
            sv: noise.velocity,
            clamped,
            h: BivNormArg::from(h),
            rho: BivNormRho::from(if sd > 0.0 { spush / sd } else { 0.0 }),
        }
    }

    /// `P(D ≤ d)`. Without the clamp `D` is normal, `N(b V_p, sd²)`; the
    /// clamp moves the mass of `z₁ < −1/σ_p` (with its `σ_v z₂`) to a push
    /// of 0: `Φ(x) − P(z₁ < −h, u < x) + P(z₁ < −h) Φ(d / σ_v)`, with
    /// `u` the standardised unclamped `D`, `x = (d − b V_p)/sd`, `h = 1/σ_p`.
    pub fn cdf(&self, d: f64) -> f64 {
        let x = (d - self.mean) / self.sd;
        let mut f = phi(x);
        if self.clamped > 0.0 {
            // P(z₁ < −h, u < x) = P(−z₁ > h, −u > −x), correlation ρ
            let tail = biv_norm_inner(self.h, BivNormArg::from(-x), self.rho);
            f += self.clamped * phi(d / self.sv) - tail;
        }
        f.clamp(0.0, 1.0)
    }

    /// The range of `d` outside which the CDF is 0 or 1 to `Φ(−9)`.
    pub fn band(&self) -> (f64, f64) {
        let lo = self.mean.min(0.0) - BAND_SD * self.sd;
        (lo, self.mean.max(0.0) + BAND_SD * self.sd)
    }
}

/// One row of the chain: the probability that the step walks, and the
/// masses of the next start's cells given that it does (from cell `first`
/// on).
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// The probability that the step ends in a heel strike.
    pub walk: f64,
    /// The first cell with mass.
    pub first: usize,
    /// The masses of cells `first..first + mass.len()`.
    pub mass: Vec<f64>,
}

impl Row {
    /// The row as a start: its walk probability and its masses on all
    /// `cells` states.
    pub fn landing(&self, cells: usize) -> (f64, DVector<f64>) {
        let mut pi = DVector::zeros(cells);
        for (m, x) in self.mass.iter().enumerate() {
            pi[self.first + m] = *x;
        }
        (self.walk, pi)
    }

    /// The probability that the step, or the next one's start, falls.
    pub fn fall(&self) -> f64 {
        1.0 - self.walk * self.mass.iter().sum::<f64>()
    }
}

/// The chain's kernel on a grid: the law of the next start's cell.
#[derive(Debug, Clone)]
pub struct Kernel {
    grid: Grid,
    cos_alpha: f64,
    spreads: Vec<Spread>,
    /// Per `V_p` node, the CDF at multiples of a quarter cell: `(m₀, F)`
    /// with `F[m] = P(D ≤ (m₀ + m) · width / 4)` over the band.
    quarters: Vec<(i64, Vec<f64>)>,
}

impl Kernel {
    /// The kernel of `grid` for the robot `w` under `noise`; `σ_v` must be > 0.
    pub fn new(w: &WalkerConfig, grid: &Grid, noise: Noise) -> Result<Self> {
        check_noise(noise)?;
        let spreads: Vec<Spread> = grid
            .vp
            .iter()
            .map(|&vp| Spread::new(w, noise, vp))
            .collect();
        let q = grid.width() / NODES_PER_CELL as f64;
        let quarters = spreads
            .iter()
            .map(|s| {
                let (dlo, dhi) = s.band();
                let (m0, m1) = ((dlo / q).floor() as i64, (dhi / q).ceil() as i64);
                (
                    m0,
                    par_map((m1 - m0 + 1) as usize, |m| {
                        s.cdf((m0 + m as i64) as f64 * q)
                    }),
                )
            })
            .collect();
        Ok(Self {
            grid: grid.clone(),
            cos_alpha: w.alpha.cos(),
            spreads,
            quarters,
        })
    }

    /// The spread of `V_p` node `p`.
    pub fn spread(&self, p: usize) -> &Spread {
        &self.spreads[p]
    }

    /// The row of a step that walks with probability `walk` and then
    /// strikes at `θ̇⁻`, with `V_p` node `p`.
    pub fn row(&self, walk: f64, theta_dot_minus: Option<f64>, p: usize) -> Row {
        spread_row(
            &self.grid,
            self.cos_alpha,
            &self.spreads[p],
            walk,
            theta_dot_minus,
        )
    }

    /// The row of a deterministic step (walks with probability 0 or 1).
    pub fn row_of(&self, step: Step, p: usize) -> Row {
        let (walk, thd) = step.walk();
        self.row(walk, thd, p)
    }

    /// `E[V(next)]` for `a = cos α · θ̇⁻ = lo + (n₀ + n) · width / 4`,
    /// `n` in `0..count`, with `V_p` node `p`: the CDF's quarter-cell values
    /// shared by every node.
    fn expect_on_quarters(&self, p: usize, n0: i64, count: usize, v: &[f64]) -> Vec<f64> {
        let (m0, f) = &self.quarters[p];
        let len = f.len() as i64;
        let cdf = |m: i64| {
            let x = m - m0;
            if x < 0 {
                0.0
            } else if x >= len {
                1.0
            } else {
                f[x as usize]
            }
        };
        let quarter = NODES_PER_CELL as i64;
        let cells = v.len() as i64;
        (0..count as i64)
            .map(|n| {
                // edge j minus a is (4j − n₀ − n) quarters
                let shift = n0 + n;
                let j_lo = ((m0 + shift).div_euclid(quarter) - 1).clamp(0, cells);
                let j_hi = ((m0 + len + shift).div_euclid(quarter) + 1).clamp(0, cells);
                let mut sum = 0.0;
                let mut prev = cdf(quarter * j_lo - shift);
                for j in j_lo..j_hi {
                    let next = cdf(quarter * (j + 1) - shift);
                    sum += (next - prev) * v[j as usize];
                    prev = next;
                }
                sum
            })
            .collect()
    }
}

/// The row on `g` of a step that walks with probability `walk` and then
/// strikes at `θ̇⁻`, its impact spread by `s`: the masses between the edges
/// whose CDF is neither 0 nor 1.
fn spread_row(
    g: &Grid,
    cos_alpha: f64,
    s: &Spread,
    walk: f64,
    theta_dot_minus: Option<f64>,
) -> Row {
    let Some(thd) = theta_dot_minus.filter(|_| walk > 0.0) else {
        return Row {
            walk: 0.0,
            first: 0,
            mass: Vec::new(),
        };
    };
    let a = cos_alpha * thd;
    let (dlo, dhi) = s.band();
    let j0 = (((a + dlo - g.lo) / g.width()).floor().max(0.0) as usize).min(g.cells);
    let j1 = (((a + dhi - g.lo) / g.width()).ceil().max(0.0) as usize).min(g.cells);
    let cdf: Vec<f64> = (j0..=j1).map(|j| s.cdf(g.edge(j) - a)).collect();
    let mass: Vec<f64> = cdf.windows(2).map(|c| (c[1] - c[0]).max(0.0)).collect();
    Row {
        walk,
        first: j0,
        mass,
    }
}

/// A chain that policy iteration solves: its states, each policy's rows,
/// and the improvement of a policy against a value.
pub trait Chain: Sync {
    /// Number of states.
    fn states(&self) -> usize;
    /// The row of state `i` under action `a`.
    fn row(&self, i: usize, a: usize) -> Row;
    /// The policy to start from.
    fn initial(&self) -> Vec<usize>;
    /// A best action of each state against the value `v`, each state's
    /// action in `policy` where no action is better.
    fn improve(&self, v: &[f64], policy: &[usize]) -> Vec<usize>;
}

/// `walk · (1 + Σ mass · v)`: an action's value against `v`.
pub fn q_value(row: &Row, v: &[f64]) -> f64 {
    if row.walk == 0.0 {
        return 0.0;
    }
    row.walk
        * (1.0
            + row
                .mass
                .iter()
                .zip(&v[row.first..])
                .map(|(m, x)| m * x)
                .sum::<f64>())
}

/// The transient matrix `Q` (`Q[i][j] = walk · mass`) and the walk
/// vector `w` of a policy.
pub fn transient(chain: &impl Chain, policy: &[usize]) -> (DMatrix<f64>, DVector<f64>) {
    let n = chain.states();
    let rows = par_map(n, |i| chain.row(i, policy[i]));
    let mut q = DMatrix::zeros(n, n);
    let mut w = DVector::zeros(n);
    for (i, r) in rows.iter().enumerate() {
        w[i] = r.walk;
        for (k, m) in r.mass.iter().enumerate() {
            q[(i, r.first + k)] = r.walk * m;
        }
    }
    (q, w)
}

/// The mean steps before a fall from each state under `policy`: the
/// solution of `(I − Q) V = w`. States whose value exceeds [`UNBOUNDED`],
/// or is negative (the solve lost every digit), or where the solve fails,
/// get `f64::INFINITY`.
pub fn evaluate(chain: &impl Chain, policy: &[usize]) -> Vec<f64> {
    let (q, w) = transient(chain, policy);
    let n = q.nrows();
    let a = DMatrix::identity(n, n) - q;
    match a.lu().solve(&w) {
        Some(v) => v
            .iter()
            .map(|&x| {
                // a passage is >= 0: a value below that by more than
                // rounding is a solve that lost every digit, as one above
                // UNBOUNDED is (seen under light, with S1 networks)
                if x.is_finite() && x <= UNBOUNDED && x > -1e-6 {
                    x.max(0.0)
                } else {
                    f64::INFINITY
                }
            })
            .collect(),
        None => vec![f64::INFINITY; n],
    }
}

/// What [`policy_iteration`] found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Solution {
    /// Mean steps before a fall from each state.
    pub value: Vec<f64>,
    /// The action of each state.
    pub policy: Vec<usize>,
    /// Policy evaluations made.
    pub iterations: usize,
    /// Whether the last improvement changed no action.
    pub stable: bool,
}

/// Policy iteration: evaluate, improve every state, until no action
/// changes or `max_iterations` evaluations. A value that is unbounded is
/// improved against [`UNBOUNDED`] in its place.
pub fn policy_iteration(chain: &impl Chain, max_iterations: usize) -> Solution {
    let mut policy = chain.initial();
    let mut iterations = 0;
    loop {
        let t0 = Instant::now();
        let value = evaluate(chain, &policy);
        iterations += 1;
        tracing::debug!(
            iterations,
            seconds = t0.elapsed().as_secs_f64(),
            "policy evaluated"
        );
        let capped: Vec<f64> = value.iter().map(|v| v.min(UNBOUNDED)).collect();
        let next = chain.improve(&capped, &policy);
        tracing::debug!(
            iterations,
            seconds = t0.elapsed().as_secs_f64(),
            "policy improved"
        );
        let stable = next == policy;
        if stable || iterations >= max_iterations {
            let value = if stable {
                value
            } else {
                evaluate(chain, &next)
            };
            return Solution {
                value,
                policy: next,
                iterations,
                stable,
            };
        }
        policy = next;
    }
}

/// The mean and standard deviation of `min(T, cap)`, `T` the completed
/// steps, for a chain that starts with a step that walks with probability
/// `start_walks` and then lands with the masses `start` on the states:
/// `E[min(T, C)] = Σ_{n=1..C} P(T ≥ n)`, `E[min(T, C)²] = Σ (2n − 1) P(T ≥
/// n)`, with `P(T ≥ n) = π₁ Qⁿ⁻² w` summed by doubling powers of `Q`.
pub fn capped(
    q: &DMatrix<f64>,
    w: &DVector<f64>,
    start_walks: f64,
    start: &DVector<f64>,
    cap: u64,
) -> (f64, f64) {
    if cap == 0 || start_walks == 0.0 {
        return (0.0, 0.0);
    }
    // S(n) w = Σ_{m<n} Qᵐ w and R(n) w = Σ_{m<n} m Qᵐ w for n = cap − 1
    let n_total = cap - 1;
    let dim = q.nrows();
    let mut a = DMatrix::<f64>::identity(dim, dim);
    let mut s = DVector::<f64>::zeros(dim);
    let mut r = DVector::<f64>::zeros(dim);
    let mut n: u64 = 0;
    for bit in (0..64).rev() {
        if n > 0 {
            // (n) ⊕ (n): S' = S + Qⁿ S, R' = R + Qⁿ (R + n S)
            let a_s = &a * &s;
            let a_r = &a * (&r + &s * n as f64);
            s += a_s;
            r += a_r;
            a = &a * &a;
            n *= 2;
        }
        if n_total >> bit & 1 == 1 {
            // (n) ⊕ (1): S' = S + Qⁿ w, R' = R + n Qⁿ w
            let a_w = &a * w;
            r += &a_w * n as f64;
            s += a_w;
            a = &a * q;
            n += 1;
        }
    }
    let sum1 = start.dot(&s); // Σ_{n=2..C} P(T ≥ n)
    let sum_n = start.dot(&(&r + &s * 2.0)); // Σ_{n=2..C} n P(T ≥ n)
    let mean = start_walks * (1.0 + sum1);
    let second = start_walks * (1.0 + 2.0 * sum_n - sum1);
    (mean, (second - mean * mean).max(0.0).sqrt())
}

/// The biped's chain on one grid under one disturbance.
#[derive(Debug)]
pub struct BipedChain {
    /// The deterministic steps.
    pub table: StepTable,
    /// The kernel.
    pub kernel: Kernel,
}

impl BipedChain {
    /// Tabulates the steps of `grid` and builds its kernel.
    pub fn new(w: &WalkerConfig, grid: &Grid, noise: Noise, theta_dot0: f64) -> Result<Self> {
        Ok(Self {
            kernel: Kernel::new(w, grid, noise)?,
            table: tabulate(w, grid, theta_dot0)?,
        })
    }

    fn grid(&self) -> &Grid {
        &self.table.grid
    }

    /// `E[V(next)]` of each `V_p` node at every quarter cell of `a = cos α
    /// θ̇⁻` over the range the steps reach, to rank the actions of an
    /// improvement by interpolation.
    fn ranker(&self, v: &[f64]) -> Ranker {
        let g = self.grid();
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let reached = self.table.cells.iter().filter_map(|c| c.theta_dot_minus);
        let started = self.table.start.iter().filter_map(|s| match s {
            Step::Strike(t) => Some(*t),
            Step::Fall(_) => None,
        });
        for t in reached.chain(started) {
            let a = self.kernel.cos_alpha * t;
            lo = lo.min(a);
            hi = hi.max(a);
        }
        let step = g.width() / NODES_PER_CELL as f64;
        if lo > hi {
            return Ranker {
                lo: g.lo,
                step,
                values: vec![Vec::new(); g.vp.len()],
            };
        }
        let n0 = ((lo - g.lo) / step).floor() as i64;
        let count = ((hi - g.lo) / step).ceil() as i64 - n0 + 2;
        let values = par_map(g.vp.len(), |p| {
            self.kernel.expect_on_quarters(p, n0, count as usize, v)
        });
        Ranker {
            lo: g.lo + n0 as f64 * step,
            step,
            values,
        }
    }
}

/// Interpolated expectations (see [`BipedChain::ranker`]).
struct Ranker {
    lo: f64,
    step: f64,
    values: Vec<Vec<f64>>,
}

impl Ranker {
    fn at(&self, a: f64, p: usize) -> f64 {
        let vs = &self.values[p];
        if vs.is_empty() {
            return 0.0;
        }
        let x = ((a - self.lo) / self.step).max(0.0);
        let m = (x as usize).min(vs.len() - 2);
        let f = (x - m as f64).min(1.0);
        vs[m] * (1.0 - f) + vs[m + 1] * f
    }
}

impl BipedChain {
    /// The policy to start from: in each cell the action most likely to
    /// walk the step and land inside the grid (an improvement against
    /// `V ≡ 1`).
    fn initial(&self) -> Vec<usize> {
        let ones = vec![1.0; self.grid().cells];
        Chain::improve(self, &ones, &vec![0; self.grid().cells])
    }

    /// Solves the chain by policy iteration.
    pub fn solve(&self, max_iterations: usize) -> Solution {
        policy_iteration(self, max_iterations)
    }

    /// A best action of cell `i` against `v`: every action ranked by
    /// `ranker`, the best [`CANDIDATES`] and `current` decided exactly.
    fn improve_cell(&self, ranker: &Ranker, i: usize, v: &[f64], current: usize) -> usize {
        let g = self.grid();
        let cos_a = self.kernel.cos_alpha;
        let mut ranked: Vec<(f64, usize)> = Vec::with_capacity(g.actions());
        for k in 0..g.vk.len() {
            let c = self.table.at(i, k);
            if let Some(t) = c.theta_dot_minus.filter(|_| c.walk > 0.0) {
                for p in 0..g.vp.len() {
                    let score = c.walk * (1.0 + ranker.at(cos_a * t, p));
                    ranked.push((score, k * g.vp.len() + p));
                }
            }
        }
        if ranked.is_empty() {
            return current;
        }
        let keep = CANDIDATES.min(ranked.len());
        ranked.select_nth_unstable_by(keep - 1, |x, y| y.0.total_cmp(&x.0));
        let exact = |a: usize| q_value(&self.row(i, a), v);
        let mut best = (exact(current), current);
        for &(_, a) in &ranked[..keep] {
            let q = exact(a);
            if q > best.0 * (1.0 + 1e-12) {
                best = (q, a);
            }
        }
        best.1
    }

    /// The start: the action of the cell that holds `θ̇₀`, the step from
    /// `θ̇₀` itself; its walk probability (0 or 1) and its masses.
    pub fn start(&self, policy: &[usize]) -> (f64, DVector<f64>) {
        let g = self.grid();
        let cell = (((self.table.theta_dot0 - g.lo) / g.width())
            .floor()
            .max(0.0) as usize)
            .min(g.cells - 1);
        let (k, p) = g.split(policy[cell]);
        self.kernel.row_of(self.table.start[k], p).landing(g.cells)
    }
}

impl Chain for BipedChain {
    fn states(&self) -> usize {
        self.grid().cells
    }

    fn row(&self, i: usize, a: usize) -> Row {
        let (k, p) = self.grid().split(a);
        let c = self.table.at(i, k);
        self.kernel.row(c.walk, c.theta_dot_minus, p)
    }

    fn initial(&self) -> Vec<usize> {
        BipedChain::initial(self)
    }

    fn improve(&self, v: &[f64], policy: &[usize]) -> Vec<usize> {
        let ranker = self.ranker(v);
        par_map(self.grid().cells, |i| {
            self.improve_cell(&ranker, i, v, policy[i])
        })
    }
}

/// One level's optimum.
#[derive(Debug, Clone, Serialize)]
pub struct Level {
    /// The level.
    pub level: u32,
    /// Cells of `θ̇`.
    pub cells: usize,
    /// `V_k` nodes.
    pub vk_nodes: usize,
    /// `V_p` nodes.
    pub vp_nodes: usize,
    /// Mean first passage from the reset `θ̇₀`, uncapped (infinite when
    /// above [`UNBOUNDED`]).
    pub mean_first_passage: f64,
    /// `E[min(T, cap)]` from the reset.
    pub capped_mean: f64,
    /// Its standard deviation.
    pub capped_sd: f64,
    /// The cap.
    pub cap: u64,
    /// Policy evaluations.
    pub iterations: usize,
    /// Whether policy iteration ended with a stable policy.
    pub stable: bool,
    /// The relative change of the figure from the level before.
    pub change: Option<f64>,
    /// Wall time of the level (s).
    pub seconds: f64,
}

/// One level solved: the figure, the chain and its solution.
#[derive(Debug)]
pub struct Solved {
    /// The figures.
    pub level: Level,
    /// The chain.
    pub chain: BipedChain,
    /// Its solution.
    pub solution: Solution,
}

impl Solved {
    /// The solution as a table policy for `biped eval`.
    pub fn table_policy(&self, w: &WalkerConfig, note: &str) -> agent::table::TablePolicy {
        let g = self.chain.grid();
        let (vp, vk) = self
            .solution
            .policy
            .iter()
            .map(|&a| {
                let (k, p) = g.split(a);
                (g.vp[p], g.vk[k])
            })
            .unzip();
        agent::table::TablePolicy {
            walker: WalkerConfig {
                velocity_noise: 0.0,
                push_noise: 0.0,
                ..w.clone()
            },
            lo: g.lo,
            hi: g.hi,
            vp,
            vk,
            note: note.into(),
        }
    }
}

/// Most policy evaluations of one level.
pub const MAX_ITERATIONS: usize = 60;

/// Solves one level for the robot `w` under `noise` from the reset `θ̇₀`.
pub fn solve_level(
    w: &WalkerConfig,
    noise: Noise,
    level: u32,
    theta_dot0: f64,
    cap: u64,
) -> Result<Solved> {
    let t0 = Instant::now();
    let grid = Grid::at_level(w, level);
    let chain = BipedChain::new(w, &grid, noise, theta_dot0)
        .with_context(|| format!("cannot tabulate the steps of level {level}"))?;
    tracing::debug!(
        level,
        seconds = t0.elapsed().as_secs_f64(),
        "steps tabulated"
    );
    let solution = chain.solve(MAX_ITERATIONS);
    tracing::debug!(
        level,
        seconds = t0.elapsed().as_secs_f64(),
        "policy iteration done"
    );
    let start = chain.start(&solution.policy);
    let (mfpt, capped_mean, capped_sd) =
        figures(&chain, &solution.policy, &solution.value, start, cap);
    tracing::debug!(
        level,
        seconds = t0.elapsed().as_secs_f64(),
        "capped moments done"
    );
    Ok(Solved {
        level: Level {
            level,
            cells: grid.cells,
            vk_nodes: grid.vk.len(),
            vp_nodes: grid.vp.len(),
            mean_first_passage: mfpt,
            capped_mean,
            capped_sd,
            cap,
            iterations: solution.iterations,
            stable: solution.stable,
            change: None,
            seconds: t0.elapsed().as_secs_f64(),
        },
        chain,
        solution,
    })
}

/// The figures of `policy` on `chain`, its values `value`, from a start that
/// walks with probability `walks` and lands with the masses `pi`: the mean
/// first passage (infinite where a start reaches an unbounded value) and the
/// mean and standard deviation of the passage capped at `cap`.
fn figures(
    chain: &impl Chain,
    policy: &[usize],
    value: &[f64],
    (walks, pi): (f64, DVector<f64>),
    cap: u64,
) -> (f64, f64, f64) {
    let v = DVector::from_iterator(value.len(), value.iter().map(|x| x.min(UNBOUNDED)));
    let unbounded = value
        .iter()
        .zip(pi.iter())
        .any(|(v, p)| v.is_infinite() && *p > 0.0);
    let mfpt = if unbounded {
        f64::INFINITY
    } else {
        walks * (1.0 + pi.dot(&v))
    };
    let (q, wv) = transient(chain, policy);
    let (capped_mean, capped_sd) = capped(&q, &wv, walks, &pi, cap);
    (mfpt, capped_mean, capped_sd)
}

/// What the chain says of one fixed controller (see [`controller_figure`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ChainFigure {
    /// The grid level.
    pub level: u32,
    /// Mean first passage from the reset `θ̇₀`, uncapped (infinite when
    /// above [`UNBOUNDED`]).
    pub mean_first_passage: f64,
    /// `E[min(T, cap)]` from the reset.
    pub capped_mean: f64,
    /// Its standard deviation.
    pub capped_sd: f64,
    /// The cap.
    pub cap: u64,
}

/// The chain of a fixed controller: one row per cell, one action.
struct FixedChain {
    rows: Vec<Row>,
}

impl Chain for FixedChain {
    fn states(&self) -> usize {
        self.rows.len()
    }

    fn row(&self, i: usize, _a: usize) -> Row {
        self.rows[i].clone()
    }

    fn initial(&self) -> Vec<usize> {
        vec![0; self.rows.len()]
    }

    fn improve(&self, _v: &[f64], policy: &[usize]) -> Vec<usize> {
        policy.to_vec()
    }
}

/// The mean first passage of a controller that acts on `θ̇` alone,
/// `act(θ̇) = (V_p, V_k)`, by the chain on the grid of `level` under
/// `noise`: the exact figure of that controller up to the grid, where a
/// simulator's mean over seeds has the spread of the passage itself (under
/// heavy its standard deviation is about a third of its mean). Each cell
/// takes the action at its centre, its step is tabulated as the optimum's
/// (the walker, the fall's boundary by bisection), its impact spread by the
/// same closed form; the first step is from `θ̇₀` with the action there.
pub fn controller_figure(
    w: &WalkerConfig,
    noise: Noise,
    level: u32,
    theta_dot0: f64,
    cap: u64,
    mut act: impl FnMut(f64) -> Result<(f64, f64)>,
) -> Result<ChainFigure> {
    check_noise(noise)?;
    let g = Grid::at_level(w, level);
    let actions = (0..g.cells)
        .map(|i| act(g.center(i)))
        .collect::<Result<Vec<_>>>()?;
    let cos_alpha = w.alpha.cos();
    let rows = par_map(g.cells, |i| -> Result<Row> {
        let (vp, vk) = actions[i];
        let (a, b) = (g.edge(i), g.edge(i + 1));
        let three = (step(w, a, vk)?, step(w, g.center(i), vk)?, step(w, b, vk)?);
        let c = cell_step(w, (a, b), vk, three)?;
        let spread = Spread::new(w, noise, vp);
        Ok(spread_row(
            &g,
            cos_alpha,
            &spread,
            c.walk,
            c.theta_dot_minus,
        ))
    })
    .into_iter()
    .collect::<Result<Vec<_>>>()?;
    let chain = FixedChain { rows };
    let policy = chain.initial();
    let value = evaluate(&chain, &policy);
    let (vp0, vk0) = act(theta_dot0)?;
    let (walk0, thd0) = step(w, theta_dot0, vk0)?.walk();
    let first = spread_row(&g, cos_alpha, &Spread::new(w, noise, vp0), walk0, thd0);
    let (mean_first_passage, capped_mean, capped_sd) =
        figures(&chain, &policy, &value, first.landing(g.cells), cap);
    Ok(ChainFigure {
        level,
        mean_first_passage,
        capped_mean,
        capped_sd,
        cap,
    })
}

/// Levels from `first` on, each halving every spacing, until the figures
/// (the mean first passage and the capped mean) both move by less than
/// `tolerance` (relative) or `max_level` is solved. `on_level` sees each level as it ends. Returns the levels and
/// the last one solved.
pub fn converge(
    w: &WalkerConfig,
    noise: Noise,
    theta_dot0: f64,
    cap: u64,
    (first, max_level): (u32, u32),
    tolerance: f64,
    mut on_level: impl FnMut(&Level),
) -> Result<(Vec<Level>, Solved)> {
    let mut levels: Vec<Level> = Vec::new();
    let mut level = first;
    loop {
        let mut solved = solve_level(w, noise, level, theta_dot0, cap)?;
        if let Some(prev) = levels.last() {
            let rel = |a: f64, b: f64| {
                if a.is_infinite() && b.is_infinite() {
                    0.0
                } else if a.is_infinite() || b.is_infinite() {
                    1.0
                } else if b > 0.0 {
                    (b - a).abs() / b
                } else {
                    0.0
                }
            };
            let l = &solved.level;
            let moved = rel(prev.capped_mean, l.capped_mean)
                .max(rel(prev.mean_first_passage, l.mean_first_passage));
            solved.level.change = Some(if moved.is_finite() { moved } else { 1.0 });
        }
        on_level(&solved.level);
        levels.push(solved.level.clone());
        let done = solved.level.change.is_some_and(|c| c < tolerance);
        if done || level >= max_level {
            return Ok((levels, solved));
        }
        level += 1;
    }
}

/// The steps `controller` walks on `w` (with its disturbances) from `θ̇₀`
/// before a fall, capped at `cap`, for each disturbance seed of `seeds`,
/// on every core; `done` is called after each seed.
pub fn passages(
    controller: &crate::eval::Controller,
    w: &WalkerConfig,
    theta_dot0: f64,
    cap: u64,
    seeds: std::ops::Range<u64>,
    done: &(dyn Fn() + Sync),
) -> Result<Vec<u64>> {
    let first = seeds.start;
    let n = (seeds.end.saturating_sub(seeds.start)) as usize;
    par_map(n, |i| {
        let r = controller.walk(w, theta_dot0, cap, first + i as u64);
        done();
        r.map(|r| r.steps_walked)
    })
    .into_iter()
    .collect()
}

/// How the simulator's capped passages compare with the DP's capped mean.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Agreement {
    /// Whether the passages' 95 % confidence interval of their mean
    /// (Student's t over the seeds, widened by half a step) holds the DP's
    /// capped mean.
    pub within_ci: bool,
    /// `(mean − DP) / (DP's sd / √n)`: how many of the DP's own standard
    /// errors of an `n`-seed mean apart the two are.
    pub z: f64,
}

/// Compares `passages` (steps per seed) with the DP's capped mean and sd.
pub fn agreement(dp_mean: f64, dp_sd: f64, passages: &[f64]) -> Agreement {
    let n = passages.len().max(1) as f64;
    let mean = passages.iter().sum::<f64>() / n;
    // passages are whole steps: half a step is the resolution of a mean
    // whose seeds all reached the cap (an interval of width 0)
    let within_ci = match crate::stats::ci95(passages) {
        Some((m, half)) => (m - dp_mean).abs() <= half + 0.5,
        None => (mean - dp_mean).abs() <= 0.5,
    };
    let se = dp_sd / n.sqrt();
    let z = if se > 0.0 { (mean - dp_mean) / se } else { 0.0 };
    Agreement { within_ci, z }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `biped eval`'s harsh preset for the servo robot.
    const HARSH: Noise = Noise {
        velocity: 0.15,
        push: 0.3,
    };

    /// Gambler's ruin: states 0..n, +1 with probability p, −1 otherwise,
    /// absorbed beyond either end; one action. Its mean duration from
    /// state i is known in closed form.
    struct Ruin {
        n: usize,
        p: f64,
    }

    impl Chain for Ruin {
        fn states(&self) -> usize {
            self.n
        }
        fn row(&self, i: usize, _: usize) -> Row {
            let mut mass = vec![0.0; self.n];
            if i + 1 < self.n {
                mass[i + 1] = self.p;
            }
            if i > 0 {
                mass[i - 1] = 1.0 - self.p;
            }
            Row {
                walk: 1.0,
                first: 0,
                mass,
            }
        }
        fn initial(&self) -> Vec<usize> {
            vec![0; self.n]
        }
        fn improve(&self, _: &[f64], policy: &[usize]) -> Vec<usize> {
            policy.to_vec()
        }
    }

    /// Expected duration of the walk from k in 1..=m before hitting 0 or
    /// m + 1, +1 w.p. p.
    fn duration(k: f64, m: f64, p: f64) -> f64 {
        let q = 1.0 - p;
        if (p - q).abs() < 1e-12 {
            return k * (m + 1.0 - k);
        }
        let r = q / p;
        k / (q - p) - (m + 1.0) / (q - p) * (1.0 - r.powf(k)) / (1.0 - r.powf(m + 1.0))
    }

    #[test]
    fn the_linear_solve_gives_the_ruin_chains_mean_duration() {
        for (n, p) in [(9, 0.5), (30, 0.6), (20, 0.3)] {
            let chain = Ruin { n, p };
            let v = evaluate(&chain, &vec![0; n]);
            for (i, vi) in v.iter().enumerate() {
                let want = duration(i as f64 + 1.0, n as f64, p);
                assert!(
                    (vi - want).abs() < 1e-9 * want,
                    "n {n} p {p} i {i}: {vi} vs {want}"
                );
            }
        }
    }

    /// Two actions per state: stay safe (fall w.p. `f`, else stay) or a
    /// risky one (fall w.p. `2f`): the optimum is `1/f` steps.
    struct TwoActions {
        f: f64,
    }

    impl Chain for TwoActions {
        fn states(&self) -> usize {
            3
        }
        fn row(&self, i: usize, a: usize) -> Row {
            let fall = if a == 0 { 2.0 * self.f } else { self.f };
            let mut mass = vec![0.0; 3];
            mass[i] = 1.0 - fall;
            Row {
                walk: 1.0,
                first: 0,
                mass,
            }
        }
        fn initial(&self) -> Vec<usize> {
            vec![0; 3]
        }
        fn improve(&self, v: &[f64], policy: &[usize]) -> Vec<usize> {
            (0..3)
                .map(|i| {
                    let q = |a| q_value(&self.row(i, a), v);
                    let other = 1 - policy[i];
                    if q(other) > q(policy[i]) {
                        other
                    } else {
                        policy[i]
                    }
                })
                .collect()
        }
    }

    #[test]
    fn policy_iteration_finds_the_safer_action_and_its_passage() {
        let s = policy_iteration(&TwoActions { f: 1e-3 }, 10);
        assert!(s.stable);
        assert_eq!(s.policy, vec![1; 3]);
        for v in &s.value {
            assert!((v - 1e3).abs() < 1e-6, "{v}");
        }
    }

    #[test]
    fn the_capped_moments_match_a_geometric_passage() {
        // survive each step w.p. s: T ~ completed steps, P(T ≥ n) = sⁿ⁻¹ (start walks)
        let s = 0.99;
        let q = DMatrix::from_element(1, 1, s);
        let w = DVector::from_element(1, 1.0);
        let start = DVector::from_element(1, s);
        for cap in [1u64, 2, 7, 100, 1000, 12345] {
            let (m, sd) = capped(&q, &w, 1.0, &start, cap);
            let (mut m1, mut m2) = (0.0, 0.0);
            for n in 1..=cap {
                let u = s.powi(n as i32 - 1);
                m1 += u;
                m2 += (2.0 * n as f64 - 1.0) * u;
            }
            let sd_want = (m2 - m1 * m1).sqrt();
            assert!((m - m1).abs() < 1e-9 * m1, "cap {cap}: {m} vs {m1}");
            assert!(
                (sd - sd_want).abs() < 1e-6 * sd_want.max(1.0),
                "cap {cap}: {sd} vs {sd_want}"
            );
        }
    }

    #[test]
    fn the_clamped_spread_is_the_law_of_its_two_deviates() {
        // Monte Carlo of D = b vp max(0, 1 + σp z1) + σv z2 against the CDF
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let w = WalkerConfig::default();
        let noise = Noise {
            velocity: 0.05,
            push: 0.9, // a clamp of P(z1 < −1.1) ≈ 13.4 %: visible
        };
        let s = Spread::new(&w, noise, 0.5);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let b = w.alpha.sin() / w.leg_length;
        let n = 200_000;
        let draws: Vec<f64> = (0..n)
            .map(|_| {
                let z1: f64 = StandardNormal.sample(&mut rng);
                let z2: f64 = StandardNormal.sample(&mut rng);
                b * 0.5 * (1.0 + noise.push * z1).max(0.0) + noise.velocity * z2
            })
            .collect();
        for d in [-0.1, 0.0, 0.05, 0.2, 0.4, 0.6] {
            let emp = draws.iter().filter(|&&x| x <= d).count() as f64 / n as f64;
            let f = s.cdf(d);
            let sd = (f * (1.0 - f) / n as f64).sqrt().max(1e-6);
            assert!(
                (emp - f).abs() < 5.0 * sd,
                "d {d}: empirical {emp} vs cdf {f}"
            );
        }
    }

    #[test]
    fn the_tabulated_step_is_the_walkers_bit_for_bit_and_ignores_v_p() {
        use rand::{Rng, SeedableRng};
        let w = WalkerConfig::default();
        let grid = Grid::at_level(&w, 1);
        let table = tabulate(&w, &grid, 1.25).unwrap();
        let kn = grid.vk.len();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (mut strikes, mut falls) = (0, 0);
        for n in 0..80 {
            // a cell's centre or an edge, a V_k node, any V_p
            let edge = n % 2 == 1;
            let i = rng.random_range(0..grid.cells + usize::from(edge));
            let k = rng.random_range(0..kn);
            let (thd, got) = if edge {
                (grid.edge(i), table.edges[i * kn + k])
            } else {
                (grid.center(i), table.centers[i * kn + k])
            };
            let vp = rng.random_range(w.vp.lo..=w.vp.hi);
            let mut walker = Walker::new(w.clone()).unwrap();
            walker.reset_at(9, -0.5 * w.alpha, thd).unwrap();
            let action = Action {
                vp,
                vk: grid.vk[k],
                sa: w.alpha,
            };
            let want = match walker.step(action).unwrap() {
                StepOutcome::Walked(r) => {
                    strikes += 1;
                    Step::Strike(r.theta_dot_minus)
                }
                StepOutcome::Fell { kind, .. } => {
                    falls += 1;
                    Step::Fall(kind)
                }
            };
            match (got, want) {
                (Step::Strike(a), Step::Strike(b)) => {
                    assert_eq!(a.to_bits(), b.to_bits(), "θ̇ {thd} V_k {k}")
                }
                (a, b) => assert_eq!(a, b, "θ̇ {thd} V_k {k}"),
            }
        }
        assert!(
            strikes > 5 && falls > 5,
            "both ends drawn: {strikes} strikes, {falls} falls"
        );
        assert_eq!(table.start.len(), kn);
        // a cell walks wholly when its edges and centre do, not at all when
        // both edges fall, and up to the fall's boundary when one edge does:
        // the walker walks just inside that part and falls just outside it
        let strikes = |s: Step| matches!(s, Step::Strike(_));
        let mut boundaries = 0;
        for i in 0..grid.cells {
            for k in 0..kn {
                let c = table.at(i, k);
                let (lo, mid, hi) = (
                    table.edges[i * kn + k],
                    table.centers[i * kn + k],
                    table.edges[(i + 1) * kn + k],
                );
                match (strikes(lo), strikes(hi)) {
                    (true, true) => assert_eq!(c.walk, if strikes(mid) { 1.0 } else { 0.0 }),
                    (false, false) => assert_eq!(c.walk, 0.0),
                    (lo_walks, _) => {
                        boundaries += 1;
                        let (from, dir) = if lo_walks {
                            (grid.edge(i), 1.0)
                        } else {
                            (grid.edge(i + 1), -1.0)
                        };
                        let cut = from + dir * c.walk * grid.width();
                        let at = |x: f64| strikes(step(&w, x, grid.vk[k]).unwrap());
                        assert!(c.walk > 0.0 && c.walk < 1.0, "cell {i} V_k {k}: {c:?}");
                        assert!(
                            at(cut - dir * 1e-6 * grid.width()),
                            "cell {i} V_k {k}: walks inside"
                        );
                        assert!(
                            !at(cut + dir * 1e-6 * grid.width()),
                            "cell {i} V_k {k}: falls outside"
                        );
                    }
                }
            }
        }
        assert!(boundaries > 10, "{boundaries} cells hold a fall's boundary");
    }

    #[test]
    fn a_rows_mass_is_one_minus_its_fall_and_the_walkers_own_draws_follow_it() {
        use walker::StepOutcome;
        let mut w = WalkerConfig::default();
        let grid = Grid::at_level(&w, 1);
        let noise = HARSH;
        let kernel = Kernel::new(&w, &grid, noise).unwrap();
        let i = grid.cells / 3;
        let (k, p) = (grid.vk.len() - 1, grid.vp.len() / 2);
        let step = step(&w, grid.center(i), grid.vk[k]).unwrap();
        let row = kernel.row_of(step, p);
        assert_eq!(row.walk, 1.0);
        // the masses and the two ways out sum to one
        let Step::Strike(thd) = step else {
            unreachable!()
        };
        let a = w.alpha.cos() * thd;
        let s = kernel.spread(p);
        let below = s.cdf(grid.lo - a);
        let above = 1.0 - s.cdf(grid.hi - a);
        let total: f64 = row.mass.iter().sum();
        assert!(
            (total + below + above - 1.0).abs() < 1e-12,
            "{total} + {below} + {above}"
        );
        assert!((row.fall() - (below + above)).abs() < 1e-12);
        // the walker's disturbed steps land where the row says, bin by bin
        (w.velocity_noise, w.push_noise) = (noise.velocity, noise.push);
        let n = 20_000;
        let bins = 8;
        let width = row.mass.len().div_ceil(bins);
        let mut counts = vec![0usize; bins + 1];
        for seed in 0..n {
            let mut walker = Walker::new(w.clone()).unwrap();
            walker.reset(seed, grid.center(i)).unwrap();
            let action = Action {
                vp: grid.vp[p],
                vk: grid.vk[k],
                sa: w.alpha,
            };
            let StepOutcome::Walked(r) = walker.step(action).unwrap() else {
                panic!("the swing walks")
            };
            let x = r.next.theta_dot;
            let cell = ((x - grid.lo) / grid.width()).floor();
            let b = if cell < row.first as f64 || x > grid.hi {
                bins
            } else {
                ((cell as usize - row.first) / width).min(bins)
            };
            counts[b] += 1;
        }
        for (b, &c) in counts.iter().enumerate().take(bins) {
            let want: f64 = row.mass.iter().skip(b * width).take(width).sum();
            let emp = c as f64 / n as f64;
            let sd = (want * (1.0 - want) / n as f64).sqrt().max(1e-4);
            assert!(
                (emp - want).abs() < 5.0 * sd,
                "bin {b}: walker {emp}, kernel {want}"
            );
        }
    }

    #[test]
    fn a_level_solves_and_its_table_walks_in_eval() {
        let w = WalkerConfig::default();
        let noise = HARSH;
        let solved = solve_level(&w, noise, 0, 1.25, 100_000).unwrap();
        let l = &solved.level;
        assert!(l.stable && l.mean_first_passage > 100.0, "{l:?}");
        assert!((l.capped_mean - l.mean_first_passage).abs() < 1e-6 * l.mean_first_passage);
        // every cell's value is its action's Q-value against the others'
        for i in 0..l.cells {
            let q = q_value(
                &solved.chain.row(i, solved.solution.policy[i]),
                &solved.solution.value,
            );
            assert!(
                (q - solved.solution.value[i]).abs() < 1e-6 * q.max(1.0),
                "cell {i}"
            );
        }
        // the table through the model file, walked by eval's controller
        let t = solved.table_policy(&w, "test");
        let back = agent::table::TablePolicy::decode(&t.encode().unwrap()).unwrap();
        let c = crate::eval::Controller::Table(Box::new(back));
        let mut noisy = w.clone();
        (noisy.velocity_noise, noisy.push_noise) = (noise.velocity, noise.push);
        let steps = passages(&c, &noisy, 1.25, 100_000, 0..8, &|| {}).unwrap();
        let by_hand: Vec<u64> = (0..8)
            .map(|seed| {
                agent::walk(&noisy, 1.25, 100_000, seed, 0.0, |s, _| Ok(t.action(s)))
                    .unwrap()
                    .steps_walked
            })
            .collect();
        assert_eq!(steps, by_hand);
        assert!(steps.iter().all(|&s| s > 0));
    }

    #[test]
    fn a_tables_chain_figure_is_the_dps_own() {
        let w = WalkerConfig::default();
        let noise = HARSH;
        let solved = solve_level(&w, noise, 1, 1.25, 2_000).unwrap();
        let l = &solved.level;
        let t = solved.table_policy(&w, "test");
        let c = crate::eval::Controller::Table(Box::new(t));
        let f = controller_figure(&w, noise, 1, 1.25, 2_000, |thd| {
            c.action_of_theta_dot(&w, thd)
        })
        .unwrap();
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1.0);
        assert!(
            close(f.mean_first_passage, l.mean_first_passage),
            "{f:?} vs {l:?}"
        );
        assert!(close(f.capped_mean, l.capped_mean), "{f:?} vs {l:?}");
        assert!(close(f.capped_sd, l.capped_sd), "{f:?} vs {l:?}");
        assert!(f.capped_mean < f.mean_first_passage);
    }

    #[test]
    fn a_controllers_chain_figure_is_what_the_walker_walks() {
        // a controller of θ̇ alone, off the grid's nodes: V_p falls with θ̇,
        // V_k eases off at the top; under a noise that makes passages short
        let act = |thd: f64| {
            let vp = (0.45 * (1.95 - thd) / 0.76).clamp(0.0, 0.6);
            let vk = (7.0 - 2.0 * (thd - 1.6).max(0.0)).clamp(0.0, 7.0);
            (vp, vk)
        };
        let w = WalkerConfig::default();
        let noise = Noise {
            velocity: 0.2,
            push: 0.3,
        };
        let cap = 1_000_000;
        let f = controller_figure(&w, noise, 3, 1.25, cap, |thd| Ok(act(thd))).unwrap();
        assert!(
            f.mean_first_passage > 20.0 && f.mean_first_passage < 200.0,
            "{f:?}"
        );
        let mut noisy = w.clone();
        (noisy.velocity_noise, noisy.push_noise) = (noise.velocity, noise.push);
        let n = 20_000u64;
        let steps = par_map(n as usize, |seed| {
            agent::walk(&noisy, 1.25, cap, seed as u64, 0.0, |s, _| {
                let (vp, vk) = act(s.theta_dot);
                Ok(Action {
                    vp,
                    vk,
                    sa: w.sa_absent(),
                })
            })
            .unwrap()
            .steps_walked as f64
        });
        let mean = steps.iter().sum::<f64>() / n as f64;
        let var = steps.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let se = (var / n as f64).sqrt();
        // the walker's mean within 4 standard errors, and 1 % for the grid
        assert!(
            (mean - f.mean_first_passage).abs() < 4.0 * se + 0.01 * f.mean_first_passage,
            "walker {mean} ± {se}, chain {f:?}"
        );
        // and the spread of the passage: its sd within 10 %
        assert!(
            (var.sqrt() - f.capped_sd).abs() < 0.1 * f.capped_sd,
            "walker sd {}, chain {f:?}",
            var.sqrt()
        );
    }

    #[test]
    fn only_a_controller_of_theta_dot_alone_gets_a_chain_figure() {
        let w = WalkerConfig::default();
        let net = |variant: walker::Variant| {
            let cfg = agent::AgentConfig {
                variant,
                ..agent::AgentConfig::default()
            };
            let p = agent::Policy::new(&cfg, &w, 3).unwrap();
            let (p, meta) = agent::model::decode(&agent::model::encode(&p, "").unwrap()).unwrap();
            crate::eval::Controller::Net(Box::new(p), Box::new(meta))
        };
        let s1 = net(walker::Variant::S1);
        let (vp, vk) = s1.action_of_theta_dot(&w, 1.4).unwrap();
        assert!(w.vp.lo <= vp && vp <= w.vp.hi && w.vk.lo <= vk && vk <= w.vk.hi);
        let e = net(walker::Variant::S4)
            .action_of_theta_dot(&w, 1.4)
            .unwrap_err();
        assert!(e.to_string().contains("not a chain on θ̇ alone"), "{e}");
    }

    #[test]
    fn the_rankers_shared_quarters_give_each_rows_expectation() {
        let w = WalkerConfig::default();
        let grid = Grid::at_level(&w, 1);
        let kernel = Kernel::new(
            &w,
            &grid,
            Noise {
                velocity: 0.1,
                push: 0.2,
            },
        )
        .unwrap();
        let v: Vec<f64> = (0..grid.cells)
            .map(|j| (j as f64 * 0.37).sin().abs() * 100.0)
            .collect();
        let q = grid.width() / NODES_PER_CELL as f64;
        for p in [0, grid.vp.len() / 2, grid.vp.len() - 1] {
            let n0 = 150;
            let got = kernel.expect_on_quarters(p, n0, 200, &v);
            for n in (0..200).step_by(13) {
                let a = grid.lo + (n0 + n as i64) as f64 * q;
                let row = kernel.row(1.0, Some(a / w.alpha.cos()), p);
                let want = q_value(&row, &v) - 1.0;
                assert!(
                    (got[n] - want).abs() < 1e-9 * want.max(1.0),
                    "p {p} n {n}: {} vs {want}",
                    got[n]
                );
            }
        }
    }

    #[test]
    fn no_velocity_noise_is_refused_with_why() {
        let w = WalkerConfig::default();
        let grid = Grid::at_level(&w, 0);
        let e = Kernel::new(
            &w,
            &grid,
            Noise {
                velocity: 0.0,
                push: 0.2,
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("velocity noise > 0"), "{e}");
    }
}
