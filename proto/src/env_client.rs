//! The client side of `maxent.v1.EnvService`: environments that are not built in, served by an
//! environment host (`python -m maxent_client.env_host`, or a simulator in any language that
//! speaks the protocol), as a blocking [`EnvSession`] of K copies stepped together.
//!
//! An environment is named by URL: `grpc://HOST:PORT/ENV_ID` (or `grpcs://` for TLS), where
//! `ENV_ID` is what `gymnasium.make` takes, `module:EnvId` included. [`EnvUrl::parse`] splits it.
//!
//! Every call has a deadline: a host that never answers fails the call with
//! [`EnvClientError::Unavailable`] after it instead of hanging. A step's response carries each
//! copy's next observation, reward, `terminated`, `truncated` and, for copies whose episode
//! ended, the final observation of that episode (the copy is already reset: same-step autoreset).

use crate::convert::{f32_from_bytes as f32s, f32_to_bytes as f32_bytes};
use crate::serving::{BearerToken, ClientSecurity};
use crate::v1::env_service_client::EnvServiceClient;
use crate::v1::{
    CloseSessionRequest, CreateSessionRequest, EnvRenderRequest, EnvResetRequest, EnvSessionSpec,
    EnvStepRequest, EnvStepResponse,
};
use crate::weights_grpc::{self, GrpcError};
use maxent_core::space::Space;
use std::time::Duration;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

/// The largest message either side sends (a batch of large observations).
pub const MAX_MESSAGE_BYTES: usize = 256 << 20;
/// The default deadline of one call.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(30);

/// Why an environment call failed.
#[derive(Debug, thiserror::Error)]
pub enum EnvClientError {
    #[error("bad environment URL {0:?}: use grpc://HOST:PORT/ENV_ID")]
    BadUrl(String),
    /// The host is down or did not answer within the deadline.
    #[error("environment host {url} unavailable: {reason}")]
    Unavailable { url: String, reason: String },
    /// The host refused the call (a bad action, an unknown id, an exception in the env).
    #[error("environment host {url}: {code:?}: {message}")]
    Status {
        url: String,
        code: tonic::Code,
        message: String,
    },
    /// The host's answer does not fit the session.
    #[error("environment host {url}: malformed response: {why}")]
    BadResponse { url: String, why: String },
    /// The token to send is unusable.
    #[error("environment host {url}: {why}")]
    Security { url: String, why: String },
}

impl EnvClientError {
    /// Whether reconnecting (a new session) may help: the host went away or restarted.
    pub fn is_transient(&self) -> bool {
        matches!(self, Self::Unavailable { .. })
            || matches!(self, Self::Status { code, .. } if *code == tonic::Code::NotFound)
    }

    fn from_grpc(url: &str, e: GrpcError) -> Self {
        match e {
            // The call's deadline passed (tonic reports its own timeout as Cancelled).
            GrpcError::Status {
                code: tonic::Code::DeadlineExceeded | tonic::Code::Cancelled,
                message,
            } => Self::Unavailable {
                url: url.to_string(),
                reason: format!("no answer before the deadline ({message})"),
            },
            GrpcError::Status { code, message } => Self::Status {
                url: url.to_string(),
                code,
                message,
            },
            GrpcError::BadUrl(u) => Self::BadUrl(u),
            other => Self::Unavailable {
                url: url.to_string(),
                reason: other.to_string(),
            },
        }
    }
}

/// `grpc://HOST:PORT/ENV_ID`, split.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EnvUrl {
    /// `http://HOST:PORT` (or `https://`).
    pub endpoint: String,
    /// The environment's id on the host.
    pub env_id: String,
}

