//! `maxent actor`: flags → [`ActorConfig`] → [`maxent_actor::process::run`], then the
//! summary line. SIGTERM or Ctrl-C stops stepping and ships what is buffered before exiting.

use anyhow::Result;
use maxent_actor::ActorConfig;
use maxent_proto::stop::Stop;

pub fn run(config: ActorConfig) -> Result<()> {
    let summary = maxent_actor::process::run(&config, &Stop::on_signals())?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::Parser;
    use maxent_actor::{ActorConfig, Collector, Exploration, ExplorationSpec};
    use maxent_core::rng::Rng;
    use maxent_core::sac::Sac;
    use maxent_core::space::Space;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        actor: ActorConfig,
    }

    /// Held while a test parses flags or sets MAXENT_HIDE_REWARD: parsing reads the variable,
    /// and tests run in parallel.
    static ENV: std::sync::Mutex<()> = std::sync::Mutex::new(());

    fn parse(args: &[&str]) -> Result<ActorConfig, clap::Error> {
        let _g = ENV.lock().unwrap_or_else(|e| e.into_inner());
        parse_locked(args)
    }

    fn parse_locked(args: &[&str]) -> Result<ActorConfig, clap::Error> {
        Cli::try_parse_from(["actor", "--replay", "shm://r"].iter().chain(args)).map(|c| c.actor)
    }

    /// MAXENT_HIDE_REWARD is declared on --hide-reward: true/false/1/0, empty = the default.
    #[test]
    fn hide_reward_flag_and_its_environment_variable() {
        assert!(!parse(&[]).unwrap().hide_reward);
        assert!(parse(&["--hide-reward"]).unwrap().hide_reward);
        assert!(!parse(&["--hide-reward=false"]).unwrap().hide_reward);
        // Under the lock, so no other test parses while the variable is set.
        for (v, want) in [
            ("true", Some(true)),
            ("1", Some(true)),
            ("0", Some(false)),
            ("false", Some(false)),
            ("", Some(false)),
            ("maybe", None),
        ] {
            let _g = ENV.lock().unwrap_or_else(|e| e.into_inner());
            std::env::set_var("MAXENT_HIDE_REWARD", v);
            let got = parse_locked(&[]).map(|a| a.hide_reward).ok();
            std::env::remove_var("MAXENT_HIDE_REWARD");
            assert_eq!(got, want, "MAXENT_HIDE_REWARD={v:?}");
        }
    }

    #[test]
    fn explore_flags_parse_with_defaults_and_clear_errors() {
        let a = parse(&[]).unwrap();
        assert_eq!(a.explore, ExplorationSpec::Policy);
        assert_eq!(a.num_actors, 1);
        let a = parse(&["--explore", "apex", "--num-actors", "8", "--actor-id", "7"]).unwrap();
        assert_eq!(a.explore, "apex:eps=0.4,alpha=7".parse().unwrap());
        assert_eq!(a.num_actors, 8);
        let e = parse(&["--explore", "eps:2"]).err().unwrap().to_string();
        assert!(
            e.contains("--explore") && e.contains("not a probability"),
            "{e}"
        );
    }

    /// A Pendulum policy shaped by its preset, as the actor builds it.
    fn pendulum_policy() -> (Sac, Space) {
        let mut rng = Rng::seed(0);
        let env = Box::new(maxent_core::env::Local::new("Pendulum-v1", 1).unwrap());
        let c = Collector::new(env, 0, &mut rng).unwrap();
        let sac = Sac::new(
            maxent_learner::preset::sac_for("Pendulum-v1").unwrap(),
            &c.observation_space(),
            c.action_space(),
            &mut rng,
            &candle_core::Device::Cpu,
        )
        .unwrap();
        (sac, c.action_space().clone())
    }

    /// With the real SAC policy: the default and ε = 0 are the policy's own samples, ε = 1 only
    /// random actions in bounds, and a noise-scale-0 arm the deterministic action.
    #[test]
    fn exploration_with_the_sac_policy() {
        let (sac, space) = pendulum_policy();
        let k = 4;
        let obs = Rng::seed(1).normal_vec_f32(k * 3);
        for text in ["policy", "eps:0"] {
            let mut ex =
                Exploration::new(&text.parse().unwrap(), 0, 1, k, &mut Rng::seed(0)).unwrap();
            let a = ex.actions(&obs, &sac, &space, &mut Rng::seed(2)).unwrap();
            assert_eq!(
                a,
                sac.act(&obs, false, &mut Rng::seed(2)).unwrap(),
                "{text}"
            );
        }
        let mut ex =
            Exploration::new(&"eps:1".parse().unwrap(), 0, 1, k, &mut Rng::seed(0)).unwrap();
        let mut rng = Rng::seed(3);
        for _ in 0..200 {
            let a = ex.actions(&obs, &sac, &space, &mut rng).unwrap();
            assert!(a.chunks(1).all(|x| space.contains(x)), "{a:?}");
        }
        let spec = "bandit:sw-ucb,arms=scale0".parse().unwrap();
        let mut ex = Exploration::new(&spec, 0, 1, k, &mut Rng::seed(0)).unwrap();
        let a = ex.actions(&obs, &sac, &space, &mut Rng::seed(4)).unwrap();
        assert_eq!(a, sac.act(&obs, true, &mut Rng::seed(0)).unwrap());
    }
}
