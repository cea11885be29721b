//! Server plumbing every maxent gRPC server shares: bearer-token auth, TLS (rustls), the
//! standard gRPC health service, and server reflection — and the client side of the same
//! (https:// endpoints with a CA, a token on every call).
//!
//! # Server side
//!
//! ```ignore
//! let sec = Security::from_flags(token_file, tls_cert, tls_key)?; // or Security::default()
//! check_exposure(addr, &sec)?;
//! let (reporter, health) = health(&["maxent.v1.ReplayService"]).await;
//! serving::builder(&sec)?              // a tonic Server, TLS configured when sec.tls is set
//!     .add_service(health)             // grpc.health.v1.Health: "" and each name SERVING
//!     .add_service(reflection())       // grpc.reflection.v1 (all of maxent.v1 + health)
//!     .add_service(reflection_v1alpha())
//!     .add_service(my_service)
//!     .serve_with_incoming_shutdown(incoming, shutdown);
//! ```
//!
//! Inside a service, `require_token(&request, &sec)?` (or `sec.check(&request)?`) at the top of
//! each RPC that must be authenticated. It passes everything when no token is configured, and
//! otherwise answers `UNAUTHENTICATED` with a message that says what was wrong (missing header,
//! malformed header, wrong token). The token is compared in constant time. Health and reflection
//! are never authenticated: they change nothing and generic tools (grpcurl, Kubernetes probes)
//! must reach them.
//!
//! Where the token comes from: `--auth-token-file FILE` (the file's content, trimmed), else the
//! environment variable `MAXENT_AUTH_TOKEN`. TLS from `--tls-cert FILE --tls-key FILE` (PEM).
//! Servers bind to loopback by default; `check_exposure` refuses another address without a
//! token unless `--insecure` is given. A server's token has at least [`MIN_TOKEN_LEN`]
//! characters and is not one of the [`PLACEHOLDER_TOKENS`].
//!
//! # Client side
//!
//! `ClientSecurity { token, ca_cert }` (or `ClientSecurity::from_env()`: `MAXENT_AUTH_TOKEN` and
//! `MAXENT_TLS_CA`), then `endpoint(url, &sec)` gives a tonic `Endpoint` with TLS for `https://`
//! (trusting `ca_cert` when set, else the host's CA store), and `sec.interceptor()?` a
//! `BearerToken` interceptor that sets `authorization: Bearer <token>` on every call:
//! `FooClient::with_interceptor(channel, sec.interceptor()?)`.
//!
//! # Shared memory
//!
//! The `shm://` transport is local to one host and carries no credentials: it is not
//! authenticated. Who may use it is decided by the host — same machine, the permissions of
//! iceoryx2's files in /dev/shm and /tmp/iceoryx2 — not by the token.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use tonic::metadata::{Ascii, MetadataValue};
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity, ServerTlsConfig};
use tonic::{Request, Status};

pub use tonic_health::server::HealthReporter;
pub use tonic_health::ServingStatus;

/// The generated types of `grpc.health.v1` (`health_client::HealthClient` for probes and tests).
pub mod health_pb {
    pub use tonic_health::pb::*;
}

/// The generated types of `grpc.reflection.v1` (`server_reflection_client` for tests).
pub mod reflection_pb {
    pub use tonic_reflection::pb::v1::*;
}

/// The environment variable a token is read from when no token file is given.
pub const TOKEN_ENV: &str = "MAXENT_AUTH_TOKEN";
/// The environment variable a client reads the CA certificate (PEM file) for https:// from.
pub const CA_ENV: &str = "MAXENT_TLS_CA";

/// The message for a call without a token, where one is required.
pub const MISSING_TOKEN: &str =
    "missing bearer token: this call changes state; send 'authorization: Bearer <token>'";
/// The message for an `authorization` header that is not `Bearer <token>`.
pub const MALFORMED_TOKEN: &str =
    "malformed authorization header: expected 'authorization: Bearer <token>'";
/// The message for a token that does not match.
pub const BAD_TOKEN: &str = "bad bearer token";

/// Why security settings could not be loaded or applied.
#[derive(Debug, thiserror::Error)]
pub enum SecurityError {
    #[error("{path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{0}")]
    Invalid(String),
    #[error("TLS: {0}")]
    Tls(String),
}

