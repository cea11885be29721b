//! `maxent learner`: flags → [`LearnerConfig`] → [`maxent_learner::process::run`], then the
//! summary (and, with `--keep-serving`, serving the final policy until SIGINT/SIGTERM).

use anyhow::Result;
use maxent_learner::process::{self, LearnerConfig};
use maxent_proto::stop::Stop;
use std::io::Write;

#[derive(clap::Args, Debug)]
pub struct LearnerArgs {
    #[command(flatten)]
    pub config: LearnerConfig,
    /// End with one JSON summary line.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: LearnerArgs) -> Result<()> {
    let stop = Stop::on_signals();
    let finished = process::run(&a.config, &stop)?;
    let s = &finished.summary;
    if a.json {
        println!("{}", serde_json::to_string(s)?);
    } else {
        println!(
            "{}: eval {:.1} ± {:.1} after {} updates",
            s.env, s.eval_return_mean, s.eval_return_std, s.updates
        );
    }
    if a.config.keep_serving {
        std::io::stdout().flush()?;
        process::serve_until(&stop);
    }
    Ok(())
}