impl EnvUrl {
    /// Parses `grpc://HOST:PORT/ENV_ID` (`grpcs://` for TLS); `None` if `s` is not of that form.
    pub fn parse(s: &str) -> Option<Self> {
        let (scheme, rest) = if let Some(r) = s.strip_prefix("grpc://") {
            ("http", r)
        } else {
            ("https", s.strip_prefix("grpcs://")?)
        };
        let (host, id) = rest.split_once('/')?;
        if host.is_empty() || id.is_empty() || !host.contains(':') {
            return None;
        }
        Some(Self {
            endpoint: format!("{scheme}://{host}"),
            env_id: id.to_string(),
        })
    }
}

/// What a session's copies look like.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvSpec {
    pub env_id: String,
    pub num_envs: usize,
    pub observation_space: Space,
    pub action_space: Space,
    /// The time limit in steps, if the host knows one.
    pub max_episode_steps: Option<usize>,
    /// What serves it.
    pub host: String,
}

pub use maxent_core::env::Frame;
pub use maxent_core::env::VecStep as StepBatch;

/// K copies of one environment on a host, stepped together.
pub struct EnvSession {
    url: String,
    rt: tokio::runtime::Runtime,
    client: EnvServiceClient<InterceptedService<Channel, BearerToken>>,
    id: String,
    spec: EnvSpec,
    obs_dim: usize,
    act_dim: usize,
    timeout: Duration,
    /// The open StepStream, if any (opened by the first step, dropped after any error).
    stream: Option<StepStream>,
    /// The host answered StepStream with UNIMPLEMENTED: steps go as unary calls.
    unary_only: bool,
    /// The host's local step socket, when this session steps over it.
    local: Option<LocalSteps>,
    /// The host is gone: dropping sends no CloseSession.
    gone: bool,
}

/// A connection to a host's local step socket (`EnvStepReply` in env.proto).
struct LocalSteps {
    conn: std::os::unix::net::UnixStream,
    path: std::path::PathBuf,
    buf: Vec<u8>,
    /// How long to poll for the answer, yielding the core, before blocking.
    spin: Duration,
}

/// How long a local step polls for its answer before it blocks, in µs (0 = always block; the
/// `gym:` host takes the same value for its side, `--spin-us`).
pub const SPIN_VAR: &str = "MAXENT_ENV_SPIN_US";
/// [`SPIN_VAR`]'s default: longer than a step of a few MuJoCo copies.
pub const DEFAULT_SPIN_US: u64 = 2000;

/// The spin of local steps, from [`SPIN_VAR`].
pub fn spin_us() -> u64 {
    std::env::var(SPIN_VAR)
        .ok()
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(DEFAULT_SPIN_US)
}

/// Waits until `conn` has something to read (or an error or EOF to report), polling without
/// blocking and yielding the core between polls for up to `spin`. Waking a blocked thread
/// costs more than a step of a few MuJoCo copies here (docs/ARCHITECTURE.md has the numbers);
/// a yielding one gives the core away when another process needs it. After `spin` the
/// caller's blocking read takes over.
fn spin_until_readable(conn: &std::os::unix::net::UnixStream, spin: Duration) {
    use std::os::fd::AsRawFd;
    if spin.is_zero() {
        return;
    }
    let start = std::time::Instant::now();
    let mut b = 0u8;
    loop {
        // SAFETY: a one-byte peek into a local buffer, on an open socket borrowed for the call.
        let n = unsafe {
            libc::recv(
                conn.as_raw_fd(),
                (&mut b as *mut u8).cast(),
                1,
                libc::MSG_PEEK | libc::MSG_DONTWAIT,
            )
        };
        let again =
            n < 0 && std::io::Error::last_os_error().kind() == std::io::ErrorKind::WouldBlock;
        if !again || start.elapsed() >= spin {
            return;
        }
        // SAFETY: no arguments, no memory.
        unsafe {
            libc::sched_yield();
        }
    }
}

/// One open `StepStream`: requests go in through `tx`, answers come back in order on `rx`.
struct StepStream {
    tx: tokio::sync::mpsc::Sender<EnvStepRequest>,
    rx: tonic::Streaming<EnvStepResponse>,
}

