//! `maxent up`: flags → [`UpConfig`] → [`maxent_launch::up::run`] with this binary for every
//! process, then the run's summary.

use anyhow::{Context, Result};
use maxent_launch::up::UpConfig;
use maxent_proto::stop::Stop;

#[derive(clap::Args, Debug)]
pub struct UpArgs {
    #[command(flatten)]
    pub config: UpConfig,
    /// End with one JSON summary line on stdout (the same keys as `maxent train`).
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: UpArgs) -> Result<()> {
    let exe = std::env::current_exe().context("locating the maxent binary")?;
    let summary = maxent_launch::up::run(&a.config, &exe, &Stop::on_signals())?;
    if a.json {
        println!("{summary}");
    } else {
        println!(
            "{}: eval return {} after {} env steps with {} actors; run dir {}",
            summary["env"].as_str().unwrap_or_default(),
            summary["eval_return_mean"],
            summary["steps"],
            summary["actors"],
            summary["run_dir"].as_str().unwrap_or_default()
        );
    }
    Ok(())
}