fn read(path: &Path) -> Result<Vec<u8>, SecurityError> {
    std::fs::read(path).map_err(|source| SecurityError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// The shortest token a server accepts (`maxent token new` makes 64 hex digits).
pub const MIN_TOKEN_LEN: usize = 32;
/// Tokens that appear in examples and manifests: a server refuses them whatever their length.
pub const PLACEHOLDER_TOKENS: &[&str] = &[
    "replace-me-with-a-random-token",
    "changeme",
    "change-me",
    "secret",
    "token",
];

/// Checks a token a server is to require: [`valid_token`], at least [`MIN_TOKEN_LEN`]
/// characters, and not a placeholder. Clients only check the header form: the server they
/// talk to decides what it accepts.
fn valid_server_token(t: &str) -> Result<(), SecurityError> {
    valid_token(t)?;
    if PLACEHOLDER_TOKENS.contains(&t.to_ascii_lowercase().as_str()) {
        return Err(SecurityError::Invalid(
            "the auth token is a placeholder from an example: make one with `maxent token new`"
                .into(),
        ));
    }
    if t.len() < MIN_TOKEN_LEN {
        return Err(SecurityError::Invalid(format!(
            "the auth token has {} characters; a server needs at least {MIN_TOKEN_LEN}: make \
             one with `maxent token new`",
            t.len()
        )));
    }
    Ok(())
}

/// Checks a token for use in an `authorization` header (visible ASCII, no spaces).
fn valid_token(t: &str) -> Result<(), SecurityError> {
    if t.is_empty() {
        return Err(SecurityError::Invalid("the auth token is empty".into()));
    }
    if !t.bytes().all(|b| b.is_ascii_graphic()) {
        return Err(SecurityError::Invalid(
            "the auth token must be visible ASCII without spaces".into(),
        ));
    }
    Ok(())
}

/// A fresh random token: 32 bytes from the kernel's CSPRNG (`/dev/urandom`), as 64 hex digits.
pub fn new_token() -> std::io::Result<String> {
    use std::io::Read;
    let mut b = [0u8; 32];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut b)?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

/// Reads a token file: its content without surrounding whitespace.
pub fn read_token_file(path: &Path) -> Result<String, SecurityError> {
    let bytes = read(path)?;
    let text = String::from_utf8(bytes)
        .map_err(|_| SecurityError::Invalid(format!("{}: not UTF-8", path.display())))?;
    let t = text.trim().to_string();
    valid_token(&t).map_err(|e| SecurityError::Invalid(format!("{}: {e}", path.display())))?;
    Ok(t)
}

/// A PEM certificate chain and its private key.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TlsFiles {
    pub cert: PathBuf,
    pub key: PathBuf,
}

/// A server's security settings. The default is open: no token, plain TCP.
#[derive(Clone, Default, PartialEq, Eq)]
pub struct Security {
    /// When set, calls that need auth must carry `authorization: Bearer <token>`.
    pub token: Option<String>,
    /// When set, the server speaks TLS only.
    pub tls: Option<TlsFiles>,
    /// Allows binding beyond loopback without a token (`--insecure`): for a network that
    /// something else guards. Without it [`check_exposure`] refuses.
    pub insecure: bool,
}

impl std::fmt::Debug for Security {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Security")
            .field("token", &self.token.as_ref().map(|_| "<set>"))
            .field("tls", &self.tls)
            .field("insecure", &self.insecure)
            .finish()
    }
}

impl Security {
    /// From the usual flags: the token from `token_file`, else from `MAXENT_AUTH_TOKEN` when
    /// set and not empty; TLS when both `tls_cert` and `tls_key` are given (one alone is an
    /// error). Files are checked here, so a bad path fails at start, not at the first call.
    pub fn from_flags(
        token_file: Option<&Path>,
        tls_cert: Option<&Path>,
        tls_key: Option<&Path>,
    ) -> Result<Self, SecurityError> {
        let token = match token_file {
            Some(p) => {
                let t = read_token_file(p)?;
                valid_server_token(&t)
                    .map_err(|e| SecurityError::Invalid(format!("{}: {e}", p.display())))?;
                Some(t)
            }
            None => match std::env::var(TOKEN_ENV) {
                Ok(t) if !t.trim().is_empty() => {
                    let t = t.trim().to_string();
                    valid_server_token(&t)
                        .map_err(|e| SecurityError::Invalid(format!("{TOKEN_ENV}: {e}")))?;
                    Some(t)
                }
                _ => None,
            },
        };
        let tls = match (tls_cert, tls_key) {
            (Some(c), Some(k)) => Some(TlsFiles {
                cert: c.to_path_buf(),
                key: k.to_path_buf(),
            }),
            (None, None) => None,
            _ => {
                return Err(SecurityError::Invalid(
                    "TLS needs both --tls-cert and --tls-key".into(),
                ))
            }
        };
        let sec = Security {
            token,
            tls,
            insecure: false,
        };
        sec.server_tls()?;
        Ok(sec)
    }

