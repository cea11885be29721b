//! The learner's gRPC server against the real clients: weights streamed with latest-value
//! semantics, late joiners, reconnecting across a server restart, and `Info`.

use maxent_core::space::Space;
use maxent_learner::server::{state, LearnerHandle, LearnerServer};
use maxent_proto::v1::policy_service_client::PolicyServiceClient;
use maxent_proto::v1::StreamWeightsRequest;
use maxent_proto::weights_grpc::{
    policy_spec, space_from_wire, GrpcWeightSubscriber, LearnerClient,
};
use std::net::SocketAddr;
use std::time::{Duration, Instant};

/// About the size of a Pendulum policy.
const BLOB_LEN: usize = 300_000;

fn blob(version: u64) -> Vec<u8> {
    (0..BLOB_LEN)
        .map(|i| (i as u64).wrapping_mul(31).wrapping_add(version * 7) as u8)
        .collect()
}

fn start(addr: &str) -> LearnerHandle {
    let spec = policy_spec(
        "Pendulum-v1",
        &Space::uniform_box(3, f32::NEG_INFINITY, f32::INFINITY),
        &Space::uniform_box(1, -2.0, 2.0),
    );
    LearnerServer::start(addr.parse().unwrap(), spec).expect("server starts")
}

fn wait_until(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !f() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn streamed_versions_rise_and_end_at_the_latest() {
    let server = start("127.0.0.1:0");
    let mut sub = GrpcWeightSubscriber::connect(&server.url()).unwrap();
    wait_until("the stream", Duration::from_secs(5), || sub.is_connected());
    let reader = std::thread::spawn(move || {
        let mut seen = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(20);
        while seen.last() != Some(&50) && Instant::now() < deadline {
            if let Some((v, bytes)) = sub.wait_newer(0, Duration::from_millis(200)).unwrap() {
                assert!(bytes == blob(v), "bytes of version {v} differ");
                seen.push(v);
            }
        }
        seen
    });
    for v in 1..=50 {
        server.publish(v, blob(v)).unwrap();
    }
    let seen = reader.join().unwrap();
    assert!(
        seen.windows(2).all(|w| w[0] < w[1]),
        "versions not strictly increasing: {seen:?}"
    );
    assert_eq!(seen.last(), Some(&50), "seen {seen:?}");
    eprintln!("subscriber saw {} of 50 versions", seen.len());
}

#[test]
fn a_slow_reader_skips_to_the_newest() {
    let server = start("127.0.0.1:0");
    let mut sub = GrpcWeightSubscriber::connect(&server.url()).unwrap();
    wait_until("the stream", Duration::from_secs(5), || sub.is_connected());
    for v in 1..=50 {
        server.publish(v, blob(v)).unwrap();
    }
    // Not reading meanwhile: the next read is the newest version, never an old one.
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut got = None;
    while Instant::now() < deadline {
        if let Some((v, b)) = sub.latest().unwrap() {
            assert_eq!(b, blob(v));
            got = Some(v);
            if v == 50 {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(got, Some(50));
    assert_eq!(sub.latest().unwrap(), None, "nothing newer than 50");
    assert_eq!(sub.last_version(), Some(50));
}

#[test]
fn a_late_subscriber_gets_the_latest_at_once() {
    let server = start("127.0.0.1:0");
    for v in [1, 51, 101] {
        server.publish(v, blob(v)).unwrap();
    }
    let t0 = Instant::now();
    let mut sub = GrpcWeightSubscriber::connect(&server.url()).unwrap();
    let (v, bytes) = sub
        .wait_newer(0, Duration::from_secs(5))
        .unwrap()
        .expect("the latest weights");
    assert_eq!(v, 101);
    assert!(bytes == blob(101));
    assert!(
        t0.elapsed() < Duration::from_secs(2),
        "took {:?}",
        t0.elapsed()
    );
    assert_eq!(
        sub.wait_newer(101, Duration::from_millis(100)).unwrap(),
        None
    );

    let mut client = LearnerClient::connect(&server.url()).unwrap();
    let spec = client.spec(Duration::from_secs(2)).unwrap();
    assert_eq!(spec.env_id, "Pendulum-v1");
    assert_eq!(spec.policy_version, 101);
    let act = space_from_wire(spec.action_space.as_ref().unwrap()).unwrap();
    assert_eq!(act, Space::uniform_box(1, -2.0, 2.0));
    let obs = space_from_wire(spec.observation_space.as_ref().unwrap()).unwrap();
    assert_eq!(obs.flat_dim(), 3);
}

#[test]
fn the_subscriber_survives_a_server_restart_on_the_same_port() {
    let first = start("127.0.0.1:0");
    let addr: SocketAddr = first.local_addr();
    let url = first.url();
    let mut sub = GrpcWeightSubscriber::connect(&url).unwrap();
    first.publish(7, blob(7)).unwrap();
    let got = sub.wait_newer(0, Duration::from_secs(5)).unwrap();
    assert_eq!(got.map(|(v, _)| v), Some(7));

    first.shutdown();
    drop(first);
    wait_until("the stream to drop", Duration::from_secs(5), || {
        !sub.is_connected()
    });
    assert_eq!(sub.latest().unwrap(), None);
    assert!(sub.last_error().is_some());

    // A learner restarted from scratch numbers its versions from 1 again: its weights still
    // count as newer (later epoch), as on the shm transport.
    let second = start(&addr.to_string());
    second.publish(1, blob(1)).unwrap();
    let (v, bytes) = sub
        .wait_newer(7, Duration::from_secs(10))
        .unwrap()
        .expect("weights of the restarted learner");
    assert_eq!(v, 1);
    assert!(bytes == blob(1));
    second.publish(8, blob(8)).unwrap();
    let got = sub.wait_newer(1, Duration::from_secs(5)).unwrap();
    assert_eq!(got.map(|(v, _)| v), Some(8));
    assert!(sub.is_connected());
}

#[test]
fn the_stream_starts_after_the_clients_version() {
    let server = start("127.0.0.1:0");
    server.publish(5, blob(5)).unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let mut client = PolicyServiceClient::connect(server.url())
            .await
            .unwrap()
            .max_decoding_message_size(64 << 20);
        // Already has version 5 of this server: nothing until version 6.
        let mut s = client
            .stream_weights(StreamWeightsRequest {
                from_version: 5,
                from_epoch: server.epoch(),
            })
            .await
            .unwrap()
            .into_inner();
        let early = tokio::time::timeout(Duration::from_millis(200), s.message()).await;
        assert!(early.is_err(), "got a message before version 6: {early:?}");
        server.publish(6, blob(6)).unwrap();
        let w = s.message().await.unwrap().expect("version 6");
        assert_eq!((w.version, w.epoch), (6, server.epoch()));
        assert!(w.safetensors == blob(6));

        // Version 5 of another (earlier) server: this one's latest comes at once.
        let mut s = client
            .stream_weights(StreamWeightsRequest {
                from_version: 99,
                from_epoch: 1,
            })
            .await
            .unwrap()
            .into_inner();
        let w = s.message().await.unwrap().expect("the latest");
        assert_eq!(w.version, 6);

        // The stream ends when the server shuts down.
        let server2 = server.clone();
        std::thread::spawn(move || server2.shutdown());
        let end = tokio::time::timeout(Duration::from_secs(5), s.message())
            .await
            .expect("stream ends on shutdown");
        assert!(matches!(end, Ok(None) | Err(_)), "{end:?}");
    });
}

#[test]
fn info_returns_what_was_set() {
    let server = start("127.0.0.1:0");
    let mut client = LearnerClient::connect(&server.url()).unwrap();
    let i = client.info(Duration::from_secs(2)).unwrap();
    assert_eq!(i.env, "Pendulum-v1");
    assert_eq!(i.state(), state::STARTING);
    assert_eq!(i.last_eval_return, None);
    assert_eq!(i.policy_version, 0);

    server.publish(42, blob(42)).unwrap();
    server.update_info(|i| {
        i.set_state(state::TRAINING);
        i.updates = 1234;
        i.target_updates = 20_000;
        i.updates_per_s = 55.5;
        i.last_eval_return = Some(-150.25);
        i.policy_lag_mean = 12.5;
        i.env_steps_sampled = 1234 * 256;
    });
    let i = client.info(Duration::from_secs(2)).unwrap();
    assert_eq!(i.state(), state::TRAINING);
    assert_eq!(i.updates, 1234);
    assert_eq!(i.target_updates, 20_000);
    assert_eq!(i.updates_per_s, 55.5);
    assert_eq!(i.last_eval_return, Some(-150.25));
    assert_eq!(i.policy_lag_mean, 12.5);
    assert_eq!(i.env_steps_sampled, 1234 * 256);
    assert_eq!(i.policy_version, 42);
    assert_eq!(i.pid, std::process::id());
    assert!(i.uptime_s > 0.0);
    server.set_state(state::DONE);
    assert_eq!(
        client.info(Duration::from_secs(2)).unwrap().state(),
        state::DONE
    );

    server.shutdown();
    let e = client.info(Duration::from_secs(2)).unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unavailable, "{e}");
}
