//! Where a learned S1 model loses against the optimum: the chain's exact
//! figure (`lab::optimum::controller_figure`) of the model, of the optimum's
//! table, and of hybrids that take one part of the policy from the optimum
//! (its `V_p`, its `V_k`, its actions above a `θ̇`).
//!
//! `cargo run --release -p lab --example optimum_parts -- TABLE MODEL heavy|harsh [LEVEL] [CUT]`
//!
//! TABLE is `biped optimum`'s policy.safetensors for the same disturbance,
//! LEVEL its grid level (default 5), CUT the `θ̇` above which the optimum
//! stops pushing (default 1.86 rad/s).
use lab::eval::{Controller, Disturbance};
use lab::optimum::{controller_figure, Noise};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(
        a.len() >= 3,
        "usage: optimum_parts TABLE MODEL heavy|harsh [LEVEL] [CUT]"
    );
    let (opt, w) = Controller::load(std::path::Path::new(&a[0]))?;
    let (net, _) = Controller::load(std::path::Path::new(&a[1]))?;
    let d = match a[2].as_str() {
        "heavy" => Disturbance::Heavy,
        "harsh" => Disturbance::Harsh,
        other => anyhow::bail!("disturbance {other}: heavy or harsh"),
    };
    let level: u32 = a.get(3).map(|s| s.parse()).transpose()?.unwrap_or(5);
    let cut: f64 = a.get(4).map(|s| s.parse()).transpose()?.unwrap_or(1.86);
    let (velocity, push) = d.noise(w.hip);
    let noise = Noise { velocity, push };
    let o = |t: f64| opt.action_of_theta_dot(&w, t);
    let n = |t: f64| net.action_of_theta_dot(&w, t);
    type Act<'a> = Box<dyn Fn(f64) -> anyhow::Result<(f64, f64)> + 'a>;
    let parts: Vec<(&str, Act)> = vec![
        ("the optimum's table", Box::new(o)),
        ("the model", Box::new(n)),
        (
            "the model's V_p, the optimum's V_k",
            Box::new(|t| Ok((n(t)?.0, o(t)?.1))),
        ),
        (
            "the optimum's V_p, the model's V_k",
            Box::new(|t| Ok((o(t)?.0, n(t)?.1))),
        ),
        (
            "the model, the optimum above the cut",
            Box::new(|t| if t > cut { o(t) } else { n(t) }),
        ),
        (
            "the model, V_p = 0 above the cut",
            Box::new(|t| {
                let (p, k) = n(t)?;
                Ok((if t > cut { 0.0 } else { p }, k))
            }),
        ),
        (
            "the model, V_k at its top everywhere",
            Box::new(|t| Ok((n(t)?.0, w.vk.hi))),
        ),
    ];
    println!(
        "{d:?} (σ_v {velocity}, σ_p {push}), level {level}, cut θ̇ {cut}: mean first passage from θ̇₀ = 1.25, capped at 10⁶"
    );
    let mut first = None;
    for (name, act) in &parts {
        let f = controller_figure(&w, noise, level, 1.25, 1_000_000, act)?;
        let base = *first.get_or_insert(f.capped_mean);
        println!(
            "{name:40} {:>12.1} ({:>12.1} uncapped) {:6.1} %",
            f.capped_mean,
            f.mean_first_passage,
            100.0 * f.capped_mean / base
        );
    }
    Ok(())
}
