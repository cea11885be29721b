//! The replay service as a real process: SIGKILL in the middle of acknowledged inserts loses
//! nothing acknowledged; sampling and limiter counters survive a restart; a blocked sample
//! honours its deadline on both transports; bad input gets a clear status and the service keeps
//! serving.

mod common;

use maxent_core::batch::{Batch, BatchSpec, Transition};
use maxent_proto::client::ReplayClient;
use std::collections::HashMap;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

struct Server {
    child: Child,
    url: String,
}

impl Server {
    fn start(port: u16, data: &std::path::Path, extra: &[&str]) -> Server {
        let mut args = vec![
            "replay".to_string(),
            "--listen".into(),
            format!("127.0.0.1:{port}"),
            "--data-dir".into(),
            data.display().to_string(),
            "--capacity".into(),
            "200000".into(),
        ];
        args.extend(extra.iter().map(|s| s.to_string()));
        let child = common::maxent()
            .args(&args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("replay starts");
        let url = format!("http://127.0.0.1:{port}");
        let s = Server { child, url };
        s.wait_ready();
        s
    }

    fn wait_ready(&self) {
        common::wait_replay(&self.url);
    }

    fn kill(&mut self) {
        let _ = self.child.kill(); // SIGKILL
        let _ = self.child.wait();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A batch of `n` transitions whose contents are derived from their global index `from + k`.
fn batch(from: u64, n: usize) -> Batch {
    let mut b = Batch::with_capacity(
        BatchSpec {
            obs_dim: 3,
            act_dim: 1,
        },
        n,
    );
    for k in 0..n as u64 {
        let i = from + k;
        let x = i as f32;
        b.push(&Transition {
            obs: vec![x, (x * 0.37).sin(), -x],
            action: vec![(x * 0.11).cos()],
            reward: -((i % 97) as f32),
            next_obs: vec![x + 0.5, 1.0, 2.0],
            terminated: i.is_multiple_of(5),
            truncated: i.is_multiple_of(7),
            actor_id: (i % 3) as u32,
            episode_id: i / 200,
            policy_version: i / 1000,
        });
    }
    b
}

/// A checksum over every field of transition `t`.
fn checksum(t: &Transition) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |v: u64| {
        h ^= v;
        h = h.wrapping_mul(0x0100_0000_01b3);
    };
    for x in t
        .obs
        .iter()
        .chain(&t.action)
        .chain(&t.next_obs)
        .chain(std::iter::once(&t.reward))
    {
        eat(x.to_bits() as u64);
    }
    eat(t.terminated as u64);
    eat(t.truncated as u64);
    eat(t.actor_id as u64);
    eat(t.episode_id);
    eat(t.policy_version);
    h
}

fn table_info(c: &mut ReplayClient) -> maxent_proto::v1::TableInfo {
    c.info(Duration::from_secs(2)).unwrap().tables.remove(0)
}

#[test]
fn sigkill_mid_stream_loses_no_acknowledged_insert() {
    let dir = common::TempDir::new("replay-kill");
    let port = common::free_port();
    let mut server = Server::start(port, dir.path(), &["--snapshot-every", "1"]);
    let url = server.url.clone();

    // A writer streams acknowledged inserts; the server is killed while it does. The writer
    // stops at 190k transitions (paced, so the kill comes first), below the table's capacity, so nothing is evicted.
    let progress = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let p2 = progress.clone();
    let writer = std::thread::spawn(move || {
        let mut c = ReplayClient::connect(&url).unwrap();
        let mut acked: Vec<(u64, usize)> = Vec::new();
        let mut next = 0u64;
        let t0 = Instant::now();
        while next < 190_000 && t0.elapsed() < Duration::from_secs(60) {
            let n = 64;
            match c.insert("replay", &batch(next, n), Duration::from_secs(2)) {
                Ok(ack) => {
                    assert_eq!(ack.inserted as usize, n);
                    acked.push((next, n));
                    next += n as u64;
                    p2.store(next as usize, std::sync::atomic::Ordering::Relaxed);
                    std::thread::sleep(Duration::from_micros(500));
                }
                Err(_) => break, // the server died
            }
        }
        acked
    });
    // Kill once a good part is acknowledged and at least one background snapshot ran.
    let t0 = Instant::now();
    while progress.load(std::sync::atomic::Ordering::Relaxed) < 40_000
        || t0.elapsed() < Duration::from_millis(1500)
    {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "writer made no progress"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    server.kill();
    let acked = writer.join().unwrap();
    let acked_n: usize = acked.iter().map(|a| a.1).sum();
    assert!(
        acked_n > 1000,
        "only {acked_n} transitions acknowledged before the kill"
    );

    // Restart on the same data: everything acknowledged is there.
    let server = Server::start(port, dir.path(), &[]);
    let mut c = ReplayClient::connect(&server.url).unwrap();
    let info = table_info(&mut c);
    assert!(
        info.inserted as usize >= acked_n,
        "{} < {acked_n}",
        info.inserted
    );
    drop(server);

    // Read the restored table directly and compare contents transition by transition.
    let cfg = maxent_replay::config::ReplayConfig::single({
        let mut t = maxent_replay::config::TableConfig::new("replay", 3, 1);
        t.capacity = 200_000;
        t
    });
    let (replay, _) = maxent_replay::service::Replay::open(cfg, dir.path()).unwrap();
    let held = replay.contents("replay").unwrap();
    let mut by_index: HashMap<u64, u64> = HashMap::new();
    for i in 0..held.len() {
        let t = held.get(i);
        by_index.insert(t.obs[0] as u64, checksum(&t));
    }
    let mut sum_want = 0u64;
    let mut sum_got = 0u64;
    for &(from, n) in &acked {
        let b = batch(from, n);
        for k in 0..n {
            let t = b.get(k);
            let i = from + k as u64;
            let got = by_index
                .get(&i)
                .unwrap_or_else(|| panic!("acknowledged transition {i} lost"));
            sum_want = sum_want.wrapping_add(checksum(&t));
            sum_got = sum_got.wrapping_add(*got);
        }
    }
    assert_eq!(
        sum_got, sum_want,
        "content checksum of acknowledged transitions"
    );
}

#[test]
fn sampling_and_limiter_counters_survive_restart() {
    let dir = common::TempDir::new("replay-restore");
    let port = common::free_port();
    let mut server = Server::start(port, dir.path(), &["--min-size", "100"]);
    let mut c = ReplayClient::connect(&server.url).unwrap();
    for k in 0..10 {
        c.insert("replay", &batch(k * 100, 100), Duration::from_secs(5))
            .unwrap();
    }
    for _ in 0..7 {
        let s = c.sample("replay", 50, Duration::from_secs(5)).unwrap();
        assert_eq!(s.batch.len(), 50);
    }
    let before = table_info(&mut c);
    assert_eq!(
        (before.inserted, before.sampled, before.size),
        (1000, 350, 1000)
    );
    // Sample counts reach the disk on the service's 200 ms sync timer.
    std::thread::sleep(Duration::from_millis(600));
    server.kill();

    let server = Server::start(port, dir.path(), &["--min-size", "100"]);
    let mut c = ReplayClient::connect(&server.url).unwrap();
    let after = table_info(&mut c);
    assert_eq!(
        (after.inserted, after.sampled, after.size),
        (1000, 350, 1000)
    );
    let s = c.sample("replay", 256, Duration::from_secs(5)).unwrap();
    assert_eq!(s.batch.len(), 256);
    // Sampled rows are rows that were inserted.
    for i in 0..s.batch.len() {
        let t = s.batch.get(i);
        let want = batch(t.obs[0] as u64, 1).get(0);
        assert_eq!(t, want);
    }
}

fn assert_deadline(c: &mut ReplayClient, timeout: Duration) {
    let t0 = Instant::now();
    let e = c.sample("replay", 10, timeout).unwrap_err();
    let waited = t0.elapsed();
    assert_eq!(e.code(), tonic::Code::DeadlineExceeded, "{e}");
    assert!(waited >= timeout, "returned after {waited:?}");
    assert!(
        waited < timeout + Duration::from_millis(1500),
        "returned after {waited:?}"
    );
}

#[test]
fn blocked_sample_honours_its_deadline_and_bad_input_is_rejected() {
    let dir = common::TempDir::new("replay-deadline");
    let port = common::free_port();
    let shm = format!("test-deadline-{}", std::process::id());
    let metrics_port = common::free_port();
    let metrics = format!("127.0.0.1:{metrics_port}");
    let server = Server::start(
        port,
        dir.path(),
        &[
            "--min-size",
            "1000",
            "--shm",
            &shm,
            "--metrics-listen",
            &metrics,
        ],
    );
    let mut grpc = ReplayClient::connect(&server.url).unwrap();
    let mut local = ReplayClient::connect(&format!("shm://{shm}")).unwrap();
    assert_deadline(&mut grpc, Duration::from_millis(300));
    assert_deadline(&mut local, Duration::from_millis(300));

    // Bad input: each gets a clear status; the service keeps serving.
    let e = grpc
        .insert("nope", &batch(0, 4), Duration::from_secs(2))
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::NotFound, "{e}");
    let mut wrong = Batch::with_capacity(
        BatchSpec {
            obs_dim: 2,
            act_dim: 1,
        },
        1,
    );
    wrong.push(&Transition {
        obs: vec![0.0, 0.0],
        action: vec![0.0],
        reward: 0.0,
        next_obs: vec![0.0, 0.0],
        terminated: false,
        truncated: false,
        actor_id: 0,
        episode_id: 0,
        policy_version: 0,
    });
    for c in [&mut grpc, &mut local] {
        let e = c
            .insert("replay", &wrong, Duration::from_secs(2))
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e}");
        let mut nan = batch(0, 3);
        nan.reward[1] = f32::NAN;
        let e = c
            .insert("replay", &nan, Duration::from_secs(2))
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e}");
        let e = c
            .insert("replay", &Batch::default(), Duration::from_secs(2))
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e}");
    }
    let big = batch(0, 70_000);
    let e = grpc
        .insert("replay", &big, Duration::from_secs(10))
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e}");
    // Garbage bytes on the shm endpoint get INVALID_ARGUMENT, not a crash.
    {
        use prost::Message;
        let raw = maxent_proto::shm::ShmClient::connect(&shm, Default::default()).unwrap();
        let bytes = raw
            .call(b"\xff\xfe garbage \x00", Duration::from_secs(2))
            .unwrap();
        let resp = maxent_proto::v1::ShmResponse::decode(bytes.as_slice()).unwrap();
        match resp.result {
            Some(maxent_proto::v1::shm_response::Result::Error(e)) => {
                assert_eq!(e.code, tonic::Code::InvalidArgument as i32, "{}", e.message)
            }
            other => panic!("garbage answered with {other:?}"),
        }
    }
    // Still serving, on both transports.
    grpc.insert("replay", &batch(0, 10), Duration::from_secs(2))
        .unwrap();
    local
        .insert("replay", &batch(10, 10), Duration::from_secs(2))
        .unwrap();
    assert_eq!(table_info(&mut grpc).size, 20);
    // Limits change at run time: with min size 1 the blocked sample goes through.
    grpc.set_limits("replay", 1, 0.0, 0.0, Duration::from_secs(2))
        .unwrap();
    assert_eq!(
        local
            .sample("replay", 10, Duration::from_secs(2))
            .unwrap()
            .batch
            .len(),
        10
    );
}