    /// Whether a token is configured.
    pub fn requires_token(&self) -> bool {
        self.token.is_some()
    }

    /// The rustls settings for the server, when TLS is configured.
    pub fn server_tls(&self) -> Result<Option<ServerTlsConfig>, SecurityError> {
        let Some(files) = &self.tls else {
            return Ok(None);
        };
        let cert = read(&files.cert)?;
        let key = read(&files.key)?;
        if !String::from_utf8_lossy(&cert).contains("-----BEGIN") {
            return Err(SecurityError::Tls(format!(
                "{}: not a PEM certificate",
                files.cert.display()
            )));
        }
        if !String::from_utf8_lossy(&key).contains("PRIVATE KEY-----") {
            return Err(SecurityError::Tls(format!(
                "{}: not a PEM private key",
                files.key.display()
            )));
        }
        Ok(Some(
            ServerTlsConfig::new().identity(Identity::from_pem(cert, key)),
        ))
    }

    /// Passes the call when no token is configured or the request carries it; otherwise
    /// `UNAUTHENTICATED` saying what was wrong.
    #[allow(clippy::result_large_err)]
    pub fn check<T>(&self, req: &Request<T>) -> Result<(), Status> {
        self.check_header(
            req.metadata()
                .get("authorization")
                .map(|v| v.to_str().map_err(|_| ())),
        )
    }

    /// [`Security::check`] on the `authorization` header's value: absent, not visible ASCII
    /// (`Err`), or its text.
    #[allow(clippy::result_large_err)]
    fn check_header(&self, value: Option<Result<&str, ()>>) -> Result<(), Status> {
        let Some(want) = &self.token else {
            return Ok(());
        };
        let Some(value) = value else {
            return Err(Status::unauthenticated(MISSING_TOKEN));
        };
        let Ok(value) = value else {
            return Err(Status::unauthenticated(MALFORMED_TOKEN));
        };
        let value = value.trim();
        let (scheme, got) = value.split_once(' ').unwrap_or((value, ""));
        if !scheme.eq_ignore_ascii_case("bearer") {
            return Err(Status::unauthenticated(MALFORMED_TOKEN));
        }
        let got = got.trim();
        if got.is_empty() {
            return Err(Status::unauthenticated(MISSING_TOKEN));
        }
        if constant_time_eq(got.as_bytes(), want.as_bytes()) {
            Ok(())
        } else {
            Err(Status::unauthenticated(BAD_TOKEN))
        }
    }
}

/// A gRPC service behind the token check, done on the request's headers before its body is
/// read, so a client without the token cannot make the server decode (and allocate for) a large
/// message; the `open` methods (by name, e.g. `"Info"`) pass unchecked. Made by
/// [`authenticated`]; add it to a tonic server like the service it wraps.
#[derive(Clone)]
pub struct Authenticated<S> {
    inner: S,
    sec: std::sync::Arc<Security>,
    open: &'static [&'static str],
}

/// `inner` with every call but the `open` methods authenticated by `sec` before decoding
/// (a pass-through when `sec` has no token).
pub fn authenticated<S>(
    inner: S,
    sec: &Security,
    open: &'static [&'static str],
) -> Authenticated<S> {
    Authenticated {
        inner,
        sec: std::sync::Arc::new(sec.clone()),
        open,
    }
}

impl<S: tonic::server::NamedService> tonic::server::NamedService for Authenticated<S> {
    const NAME: &'static str = S::NAME;
}

impl<S> tonic::codegen::Service<tonic::codegen::http::Request<tonic::body::Body>>
    for Authenticated<S>
