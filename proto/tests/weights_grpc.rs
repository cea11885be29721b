//! The gRPC learner clients with no learner there: bad URLs are refused, a subscriber waits
//! without error and stops promptly, calls fail with `Unavailable` within their timeout.
//! (Against a real server: learner/tests/server.rs.)

use maxent_core::space::Space;
use maxent_proto::weights_grpc::{
    space_from_wire, space_to_wire, GrpcError, GrpcWeightSubscriber, LearnerClient,
};
use std::time::{Duration, Instant};

/// A local port with nothing listening on it.
fn closed_port_url() -> String {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = l.local_addr().unwrap().port();
    drop(l);
    format!("http://127.0.0.1:{port}")
}

#[test]
fn bad_urls_are_refused() {
    for url in ["shm://weights", "127.0.0.1:7071", ""] {
        assert!(matches!(
            GrpcWeightSubscriber::connect(url),
            Err(GrpcError::BadUrl(_))
        ));
        assert!(matches!(
            LearnerClient::connect(url),
            Err(GrpcError::BadUrl(_))
        ));
    }
}

#[test]
fn a_subscriber_without_a_learner_waits_and_stops_promptly() {
    let url = closed_port_url();
    let mut sub = GrpcWeightSubscriber::connect(&url).unwrap();
    assert_eq!(sub.latest().unwrap(), None);
    let t0 = Instant::now();
    assert_eq!(sub.wait_newer(0, Duration::from_millis(300)).unwrap(), None);
    let waited = t0.elapsed();
    assert!(waited >= Duration::from_millis(300) && waited < Duration::from_secs(2));
    assert!(!sub.is_connected());
    assert!(sub.last_error().is_some());
    assert_eq!(sub.last_version(), None);
    let t0 = Instant::now();
    drop(sub);
    assert!(
        t0.elapsed() < Duration::from_secs(1),
        "drop took {:?}",
        t0.elapsed()
    );
}

#[test]
fn calls_to_a_missing_learner_are_unavailable_within_the_timeout() {
    let mut c = LearnerClient::connect(&closed_port_url()).unwrap();
    let t0 = Instant::now();
    let e = c.info(Duration::from_millis(500)).unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unavailable, "{e}");
    assert!(e.to_string().contains("unreachable"), "{e}");
    let e = c.spec(Duration::from_millis(500)).unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unavailable, "{e}");
    assert!(t0.elapsed() < Duration::from_secs(3));
}

#[test]
fn spaces_round_trip_and_bad_ones_are_refused() {
    for s in [
        Space::uniform_box(3, f32::NEG_INFINITY, f32::INFINITY),
        Space::Box {
            low: vec![-1.0, 0.0],
            high: vec![1.0, 5.0],
        },
        Space::Discrete { n: 4 },
    ] {
        assert_eq!(space_from_wire(&space_to_wire(&s)).unwrap(), s);
    }
    let mut bad = space_to_wire(&Space::uniform_box(2, -1.0, 1.0));
    if let Some(maxent_proto::v1::space::Kind::Box(b)) = &mut bad.kind {
        b.high.pop();
    }
    assert!(space_from_wire(&bad).is_err());
    assert!(space_from_wire(&space_to_wire(&Space::Discrete { n: 0 })).is_err());
    assert!(space_from_wire(&maxent_proto::v1::Space { kind: None }).is_err());
}
