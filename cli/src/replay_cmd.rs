//! `maxent replay`: flags → [`ReplayProcessConfig`] → [`maxent_replay::process::run`].

use anyhow::Result;
use maxent_proto::stop::Stop;
use maxent_replay::process::{self, ReplayProcessConfig};

pub fn run(config: ReplayProcessConfig) -> Result<()> {
    if config.inspect {
        println!("{}", process::inspect(&config)?);
        return Ok(());
    }
    process::run(&config, &Stop::on_signals())?;
    Ok(())
}
