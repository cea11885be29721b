//! The batching inference engine behind `PolicyService.Act`.
//!
//! One thread owns the policy (a [`Sac`] rebuilt from the weights the server publishes) and a
//! queue of pending requests. It takes requests until the batch holds [`InferenceConfig::max_batch`]
//! rows or the oldest request has waited [`InferenceConfig::max_wait`], then runs one forward
//! pass per group (deterministic, stochastic) and answers every request of the batch. Under
//! load the thread is busy while new requests queue up, so the next batch is full (or past its
//! wait) at once: batching grows with the load. The thread waits for more requests only while
//! the mean gap between arrivals says one is due before the deadline, so a lone caller is not
//! held up waiting for company.
//!
//! Requests are validated before they are queued ([`Engine::validate`]): a bad one never reaches
//! the policy, and the engine keeps serving. Sampling draws from a seeded
//! [`maxent_core::rng::Rng`] owned by the thread.
//!
//! Weights: [`Engine::publish`] stores the newest safetensors blob (cheap: the bytes are shared,
//! only the header is read); the thread loads it before its next batch, with
//! [`Sac::load_policy_bytes`] when the network's shape is unchanged, else by rebuilding it.

use candle_core::Device;
use maxent_core::rng::Rng;
use maxent_core::sac::{policy_metadata, Sac};
use maxent_proto::v1::{ActRequest, ActResponse};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use tonic::codegen::Bytes;
use tonic::Status;

/// The batching knobs, every default written down.
#[derive(Clone, Debug, PartialEq)]
pub struct InferenceConfig {
    /// Rows (observations) one forward pass takes at most; a request is never split, so a
    /// batch can exceed this by the rows of its last request. Default 256.
    pub max_batch: usize,
    /// Longest the oldest request of a batch waits for others to join it. Default 200 µs.
    pub max_wait: Duration,
    /// Most rows one request may carry. Default 4096.
    pub max_request_rows: usize,
    /// Seed of the sampling RNG. Default 0.
    pub seed: u64,
}

impl Default for InferenceConfig {
    fn default() -> Self {
        Self {
            max_batch: 256,
            max_wait: Duration::from_micros(200),
            max_request_rows: 4096,
            seed: 0,
        }
    }
}

/// What the engine has done so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct InferenceStats {
    /// Requests answered with actions.
    pub requests: u64,
    /// Observation rows acted on.
    pub rows: u64,
    /// Forward passes run (one per deterministic/stochastic group of a batch).
    pub forward_passes: u64,
    /// Batches taken from the queue.
    pub batches: u64,
}

/// The newest published weights, not yet loaded by the thread.
struct Pending {
    version: u64,
    bytes: Bytes,
}

/// What the handlers and the thread share.
struct Shared {
    /// Set by `publish`, taken by the thread.
    pending: Mutex<Option<Pending>>,
    /// The newest version published and its dims (obs, action), for validation.
    latest: Mutex<Option<(u64, usize, usize)>>,
    requests: AtomicU64,
    rows: AtomicU64,
    forward_passes: AtomicU64,
    batches: AtomicU64,
    /// Observation rows submitted and not yet taken into a batch: at most [`MAX_QUEUED_ROWS`].
    queued_rows: AtomicU64,
}

/// Rows that may wait in the queue: past it `Act` gets RESOURCE_EXHAUSTED, so clients that
/// send faster than the policy answers meet back-pressure instead of growing the server's
/// memory without bound.
pub const MAX_QUEUED_ROWS: u64 = 1 << 16;

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Where a request's answer goes: called once, on the inference thread (or at once, by
/// [`Engine::submit`], for a request that is never queued).
pub type Reply = Box<dyn FnOnce(Result<ActResponse, Status>) + Send>;

/// A validated request on its way to the thread.
struct Job {
    obs: Vec<f32>,
    rows: usize,
    deterministic: bool,
    enqueued: Instant,
    reply: Reply,
}

enum Msg {
    Job(Job),
    Stop,
}

/// The engine: cheap to share between handlers (`&Engine` is all `act` needs).
pub struct Engine {
    cfg: InferenceConfig,
    shared: Arc<Shared>,
    tx: mpsc::Sender<Msg>,
    thread: Mutex<Option<JoinHandle<()>>>,
}

impl std::fmt::Debug for Engine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Engine")
            .field("cfg", &self.cfg)
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