where
    S: tonic::codegen::Service<
            tonic::codegen::http::Request<tonic::body::Body>,
            Response = tonic::codegen::http::Response<tonic::body::Body>,
            Error = std::convert::Infallible,
        > + Send
        + 'static,
    S::Future: Send + 'static,
{
    type Response = tonic::codegen::http::Response<tonic::body::Body>;
    type Error = std::convert::Infallible;
    type Future = tonic::codegen::BoxFuture<Self::Response, Self::Error>;

    fn poll_ready(
        &mut self,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: tonic::codegen::http::Request<tonic::body::Body>) -> Self::Future {
        let method = req.uri().path().rsplit('/').next().unwrap_or("");
        if !self.open.contains(&method) {
            let header = req
                .headers()
                .get("authorization")
                .map(|v| v.to_str().map_err(|_| ()));
            if let Err(status) = self.sec.check_header(header) {
                return Box::pin(async move { Ok(status.into_http()) });
            }
        }
        Box::pin(self.inner.call(req))
    }
}

/// `sec.check(req)`: for service impls.
#[allow(clippy::result_large_err)]
pub fn require_token<T>(req: &Request<T>, sec: &Security) -> Result<(), Status> {
    sec.check(req)
}

/// Equality whose time depends on the lengths only, not on where the bytes differ.
pub fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    let n = a.len().max(b.len());
    let mut diff = (a.len() ^ b.len()) as u64;
    for i in 0..n {
        let x = a.get(i).copied().unwrap_or(0);
        let y = b.get(i).copied().unwrap_or(0);
        diff |= u64::from(x ^ y);
    }
    // Keep the optimiser from turning the loop into an early exit.
    std::hint::black_box(diff) == 0
}

/// Concurrent HTTP/2 streams one connection may open: a client cannot hold an unbounded number
/// of calls (each a task, and for replay's `SampleStream` a blocking thread) on one connection.
pub const MAX_CONCURRENT_STREAMS: u32 = 256;

/// A tonic server builder, with TLS configured when `sec.tls` is set and at most
/// [`MAX_CONCURRENT_STREAMS`] streams per connection.
pub fn builder(sec: &Security) -> Result<tonic::transport::Server, SecurityError> {
    let b =
        tonic::transport::Server::builder().max_concurrent_streams(Some(MAX_CONCURRENT_STREAMS));
    match sec.server_tls()? {
        Some(tls) => b
            .tls_config(tls)
            .map_err(|e| SecurityError::Tls(error_chain(&e))),
        None => Ok(b),
    }
}

/// Refuses an `addr` reachable from other hosts that no token protects, unless
/// [`Security::insecure`] (then it warns), as Redis's protected mode does; warns about a token
/// sent in the clear beyond loopback.
pub fn check_exposure(addr: SocketAddr, sec: &Security) -> Result<(), SecurityError> {
    if !addr.ip().is_loopback() && !sec.requires_token() {
        if !sec.insecure {
            return Err(SecurityError::Invalid(format!(
                "refusing to serve on {addr} without an auth token: anyone who can reach it \
                 could change state. Make a token with `maxent token new > token` and pass \
                 --auth-token-file token (or set {TOKEN_ENV}), bind 127.0.0.1, or pass \
                 --insecure if something else guards this network"
            )));
        }
        tracing::warn!(
            %addr,
            "serving beyond loopback without an auth token (--insecure): anyone who can reach \
             it may change state"
        );
    }
    if !addr.ip().is_loopback() && sec.requires_token() && sec.tls.is_none() {
        tracing::warn!(%addr, "auth token over plain TCP beyond loopback: use --tls-cert/--tls-key");
    }
    Ok(())
}

/// The standard health service with the whole server (`""`) and each of `services` (full
/// names, e.g. `"maxent.v1.ReplayService"`) SERVING. Keep the reporter to report changes
/// (`reporter.set_service_status(name, ServingStatus::NotServing).await` while draining).
pub async fn health(
    services: &[&str],
) -> (
    HealthReporter,
    health_pb::health_server::HealthServer<impl health_pb::health_server::Health>,
) {
    let (reporter, server) = tonic_health::server::health_reporter();
    reporter
        .set_service_status("", ServingStatus::Serving)
        .await;
    for s in services {
        reporter
            .set_service_status(*s, ServingStatus::Serving)
            .await;
    }
    (reporter, server)
}

