//! `biped simulate`: walk N steps with a constant action from the reset.

use std::io::Write;

use anyhow::{Context, Result};
use serde::Serialize;
use walker::{Action, StepOutcome, Walker, WalkerConfig};

/// One line of `--json` output per completed step.
#[derive(Debug, Serialize)]
struct StepLine {
    step: u64,
    step_time_s: f64,
    theta_impact_rad: f64,
    interleg_deg: f64,
    thetadot_plus: f64,
    speed_kmh: f64,
    hip_work_j: f64,
    peak_torque_nm: f64,
}

/// The last line after a fall.
#[derive(Debug, Serialize)]
struct FallLine {
    fell: &'static str,
    step: u64,
}

/// Options of `biped simulate`.
#[derive(Debug, Clone)]
pub struct SimulateOpts {
    /// The walker's parameters.
    pub walker: WalkerConfig,
    /// The constant action.
    pub action: Action,
    /// Initial θ̇ at the reset.
    pub theta_dot0: f64,
    /// How many steps to walk.
    pub steps: u64,
    /// Seed of the disturbances.
    pub seed: u64,
    /// JSON lines instead of a table.
    pub json: bool,
}

/// Runs the simulation and writes one line per step to `out`.
pub fn run(opts: &SimulateOpts, out: &mut impl Write) -> Result<()> {
    let mut w = Walker::new(opts.walker.clone()).context("invalid walker parameters")?;
    w.reset(opts.seed, opts.theta_dot0)
        .context("invalid --theta-dot0")?;
    w.check_action(&opts.action).with_context(|| {
        format!(
            "the {} hip cannot take this action (see --sa in `biped simulate --help`)",
            opts.walker.hip.as_str()
        )
    })?;
    if !opts.json {
        writeln!(
            out,
            "{:>6} {:>10} {:>10} {:>10} {:>10} {:>9} {:>9} {:>9}",
            "step", "T_s [s]", "θ⁻ [rad]", "2θ⁻ [°]", "θ̇⁺ [r/s]", "km/h", "W_hip [J]", "|τ| [Nm]"
        )?;
    }
    for step in 1..=opts.steps {
        match w.step(opts.action).context("step failed")? {
            StepOutcome::Walked(r) => {
                let line = StepLine {
                    step,
                    step_time_s: r.step_time,
                    theta_impact_rad: r.theta_minus,
                    interleg_deg: (2.0 * r.theta_minus).to_degrees(),
                    thetadot_plus: r.next.theta_dot,
                    speed_kmh: r.speed * 3.6,
                    hip_work_j: r.hip_work,
                    peak_torque_nm: r.peak_torque,
                };
                if opts.json {
                    serde_json::to_writer(&mut *out, &line)?;
                    writeln!(out)?;
                } else {
                    writeln!(
                        out,
                        "{:>6} {:>10.6} {:>10.6} {:>10.4} {:>10.6} {:>9.4} {:>9.4} {:>9.4}",
                        line.step,
                        line.step_time_s,
                        line.theta_impact_rad,
                        line.interleg_deg,
                        line.thetadot_plus,
                        line.speed_kmh,
                        line.hip_work_j,
                        line.peak_torque_nm
                    )?;
                }
            }
            StepOutcome::Fell { kind, time } => {
                if opts.json {
                    serde_json::to_writer(
                        &mut *out,
                        &FallLine {
                            fell: kind.as_str(),
                            step,
                        },
                    )?;
                    writeln!(out)?;
                } else {
                    writeln!(
                        out,
                        "fell {} during step {step}, {time:.3} s into it",
                        kind.as_str()
                    )?;
                }
                break;
            }
        }
    }
    Ok(())
}
