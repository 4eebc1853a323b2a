//! Which constant actions walk: a grid over (V_p, V_k) from the default
//! reset, with the settled step time and speed of each walking one.
//!
//! `cargo run --release -p walker --example grid -- [servo|spring] [STEPS]`

use walker::{Action, Hip, StepOutcome, Walker, WalkerConfig};

fn main() {
    let mut args = std::env::args().skip(1);
    let hip = match args.next().as_deref() {
        None | Some("servo") => Hip::Servo,
        Some("spring") => Hip::Spring,
        Some(other) => {
            eprintln!("unknown hip `{other}`: give servo or spring");
            std::process::exit(2);
        }
    };
    let steps: u64 = match args.next().map(|s| s.parse()) {
        None => 60,
        Some(Ok(n)) => n,
        Some(Err(e)) => {
            eprintln!("STEPS must be a whole number: {e}");
            std::process::exit(2);
        }
    };
    let cfg = WalkerConfig {
        hip,
        ..WalkerConfig::default()
    };
    let sa = cfg.sa_absent();
    let vps = [0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.45, 0.6];
    let vks = [1.0, 2.0, 3.0, 5.0, 7.0];
    let mut walking = 0;
    println!("hip {}, {steps} steps from θ̇₀ = 1.25", hip.as_str());
    println!(
        "{:>6} {:>6} {:>8} {:>10} {:>8}",
        "V_p", "V_k", "walked", "T_s [s]", "km/h"
    );
    for &vp in &vps {
        for &vk in &vks {
            let mut w = Walker::new(cfg.clone()).expect("valid config");
            w.reset(0, 1.25).expect("valid reset");
            let mut last = None;
            let mut walked = 0;
            let mut end = String::new();
            for _ in 0..steps {
                match w.step(Action { vp, vk, sa }).expect("valid action") {
                    StepOutcome::Walked(r) => {
                        walked += 1;
                        last = Some(r);
                    }
                    StepOutcome::Fell { kind, .. } => {
                        end = kind.as_str().to_string();
                        break;
                    }
                }
            }
            if walked == steps {
                walking += 1;
            }
            let (ts, kmh) = last.map_or((f64::NAN, f64::NAN), |r| (r.step_time, r.speed * 3.6));
            println!("{vp:>6.2} {vk:>6.1} {walked:>8} {ts:>10.4} {kmh:>8.3} {end}");
        }
    }
    println!("{walking} of {} walk {steps} steps", vps.len() * vks.len());
}