impl std::fmt::Debug for EnvSession {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EnvSession")
            .field("url", &self.url)
            .field("id", &self.id)
            .field("spec", &self.spec)
            .finish_non_exhaustive()
    }
}

impl EnvSession {
    /// Makes `num_envs` copies of `url.env_id` on the host (`kwargs_json`: constructor keyword
    /// arguments as a JSON object, "" for none). Each call waits at most `timeout`.
    pub fn create(
        url: &EnvUrl,
        kwargs_json: &str,
        num_envs: usize,
        seed: u64,
        timeout: Duration,
    ) -> Result<Self, EnvClientError> {
        Self::create_with(url, kwargs_json, num_envs, seed, timeout, false)
    }

    /// [`EnvSession::create`], with `render`: the copies render `rgb_array` frames
    /// ([`EnvSession::render`]). Every call carries `MAXENT_AUTH_TOKEN` when it is set.
    pub fn create_with(
        url: &EnvUrl,
        kwargs_json: &str,
        num_envs: usize,
        seed: u64,
        timeout: Duration,
        render: bool,
    ) -> Result<Self, EnvClientError> {
        let token = ClientSecurity::from_env().token;
        Self::create_authed(
            url,
            kwargs_json,
            num_envs,
            seed,
            timeout,
            render,
            token.as_deref(),
        )
    }