fn reflection_builder() -> tonic_reflection::server::Builder<'static> {
    tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(crate::v1::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
}

/// Server reflection (`grpc.reflection.v1`) for every `maxent.v1` service, the health service
/// and reflection itself. Services a server does not add are listed but answer UNIMPLEMENTED.
pub fn reflection() -> tonic_reflection::server::v1::ServerReflectionServer<
    impl tonic_reflection::server::v1::ServerReflection,
> {
    reflection_builder()
        .build_v1()
        .expect("compiled-in descriptor sets decode (tested)")
}

/// The same as [`reflection`] on the older `grpc.reflection.v1alpha`, which some tools ask for.
pub fn reflection_v1alpha() -> tonic_reflection::server::v1alpha::ServerReflectionServer<
    impl tonic_reflection::server::v1alpha::ServerReflection,
> {
    reflection_builder()
        .build_v1alpha()
        .expect("compiled-in descriptor sets decode (tested)")
}

/// An error with its sources, `: `-joined (tonic's transport errors hide the cause otherwise).
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        s.push_str(": ");
        s.push_str(&c.to_string());
        cur = c.source();
    }
    s
}

/// A client's security settings. The default: no token, system roots for https://.
#[derive(Clone, Default, PartialEq, Eq)]
pub struct ClientSecurity {
    /// Sent as `authorization: Bearer <token>` on every call.
    pub token: Option<String>,
    /// PEM file with the CA certificate(s) that sign the server's certificate (https:// only).
    pub ca_cert: Option<PathBuf>,
    /// The name to check the server's certificate against, when not the URL's host.
    pub domain: Option<String>,
}

impl std::fmt::Debug for ClientSecurity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClientSecurity")
            .field("token", &self.token.as_ref().map(|_| "<set>"))
            .field("ca_cert", &self.ca_cert)
            .field("domain", &self.domain)
            .finish()
    }
}

impl ClientSecurity {
    /// `MAXENT_AUTH_TOKEN` as the token and `MAXENT_TLS_CA` as the CA file, each when set and
    /// not empty.
    pub fn from_env() -> Self {
        let var = |k: &str| {
            std::env::var(k)
                .ok()
                .map(|v| v.trim().to_string())
                .filter(|v| !v.is_empty())
        };
        ClientSecurity {
            token: var(TOKEN_ENV),
            ca_cert: var(CA_ENV).map(PathBuf::from),
            domain: None,
        }
    }

    /// With `token` as the bearer token.
    pub fn with_token(mut self, token: impl Into<String>) -> Self {
        self.token = Some(token.into());
        self
    }

    /// Trusting the CA certificate in PEM file `path` for https://.
    pub fn with_ca_cert(mut self, path: impl Into<PathBuf>) -> Self {
        self.ca_cert = Some(path.into());
        self
    }

    /// The interceptor that adds the token to every call (passes calls through when unset).
    pub fn interceptor(&self) -> Result<BearerToken, SecurityError> {
        BearerToken::new(self.token.as_deref())
    }
}

/// A channel whose calls carry the bearer token: what a generated client is built on with
/// `FooClient::with_interceptor(channel, sec.interceptor()?)`.
pub type AuthChannel =
    tonic::service::interceptor::InterceptedService<tonic::transport::Channel, BearerToken>;

/// A tonic `Endpoint` for `url` (`http://` or `https://`): TLS for https://, trusting
/// `sec.ca_cert` when set and else the host's CA store.
pub fn endpoint(url: &str, sec: &ClientSecurity) -> Result<Endpoint, SecurityError> {
    let e = Endpoint::from_shared(url.to_string())
        .map_err(|e| SecurityError::Invalid(format!("bad URL {url:?}: {e}")))?;
    if !url.starts_with("https://") {
        if sec.ca_cert.is_some() {
            tracing::debug!(url, "CA certificate ignored for a plain http:// URL");
        }
        return Ok(e);
    }
    let mut tls = ClientTlsConfig::new();
    match &sec.ca_cert {
        Some(path) => {
            let pem = read(path)?;
            if !String::from_utf8_lossy(&pem).contains("-----BEGIN CERTIFICATE") {
                return Err(SecurityError::Tls(format!(
                    "{}: not a PEM certificate",
                    path.display()
                )));
            }
            tls = tls.ca_certificate(Certificate::from_pem(pem));
        }
        None => tls = tls.with_native_roots(),
    }
    if let Some(d) = &sec.domain {
        tls = tls.domain_name(d.clone());
    }
    let no_ca = sec.ca_cert.is_none();
    e.tls_config(tls).map_err(|e| {
        let why = error_chain(&e);
        SecurityError::Tls(if no_ca {
            format!("{why} (no CA file given: set {CA_ENV} or ClientSecurity::ca_cert)")
        } else {
            why
        })
    })
}

