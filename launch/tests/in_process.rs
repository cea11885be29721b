//! The cluster's processes run in-process, each on a thread of this test: replay, an actor and
//! the learner, each through its crate's config and `run`, stopped by a `Stop` the test holds.
//! The learner trains on what the actor inserted, publishes weights the actor picks up, and
//! the replay saw the actor's episodes end.

use maxent_actor::ActorConfig;
use maxent_learner::process::LearnerConfig;
use maxent_proto::client::ReplayClient;
use maxent_proto::stop::Stop;
use maxent_replay::process::ReplayProcessConfig;
use std::time::{Duration, Instant};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn parse<T: clap::Args>(args: &[&str]) -> T {
    #[derive(clap::Parser)]
    struct Cli<T: clap::Args> {
        #[command(flatten)]
        inner: T,
    }
    <Cli<T> as clap::Parser>::try_parse_from(std::iter::once("test").chain(args.iter().copied()))
        .unwrap()
        .inner
}

#[test]
fn replay_actor_and_learner_run_in_process() {
    let dir = std::env::temp_dir().join(format!("maxent-in-process-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let port = free_port();
    let replay_url = format!("http://127.0.0.1:{port}");
    let data = dir.join("replay");
    let replay: ReplayProcessConfig = parse(&[
        "--listen",
        &format!("127.0.0.1:{port}"),
        "--data-dir",
        data.to_str().unwrap(),
        "--min-size",
        "256",
        "--snapshot-every",
        "0",
    ]);
    let replay_stop = Stop::new();
    let replay_thread = {
        let stop = replay_stop.clone();
        std::thread::spawn(move || maxent_replay::process::run(&replay, &stop))
    };
    let mut info = ReplayClient::connect(&replay_url).unwrap();
    let t0 = Instant::now();
    while info.info(Duration::from_millis(200)).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "replay did not start"
        );
        std::thread::sleep(Duration::from_millis(20));
    }

    // The learner serves its weights over gRPC; the actor subscribes to them.
    let learner_port = free_port();
    let learner: LearnerConfig = parse(&[
        "--replay",
        &replay_url,
        "--listen",
        &format!("127.0.0.1:{learner_port}"),
        "--updates",
        "150",
        "--eval-episodes",
        "1",
        "--eval-every",
        "1000",
        "--out",
        dir.join("learner").to_str().unwrap(),
    ]);
    let actor: ActorConfig = parse(&[
        "--replay",
        &replay_url,
        "--weights",
        &format!("http://127.0.0.1:{learner_port}"),
        "--actor-id",
        "3",
        "--ship-every",
        "16",
    ]);
    let actor_stop = Stop::new();
    let actor_thread = {
        let stop = actor_stop.clone();
        std::thread::spawn(move || maxent_actor::process::run(&actor, &stop))
    };
    let finished = maxent_learner::process::run(&learner, &Stop::new()).unwrap();
    assert_eq!(finished.summary.updates, 150);
    assert!(finished.summary.eval_return_mean.is_finite());
    // Let the actor pick up a published policy before stopping it.
    std::thread::sleep(Duration::from_millis(300));
    actor_stop.request();
    let a = actor_thread.join().unwrap().unwrap();
    assert_eq!(a.actor_id, 3);
    assert!(a.env_steps >= 256, "{a:?}");
    assert_eq!(a.acked, a.env_steps, "everything stepped was acknowledged");
    assert!(
        a.policy_version.is_some(),
        "the actor acted with learned weights: {a:?}"
    );
    let t = info.info(Duration::from_secs(2)).unwrap().tables.remove(0);
    assert_eq!(t.inserted, a.env_steps);
    // Pendulum's episodes are 200 steps: every one the actor finished, replay saw end.
    assert_eq!(t.episodes, a.episodes, "{t:?}");
    assert!(t.episode_length_mean == 200.0 || a.episodes == 0, "{t:?}");
    drop(finished);
    replay_stop.request();
    replay_thread.join().unwrap().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
