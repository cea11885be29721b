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
use crate::v1::env_service_client::EnvServiceClient;
use crate::v1::{
    CloseSessionRequest, CreateSessionRequest, EnvRenderRequest, EnvResetRequest, EnvSessionSpec,
    EnvStepRequest, EnvStepResponse,
};
use crate::weights_grpc::{self, GrpcError};
use maxent_core::space::Space;
use std::time::Duration;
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
    client: EnvServiceClient<Channel>,
    id: String,
    spec: EnvSpec,
    obs_dim: usize,
    act_dim: usize,
    timeout: Duration,
    /// The host is gone: dropping sends no CloseSession.
    gone: bool,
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
    /// ([`EnvSession::render`]).
    pub fn create_with(
        url: &EnvUrl,
        kwargs_json: &str,
        num_envs: usize,
        seed: u64,
        timeout: Duration,
        render: bool,
    ) -> Result<Self, EnvClientError> {
        let endpoint = url.endpoint.clone();
        let (rt, channel) = weights_grpc::lazy_channel(&endpoint)
            .map_err(|e| EnvClientError::from_grpc(&endpoint, e))?;
        let mut client = EnvServiceClient::new(channel)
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
    pub fn step(&mut self, actions: &[f32]) -> Result<StepBatch, EnvClientError> {
        let req = EnvStepRequest {
            session_id: self.id.clone(),
            actions: f32_bytes(actions),
        };
        let (url, t) = (&self.url, self.timeout);
        let r: EnvStepResponse = self
            .rt
            .block_on(weights_grpc::unary(
                url,
                t,
                self.client.step(weights_grpc::request(req, t)),
            ))
            .map_err(|e| EnvClientError::from_grpc(url, e))?;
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
