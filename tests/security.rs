//! Security and standard services of a real `maxent replay` process: a bearer token guards every
//! RPC but Info (UNAUTHENTICATED with a message saying what was wrong, and the server keeps
//! serving), the gRPC health service answers SERVING, reflection lists the services, and TLS
//! serves https:// clients that trust the CA while refusing plain http.

mod common;

use maxent_core::batch::{Batch, BatchSpec, Transition};
use maxent_proto::client::{ClientError, ReplayClient};
use maxent_proto::serving::{self, health_pb, reflection_pb, ClientSecurity};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};
use tonic::transport::Channel;

const T: Duration = Duration::from_secs(5);
const TOKEN: &str = "tok-3f9a2c7e-test-token-of-forty-characters";

/// A `maxent replay` child process, killed on drop.
struct Server {
    child: Child,
    port: u16,
}

impl Server {
    fn start(data: &std::path::Path, extra: &[String]) -> Server {
        let port = common::free_port();
        let child = common::maxent()
            .args([
                "replay",
                "--listen",
                &format!("127.0.0.1:{port}"),
                "--data-dir",
                &data.display().to_string(),
                "--capacity",
                "10000",
            ])
            .args(extra)
            // The server's token comes from the flags alone.
            .env_remove(serving::TOKEN_ENV)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("replay starts");
        Server { child, port }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Waits (at most 20 s) until `Info` answers through `c`.
fn wait_info(c: &mut ReplayClient) {
    let t0 = Instant::now();
    while let Err(e) = c.info(Duration::from_millis(500)) {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "replay did not come up: {e}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn batch(n: usize) -> Batch {
    let mut b = Batch::with_capacity(
        BatchSpec {
            obs_dim: 3,
            act_dim: 1,
        },
        n,
    );
    for i in 0..n {
        let x = i as f32;
        b.push(&Transition {
            obs: vec![x, 1.0, -x],
            action: vec![0.5],
            reward: -x,
            next_obs: vec![x + 1.0, 1.0, 0.0],
            terminated: false,
            truncated: i == n - 1,
            actor_id: 0,
            episode_id: 0,
            policy_version: 0,
        });
    }
    b
}

fn assert_unauthenticated<T: std::fmt::Debug>(r: Result<T, ClientError>, want: &str, what: &str) {
    match r {
        Err(ClientError::Status { code, message }) => {
            assert_eq!(
                code,
                tonic::Code::Unauthenticated,
                "{what}: {code:?} {message}"
            );
            assert!(message.contains(want), "{what}: message {message:?}");
        }
        other => panic!("{what}: expected UNAUTHENTICATED, got {other:?}"),
    }
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

/// The health status of `service` (`Err` carries the gRPC code).
async fn health(ch: Channel, service: &str) -> Result<i32, tonic::Code> {
    let mut c = health_pb::health_client::HealthClient::new(ch);
    c.check(health_pb::HealthCheckRequest {
        service: service.into(),
    })
    .await
    .map(|r| r.into_inner().status)
    .map_err(|s| s.code())
}

/// The service names server reflection lists.
async fn list_services(ch: Channel) -> Vec<String> {
    use reflection_pb::server_reflection_request::MessageRequest;
    use reflection_pb::server_reflection_response::MessageResponse;
    let mut c = reflection_pb::server_reflection_client::ServerReflectionClient::new(ch);
    let req = reflection_pb::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut resp = c
        .server_reflection_info(tokio_stream::once(req))
        .await
        .expect("reflection answers")
        .into_inner();
    let msg = resp
        .message()
        .await
        .expect("reflection stream")
        .expect("one response");
    match msg.message_response {
        Some(MessageResponse::ListServicesResponse(l)) => {
            l.service.into_iter().map(|s| s.name).collect()
        }
        other => panic!("unexpected reflection response {other:?}"),
    }
}

#[test]
fn token_guards_every_rpc_but_info_and_standard_services_answer() {
    let dir = common::TempDir::new("security-token");
    let token_file = dir.path().join("token");
    std::fs::write(&token_file, format!("{TOKEN}\n")).unwrap();
    let server = Server::start(
        &dir.path().join("data"),
        &["--auth-token-file".into(), token_file.display().to_string()],
    );
    let url = format!("http://127.0.0.1:{}", server.port);

    // Without a token: Info is open, everything else is refused with a message.
    let mut anon = ReplayClient::connect_with(&url, &ClientSecurity::default()).unwrap();
    wait_info(&mut anon);
    assert_unauthenticated(
        anon.insert("replay", &batch(8), T),
        "missing bearer token",
        "insert without token",
    );
    assert_unauthenticated(
        anon.sample("replay", 4, T),
        "missing bearer token",
        "sample without token",
    );
    assert_unauthenticated(
        anon.checkpoint(T),
        "missing bearer token",
        "checkpoint without token",
    );
    assert_unauthenticated(
        anon.set_limits("replay", 1, 0.0, 0.0, T),
        "missing bearer token",
        "set_limits without token",
    );
    assert_unauthenticated(
        anon.update_priorities("replay", &[1], &[1.0], None, T),
        "missing bearer token",
        "update_priorities without token",
    );
    let info = anon.info(T).expect("info needs no token");
    assert_eq!(info.tables[0].size, 0, "nothing was inserted");

    // A wrong token: "bad bearer token".
    let mut wrong =
        ReplayClient::connect_with(&url, &ClientSecurity::default().with_token("nope")).unwrap();
    assert_unauthenticated(
        wrong.insert("replay", &batch(8), T),
        "bad bearer token",
        "insert with a wrong token",
    );

    // The right token: everything works, and the server kept serving after the bad calls.
    let mut ok =
        ReplayClient::connect_with(&url, &ClientSecurity::default().with_token(TOKEN)).unwrap();
    let ack = ok
        .insert("replay", &batch(8), T)
        .expect("insert with token");
    assert_eq!(ack.inserted, 8);
    let s = ok.sample("replay", 4, T).expect("sample with token");
    assert_eq!(s.batch.len(), 4);
    ok.checkpoint(T).expect("checkpoint with token");
    assert_eq!(anon.info(T).unwrap().tables[0].size, 8);

    // The same client, failing again, then the insert stream reopens fine.
    assert_unauthenticated(
        anon.insert("replay", &batch(2), T),
        "missing bearer token",
        "insert without token, again",
    );
    ok.insert("replay", &batch(2), T).expect("second insert");

    // Health and reflection need no token.
    let rt = rt();
    rt.block_on(async {
        let ch = Channel::from_shared(url.clone())
            .unwrap()
            .connect()
            .await
            .unwrap();
        let serving = health_pb::health_check_response::ServingStatus::Serving as i32;
        assert_eq!(health(ch.clone(), "").await, Ok(serving));
        assert_eq!(
            health(ch.clone(), "maxent.v1.ReplayService").await,
            Ok(serving)
        );
        assert_eq!(
            health(ch.clone(), "no.such.Service").await,
            Err(tonic::Code::NotFound)
        );
        let names = list_services(ch).await;
        for want in [
            "maxent.v1.ReplayService",
            "grpc.health.v1.Health",
            "grpc.reflection.v1.ServerReflection",
        ] {
            assert!(names.iter().any(|n| n == want), "{want} not in {names:?}");
        }
    });
}

#[test]
fn tls_serves_https_with_the_ca_and_refuses_plain_http() {
    let dir = common::TempDir::new("security-tls");
    let ck = rcgen::generate_simple_self_signed(vec!["localhost".into(), "127.0.0.1".into()])
        .expect("self-signed certificate");
    let cert = dir.path().join("cert.pem");
    let key = dir.path().join("key.pem");
    std::fs::write(&cert, ck.cert.pem()).unwrap();
    std::fs::write(&key, ck.signing_key.serialize_pem()).unwrap();
    let server = Server::start(
        &dir.path().join("data"),
        &[
            "--tls-cert".into(),
            cert.display().to_string(),
            "--tls-key".into(),
            key.display().to_string(),
        ],
    );
    let https = format!("https://127.0.0.1:{}", server.port);
    let sec = ClientSecurity::default().with_ca_cert(&cert);
    let mut c = ReplayClient::connect_with(&https, &sec).unwrap();
    wait_info(&mut c);
    let ack = c.insert("replay", &batch(4), T).expect("insert over TLS");
    assert_eq!(ack.inserted, 4);
    assert_eq!(c.info(T).unwrap().tables[0].size, 4);

    // Plain http to the TLS port fails; the server goes on serving TLS.
    let mut plain = ReplayClient::connect_with(
        &format!("http://127.0.0.1:{}", server.port),
        &ClientSecurity::default(),
    )
    .unwrap();
    assert!(
        plain.info(Duration::from_secs(2)).is_err(),
        "plain http to a TLS port must fail"
    );
    // https without trusting the self-signed CA fails too.
    // (Or the client refuses to start: a host without a CA store has nothing to trust.)
    if let Ok(mut untrusted) = ReplayClient::connect_with(&https, &ClientSecurity::default()) {
        assert!(
            untrusted.info(Duration::from_secs(2)).is_err(),
            "an untrusted certificate must be refused"
        );
    }
    assert_eq!(c.info(T).unwrap().tables[0].size, 4);

    // Health over TLS through the shared endpoint helper.
    rt().block_on(async {
        let ch = serving::endpoint(&https, &sec)
            .unwrap()
            .connect()
            .await
            .expect("TLS channel");
        let serving = health_pb::health_check_response::ServingStatus::Serving as i32;
        assert_eq!(health(ch, "maxent.v1.ReplayService").await, Ok(serving));
    });
}

#[test]
fn bad_security_flags_fail_at_start_with_a_message() {
    let dir = common::TempDir::new("security-flags");
    let data = dir.path().join("data").display().to_string();
    let port = format!("127.0.0.1:{}", common::free_port());
    let o = common::run(
        &[
            "replay",
            "--listen",
            &port,
            "--data-dir",
            &data,
            "--tls-cert",
            "/nonexistent/cert.pem",
            "--tls-key",
            "/nonexistent/key.pem",
        ],
        "",
    );
    assert!(!o.status.success());
    assert!(
        common::stderr(&o).contains("/nonexistent/cert.pem"),
        "{}",
        common::stderr(&o)
    );
    // Token files that a server refuses, with what its message must say: an empty one, a
    // short one, and the Kubernetes example's placeholder (the last two say how to make one).
    for (name, text, says) in [
        ("empty-token", "\n", "empty"),
        ("short-token", "abc123\n", "maxent token new"),
        (
            "placeholder",
            "replace-me-with-a-random-token\n",
            "maxent token new",
        ),
    ] {
        let f = dir.path().join(name);
        std::fs::write(&f, text).unwrap();
        let o = common::run(
            &[
                "replay",
                "--listen",
                &port,
                "--data-dir",
                &data,
                "--auth-token-file",
                &f.display().to_string(),
            ],
            "",
        );
        assert!(!o.status.success(), "{name} accepted");
        assert!(
            common::stderr(&o).contains(says),
            "{name}: {}",
            common::stderr(&o)
        );
    }
    let o = common::run(
        &[
            "replay",
            "--listen",
            &port,
            "--data-dir",
            &data,
            "--tls-cert",
            "/x.pem",
        ],
        "",
    );
    assert!(!o.status.success(), "--tls-cert alone is refused");
}

/// A server refuses an address beyond loopback without a token, before it binds, and says
/// what to do (the check is `serving::check_exposure`, which every gRPC server calls).
#[test]
fn servers_refuse_to_face_a_network_without_a_token() {
    let dir = common::TempDir::new("security-exposed");
    let data = dir.path().join("data").display().to_string();
    let any = format!("0.0.0.0:{}", common::free_port());
    let o = common::maxent()
        .args(["replay", "--listen", &any, "--data-dir", &data])
        .env_remove("MAXENT_AUTH_TOKEN")
        .env_remove("MAXENT_AUTH_TOKEN_FILE")
        .output()
        .unwrap();
    let err = common::stderr(&o);
    assert!(!o.status.success(), "served on {any}: {err}");
    assert!(
        err.contains("refusing to serve")
            && err.contains("--insecure")
            && err.contains("token new"),
        "{err}"
    );
}