    /// [`EnvSession::create_with`] with `token` (not `MAXENT_AUTH_TOKEN`) as the bearer token
    /// of every call: a host this process started has a token of its own.
    #[allow(clippy::too_many_arguments)]
    pub fn create_authed(
        url: &EnvUrl,
        kwargs_json: &str,
        num_envs: usize,
        seed: u64,
        timeout: Duration,
        render: bool,
        token: Option<&str>,
    ) -> Result<Self, EnvClientError> {
        let endpoint = url.endpoint.clone();
        let (rt, channel) = weights_grpc::lazy_channel(&endpoint)
            .map_err(|e| EnvClientError::from_grpc(&endpoint, e))?;
        let bearer = BearerToken::new(token).map_err(|e| EnvClientError::Security {
            url: endpoint.clone(),
            why: e.to_string(),
        })?;
        let mut client = EnvServiceClient::with_interceptor(channel, bearer)
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES);
        let req = CreateSessionRequest {
            env_id: url.env_id.clone(),
            kwargs_json: kwargs_json.to_string(),
            num_envs: num_envs as u32,
            seed,
            render,
        };
        let spec: EnvSessionSpec = rt
            .block_on(weights_grpc::unary(
                &endpoint,
                timeout,
                client.create_session(weights_grpc::request(req, timeout)),
            ))
            .map_err(|e| EnvClientError::from_grpc(&endpoint, e))?;
        let bad = |why: String| EnvClientError::BadResponse {
            url: endpoint.clone(),
            why,
        };
        let space = |s: &Option<crate::v1::Space>, what: &str| -> Result<Space, EnvClientError> {
            let s = s.as_ref().ok_or_else(|| bad(format!("no {what} space")))?;
            weights_grpc::space_from_wire(s).map_err(|e| bad(format!("{what} space: {e}")))
        };
        let observation_space = space(&spec.observation_space, "observation")?;
        let action_space = space(&spec.action_space, "action")?;
        if spec.num_envs as usize != num_envs {
            return Err(bad(format!(
                "{} copies made, {num_envs} asked for",
                spec.num_envs
            )));
        }
        let (obs_dim, act_dim) = (observation_space.flat_dim(), action_space.flat_dim());
        Ok(Self {
            id: spec.session_id.clone(),
            spec: EnvSpec {
                env_id: spec.env_id,
                num_envs,
                observation_space,
                action_space,
                max_episode_steps: (spec.max_episode_steps > 0)
                    .then_some(spec.max_episode_steps as usize),
                host: spec.host,
            },
            url: endpoint,
            rt,
            client,
            obs_dim,
            act_dim,
            timeout,
            stream: None,
            unary_only: false,
            local: None,
            gone: false,
        })
    }

    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// Resets every copy, copy i from `seeds[i]` (or, with no seeds, from the session's
    /// stream). Returns K × obs_dim observations.
    pub fn reset(&mut self, seeds: &[u64]) -> Result<Vec<f32>, EnvClientError> {
        let req = EnvResetRequest {
            session_id: self.id.clone(),
            seeds: seeds.to_vec(),
        };
        let (url, t) = (&self.url, self.timeout);
        let r = self
            .rt
            .block_on(weights_grpc::unary(
                url,
                t,
                self.client.reset(weights_grpc::request(req, t)),
            ))
            .map_err(|e| EnvClientError::from_grpc(url, e))?;
        let obs = f32s(&r.obs);
        if obs.len() != self.spec.num_envs * self.obs_dim {
            return Err(EnvClientError::BadResponse {
                url: self.url.clone(),
                why: format!("{} observation values on reset", obs.len()),
            });
        }
        Ok(obs)
    }

    /// Steps every copy with its row of `actions` (K × act_dim).
    ///
    /// Steps go over one `StepStream` (opened by the first step, reopened after an error),
    /// or as unary `Step` calls to a host that does not implement the stream.
    pub fn step(&mut self, actions: &[f32]) -> Result<StepBatch, EnvClientError> {
        let req = EnvStepRequest {
            session_id: self.id.clone(),
            actions: f32_bytes(actions),
        };
        let r = if self.local.is_some() {
            self.step_local(&req)?
        } else if self.unary_only {
            self.step_unary(req)?
        } else {
            match self.step_streamed(req) {
                Err(EnvClientError::Status {
                    code: tonic::Code::Unimplemented,
                    ..
                }) => {
                    tracing::debug!(url = %self.url, "the env host has no StepStream: unary Step");
                    self.unary_only = true;
                    // Made again only here, once per session: the stream took the request.
                    self.step_unary(EnvStepRequest {
                        session_id: self.id.clone(),
                        actions: f32_bytes(actions),
                    })?
                }
                r => r?,
            }
        };
        self.decode_step(r)
    }

    /// Steps over the host's local step socket at `path` from now on (a host on this machine,
    /// e.g. one this process started: env.proto's local step channel). Every other call stays
    /// on gRPC.
    pub fn use_step_socket(&mut self, path: &std::path::Path) -> Result<(), EnvClientError> {
        let gone = |e: std::io::Error| EnvClientError::Unavailable {
            url: self.url.clone(),
            reason: format!("step socket {}: {e}", path.display()),
        };
        let conn = std::os::unix::net::UnixStream::connect(path).map_err(gone)?;
        conn.set_read_timeout(Some(self.timeout)).map_err(gone)?;
        conn.set_write_timeout(Some(self.timeout)).map_err(gone)?;
        self.local = Some(LocalSteps {
            conn,
            path: path.to_path_buf(),
            buf: Vec::new(),
            spin: Duration::from_micros(spin_us()),
        });
        Ok(())
    }

    /// Whether steps go over a local step socket.
    pub fn steps_locally(&self) -> bool {
        self.local.is_some()
    }

    /// One step over the local socket: a frame out, a frame back. A broken or silent socket
    /// drops the channel and is reported as the host gone (transient).
    fn step_local(&mut self, req: &EnvStepRequest) -> Result<EnvStepResponse, EnvClientError> {
        use prost::Message;
        use std::io::{Read, Write};
        let l = self.local.as_mut().expect("checked by the caller");
        let exchange = |l: &mut LocalSteps| -> std::io::Result<crate::v1::EnvStepReply> {
            l.buf.clear();
            l.buf
                .extend_from_slice(&(req.encoded_len() as u32).to_le_bytes());
            req.encode(&mut l.buf).expect("a Vec grows");
            l.conn.write_all(&l.buf)?;
            spin_until_readable(&l.conn, l.spin);
            let mut head = [0u8; 4];
            l.conn.read_exact(&mut head)?;
            let n = u32::from_le_bytes(head) as usize;
            if n > MAX_MESSAGE_BYTES {
                return Err(std::io::Error::other(format!("a reply of {n} bytes")));
            }
            l.buf.resize(n, 0);
            l.conn.read_exact(&mut l.buf)?;
            crate::v1::EnvStepReply::decode(l.buf.as_slice())
                .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))
        };
        match exchange(l) {
            Ok(reply) if reply.code == 0 => {
                reply.response.ok_or_else(|| EnvClientError::BadResponse {
                    url: self.url.clone(),
                    why: "a step reply with neither a response nor an error".into(),
                })
            }
            Ok(reply) => Err(EnvClientError::Status {
                url: self.url.clone(),
                code: tonic::Code::from(reply.code as i32),
                message: reply.message,
            }),
            Err(e) => {
                let path = self.local.take().expect("checked above").path;
                let reason = if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) {
                    format!(
                        "no answer within {:?} on step socket {}",
                        self.timeout,
                        path.display()
                    )
                } else {
                    format!("step socket {}: {e}", path.display())
                };
                Err(EnvClientError::Unavailable {
                    url: self.url.clone(),
                    reason,
                })
            }
        }
    }

    fn step_unary(&mut self, req: EnvStepRequest) -> Result<EnvStepResponse, EnvClientError> {
        let (url, t) = (&self.url, self.timeout);
        self.rt
            .block_on(weights_grpc::unary(
                url,
                t,
                self.client.step(weights_grpc::request(req, t)),
            ))
            .map_err(|e| EnvClientError::from_grpc(url, e))
    }

    /// One step over the open stream (opening it first if none is open). Any failure drops
    /// the stream: the host ended it, or its state is unknown after a missed deadline.
    fn step_streamed(&mut self, req: EnvStepRequest) -> Result<EnvStepResponse, EnvClientError> {
        let (url, t) = (self.url.clone(), self.timeout);
        let late = || weights_grpc::GrpcError::Unavailable {
            url: url.clone(),
            reason: format!("no answer within {t:?}"),
        };
        let mut stream = self.stream.take();
        let client = &mut self.client;
        let r = self.rt.block_on(async {
            let mut pending = Some(req);
            if let Some(s) = stream.as_mut() {
                if let Err(back) = s.tx.send(pending.take().expect("set above")).await {
                    // The host ended the stream since the last step: open a new one.
                    pending = Some(back.0);
                    stream = None;
                }
            }
            if let Some(req) = pending {
                // The first request goes in before the call is made: a host may send its
                // response headers only with its first answer.
                let (tx, rx) = tokio::sync::mpsc::channel(1);
                tx.send(req).await.expect("the receiver is alive");
                let call = client.step_stream(tokio_stream::wrappers::ReceiverStream::new(rx));
                let rx = match tokio::time::timeout(t, call).await {
                    Ok(Ok(r)) => r.into_inner(),
                    Ok(Err(s)) => return Err(weights_grpc::status_error(&url, s)),
                    Err(_) => return Err(late()),
                };
                stream = Some(StepStream { tx, rx });
            }
            let s = stream.as_mut().expect("opened above");
            match tokio::time::timeout(t, s.rx.message()).await {
                Ok(Ok(Some(r))) => Ok(r),
                Ok(Ok(None)) => Err(weights_grpc::GrpcError::Unavailable {
                    url: url.clone(),
                    reason: "the host ended the step stream without an answer".into(),
                }),
                Ok(Err(s)) => Err(weights_grpc::status_error(&url, s)),
                Err(_) => Err(late()),
            }
        });
        match r {
            Ok(r) => {
                self.stream = stream;
                Ok(r)
            }
            Err(e) => Err(EnvClientError::from_grpc(&url, e)),
        }
    }

    fn decode_step(&self, r: EnvStepResponse) -> Result<StepBatch, EnvClientError> {
        let k = self.spec.num_envs;
        let obs = f32s(&r.obs);
        let rewards = f32s(&r.rewards);
        let flags = |b: &[u8]| b.iter().map(|&x| x != 0).collect::<Vec<bool>>();
        let (terminated, truncated) = (flags(&r.terminated), flags(&r.truncated));
        let final_obs = f32s(&r.final_obs);
        let ok = obs.len() == k * self.obs_dim
            && rewards.len() == k
            && terminated.len() == k
            && truncated.len() == k
            && (final_obs.is_empty() || final_obs.len() == k * self.obs_dim);
        if !ok {
            return Err(EnvClientError::BadResponse {
                url: self.url.clone(),
                why: format!(
                    "a step of {k} copies returned {} obs, {} rewards, {}/{} flags, {} final obs values",
                    obs.len(),
                    rewards.len(),
                    terminated.len(),
                    truncated.len(),
                    final_obs.len()
                ),
            });
        }
        let mut next_obs = obs.clone();
        if !final_obs.is_empty() {
            let d = self.obs_dim;
            for i in (0..k).filter(|&i| terminated[i] || truncated[i]) {
                next_obs[i * d..(i + 1) * d].copy_from_slice(&final_obs[i * d..(i + 1) * d]);
            }
        }
        Ok(StepBatch {
            obs,
            rewards,
            terminated,
            truncated,
            next_obs,
        })
    }

    /// An RGB frame of copy `index` (a session made with `render`).
    pub fn render(&mut self, index: usize) -> Result<Frame, EnvClientError> {
        let req = EnvRenderRequest {
            session_id: self.id.clone(),
            index: index as u32,
        };
        let (url, t) = (&self.url, self.timeout);
        let f = self
            .rt
            .block_on(weights_grpc::unary(
                url,
                t,
                self.client.render(weights_grpc::request(req, t)),
            ))
            .map_err(|e| EnvClientError::from_grpc(url, e))?;
        let (w, h) = (f.width as usize, f.height as usize);
        if f.rgb.len() != w * h * 3 {
            return Err(EnvClientError::BadResponse {
                url: self.url.clone(),
                why: format!("a {w}×{h} frame of {} bytes", f.rgb.len()),
            });
        }
        Ok(Frame {
            width: w,
            height: h,
            rgb: f.rgb,
        })
    }

    /// Drops the session without telling the host (which is gone, or will free it itself).
    pub fn abandon(mut self) {
        self.gone = true;
    }

    /// The action dimension (a discrete action is one value).
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
}