/// `maxent replay --uds PATH`: gRPC on the Unix socket serves the same tables as the TCP port
/// (inserted over the socket, counted and sampled over TCP, sampled back over the socket);
/// a second service on the live socket is refused with a message naming it; SIGTERM removes
/// the socket file.
#[test]
fn grpc_on_the_unix_socket_serves_the_same_tables_and_its_file_goes_at_exit() {
    let dir = common::TempDir::new("replay-uds");
    let sock = dir.path().join("replay.sock");
    let sock_s = sock.to_str().unwrap();
    let port = common::free_port();
    let mut server = Server::start(port, &dir.path().join("data"), &["--uds", sock_s]);
    let unix = format!("unix:{sock_s}");
    let mut over_uds = ReplayClient::connect(&unix).unwrap();
    for k in 0..4 {
        let ack = over_uds
            .insert("replay", &batch(k * 50, 50), Duration::from_secs(5))
            .unwrap();
        assert_eq!(ack.inserted, 50);
    }
    let mut over_tcp = ReplayClient::connect(&server.url).unwrap();
    let t = table_info(&mut over_tcp);
    assert_eq!((t.inserted, t.size), (200, 200));
    for c in [&mut over_tcp, &mut over_uds] {
        let s = c.sample("replay", 64, Duration::from_secs(5)).unwrap();
        assert_eq!(s.batch.len(), 64);
        for i in 0..s.batch.len() {
            let got = s.batch.get(i);
            assert_eq!(got, batch(got.obs[0] as u64, 1).get(0));
        }
    }

    let o = common::maxent()
        .args([
            "replay",
            "--listen",
            &format!("127.0.0.1:{}", common::free_port()),
            "--data-dir",
            dir.path().join("data2").to_str().unwrap(),
            "--uds",
            sock_s,
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(sock_s) && err.contains("listening on this socket already"),
        "{err}"
    );
    assert_eq!(table_info(&mut over_uds).inserted, 200, "still served");

    unsafe {
        libc::kill(server.child.id() as libc::pid_t, libc::SIGTERM);
    }
    let st = server.child.wait().unwrap();
    assert!(st.success(), "{st}");
    assert!(!sock.exists(), "the socket file is removed at exit");
}

/// The unary `InsertBatch` (what the Python client uses): an ack per call with the request's id,
/// the same exactly-once tags as the stream (a resend of an acknowledged batch is a duplicate,
/// stored once), a clear INVALID_ARGUMENT for a bad batch, and the service keeps serving.
#[test]
fn unary_insert_batch_acks_dedups_and_rejects_bad_input() {
    use maxent_proto::v1::replay_service_client::ReplayServiceClient;
    use maxent_proto::v1::InsertRequest;
    let dir = common::TempDir::new("replay-insert-batch");
    let port = common::free_port();
    let server = Server::start(port, dir.path(), &[]);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let mut c = ReplayServiceClient::connect(server.url.clone())
            .await
            .unwrap();
        let req = |id: u64, seq: u64, b: &Batch| InsertRequest {
            table: "replay".into(),
            batch: Some(maxent_proto::convert::to_wire(b)),
            request_id: id,
            timeout_ms: 2000,
            producer: "test/unary".into(),
            epoch: 1,
            producer_seq: seq,
        };
        let first = batch(0, 8);
        let ack = c
            .insert_batch(req(41, 1, &first))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            (ack.request_id, ack.inserted, ack.duplicate),
            (41, 8, false)
        );
        let again = c
            .insert_batch(req(42, 1, &first))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            (again.request_id, again.inserted, again.duplicate),
            (42, 0, true)
        );
        let ack = c
            .insert_batch(req(43, 2, &batch(8, 4)))
            .await
            .unwrap()
            .into_inner();
        assert_eq!((ack.inserted, ack.duplicate), (4, false));
        let mut bad = req(44, 3, &batch(12, 2));
        bad.batch.as_mut().unwrap().obs.truncate(5);
        let e = c.insert_batch(bad).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{}", e.message());
        let e = c
            .insert_batch(InsertRequest {
                table: "nope".into(),
                ..req(45, 3, &batch(12, 2))
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::NotFound, "{}", e.message());
    });
    let mut c = ReplayClient::connect(&server.url).unwrap();
    assert_eq!(table_info(&mut c).size, 12, "the duplicate was stored once");
}

