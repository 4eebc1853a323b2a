//! `biped experiments`: the paper's experiment suites (`lab::experiments`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use lab::experiments::{self as ex, ExperimentOpts, Table};

/// Arguments of `biped experiments`.
#[derive(Debug, Clone, clap::Args)]
pub struct ExperimentsArgs {
    /// table3, table4, or robust (A trained under `heavy` disturbances).
    #[arg(value_enum)]
    pub table: Table,
    /// Seeds per experiment.
    #[arg(long, value_parser = crate::args::count, default_value_t = 5)]
    pub seeds: u64,
    /// Directory of the experiment configs (s1.toml … b.toml).
    #[arg(long, default_value = "configs")]
    pub configs: PathBuf,
    /// Parent directory of the runs and tables.
    #[arg(long, default_value = "runs/experiments")]
    pub out: PathBuf,
    /// Disturbance seeds of each best model's first-passage times.
    #[arg(long = "passage-seeds", value_parser = crate::args::count, default_value_t = ex::PASSAGE_SEEDS)]
    pub passage_seeds: u64,
    /// Cap of a first-passage time (steps).
    #[arg(long = "passage-cap", value_parser = crate::args::count, default_value_t = ex::PASSAGE_CAP)]
    pub passage_cap: u64,
    /// Run each seed on real processes (a param-server and
    /// `train.workers` workers over zenoh on loopback) instead of in
    /// process; the table goes to <out>/<table>-distributed/, with
    /// agreement.md: Welch's test of each row against the in-process table
    /// in <out>/<table>/, when it is there.
    #[arg(long)]
    pub distributed: bool,
    /// Print the results as JSON instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Runs the suite and prints the table (or JSON) and where it went.
pub fn run(a: ExperimentsArgs) -> Result<()> {
    let opts = ExperimentOpts {
        table: a.table,
        seeds: a.seeds,
        configs: a.configs,
        out: a.out,
        passage_seeds: a.passage_seeds,
        passage_cap: a.passage_cap,
        distributed: if a.distributed {
            Some(std::env::current_exe().context("cannot find the biped executable")?)
        } else {
            None
        },
    };
    let rs = ex::run(&opts)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&rs)?);
    } else {
        print!("{}", ex::markdown(a.table, &rs));
        let root = opts.root();
        println!(
            "table: {}, plot: {}",
            root.join("table.md").display(),
            root.join("curves.svg").display()
        );
        let agreement = root.join("agreement.md");
        if opts.distributed.is_some() && agreement.exists() {
            print!("{}", std::fs::read_to_string(&agreement)?);
            println!(
                "agreement with the in-process table: {}",
                agreement.display()
            );
        }
    }
    Ok(())
}
