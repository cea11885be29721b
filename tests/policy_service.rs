//! `PolicyService.Act` on a real `maxent serve` process: a checkpoint from a short
//! `maxent train`, deterministic actions equal to the checkpoint's own policy, stochastic ones
//! in bounds with finite log-probs, each kind of bad input refused with INVALID_ARGUMENT and a
//! message that names it (and the server answering afterwards), concurrent callers, and
//! `maxent act`.

mod common;
use common::*;

use candle_core::Device;
use maxent_core::rng::Rng;
use maxent_core::sac::{checkpoint, Sac};
use maxent_proto::v1::policy_service_client::PolicyServiceClient;
use maxent_proto::v1::{ActRequest, ActStreamRequest, ActStreamResponse};
use maxent_proto::weights_grpc::{Code, GrpcError, PolicyClient};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(10);

/// A `maxent serve` process, SIGTERMed (then killed) on drop.
struct Server {
    child: Child,
    url: String,
}

impl Server {
    /// Serves `checkpoint` on a free port, and on the Unix socket `uds` too if given.
    fn start(checkpoint: &std::path::Path, uds: Option<&std::path::Path>) -> Self {
        let port = free_port();
        let mut args = vec![
            "serve".to_string(),
            "--checkpoint".into(),
            checkpoint.to_str().unwrap().into(),
            "--listen".into(),
            format!("127.0.0.1:{port}"),
        ];
        if let Some(p) = uds {
            args.extend(["--uds".into(), p.to_str().unwrap().into()]);
        }
        let child = maxent()
            .args(&args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("maxent serve starts");
        let url = format!("http://127.0.0.1:{port}");
        let mut c = PolicyClient::connect(&url).unwrap();
        let t0 = Instant::now();
        while c.spec(Duration::from_millis(300)).is_err() {
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "serve did not come up"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        Self { child, url }
    }

    /// SIGTERM, and the exit status.
    fn stop(mut self) -> std::process::ExitStatus {
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
        }
        self.child.wait().expect("serve exits")
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn train(dir: &std::path::Path) -> std::path::PathBuf {
    let out = dir.join("run");
    let o = run(
        &[
            "train",
            "--env",
            "Pendulum-v1",
            "--steps",
            "300",
            "--seed",
            "3",
            "--eval-episodes",
            "1",
            "--out",
            out.to_str().unwrap(),
        ],
        "",
    );
    assert!(o.status.success(), "train failed: {}", stderr(&o));
    out
}

/// Opens an ActStream to `url` (with `token` as a bearer token, if any), sends `requests`
/// before reading anything, and returns the answers to them (by id) and the stream's sender
/// and receiver for more.
type Opened = (
    std::collections::HashMap<u64, ActStreamResponse>,
    tokio::sync::mpsc::Sender<ActStreamRequest>,
    tonic::Streaming<ActStreamResponse>,
);

async fn act_stream(
    url: &str,
    token: Option<&str>,
    requests: Vec<ActStreamRequest>,
) -> Result<Opened, tonic::Status> {
    let mut c = PolicyServiceClient::connect(url.to_string()).await.unwrap();
    let (tx, rx) = tokio::sync::mpsc::channel(256);
    let n = requests.len();
    for r in requests {
        tx.send(r).await.unwrap();
    }
    let mut req = tonic::Request::new(tokio_stream::wrappers::ReceiverStream::new(rx));
    if let Some(t) = token {
        req.metadata_mut()
            .insert("authorization", format!("Bearer {t}").parse().unwrap());
    }
    let mut answers = c.act_stream(req).await?.into_inner();
    let mut got = std::collections::HashMap::new();
    while got.len() < n {
        let a = answers.message().await?.expect("an answer per request");
        assert!(got.insert(a.id, a).is_none(), "two answers to one id");
    }
    Ok((got, tx, answers))
}

fn stream_request(id: u64, obs: &[f32], rows: u32, deterministic: bool) -> ActStreamRequest {
    ActStreamRequest {
        id,
        request: Some(ActRequest {
            observations: obs.to_vec(),
            batch_size: rows,
            deterministic,
        }),
    }
}

fn invalid(r: Result<maxent_proto::v1::ActResponse, GrpcError>, what: &str, want: &str) {
    match r {
        Err(GrpcError::Status { code, message }) => {
            assert_eq!(code, Code::InvalidArgument, "{what}: {message}");
            assert!(
                message.contains(want),
                "{what}: message {message:?} lacks {want:?}"
            );
        }
        other => panic!("{what}: expected INVALID_ARGUMENT, got {other:?}"),
    }
}

#[test]
fn serve_answers_act_like_the_checkpoint() {
    let dir = TempDir::new("policy-service");
    let run_dir = train(dir.path());
    let (tensors, meta) =
        checkpoint::load(&run_dir.join("checkpoint.safetensors"), &Device::Cpu).unwrap();
    let mut sac = Sac::from_metadata(&meta, &Device::Cpu).unwrap();
    sac.load_state(&tensors, &meta).unwrap();

    let uds = dir.path().join("policy.sock");
    let server = Server::start(&run_dir, Some(&uds));
    let mut c = PolicyClient::connect(&server.url).unwrap();
    let spec = c.spec(T).unwrap();
    assert_eq!(spec.env_id, "Pendulum-v1");
    assert_eq!(spec.policy_version, sac.updates());

    // Deterministic: the checkpoint's own policy, row by row, for a batch of 5.
    let obs: Vec<f32> = (0..5)
        .flat_map(|i| {
            let th = i as f32 - 2.0;
            [th.cos(), th.sin(), 0.3 * th]
        })
        .collect();
    let r = c.act(&obs, 5, true, T).unwrap();
    let want = sac.act(&obs, true, &mut Rng::seed(0)).unwrap();
    assert_eq!(r.action_dim, 1);
    assert_eq!(r.policy_version, sac.updates());
    assert_eq!(r.actions.len(), 5);
    for (a, w) in r.actions.iter().zip(&want) {
        assert!((a - w).abs() < 1e-5, "served {a} vs checkpoint {w}");
    }
    let (_, want_lp) = sac
        .act_with_log_prob(&obs, true, &mut Rng::seed(0))
        .unwrap();
    for (l, w) in r.log_probs.iter().zip(&want_lp) {
        assert!((l - w).abs() < 1e-4, "served log-prob {l} vs {w}");
    }

    // Stochastic: in bounds, finite log-probs, not all equal to the mode.
    let many: Vec<f32> = obs.iter().cycle().take(3 * 200).copied().collect();
    let r = c.act(&many, 200, false, T).unwrap();
    assert_eq!((r.actions.len(), r.log_probs.len()), (200, 200));
    assert!(r.actions.iter().all(|a| (-2.0..=2.0).contains(a)));
    assert!(r.log_probs.iter().all(|l| l.is_finite()));
    assert!(r
        .actions
        .iter()
        .zip(want.iter().cycle())
        .any(|(a, w)| (a - w).abs() > 1e-3));

    // Bad input: each refused with a message naming it, and the server keeps answering.
    invalid(
        c.act(&[1.0, 0.0], 1, true, T),
        "short row",
        "expected batch_size 1",
    );
    invalid(
        c.act(&[1.0, f32::NAN, 0.0], 1, false, T),
        "NaN",
        "not finite",
    );
    invalid(c.act(&[], 0, true, T), "empty batch", "batch_size is 0");
    invalid(
        c.act(&vec![0.0; 3 * 5000], 5000, true, T),
        "oversized batch",
        "exceeds",
    );
    invalid(c.act(&obs, 4, true, T), "batch_size mismatch", "15 values");
    let again = c.act(&obs[..3], 1, true, T).unwrap();
    assert!((again.actions[0] - want[0]).abs() < 1e-5);

    // 32 concurrent callers, each its own connection, each gets its own rows back.
    let handles: Vec<_> = (0..32)
        .map(|k| {
            let url = server.url.clone();
            std::thread::spawn(move || {
                let mut c = PolicyClient::connect(&url).unwrap();
                let rows = 1 + k % 4;
                let o: Vec<f32> = (0..rows * 3)
                    .map(|j| ((j + k) as f32 * 0.37).sin())
                    .collect();
                let det = k % 2 == 0;
                let mut out = Vec::new();
                for _ in 0..20 {
                    let r = c.act(&o, rows as u32, det, T).unwrap();
                    assert_eq!(r.actions.len(), rows);
                    assert_eq!(r.log_probs.len(), rows);
                    out.push((o.clone(), det, r));
                }
                out
            })
        })
        .collect();
    for h in handles {
        for (o, det, r) in h.join().expect("caller thread") {
            assert!(r.actions.iter().all(|a| (-2.0..=2.0).contains(a)));
            assert!(r.log_probs.iter().all(|l| l.is_finite()));
            if det {
                let want = sac.act(&o, true, &mut Rng::seed(0)).unwrap();
                for (a, w) in r.actions.iter().zip(&want) {
                    assert!((a - w).abs() < 1e-5, "batched {a} vs {w}");
                }
            }
        }
    }

    // ActStream: 100 requests in flight on one stream (with one bad one among them), all
    // answered by id, deterministic rows equal to the checkpoint's; the bad one's answer carries
    // INVALID_ARGUMENT and the stream goes on; closing our side ends it after the last answer.
    let rows: Vec<Vec<f32>> = (0..100)
        .map(|i| {
            let th = i as f32 * 0.063 - 3.1;
            vec![th.cos(), th.sin(), 0.1 * i as f32 - 5.0]
        })
        .collect();
    let mut requests: Vec<_> = rows
        .iter()
        .enumerate()
        .map(|(i, o)| stream_request(i as u64 + 1, o, 1, true))
        .collect();
    requests.insert(50, stream_request(777, &[1.0, 0.0], 1, true));
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let (got, tx, mut answers) = act_stream(&server.url, None, requests).await.unwrap();
        assert_eq!(got.len(), 101);
        for (i, o) in rows.iter().enumerate() {
            let a = &got[&(i as u64 + 1)];
            assert_eq!(a.code, 0, "{}", a.message);
            let r = a.response.as_ref().unwrap();
            let want = sac.act(o, true, &mut Rng::seed(0)).unwrap();
            assert!(
                (r.actions[0] - want[0]).abs() < 1e-5,
                "row {i}: {r:?} vs {want:?}"
            );
            assert_eq!(r.policy_version, sac.updates());
        }
        let bad = &got[&777];
        assert_eq!(bad.code, tonic::Code::InvalidArgument as u32);
        assert!(
            bad.message.contains("expected batch_size 1"),
            "{}",
            bad.message
        );
        assert!(bad.response.is_none());
        tx.send(stream_request(9000, &rows[0], 1, false))
            .await
            .unwrap();
        let a = answers.message().await.unwrap().unwrap();
        assert_eq!((a.id, a.code), (9000, 0), "{}", a.message);
        drop(tx);
        assert!(
            answers.message().await.unwrap().is_none(),
            "the stream ends"
        );
    });

    // `maxent act` prints the same deterministic action.
    let o = run(
        &[
            "act",
            "--addr",
            &server.url,
            "--obs",
            "1.0,0.0,0.0",
            "--deterministic",
            "--json",
        ],
        "",
    );
    assert!(o.status.success(), "act failed: {}", stderr(&o));
    let v = &stdout_lines(&o)[0];
    let want = sac.act(&[1.0, 0.0, 0.0], true, &mut Rng::seed(0)).unwrap();
    let got = v["actions"][0][0].as_f64().unwrap() as f32;
    assert!((got - want[0]).abs() < 1e-5, "{v}");
    assert_eq!(v["policy_version"], sac.updates());
    let o = run(&["act", "--addr", &server.url, "--obs", "1.0,nope"], "");
    assert!(!o.status.success());
    assert!(stderr(&o).contains("nope"), "{}", stderr(&o));

    // The same server on its Unix socket (--uds): the same spec and the same action.
    let unix = format!("unix:{}", uds.display());
    let spec = PolicyClient::connect(&unix).unwrap().spec(T).unwrap();
    assert_eq!(
        (spec.env_id.as_str(), spec.policy_version),
        ("Pendulum-v1", sac.updates())
    );
    let o = run(
        &[
            "act",
            "--addr",
            &unix,
            "--obs",
            "1.0,0.0,0.0",
            "--deterministic",
            "--json",
        ],
        "",
    );
    assert!(
        o.status.success(),
        "act over the socket failed: {}",
        stderr(&o)
    );
    let v = &stdout_lines(&o)[0];
    let over_uds = v["actions"][0][0].as_f64().unwrap() as f32;
    assert_eq!(over_uds, got, "{v}");

    assert!(server.stop().success());
    assert!(!uds.exists(), "serve removes its socket file at exit");
}

#[test]
fn serve_without_a_checkpoint_says_so() {
    let o = run(
        &[
            "serve",
            "--checkpoint",
            "/nonexistent/run",
            "--listen",
            "127.0.0.1:0",
        ],
        "",
    );
    assert!(!o.status.success());
    assert!(stderr(&o).contains("/nonexistent/run"), "{}", stderr(&o));
}

#[test]
fn bench_act_reports_one_json_line_per_transport_mode_and_client_count() {
    let o = run(
        &[
            "bench",
            "act",
            "--json",
            "--seconds",
            "0.3",
            "--clients",
            "1,4",
        ],
        "",
    );
    assert!(o.status.success(), "bench act failed: {}", stderr(&o));
    let lines = stdout_lines(&o);
    assert_eq!(lines.len(), 8, "{lines:?}");
    let runs = ["tcp", "uds"].into_iter().flat_map(|t| {
        [("unary", 1), ("unary", 4), ("stream", 1), ("stream", 4)].map(|(m, n)| (t, m, n))
    });
    for (l, (transport, mode, n)) in lines.iter().zip(runs) {
        assert_eq!(
            (l["transport"].as_str(), l["mode"].as_str(), &l["clients"]),
            (Some(transport), Some(mode), &n.into())
        );
        assert_eq!(l["errors"], 0);
        assert!(l["actions_per_s"].as_f64().unwrap() > 0.0, "{l}");
        let (p50, p99) = (l["p50_us"].as_f64().unwrap(), l["p99_us"].as_f64().unwrap());
        assert!(0.0 < p50 && p50 <= p99, "{l}");
    }
}

/// `maxent serve` over TLS: `maxent act` and `maxent health` reach it at https:// with the CA
/// from MAXENT_TLS_CA; plain http to the same port gets no answer.
#[test]
fn serve_over_tls_answers_act_and_health() {
    let dir = TempDir::new("policy-tls");
    let ckpt = train(dir.path());
    let ck = rcgen::generate_simple_self_signed(vec!["localhost".into(), "127.0.0.1".into()])
        .expect("self-signed certificate");
    let (cert, key) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    std::fs::write(&cert, ck.cert.pem()).unwrap();
    std::fs::write(&key, ck.signing_key.serialize_pem()).unwrap();
    let port = free_port();
    let mut child = maxent()
        .args(["serve", "--checkpoint", ckpt.to_str().unwrap()])
        .args(["--listen", &format!("127.0.0.1:{port}"), "--tls-cert"])
        .arg(&cert)
        .arg("--tls-key")
        .arg(&key)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let https = format!("https://127.0.0.1:{port}");
    let with_ca = |args: &[&str]| {
        maxent()
            .args(args)
            .env("MAXENT_TLS_CA", &cert)
            .output()
            .unwrap()
    };
    let t0 = Instant::now();
    while !with_ca(&["health", "--addr", &https]).status.success() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "TLS serve did not come up"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let o = with_ca(&[
        "act",
        "--addr",
        &https,
        "--obs",
        "1,0,0",
        "--deterministic",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&o.stdout).lines().last().unwrap()).unwrap();
    assert_eq!(v["actions"].as_array().unwrap().len(), 1, "{v}");
    let plain = format!("http://127.0.0.1:{port}");
    let o = maxent()
        .args(["health", "--addr", &plain, "--timeout-ms", "1000"])
        .output()
        .unwrap();
    assert!(!o.status.success(), "plain http reached the TLS server");
    let _ = child.kill();
    let _ = child.wait();
}

/// `serve --auth-token-file`: `act` without the token (or with a wrong one) fails with
/// UNAUTHENTICATED and says so, health answers without one, and the token from
/// MAXENT_AUTH_TOKEN (what `maxent --auth-token` sets) gets actions.
#[test]
fn serve_with_a_token_refuses_calls_without_it() {
    let dir = TempDir::new("policy-token");
    let ckpt = train(dir.path());
    let token = dir.path().join("token");
    std::fs::write(&token, "s3cret-token-for-tests-0123456789abcdef\n").unwrap();
    let port = free_port();
    let mut child = maxent()
        .args(["serve", "--checkpoint", ckpt.to_str().unwrap()])
        .args([
            "--listen",
            &format!("127.0.0.1:{port}"),
            "--auth-token-file",
        ])
        .arg(&token)
        .env_remove("MAXENT_AUTH_TOKEN")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let url = format!("http://127.0.0.1:{port}");
    let t0 = Instant::now();
    let health = || {
        maxent()
            .args(["health", "--addr", &url])
            .env_remove("MAXENT_AUTH_TOKEN")
            .output()
            .unwrap()
    };
    while !health().status.success() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "serve did not come up"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let act = |tok: Option<&str>| {
        let mut c = maxent();
        c.args([
            "act",
            "--addr",
            &url,
            "--obs",
            "1,0,0",
            "--deterministic",
            "--json",
        ]);
        match tok {
            Some(t) => c.env("MAXENT_AUTH_TOKEN", t),
            None => c.env_remove("MAXENT_AUTH_TOKEN"),
        };
        c.output().unwrap()
    };
    for tok in [None, Some("wrong")] {
        let o = act(tok);
        let err = String::from_utf8_lossy(&o.stderr).to_lowercase();
        assert!(!o.status.success(), "act with {tok:?} was answered");
        assert!(err.contains("unauthenticated"), "{tok:?}: {err}");
    }
    let o = act(Some("s3cret-token-for-tests-0123456789abcdef"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // ActStream: refused when it opens without the token, answered with it.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        for tok in [None, Some("wrong")] {
            match act_stream(
                &url,
                tok,
                vec![stream_request(1, &[1.0, 0.0, 0.0], 1, true)],
            )
            .await
            {
                Err(s) => assert_eq!(s.code(), tonic::Code::Unauthenticated, "{tok:?}: {s}"),
                Ok(_) => panic!("ActStream with {tok:?} was answered"),
            }
        }
        let (got, _, _) = act_stream(
            &url,
            Some("s3cret-token-for-tests-0123456789abcdef"),
            vec![stream_request(1, &[1.0, 0.0, 0.0], 1, true)],
        )
        .await
        .unwrap();
        assert_eq!(got[&1].code, 0, "{}", got[&1].message);
    });
    let v: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&o.stdout).lines().last().unwrap()).unwrap();
    assert_eq!(v["actions"].as_array().unwrap().len(), 1, "{v}");
    // The token from a file named by MAXENT_AUTH_TOKEN_FILE (a mounted Docker or Kubernetes
    // secret) works the same; a file that is not there stops the command with its path.
    let act_file = |path: &std::path::Path| {
        maxent()
            .args(["act", "--addr", &url, "--obs", "1,0,0", "--deterministic"])
            .env_remove("MAXENT_AUTH_TOKEN")
            .env("MAXENT_AUTH_TOKEN_FILE", path)
            .output()
            .unwrap()
    };
    let o = act_file(&token);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let missing = dir.path().join("no-such-token");
    let o = act_file(&missing);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("no-such-token"),
        "{err}"
    );
    let _ = child.kill();
    let _ = child.wait();
}
