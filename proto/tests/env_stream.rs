//! `EnvSession`'s steps over `StepStream`, against a small EnvService written here (one Box
//! dimension; a step's observation is twice its action): the stream answers as Step does, an
//! error ends the stream and the next step opens another, a host without StepStream is stepped
//! with unary calls, and a stream that never answers fails within the deadline.
//! (Against the real Python host: tests/python_client.rs.)

use maxent_core::space::Space;
use maxent_proto::convert::{f32_from_bytes, f32_to_bytes};
use maxent_proto::env_client::{EnvClientError, EnvSession, EnvUrl};
use maxent_proto::v1::env_service_server::{EnvService, EnvServiceServer};
use maxent_proto::v1::{
    CloseSessionRequest, CloseSessionResponse, CreateSessionRequest, EnvFrame, EnvRenderRequest,
    EnvResetRequest, EnvResetResponse, EnvSessionSpec, EnvStepRequest, EnvStepResponse,
};
use maxent_proto::weights_grpc::space_to_wire;
use std::pin::Pin;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

#[derive(Clone, Copy, PartialEq)]
enum StreamMode {
    Serve,
    Unimplemented,
    /// Reads the requests and never answers.
    Silent,
}

#[derive(Default)]
struct Counts {
    unary: AtomicUsize,
    streamed: AtomicUsize,
    streams: AtomicUsize,
}

struct Fake {
    mode: StreamMode,
    counts: Arc<Counts>,
}

/// One copy: obs = 2·action, reward = action, terminated when the action is exactly 1;
/// an action outside [-1, 1] is refused.
fn step(req: &EnvStepRequest) -> Result<EnvStepResponse, Status> {
    let a = f32_from_bytes(&req.actions);
    if a.len() != 1 || a[0].abs() > 1.0 {
        return Err(Status::invalid_argument(format!(
            "action {a:?} outside [-1, 1]"
        )));
    }
    let done = a[0] == 1.0;
    Ok(EnvStepResponse {
        obs: f32_to_bytes(&[if done { 0.0 } else { 2.0 * a[0] }]),
        rewards: f32_to_bytes(&[a[0]]),
        terminated: vec![done as u8],
        truncated: vec![0],
        final_obs: if done {
            f32_to_bytes(&[2.0])
        } else {
            Vec::new()
        },
    })
}

type Answers = Pin<Box<dyn Stream<Item = Result<EnvStepResponse, Status>> + Send>>;

#[tonic::async_trait]
impl EnvService for Fake {
    async fn create_session(
        &self,
        r: Request<CreateSessionRequest>,
    ) -> Result<Response<EnvSessionSpec>, Status> {
        let space = space_to_wire(&Space::Box {
            low: vec![-1.0],
            high: vec![1.0],
        });
        Ok(Response::new(EnvSessionSpec {
            session_id: "s1".into(),
            env_id: r.get_ref().env_id.clone(),
            num_envs: 1,
            observation_space: Some(space.clone()),
            action_space: Some(space),
            max_episode_steps: 0,
            host: "the test's fake".into(),
        }))
    }

    async fn reset(
        &self,
        _: Request<EnvResetRequest>,
    ) -> Result<Response<EnvResetResponse>, Status> {
        Ok(Response::new(EnvResetResponse {
            obs: f32_to_bytes(&[0.0]),
        }))
    }

    async fn step(&self, r: Request<EnvStepRequest>) -> Result<Response<EnvStepResponse>, Status> {
        self.counts.unary.fetch_add(1, Ordering::SeqCst);
        step(r.get_ref()).map(Response::new)
    }

    type StepStreamStream = Answers;

    async fn step_stream(
        &self,
        r: Request<Streaming<EnvStepRequest>>,
    ) -> Result<Response<Answers>, Status> {
        if self.mode == StreamMode::Unimplemented {
            return Err(Status::unimplemented("no StepStream here"));
        }
        self.counts.streams.fetch_add(1, Ordering::SeqCst);
        let (mode, counts) = (self.mode, Arc::clone(&self.counts));
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let mut inbound = r.into_inner();
        tokio::spawn(async move {
            while let Some(Ok(req)) = inbound.next().await {
                if mode == StreamMode::Silent {
                    continue;
                }
                counts.streamed.fetch_add(1, Ordering::SeqCst);
                let answer = step(&req);
                let failed = answer.is_err();
                if tx.send(answer).await.is_err() || failed {
                    return; // an error ends the stream
                }
            }
            drop(tx);
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(rx),
        )))
    }

    async fn render(&self, _: Request<EnvRenderRequest>) -> Result<Response<EnvFrame>, Status> {
        Err(Status::failed_precondition("no render"))
    }

    async fn close_session(
        &self,
        _: Request<CloseSessionRequest>,
    ) -> Result<Response<CloseSessionResponse>, Status> {
        Ok(Response::new(CloseSessionResponse {}))
    }
}