/// `SampleStream`s are capped (each holds a blocking thread): past the cap a new one gets
/// RESOURCE_EXHAUSTED, the open ones keep streaming, and closing one makes room again.
#[test]
fn sample_streams_past_the_cap_are_refused_and_room_returns() {
    use maxent_proto::v1::replay_service_client::ReplayServiceClient;
    use maxent_proto::v1::SampleStreamRequest;
    use maxent_replay::grpc::MAX_SAMPLE_STREAMS;
    let dir = common::TempDir::new("replay-stream-cap");
    let port = common::free_port();
    let server = Server::start(port, dir.path(), &[]);
    let mut w = ReplayClient::connect(&server.url).unwrap();
    w.insert("replay", &batch(0, 64), Duration::from_secs(5))
        .unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let mut c = ReplayServiceClient::connect(server.url.clone())
            .await
            .unwrap();
        let req = || SampleStreamRequest {
            table: "replay".into(),
            batch_size: 4,
            prefetch: 1,
            ..Default::default()
        };
        let mut open = Vec::new();
        for _ in 0..MAX_SAMPLE_STREAMS {
            open.push(
                c.sample_stream(req())
                    .await
                    .expect("under the cap")
                    .into_inner(),
            );
        }
        let e = c.sample_stream(req()).await.expect_err("past the cap");
        assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e}");
        assert!(e.message().contains("SampleStreams are open"), "{e}");
        // The open ones still serve.
        let first = open[0].message().await.unwrap().expect("a batch");
        let got = maxent_proto::convert::from_wire(&first.batch.unwrap()).unwrap();
        assert_eq!(got.reward.len(), 4);
        drop(open.pop());
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            match c.sample_stream(req()).await {
                Ok(_) => break,
                Err(e)
                    if e.code() == tonic::Code::ResourceExhausted && Instant::now() < deadline =>
                {
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
                Err(e) => panic!("after closing one: {e}"),
            }
        }
    });
}