/// An interceptor that sets `authorization: Bearer <token>` on every request.
#[derive(Clone, Debug, Default)]
pub struct BearerToken {
    value: Option<MetadataValue<Ascii>>,
}

impl BearerToken {
    /// `None`: a pass-through interceptor.
    pub fn new(token: Option<&str>) -> Result<Self, SecurityError> {
        let value = match token {
            None => None,
            Some(t) => {
                valid_token(t)?;
                let mut v: MetadataValue<Ascii> = format!("Bearer {t}")
                    .parse()
                    .map_err(|_| SecurityError::Invalid("the auth token is not ASCII".into()))?;
                v.set_sensitive(true);
                Some(v)
            }
        };
        Ok(BearerToken { value })
    }
}

impl tonic::service::Interceptor for BearerToken {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        if let Some(v) = &self.value {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::service::Interceptor;

    fn secured() -> Security {
        Security {
            token: Some("s3cret".into()),
            tls: None,
            insecure: false,
        }
    }

    /// The service the auth layer wraps: counts the calls that reach it.
    #[derive(Clone)]
    struct Counting(std::sync::Arc<std::sync::atomic::AtomicUsize>);

    impl tonic::codegen::Service<tonic::codegen::http::Request<tonic::body::Body>> for Counting {
        type Response = tonic::codegen::http::Response<tonic::body::Body>;
        type Error = std::convert::Infallible;
        type Future = std::future::Ready<Result<Self::Response, Self::Error>>;
        fn poll_ready(
            &mut self,
            _: &mut std::task::Context<'_>,
        ) -> std::task::Poll<Result<(), Self::Error>> {
            std::task::Poll::Ready(Ok(()))
        }
        fn call(&mut self, _: tonic::codegen::http::Request<tonic::body::Body>) -> Self::Future {
            self.0.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            std::future::ready(Ok(tonic::codegen::http::Response::new(Default::default())))
        }
    }

    /// The auth layer answers UNAUTHENTICATED from the headers alone, without passing the
    /// request (and its body) on; the open methods and calls with the token pass.
    #[test]
    fn the_auth_layer_refuses_before_the_service_sees_the_body() {
        use tonic::codegen::Service;
        let seen = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let mut svc = authenticated(Counting(seen.clone()), &secured(), &["Info"]);
        let rt = tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap();
        let mut call = |path: &str, auth: Option<&str>| {
            let mut b = tonic::codegen::http::Request::builder().uri(path);
            if let Some(a) = auth {
                b = b.header("authorization", a);
            }
            let res = rt
                .block_on(svc.call(b.body(tonic::body::Body::default()).unwrap()))
                .unwrap();
            res.headers()
                .get("grpc-status")
                .map(|v| v.to_str().unwrap().to_string())
        };
        let unauthenticated = Some((tonic::Code::Unauthenticated as i32).to_string());
        assert_eq!(
            call("/maxent.v1.ReplayService/Insert", None),
            unauthenticated
        );
        assert_eq!(
            call("/maxent.v1.ReplayService/Sample", Some("Bearer nope")),
            unauthenticated
        );
        assert_eq!(seen.load(std::sync::atomic::Ordering::SeqCst), 0);
        assert_eq!(call("/maxent.v1.ReplayService/Info", None), None);
        assert_eq!(
            call("/maxent.v1.ReplayService/Insert", Some("Bearer s3cret")),
            None
        );
        assert_eq!(seen.load(std::sync::atomic::Ordering::SeqCst), 2);
        // Without a token configured, everything passes.
        let mut open = authenticated(Counting(seen.clone()), &Security::default(), &[]);
        let req = tonic::codegen::http::Request::builder()
            .uri("/maxent.v1.ReplayService/Insert")
            .body(tonic::body::Body::default())
            .unwrap();
        rt.block_on(open.call(req)).unwrap();
        assert_eq!(seen.load(std::sync::atomic::Ordering::SeqCst), 3);
    }