impl Engine {
    /// Starts the inference thread. It acts once weights are published.
    pub fn start(cfg: InferenceConfig) -> std::io::Result<Self> {
        let cfg = InferenceConfig {
            max_batch: cfg.max_batch.max(1),
            max_request_rows: cfg.max_request_rows.max(1),
            ..cfg
        };
        let shared = Arc::new(Shared {
            pending: Mutex::new(None),
            latest: Mutex::new(None),
            requests: AtomicU64::new(0),
            rows: AtomicU64::new(0),
            forward_passes: AtomicU64::new(0),
            batches: AtomicU64::new(0),
            queued_rows: AtomicU64::new(0),
        });
        let (tx, rx) = mpsc::channel();
        let thread = {
            let shared = Arc::clone(&shared);
            let cfg = cfg.clone();
            std::thread::Builder::new()
                .name("policy-inference".into())
                .spawn(move || Worker::new(cfg, shared).run(rx))?
        };
        Ok(Self {
            cfg,
            shared,
            tx,
            thread: Mutex::new(Some(thread)),
        })
    }

    /// The configuration in force.
    pub fn config(&self) -> &InferenceConfig {
        &self.cfg
    }

    /// What the engine has done so far.
    pub fn stats(&self) -> InferenceStats {
        let s = &self.shared;
        InferenceStats {
            requests: s.requests.load(Ordering::Relaxed),
            rows: s.rows.load(Ordering::Relaxed),
            forward_passes: s.forward_passes.load(Ordering::Relaxed),
            batches: s.batches.load(Ordering::Relaxed),
        }
    }

    /// Makes `bytes` (policy safetensors from [`Sac::policy_bytes`], or a whole checkpoint) the
    /// policy as `version`. Reads only the header here; the thread loads the tensors before its
    /// next batch. An unreadable header is an error and changes nothing.
    pub fn publish(&self, version: u64, bytes: Bytes) -> Result<(), maxent_core::Invalid> {
        self.publish_problems(version, bytes)
            .map_err(maxent_core::Invalid)
    }

    fn publish_problems(&self, version: u64, bytes: Bytes) -> Result<(), String> {
        let meta = policy_metadata(&bytes).map_err(|e| e.to_string())?;
        let num = |k: &str| -> Result<usize, String> {
            meta.get(k)
                .and_then(|v| v.parse().ok())
                .ok_or_else(|| format!("policy metadata has no usable {k:?}"))
        };
        let obs_dim = num("obs_dim")?;
        let act_dim = match meta.get("kind").map(String::as_str) {
            Some("discrete") => 1,
            _ => num("act_dim")?,
        };
        *lock(&self.shared.pending) = Some(Pending { version, bytes });
        *lock(&self.shared.latest) = Some((version, obs_dim, act_dim));
        Ok(())
    }

    /// The newest published version and its (observation, action) dims, if any.
    pub fn latest(&self) -> Option<(u64, usize, usize)> {
        *lock(&self.shared.latest)
    }

    /// Checks a request against the current policy: FAILED_PRECONDITION before any policy,
    /// INVALID_ARGUMENT for an empty or oversized batch, a wrong observation length or a
    /// non-finite value, each with a message saying what was expected and what came.
    pub fn validate(&self, req: &ActRequest) -> Result<(), Status> {
        let Some((_, obs_dim, _)) = self.latest() else {
            return Err(Status::failed_precondition(
                "no policy yet: the server has not published any weights; retry shortly",
            ));
        };
        let n = req.batch_size as usize;
        if n == 0 {
            return Err(Status::invalid_argument(
                "batch_size is 0: send at least 1 observation row",
            ));
        }
        if n > self.cfg.max_request_rows {
            return Err(Status::invalid_argument(format!(
                "batch_size {n} exceeds this server's maximum of {} rows per request",
                self.cfg.max_request_rows
            )));
        }
        let want = n * obs_dim;
        if req.observations.len() != want {
            return Err(Status::invalid_argument(format!(
                "observations has {} values, expected batch_size {n} × observation dim \
                 {obs_dim} = {want}",
                req.observations.len()
            )));
        }
        if let Some(k) = req.observations.iter().position(|v| !v.is_finite()) {
            return Err(Status::invalid_argument(format!(
                "observation value {} at row {}, column {} is not finite",
                req.observations[k],
                k / obs_dim,
                k % obs_dim
            )));
        }
        Ok(())
    }

