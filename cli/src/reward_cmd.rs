//! `maxent reward`: flags → [`RewardConfig`] → [`maxent_learner::reward_learner::run`], then
//! the summary line.

use anyhow::Result;
use maxent_learner::reward_learner::{self, RewardConfig};
use maxent_proto::stop::Stop;

pub fn run(config: RewardConfig) -> Result<()> {
    let summary = reward_learner::run(&config, &Stop::on_signals())?;
    let mut line = serde_json::to_value(&summary)?;
    line["kind"] = "summary".into();
    println!("{line}");
    Ok(())
}