    /// A server refuses a token file with a short token or a placeholder, and takes a long one.
    #[test]
    fn server_tokens_are_long_and_not_placeholders() {
        let dir = std::env::temp_dir().join(format!("maxent-serving-token-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = |name: &str, text: &str| {
            let p = dir.join(name);
            std::fs::write(&p, text).unwrap();
            p
        };
        let err = |p: &Path| {
            Security::from_flags(Some(p), None, None)
                .unwrap_err()
                .to_string()
        };
        let short = err(&file("short", "a\n"));
        assert!(
            short.contains("at least 32") && short.contains("maxent token new"),
            "{short}"
        );
        let placeholder = err(&file("placeholder", "replace-me-with-a-random-token\n"));
        assert!(placeholder.contains("placeholder"), "{placeholder}");
        let good = new_token().unwrap();
        let sec = Security::from_flags(Some(&file("good", &good)), None, None).unwrap();
        assert_eq!(sec.token.as_deref(), Some(good.as_str()));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Beyond loopback without a token: refused, with how to fix it; allowed with --insecure or
    /// a token; loopback always.
    #[test]
    fn exposure_without_a_token_is_refused_unless_insecure() {
        let any: SocketAddr = "0.0.0.0:7071".parse().unwrap();
        let lo: SocketAddr = "127.0.0.1:7071".parse().unwrap();
        let lo6: SocketAddr = "[::1]:7071".parse().unwrap();
        let open = Security::default();
        let e = check_exposure(any, &open).unwrap_err().to_string();
        assert!(
            e.contains("--auth-token-file") && e.contains("--insecure"),
            "{e}"
        );
        assert!(check_exposure(lo, &open).is_ok() && check_exposure(lo6, &open).is_ok());
        let insecure = Security {
            insecure: true,
            ..Security::default()
        };
        assert!(check_exposure(any, &insecure).is_ok());
        assert!(check_exposure(any, &secured()).is_ok());
    }

    fn with_header(v: &str) -> Request<()> {
        let mut r = Request::new(());
        r.metadata_mut().insert("authorization", v.parse().unwrap());
        r
    }

    #[test]
    fn open_server_passes_everything() {
        assert!(Security::default().check(&Request::new(())).is_ok());
    }

    #[test]
    fn token_checks_say_what_was_wrong() {
        let s = secured();
        let e = s.check(&Request::new(())).unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unauthenticated);
        assert_eq!(e.message(), MISSING_TOKEN);
        let e = s.check(&with_header("Basic abc")).unwrap_err();
        assert_eq!(e.message(), MALFORMED_TOKEN);
        let e = s.check(&with_header("Bearer nope")).unwrap_err();
        assert_eq!(e.message(), BAD_TOKEN);
        let e = s.check(&with_header("Bearer s3cre")).unwrap_err();
        assert_eq!(e.message(), BAD_TOKEN);
        assert!(s.check(&with_header("Bearer s3cret")).is_ok());
        assert!(s.check(&with_header("bearer s3cret")).is_ok());
    }

    #[test]
    fn interceptor_sets_the_header_the_check_accepts() {
        let mut i = ClientSecurity::default()
            .with_token("s3cret")
            .interceptor()
            .unwrap();
        let r = i.call(Request::new(())).unwrap();
        assert!(secured().check(&r).is_ok());
        let mut none = BearerToken::new(None).unwrap();
        let r = none.call(Request::new(())).unwrap();
        assert!(r.metadata().get("authorization").is_none());
        assert!(BearerToken::new(Some("has space")).is_err());
    }

    #[test]
    fn constant_time_eq_is_eq() {
        assert!(constant_time_eq(b"", b""));
        assert!(constant_time_eq(b"abc", b"abc"));
        assert!(!constant_time_eq(b"abc", b"abd"));
        assert!(!constant_time_eq(b"abc", b"abcd"));
        assert!(!constant_time_eq(b"", b"a"));
    }

    #[test]
    fn descriptor_sets_build_reflection() {
        let _ = reflection();
        let _ = reflection_v1alpha();
    }

    #[test]
    fn tls_needs_both_files_and_checks_them() {
        assert!(Security::from_flags(None, Some(Path::new("/x")), None).is_err());
        let e = Security::from_flags(
            None,
            Some(Path::new("/nonexistent/c.pem")),
            Some(Path::new("/nonexistent/k.pem")),
        )
        .unwrap_err();
        assert!(e.to_string().contains("/nonexistent/c.pem"), "{e}");
    }

    #[test]
    fn endpoint_for_plain_and_tls_urls() {
        assert!(endpoint("http://127.0.0.1:1", &ClientSecurity::default()).is_ok());
        let e = endpoint(
            "https://127.0.0.1:1",
            &ClientSecurity::default().with_ca_cert("/nonexistent/ca.pem"),
        )
        .unwrap_err();
        assert!(e.to_string().contains("/nonexistent/ca.pem"), "{e}");
    }
}

/// A Unix domain socket a server listens on beside its TCP address (`--uds PATH`), and what
/// identifies its file, so that [`UnixSocket::remove_file`] (also run on drop) removes this
/// socket's file and not one that a later server bound at the same path.
#[derive(Debug)]
pub struct UnixSocket {
    path: PathBuf,
    dev_ino: (u64, u64),
}

impl UnixSocket {
    /// Binds a socket at `path`, readable and writable by owner and group only, and returns
    /// its tokio listener (call within a runtime). A socket file that nobody accepts on (a
    /// server that died) is removed first; a socket that accepts a connection, or a file of
    /// another kind, is refused and left as it is. The `Err` is a sentence for the user.
    pub fn bind(path: &Path) -> Result<(Self, tokio::net::UnixListener), String> {
        use std::os::unix::fs::{FileTypeExt, MetadataExt, PermissionsExt};
        use std::os::unix::net::{UnixListener, UnixStream};
        match std::fs::symlink_metadata(path) {
            Ok(m) if m.file_type().is_socket() => {
                if UnixStream::connect(path).is_ok() {
                    return Err("a server is listening on this socket already".into());
                }
                std::fs::remove_file(path)
                    .map_err(|e| format!("cannot remove the stale socket file: {e}"))?;
            }
            Ok(_) => return Err("the path exists and is not a socket".into()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e.to_string()),
        }
        let listener = UnixListener::bind(path).map_err(|e| e.to_string())?;
        let meta = std::fs::metadata(path).map_err(|e| e.to_string())?;
        let bound = Self {
            path: path.to_path_buf(),
            dev_ino: (meta.dev(), meta.ino()),
        };
        // From here on an error must not leave the file behind.
        let finish = || -> std::io::Result<tokio::net::UnixListener> {
            std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o660))?;
            listener.set_nonblocking(true)?;
            tokio::net::UnixListener::from_std(listener)
        };
        match finish() {
            Ok(l) => Ok((bound, l)),
            Err(e) => {
                bound.remove_file();
                Err(e.to_string())
            }
        }
    }