    /// Validates `req`, queues it and waits for its batch's answer.
    pub async fn act(&self, req: ActRequest) -> Result<ActResponse, Status> {
        let (reply, answer) = tokio::sync::oneshot::channel();
        self.submit(
            req,
            Box::new(move |r| {
                let _ = reply.send(r);
            }),
        );
        answer
            .await
            .map_err(|_| Status::unavailable("the policy server is shutting down"))?
    }

    /// Validates `req` and queues it; `reply` gets its answer from the inference thread, with
    /// no task in between (`ActStream` sends it straight into the stream's answers). A request
    /// that fails validation, or comes after shutdown, is answered at once, on this thread.
    pub fn submit(&self, req: ActRequest, reply: Reply) {
        if let Err(s) = self.validate(&req) {
            return reply(Err(s));
        }
        let rows = req.batch_size as u64;
        let queued = self.shared.queued_rows.fetch_add(rows, Ordering::Relaxed);
        if queued + rows > MAX_QUEUED_ROWS {
            self.shared.queued_rows.fetch_sub(rows, Ordering::Relaxed);
            return reply(Err(Status::resource_exhausted(format!(
                "{queued} observation rows are waiting for the policy (at most {MAX_QUEUED_ROWS}): \
                 retry with backoff"
            ))));
        }
        let job = Job {
            rows: req.batch_size as usize,
            obs: req.observations,
            deterministic: req.deterministic,
            enqueued: Instant::now(),
            reply,
        };
        if let Err(mpsc::SendError(Msg::Job(j))) = self.tx.send(Msg::Job(job)) {
            (j.reply)(Err(Status::unavailable(
                "the policy server is shutting down",
            )));
        }
    }

    /// Stops the thread after the batch in hand; queued requests get UNAVAILABLE. Idempotent.
    pub fn shutdown(&self) {
        let _ = self.tx.send(Msg::Stop);
        let thread = lock(&self.thread).take();
        if let Some(t) = thread {
            let _ = t.join();
        }
    }
}

impl Drop for Engine {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The inference thread's state.
struct Worker {
    cfg: InferenceConfig,
    shared: Arc<Shared>,
    policy: Option<(u64, Sac)>,
    rng: Rng,
    device: Device,
    /// When the last request was queued, and the running mean of the gaps between requests.
    last_arrival: Option<Instant>,
    gap: Duration,
}

impl Worker {
    fn new(cfg: InferenceConfig, shared: Arc<Shared>) -> Self {
        Self {
            rng: Rng::seed(cfg.seed),
            cfg,
            shared,
            policy: None,
            device: Device::Cpu,
            last_arrival: None,
            gap: Duration::ZERO,
        }
    }

    /// Updates the mean gap between arrivals (exponential, weight 1/4 on the newest gap).
    fn arrived(&mut self, at: Instant) {
        if let Some(last) = self.last_arrival {
            let g = at.saturating_duration_since(last);
            self.gap = (self.gap * 3 + g) / 4;
        }
        self.last_arrival = Some(self.last_arrival.map_or(at, |l| l.max(at)));
    }

    fn run(mut self, rx: mpsc::Receiver<Msg>) {
        let mut batch: Vec<Job> = Vec::new();
        loop {
            let first = match rx.recv() {
                Ok(Msg::Job(j)) => j,
                Ok(Msg::Stop) | Err(_) => return,
            };
            self.arrived(first.enqueued);
            let deadline = first.enqueued + self.cfg.max_wait;
            let mut rows = first.rows;
            batch.push(first);
            let mut stop = false;
            while rows < self.cfg.max_batch {
                let msg = match rx.try_recv() {
                    Ok(m) => m,
                    Err(mpsc::TryRecvError::Disconnected) => {
                        stop = true;
                        break;
                    }
                    Err(mpsc::TryRecvError::Empty) => {
                        let now = Instant::now();
                        // Wait only when another request is expected before the deadline: a
                        // lone caller is not made to wait for company that never comes.
                        if now >= deadline || now + self.gap > deadline {
                            break;
                        }
                        match rx.recv_timeout(deadline - now) {
                            Ok(m) => m,
                            Err(mpsc::RecvTimeoutError::Timeout) => break,
                            Err(mpsc::RecvTimeoutError::Disconnected) => {
                                stop = true;
                                break;
                            }
                        }
                    }
                };
                match msg {
                    Msg::Job(j) => {
                        self.arrived(j.enqueued);
                        rows += j.rows;
                        batch.push(j);
                    }
                    Msg::Stop => {
                        stop = true;
                        break;
                    }
                }
            }
            self.run_batch(&mut batch);
            if stop {
                for m in rx.try_iter() {
                    if let Msg::Job(j) = m {
                        (j.reply)(Err(Status::unavailable(
                            "the policy server is shutting down",
                        )));
                    }
                }
                return;
            }
        }
    }