/// Serves a [`Fake`] on a loopback port (a background runtime); returns its URL and counts.
fn serve(mode: StreamMode) -> (EnvUrl, Arc<Counts>, tokio::runtime::Runtime) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let counts = Arc::new(Counts::default());
    let fake = Fake {
        mode,
        counts: Arc::clone(&counts),
    };
    let listener = rt
        .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
        .unwrap();
    let addr = listener.local_addr().unwrap();
    rt.spawn(async move {
        tonic::transport::Server::builder()
            .add_service(EnvServiceServer::new(fake))
            .serve_with_incoming(tonic::transport::server::TcpIncoming::from(listener))
            .await
    });
    let url = EnvUrl::parse(&format!("grpc://{addr}/Fake-v0")).unwrap();
    (url, counts, rt)
}

fn session(url: &EnvUrl, timeout: Duration) -> EnvSession {
    let mut s = EnvSession::create(url, "", 1, 0, timeout).unwrap();
    assert_eq!(s.reset(&[0]).unwrap(), vec![0.0]);
    s
}

#[test]
fn steps_go_over_one_stream_and_answer_as_step_does() {
    let (url, counts, _rt) = serve(StreamMode::Serve);
    let mut s = session(&url, Duration::from_secs(10));
    for i in 0..50 {
        let a = (i % 7) as f32 / 10.0;
        let b = s.step(&[a]).unwrap();
        assert_eq!((b.obs, b.rewards), (vec![2.0 * a], vec![a]));
        assert_eq!((b.terminated, b.truncated), (vec![false], vec![false]));
    }
    // An episode end: the next episode's first obs, and the true next_obs.
    let b = s.step(&[1.0]).unwrap();
    assert_eq!(
        (b.obs, b.next_obs, b.terminated),
        (vec![0.0], vec![2.0], vec![true])
    );
    assert_eq!(counts.streams.load(Ordering::SeqCst), 1, "one stream");
    assert_eq!(counts.streamed.load(Ordering::SeqCst), 51);
    assert_eq!(counts.unary.load(Ordering::SeqCst), 0, "no unary Step");
}

#[test]
fn an_error_ends_the_stream_and_the_next_step_opens_another() {
    let (url, counts, _rt) = serve(StreamMode::Serve);
    let mut s = session(&url, Duration::from_secs(10));
    s.step(&[0.5]).unwrap();
    match s.step(&[3.0]) {
        Err(EnvClientError::Status { code, message, .. }) => {
            assert_eq!(code, tonic::Code::InvalidArgument);
            assert!(message.contains("outside [-1, 1]"), "{message}");
        }
        other => panic!("a refused action gave {other:?}"),
    }
    for _ in 0..3 {
        assert_eq!(s.step(&[0.25]).unwrap().obs, vec![0.5]);
    }
    assert_eq!(counts.streams.load(Ordering::SeqCst), 2);
    assert_eq!(counts.unary.load(Ordering::SeqCst), 0);
}

#[test]
fn a_host_without_step_stream_is_stepped_with_unary_calls() {
    let (url, counts, _rt) = serve(StreamMode::Unimplemented);
    let mut s = session(&url, Duration::from_secs(10));
    for _ in 0..5 {
        assert_eq!(s.step(&[-0.5]).unwrap().obs, vec![-1.0]);
    }
    assert_eq!(counts.unary.load(Ordering::SeqCst), 5);
    assert_eq!(counts.streams.load(Ordering::SeqCst), 0);
}

#[test]
fn a_stream_that_never_answers_fails_within_the_deadline() {
    let (url, _counts, _rt) = serve(StreamMode::Silent);
    let mut s = session(&url, Duration::from_millis(500));
    let t0 = Instant::now();
    let e = s.step(&[0.0]).unwrap_err();
    let waited = t0.elapsed();
    assert!(e.is_transient(), "{e}");
    assert!(
        e.to_string().contains("no answer"),
        "the error says why: {e}"
    );
    assert!(
        waited >= Duration::from_millis(450) && waited < Duration::from_secs(5),
        "{waited:?}"
    );
}