    /// The socket's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// `unix:PATH`: the target tonic's `Endpoint` and gRPC C-core clients both take.
    pub fn url(&self) -> String {
        format!("unix:{}", self.path.display())
    }

    /// Removes the socket file if it is still the one [`UnixSocket::bind`] made.
    pub fn remove_file(&self) {
        use std::os::unix::fs::MetadataExt;
        if let Ok(m) = std::fs::symlink_metadata(&self.path) {
            if (m.dev(), m.ino()) == self.dev_ino {
                let _ = std::fs::remove_file(&self.path);
            }
        }
    }
}

/// Serves the router that `routes` builds on `listener` (a [`UnixSocket::bind`]'s) until
/// `signal` completes; without a listener it builds nothing and returns at once. For the
/// socket a server keeps beside its TCP port: `routes` gets a plain builder (no TLS).
pub async fn serve_unix(
    listener: Option<tokio::net::UnixListener>,
    routes: impl FnOnce(tonic::transport::Server) -> tonic::transport::server::Router,
    signal: impl std::future::Future<Output = ()>,
) -> Result<(), tonic::transport::Error> {
    match listener {
        Some(l) => {
            routes(tonic::transport::Server::builder())
                .serve_with_incoming_shutdown(
                    tokio_stream::wrappers::UnixListenerStream::new(l),
                    signal,
                )
                .await
        }
        None => Ok(()),
    }
}

impl Drop for UnixSocket {
    fn drop(&mut self) {
        self.remove_file();
    }
}
