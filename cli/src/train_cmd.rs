//! `maxent train`: flags → [`TrainArgs`] → [`maxent_launch::train::run`], then the summary.

use anyhow::Result;
use maxent_launch::train::TrainArgs;
use maxent_proto::stop::Stop;

#[derive(clap::Args, Debug)]
pub struct TrainCmd {
    #[command(flatten)]
    pub args: TrainArgs,
    /// End with one JSON summary line on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: TrainCmd) -> Result<()> {
    let (cfg, summary) = maxent_launch::train::run(&a.args, &Stop::on_signals())?;
    if a.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!(
            "{}: eval return {:.1} ± {:.1} over {} episodes after {} steps ({:.0} updates/s, {:.0} s); run dir {}",
            summary.env,
            summary.eval_return_mean,
            summary.eval_return_std,
            cfg.eval_episodes,
            summary.steps,
            summary.updates_per_s,
            summary.wall_s,
            summary.run_dir
        );
    }
    Ok(())
}