    /// Loads the newest published weights if there are any the thread has not loaded.
    fn refresh(&mut self) -> Result<(), Status> {
        let pending = lock(&self.shared.pending).take();
        if let Some(p) = pending {
            // The network in hand takes the new weights when its shape fits; else (or if that
            // fails part-way) a new one is built from the blob's metadata.
            let reused = self
                .policy
                .take()
                .and_then(|(_, mut sac)| sac.load_policy_bytes(&p.bytes).ok().map(|()| sac));
            let loaded = match reused {
                Some(sac) => Ok(sac),
                None => Sac::from_policy_bytes(&p.bytes, &self.device),
            };
            match loaded {
                Ok(sac) => {
                    tracing::debug!(version = p.version, "inference policy loaded");
                    self.policy = Some((p.version, sac));
                }
                Err(e) => {
                    tracing::error!(version = p.version, "cannot load published policy: {e}");
                    return Err(Status::failed_precondition(format!(
                        "the published policy (version {}) cannot be loaded: {e}",
                        p.version
                    )));
                }
            }
        }
        match self.policy {
            Some(_) => Ok(()),
            None => Err(Status::failed_precondition(
                "no policy yet: the server has not published any weights; retry shortly",
            )),
        }
    }

    /// Answers every job of `batch` (and empties it).
    fn run_batch(&mut self, batch: &mut Vec<Job>) {
        let taken: u64 = batch.iter().map(|j| j.rows as u64).sum();
        self.shared.queued_rows.fetch_sub(taken, Ordering::Relaxed);
        self.shared.batches.fetch_add(1, Ordering::Relaxed);
        if let Err(s) = self.refresh() {
            for j in batch.drain(..) {
                (j.reply)(Err(s.clone()));
            }
            return;
        }
        for deterministic in [true, false] {
            let group: Vec<Job> = {
                let (g, rest): (Vec<Job>, Vec<Job>) = batch
                    .drain(..)
                    .partition(|j| j.deterministic == deterministic);
                *batch = rest;
                g
            };
            if !group.is_empty() {
                self.run_group(group, deterministic);
            }
        }
    }

