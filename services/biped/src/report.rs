//! `biped report`: the paper's late-training statistics of run directories
//! (`lab::report`).

use std::path::PathBuf;

use anyhow::Result;

/// Arguments of `biped report`.
#[derive(Debug, Clone, clap::Args)]
pub struct ReportArgs {
    /// Run directories (runs/<run>), one or more.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// JSON instead of a markdown table.
    #[arg(long)]
    pub json: bool,
}

/// Prints the table (or JSON) and the plots' paths.
pub fn run(a: ReportArgs) -> Result<()> {
    let all = a
        .runs
        .iter()
        .map(|r| lab::report::of_run(r))
        .collect::<Result<Vec<_>>>()?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&all)?);
    } else {
        print!("{}", lab::report::table(&all));
        for r in &all {
            println!("plot: {}", r.plot);
        }
    }
    Ok(())
}