impl Drop for EnvSession {
    fn drop(&mut self) {
        // Ends the step stream first (the host's handler returns), then closes the session.
        self.stream = None;
        if self.gone {
            return;
        }
        // Best effort: a host that is gone frees the copies itself.
        let req = CloseSessionRequest {
            session_id: self.id.clone(),
        };
        let t = Duration::from_secs(2);
        let _ = self.rt.block_on(weights_grpc::unary(
            &self.url,
            t,
            self.client.close_session(weights_grpc::request(req, t)),
        ));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_split_into_endpoint_and_id() {
        assert_eq!(
            EnvUrl::parse("grpc://127.0.0.1:5000/HalfCheetah-v5"),
            Some(EnvUrl {
                endpoint: "http://127.0.0.1:5000".into(),
                env_id: "HalfCheetah-v5".into()
            })
        );
        let u = EnvUrl::parse("grpcs://sim.example:443/my_pkg.envs:Robot-v0").unwrap();
        assert_eq!(u.endpoint, "https://sim.example:443");
        assert_eq!(u.env_id, "my_pkg.envs:Robot-v0");
        for bad in [
            "Pendulum-v1",
            "grpc://host/Id",
            "grpc://h:1/",
            "http://h:1/Id",
        ] {
            assert_eq!(EnvUrl::parse(bad), None, "{bad}");
        }
    }
}