    /// One forward pass over the rows of `group`, then one reply per job.
    fn run_group(&mut self, group: Vec<Job>, deterministic: bool) {
        let (version, sac) = self.policy.as_ref().expect("refresh checked the policy");
        let (version, obs_dim, act_dim) = (*version, sac.obs_dim(), sac.act_dim());
        // A job validated against an older policy of another shape cannot be run.
        let (fits, misfits): (Vec<Job>, Vec<Job>) = group
            .into_iter()
            .partition(|j| j.obs.len() == j.rows * obs_dim);
        for j in misfits {
            (j.reply)(Err(Status::invalid_argument(format!(
                "observations has {} values, expected batch_size {} × observation dim {obs_dim} \
                 = {} (the policy changed shape)",
                j.obs.len(),
                j.rows,
                j.rows * obs_dim
            ))));
        }
        if fits.is_empty() {
            return;
        }
        let rows: usize = fits.iter().map(|j| j.rows).sum();
        let result = if fits.len() == 1 {
            sac.act_with_log_prob(&fits[0].obs, deterministic, &mut self.rng)
        } else {
            let mut obs = Vec::with_capacity(rows * obs_dim);
            for j in &fits {
                obs.extend_from_slice(&j.obs);
            }
            sac.act_with_log_prob(&obs, deterministic, &mut self.rng)
        };
        self.shared.forward_passes.fetch_add(1, Ordering::Relaxed);
        let (actions, log_probs) = match result {
            Ok(r) if r.0.len() == rows * act_dim && r.1.len() == rows => r,
            Ok(_) => {
                let s = Status::internal("the policy returned actions of the wrong shape");
                for j in fits {
                    (j.reply)(Err(s.clone()));
                }
                return;
            }
            Err(e) => {
                let s = Status::internal(format!("policy forward pass failed: {e}"));
                for j in fits {
                    (j.reply)(Err(s.clone()));
                }
                return;
            }
        };
        self.shared
            .requests
            .fetch_add(fits.len() as u64, Ordering::Relaxed);
        self.shared.rows.fetch_add(rows as u64, Ordering::Relaxed);
        let mut at = 0;
        for j in fits {
            let resp = ActResponse {
                actions: actions[at * act_dim..(at + j.rows) * act_dim].to_vec(),
                log_probs: log_probs[at..at + j.rows].to_vec(),
                policy_version: version,
                action_dim: act_dim as u32,
            };
            at += j.rows;
            (j.reply)(Ok(resp));
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use maxent_core::sac::SacConfig;
    use maxent_core::space::Space;

    /// A fresh Pendulum-v1-shaped policy (3 observations, 1 action in [−2, 2]).
    pub(crate) fn pendulum_policy() -> Sac {
        let obs = Space::Box {
            low: vec![-1.0, -1.0, -8.0],
            high: vec![1.0, 1.0, 8.0],
        };
        let act = Space::Box {
            low: vec![-2.0],
            high: vec![2.0],
        };
        Sac::new(
            SacConfig::default(),
            &obs,
            &act,
            &mut Rng::seed(1),
            &Device::Cpu,
        )
        .unwrap()
    }

    fn request(obs: Vec<f32>, rows: u32, deterministic: bool) -> ActRequest {
        ActRequest {
            observations: obs,
            batch_size: rows,
            deterministic,
        }
    }

    fn runtime() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
    }

    /// Past [`MAX_QUEUED_ROWS`] waiting rows a request gets RESOURCE_EXHAUSTED at once; one
    /// that fits is answered, and the count returns to what it was once its batch is taken.
    #[test]
    fn the_act_queue_is_bounded_in_rows() {
        let sac = pendulum_policy();
        let engine = Engine::start(InferenceConfig::default()).unwrap();
        engine
            .publish(1, Bytes::from(sac.policy_bytes().unwrap()))
            .unwrap();
        let rt = runtime();
        // As if that many rows were already waiting.
        engine
            .shared
            .queued_rows
            .store(MAX_QUEUED_ROWS - 1, Ordering::Relaxed);
        let two = request(vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0], 2, true);
        let e = rt.block_on(engine.act(two)).unwrap_err();
        assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e}");
        assert!(e.message().contains("retry with backoff"), "{e}");
        let one = request(vec![1.0, 0.0, 0.0], 1, true);
        assert_eq!(rt.block_on(engine.act(one)).unwrap().actions.len(), 1);
        assert_eq!(
            engine.shared.queued_rows.load(Ordering::Relaxed),
            MAX_QUEUED_ROWS - 1
        );
        engine.shared.queued_rows.store(0, Ordering::Relaxed);
        let two = request(vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0], 2, true);
        assert_eq!(rt.block_on(engine.act(two)).unwrap().actions.len(), 2);
    }

    /// Concurrent requests share forward passes, and each gets its own rows back: the
    /// deterministic answer equals the policy's own action for that observation.
    #[test]
    fn concurrent_requests_are_batched_together() {
        let sac = pendulum_policy();
        let engine = Engine::start(InferenceConfig {
            max_wait: Duration::from_millis(20),
            ..Default::default()
        })
        .unwrap();
        engine
            .publish(7, Bytes::from(sac.policy_bytes().unwrap()))
            .unwrap();
        let n = 64;
        let obs: Vec<Vec<f32>> = (0..n)
            .map(|i| {
                let th = i as f32 * 0.1;
                vec![th.cos(), th.sin(), 0.5 - i as f32 * 0.01]
            })
            .collect();
        let answers = runtime().block_on(async {
            let calls = obs
                .iter()
                .enumerate()
                .map(|(i, o)| engine.act(request(o.clone(), 1, i % 4 != 0)));
            futures_join_all(calls).await
        });
        let stats = engine.stats();
        assert_eq!(stats.requests, n as u64);
        assert!(
            stats.forward_passes < n as u64 / 4,
            "{n} requests took {} forward passes",
            stats.forward_passes
        );
        for (i, a) in answers.into_iter().enumerate() {
            let a = a.unwrap();
            assert_eq!(a.policy_version, 7);
            assert_eq!(
                (a.actions.len(), a.log_probs.len(), a.action_dim),
                (1, 1, 1)
            );
            assert!(a.log_probs[0].is_finite());
            assert!((-2.0..=2.0).contains(&a.actions[0]));
            if i % 4 != 0 {
                let want = sac.act(&obs[i], true, &mut Rng::seed(0)).unwrap();
                assert!(
                    (a.actions[0] - want[0]).abs() < 1e-5,
                    "{i}: {a:?} vs {want:?}"
                );
            }
        }
        engine.shutdown();
    }

    /// Polls every future until all are done (no executor beyond the current-thread runtime).
    async fn futures_join_all<F: std::future::Future>(
        fs: impl Iterator<Item = F>,
    ) -> Vec<F::Output> {
        let mut set = Vec::new();
        for f in fs {
            set.push(Box::pin(f));
        }
        let mut out: Vec<Option<F::Output>> = (0..set.len()).map(|_| None).collect();
        std::future::poll_fn(|cx| {
            let mut pending = false;
            for (k, f) in set.iter_mut().enumerate() {
                if out[k].is_none() {
                    match f.as_mut().poll(cx) {
                        std::task::Poll::Ready(v) => out[k] = Some(v),
                        std::task::Poll::Pending => pending = true,
                    }
                }
            }
            if pending {
                std::task::Poll::Pending
            } else {
                std::task::Poll::Ready(())
            }
        })
        .await;
        out.into_iter().map(|o| o.expect("done")).collect()
    }

    #[test]
    fn bad_requests_are_refused_with_clear_messages() {
        let engine = Engine::start(InferenceConfig {
            max_request_rows: 8,
            ..Default::default()
        })
        .unwrap();
        let rt = runtime();
        let e = rt
            .block_on(engine.act(request(vec![0.0; 3], 1, true)))
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::FailedPrecondition, "{e:?}");
        assert!(e.message().contains("no policy"));
        engine
            .publish(1, Bytes::from(pendulum_policy().policy_bytes().unwrap()))
            .unwrap();
        let cases = [
            (
                request(vec![0.0; 2], 1, true),
                "expected batch_size 1 × observation dim 3 = 3",
            ),
            (request(vec![], 0, true), "batch_size is 0"),
            (request(vec![0.0; 27], 9, true), "maximum of 8 rows"),
            (request(vec![0.0, f32::NAN, 0.0], 1, false), "not finite"),
            (request(vec![0.0, 0.0, f32::INFINITY], 1, false), "column 2"),
        ];
        for (req, want) in cases {
            let e = rt.block_on(engine.act(req)).unwrap_err();
            assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
            assert!(
                e.message().contains(want),
                "{:?} lacks {want:?}",
                e.message()
            );
        }
        let ok = rt
            .block_on(engine.act(request(vec![0.1; 6], 2, false)))
            .unwrap();
        assert_eq!(ok.actions.len(), 2);
        assert_eq!(ok.policy_version, 1);
        assert!(engine.publish(2, Bytes::from_static(b"junk")).is_err());
        assert_eq!(engine.latest().map(|l| l.0), Some(1));
    }

    /// A newer publish replaces the policy the thread acts with.
    #[test]
    fn a_new_version_is_picked_up() {
        let engine = Engine::start(InferenceConfig::default()).unwrap();
        let rt = runtime();
        let a = pendulum_policy();
        let mut b = pendulum_policy();
        b.load_policy_bytes(
            &Sac::new(
                SacConfig::default(),
                &Space::Box {
                    low: vec![-1.0; 3],
                    high: vec![1.0; 3],
                },
                &Space::Box {
                    low: vec![-2.0],
                    high: vec![2.0],
                },
                &mut Rng::seed(99),
                &Device::Cpu,
            )
            .unwrap()
            .policy_bytes()
            .unwrap(),
        )
        .unwrap();
        let obs = vec![0.3f32, 0.9, -0.2];
        for (v, sac) in [(1, &a), (2, &b)] {
            engine
                .publish(v, Bytes::from(sac.policy_bytes().unwrap()))
                .unwrap();
            let r = rt
                .block_on(engine.act(request(obs.clone(), 1, true)))
                .unwrap();
            assert_eq!(r.policy_version, v);
            let want = sac.act(&obs, true, &mut Rng::seed(0)).unwrap();
            assert!((r.actions[0] - want[0]).abs() < 1e-5);
        }
    }
}
