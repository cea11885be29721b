//! Environments by name, built in or remote, as one [`VecEnv`]:
//!
//! | name | what it is |
//! |---|---|
//! | `Pendulum-v1` (a built-in id) | [`Local`] copies, in this process |
//! | `gym:HalfCheetah-v5` | a Python env host this process starts and supervises ([`GymHost`]) |
//! | `grpc://HOST:PORT/ID` (`grpcs://` for TLS) | a host someone else runs |
//!
//! `ID` is what `gymnasium.make` takes, `module:EnvId` included. A `gym:` host runs
//! `python -m maxent_client.env_host` under the interpreter [`python`] picks (`--python`,
//! `MAXENT_PYTHON`, else the venv `clients/python/setup-venv.sh` makes), dies with the thread that
//! started it, and is started again when it dies. Opening a `grpc://` env waits up to the call
//! deadline for a host that is not up yet (services of a deployment start in any order). A
//! remote env that loses its host reports a transient [`EnvError::Remote`]; its next `reset`
//! reconnects (see [`VecEnv`]).

use crate::env_client::{EnvClientError, EnvSession, EnvSpec, EnvUrl, DEFAULT_TIMEOUT};
use maxent_core::env::{EnvError, Frame, Local, VecEnv, VecStep};
use maxent_core::space::Space;
use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The interpreter of `gym:` hosts (also the global `--python`).
pub const PYTHON_VAR: &str = "MAXENT_PYTHON";
/// The deadline, in seconds, of each call to an env host (also the global `--env-timeout`).
pub const TIMEOUT_VAR: &str = "MAXENT_ENV_TIMEOUT";
/// Constructor keyword arguments of remote envs, a JSON object (also `--env-kwargs`).
pub const KWARGS_VAR: &str = "MAXENT_ENV_KWARGS";
/// How long a `gym:` host may take to import its packages and start serving.
pub const HOST_START_TIMEOUT: Duration = Duration::from_secs(120);

/// How remote environments are reached.
#[derive(Clone, Debug)]
pub struct EnvOptions {
    /// The interpreter of `gym:` hosts.
    pub python: PathBuf,
    /// The deadline of each call.
    pub timeout: Duration,
    /// Constructor keyword arguments, a JSON object ("" for none).
    pub kwargs_json: String,
    /// Make the copies render `rgb_array` frames ([`VecEnv::render`]).
    pub render: bool,
}

impl EnvOptions {
    /// From `MAXENT_PYTHON`, `MAXENT_ENV_TIMEOUT` and `MAXENT_ENV_KWARGS` (what the global flags
    /// set), with the defaults for what is unset.
    pub fn from_env() -> Result<Self, EnvError> {
        let timeout = match std::env::var(TIMEOUT_VAR) {
            Ok(s) if !s.trim().is_empty() => {
                let secs: f64 = s
                    .trim()
                    .parse()
                    .ok()
                    .filter(|v: &f64| *v > 0.0)
                    .ok_or_else(|| EnvError::Remote {
                        message: format!("{TIMEOUT_VAR}={s:?}: expected seconds > 0"),
                        transient: false,
                    })?;
                Duration::from_secs_f64(secs)
            }
            _ => DEFAULT_TIMEOUT,
        };
        Ok(Self {
            python: python(),
            timeout,
            kwargs_json: std::env::var(KWARGS_VAR).unwrap_or_default(),
            render: false,
        })
    }
}

/// What an env name refers to.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum EnvName {
    BuiltIn(String),
    /// `gym:ID`: a host this process starts.
    Gym(String),
    /// `grpc://HOST:PORT/ID`: a host that runs already.
    Url(EnvUrl),
}

impl EnvName {
    pub fn parse(name: &str) -> Result<Self, EnvError> {
        if let Some(id) = name.strip_prefix("gym:") {
            if id.is_empty() {
                return Err(EnvError::UnknownId(name.to_string()));
            }
            return Ok(Self::Gym(id.to_string()));
        }
        if name.starts_with("grpc://") || name.starts_with("grpcs://") {
            return EnvUrl::parse(name)
                .map(Self::Url)
                .ok_or_else(|| EnvError::Remote {
                    message: EnvClientError::BadUrl(name.to_string()).to_string(),
                    transient: false,
                });
        }
        Ok(Self::BuiltIn(name.to_string()))
    }

    /// The Gymnasium id, without the scheme or host (what presets are keyed by).
    pub fn env_id(&self) -> &str {
        match self {
            Self::BuiltIn(id) | Self::Gym(id) => id,
            Self::Url(u) => &u.env_id,
        }
    }
}

/// The Gymnasium id inside an env name (`gym:HalfCheetah-v5` → `HalfCheetah-v5`); the name
/// itself when it does not parse.
pub fn env_id(name: &str) -> String {
    EnvName::parse(name)
        .map(|n| n.env_id().to_string())
        .unwrap_or_else(|_| name.to_string())
}

/// `k` copies of the environment `name` (see the module doc).
pub fn open(name: &str, k: usize, opts: &EnvOptions) -> Result<Box<dyn VecEnv>, EnvError> {
    Ok(match EnvName::parse(name)? {
        EnvName::BuiltIn(id) => Box::new(Local::new(&id, k)?),
        EnvName::Gym(id) => Box::new(Remote::open(name, Target::Gym { id, host: None }, k, opts)?),
        EnvName::Url(url) => Box::new(Remote::open(name, Target::Url(url), k, opts)?),
    })
}

/// [`open`] with the options from the environment ([`EnvOptions::from_env`]).
pub fn open_default(name: &str, k: usize) -> Result<Box<dyn VecEnv>, EnvError> {
    open(name, k, &EnvOptions::from_env()?)
}

enum Target {
    Url(EnvUrl),
    Gym { id: String, host: Option<GymHost> },
}

/// K copies on an env host, reconnecting (and restarting a `gym:` host) after a failure.
pub struct Remote {
    name: String,
    target: Target,
    k: usize,
    opts: EnvOptions,
    session: Option<EnvSession>,
    spec: EnvSpec,
}

impl std::fmt::Debug for Remote {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Remote")
            .field("name", &self.name)
            .field("spec", &self.spec)
            .finish_non_exhaustive()
    }
}

fn remote_err(e: EnvClientError) -> EnvError {
    EnvError::Remote {
        transient: e.is_transient(),
        message: e.to_string(),
    }
}

impl Remote {
    fn open(name: &str, mut target: Target, k: usize, opts: &EnvOptions) -> Result<Self, EnvError> {
        if k == 0 {
            return Err(EnvError::NoCopies);
        }
        let session = match target {
            // A host someone else runs may not be up yet (services of a deployment start in
            // any order): wait for it, up to the call deadline, before giving up.
            Target::Url(_) => {
                let started = std::time::Instant::now();
                let mut waited = false;
                loop {
                    match connect(&mut target, k, opts, 0) {
                        Err(EnvError::Remote {
                            transient: true,
                            message,
                        }) if started.elapsed() < opts.timeout => {
                            if !waited {
                                tracing::warn!(
                                    "{name}: waiting up to {:?} for its env host ({message})",
                                    opts.timeout
                                );
                                waited = true;
                            }
                            std::thread::sleep(Duration::from_millis(500));
                        }
                        r => break r?,
                    }
                }
            }
            Target::Gym { .. } => connect(&mut target, k, opts, 0)?,
        };
        Ok(Self {
            name: name.to_string(),
            spec: session.spec().clone(),
            session: Some(session),
            target,
            k,
            opts: opts.clone(),
        })
    }

    /// What the host said the copies are.
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }
}

/// A session of `k` copies on the target's host, starting (or restarting) a `gym:` host first.
fn connect(
    target: &mut Target,
    k: usize,
    opts: &EnvOptions,
    seed: u64,
) -> Result<EnvSession, EnvError> {
    let url = match target {
        Target::Url(u) => u.clone(),
        Target::Gym { id, host } => {
            if let Some(h) = host.as_mut() {
                if let Some(status) = h.exited() {
                    tracing::warn!("env host for gym:{id} exited ({status}); starting another");
                    *host = None;
                }
            }
            if host.is_none() {
                *host = Some(GymHost::start(&opts.python, id)?);
            }
            let h = host.as_ref().expect("started above");
            let url = EnvUrl {
                endpoint: format!("http://{}", h.addr),
                env_id: id.clone(),
            };
            let mut s = EnvSession::create_authed(
                &url,
                &opts.kwargs_json,
                k,
                seed,
                opts.timeout,
                opts.render,
                Some(&h.token),
            )
            .map_err(remote_err)?;
            // Steps go over the host's local socket when it has one (env.proto's local step
            // channel); gRPC otherwise.
            if let Some(path) = &h.step_socket {
                if let Err(e) = s.use_step_socket(path) {
                    tracing::warn!("gym:{id}: stepping over gRPC: {e}");
                }
            }
            return Ok(s);
        }
    };
    EnvSession::create_with(&url, &opts.kwargs_json, k, seed, opts.timeout, opts.render)
        .map_err(remote_err)
}

impl VecEnv for Remote {
    fn id(&self) -> &str {
        &self.name
    }

    fn num_envs(&self) -> usize {
        self.k
    }

    fn observation_space(&self) -> Space {
        self.spec.observation_space.clone()
    }

    fn action_space(&self) -> Space {
        self.spec.action_space.clone()
    }

    fn max_episode_steps(&self) -> Option<usize> {
        self.spec.max_episode_steps
    }

    fn reset(&mut self, seeds: &[u64]) -> Result<Vec<f32>, EnvError> {
        if seeds.len() != self.k {
            return Err(EnvError::BatchLen {
                what: "seeds",
                expected: self.k,
                got: seeds.len(),
            });
        }
        if self.session.is_none() {
            let s = connect(&mut self.target, self.k, &self.opts, seeds[0])?;
            let (old, new) = (&self.spec, s.spec());
            if old.observation_space != new.observation_space
                || old.action_space != new.action_space
            {
                return Err(EnvError::Remote {
                    message: format!(
                        "{}: the host came back with other spaces ({:?}, {:?}; was {:?}, {:?})",
                        self.name,
                        new.observation_space,
                        new.action_space,
                        old.observation_space,
                        old.action_space
                    ),
                    transient: false,
                });
            }
            self.session = Some(s);
        }
        let r = self.session.as_mut().expect("connected above").reset(seeds);
        self.settle(r)
    }

    fn step(&mut self, actions: &[f32]) -> Result<VecStep, EnvError> {
        let session = self.session.as_mut().ok_or(EnvError::NotReset)?;
        let r = session.step(actions);
        self.settle(r)
    }

    fn render(&mut self, index: usize) -> Result<Option<Frame>, EnvError> {
        if !self.opts.render {
            return Ok(None);
        }
        let session = self.session.as_mut().ok_or(EnvError::NotReset)?;
        let r = session.render(index);
        self.settle(r).map(Some)
    }
}

impl Remote {
    /// Maps a call's error, dropping the session when the host went away.
    fn settle<T>(&mut self, r: Result<T, EnvClientError>) -> Result<T, EnvError> {
        r.map_err(|e| {
            if e.is_transient() {
                if let Some(s) = self.session.take() {
                    s.abandon();
                }
            }
            remote_err(e)
        })
    }
}

/// The interpreter for `gym:` hosts: `MAXENT_PYTHON`, else the venv that
/// `clients/python/setup-venv.sh` makes in a checkout above the working directory or the
/// executable, else `python3`.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os(PYTHON_VAR).filter(|p| !p.is_empty()) {
        return PathBuf::from(p);
    }
    find_up(Path::new("clients/python/.venv/bin/python")).unwrap_or_else(|| "python3".into())
}

/// `rel` under the working directory, the executable's directory, or one of their ancestors.
fn find_up(rel: &Path) -> Option<PathBuf> {
    let starts = [
        std::env::current_dir().ok(),
        std::env::current_exe()
            .ok()
            .and_then(|e| e.parent().map(Path::to_path_buf)),
    ];
    starts
        .into_iter()
        .flatten()
        .flat_map(|s| s.ancestors().map(|a| a.join(rel)).collect::<Vec<_>>())
        .find(|p| p.exists())
}

/// A Python env host this process started: `python -m maxent_client.env_host`, killed when
/// dropped (and by the kernel when the thread that started it exits).
pub struct GymHost {
    child: Child,
    /// HOST:PORT it serves on.
    pub addr: String,
    /// Its local step socket (in `socket_dir`), if it opened one.
    pub step_socket: Option<PathBuf>,
    /// A private directory (mode 0700) for the socket and the token file, removed on drop.
    socket_dir: Option<PathBuf>,
    /// The bearer token of this host alone, made when it started: never the user's.
    pub token: String,
    stderr_tail: Arc<Mutex<VecDeque<String>>>,
}

const STDERR_LINES: usize = 30;

impl GymHost {
    /// Starts a host for `env_id` under `python` on a free loopback port and waits for its
    /// ready line. The host gets a fresh token of its own (in a file in its private directory;
    /// the user's `MAXENT_AUTH_TOKEN` is not passed on), may import the module of a
    /// `module:EnvId` id and nothing else, and takes any constructor kwargs: its one client,
    /// this process, passes the user's own `--env-kwargs`.
    pub fn start(python: &Path, env_id: &str) -> Result<Self, EnvError> {
        let fail = |message: String| EnvError::Remote {
            message,
            transient: false,
        };
        let token = crate::serving::new_token()
            .map_err(|e| fail(format!("cannot make a token for the env host: {e}")))?;
        let mut cmd = Command::new(python);
        cmd.args(["-m", "maxent_client.env_host", "--listen", "127.0.0.1:0"])
            .args(["--allow-kwarg", "*"])
            .env_remove(crate::serving::TOKEN_ENV);
        if let Some((module, _)) = env_id.rsplit_once(':') {
            cmd.args(["--allow-module", module]);
        }
        let socket_dir = private_dir();
        // write_atomic: a 0600 file made exclusively, then renamed into the private directory.
        let token_file = socket_dir
            .as_ref()
            .map(|dir| dir.join("token"))
            .filter(|f| maxent_core::sac::checkpoint::write_atomic(f, token.as_bytes()).is_ok());
        match &token_file {
            Some(f) => {
                cmd.arg("--auth-token-file").arg(f);
            }
            None => {
                cmd.env(crate::serving::TOKEN_ENV, &token);
            }
        }
        if let Some(dir) = &socket_dir {
            cmd.arg("--step-socket").arg(dir.join("step.sock"));
            cmd.arg("--spin-us")
                .arg(crate::env_client::spin_us().to_string());
        }
        cmd.stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        // From a checkout, the package is importable without installing it.
        if let Some(pkg) = find_up(Path::new("clients/python/maxent_client/env_host.py")) {
            let dir = pkg.parent().and_then(Path::parent).expect("two levels up");
            let mut paths = vec![dir.to_path_buf()];
            if let Some(old) = std::env::var_os("PYTHONPATH") {
                paths.extend(std::env::split_paths(&old));
            }
            if let Ok(joined) = std::env::join_paths(paths) {
                cmd.env("PYTHONPATH", joined);
            }
        }
        #[cfg(target_os = "linux")]
        {
            use std::os::unix::process::CommandExt;
            // SAFETY: prctl is async-signal-safe and touches only this child's own settings.
            unsafe {
                cmd.pre_exec(|| {
                    libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                    Ok(())
                });
            }
        }
        let what = format!("{} -m maxent_client.env_host", python.display());
        let mut child = cmd
            .spawn()
            .map_err(|e| fail(format!("cannot start the env host ({what}): {e}{}", hint())))?;
        let tail = Arc::new(Mutex::new(VecDeque::new()));
        let stderr = child.stderr.take().expect("piped");
        let t = Arc::clone(&tail);
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                tracing::debug!(target: "env_host", "{line}");
                let mut t = t.lock().unwrap_or_else(|p| p.into_inner());
                if t.len() == STDERR_LINES {
                    t.pop_front();
                }
                t.push_back(line);
            }
        });
        let stdout = child.stdout.take().expect("piped");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut line = String::new();
            let r = BufReader::new(stdout).read_line(&mut line).map(|_| line);
            let _ = tx.send(r);
        });
        let mut host = Self {
            child,
            addr: String::new(),
            step_socket: None,
            socket_dir,
            token,
            stderr_tail: tail,
        };
        let line = match rx.recv_timeout(HOST_START_TIMEOUT) {
            Ok(Ok(l)) if !l.trim().is_empty() => l,
            Ok(_) | Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                // Give the stderr reader a moment to take the last lines.
                let _ = host.child.wait();
                std::thread::sleep(Duration::from_millis(100));
                return Err(fail(format!(
                    "the env host ({what}) exited before it served: {}{}",
                    host.last_words(),
                    hint()
                )));
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                return Err(fail(format!(
                    "the env host ({what}) did not start serving within {} s: {}",
                    HOST_START_TIMEOUT.as_secs(),
                    host.last_words()
                )));
            }
        };
        host.addr = ready_addr(&line).ok_or_else(|| {
            fail(format!(
                "the env host ({what}) printed {:?}, not its ready line",
                line.trim()
            ))
        })?;
        host.step_socket = ready_field(&line, "step_socket").map(PathBuf::from);
        tracing::info!(addr = %host.addr, pid = host.child.id(), step_socket = ?host.step_socket, "env host serving");
        Ok(host)
    }

    /// The process id of the host.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// How it ended, if it did.
    fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    fn last_words(&self) -> String {
        let t = self.stderr_tail.lock().unwrap_or_else(|p| p.into_inner());
        if t.is_empty() {
            "(nothing on stderr)".into()
        } else {
            t.iter().cloned().collect::<Vec<_>>().join("\n  ")
        }
    }
}

fn hint() -> &'static str {
    "\n  gym: environments need a Python with maxent_client and gymnasium: run \
     clients/python/setup-venv.sh (or pip install './clients/python[mujoco]') and name that \
     interpreter with --python or MAXENT_PYTHON"
}

/// A fresh directory only this user can enter, for a host's step socket; `None` (no socket,
/// steps over gRPC) if it cannot be made or its path is too long for a socket address.
fn private_dir() -> Option<PathBuf> {
    use std::os::unix::fs::DirBuilderExt;
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("maxent-env-{}-{n}", std::process::id()));
    // sun_path holds 108 bytes; leave room for "/step.sock".
    if dir.as_os_str().len() > 90 {
        return None;
    }
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::DirBuilder::new().mode(0o700).create(&dir).ok()?;
    Some(dir)
}

/// HOST:PORT from the host's ready line, `{"listening": "HOST:PORT", "pid": N}`.
fn ready_addr(line: &str) -> Option<String> {
    ready_field(line, "listening")
}

/// A string field of the host's ready line (one JSON object of string and number fields).
fn ready_field(line: &str, key: &str) -> Option<String> {
    // A tiny parse of a fixed shape: the value of "key", a string without escapes.
    let rest = line.split_once(&format!("\"{key}\""))?.1;
    let rest = rest
        .trim_start()
        .strip_prefix(':')?
        .trim_start()
        .strip_prefix('"')?;
    let addr = rest.split_once('"')?.0;
    (!addr.is_empty()).then(|| addr.to_string())
}

impl Drop for GymHost {
    fn drop(&mut self) {
        self.stop();
        if let Some(dir) = &self.socket_dir {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

impl GymHost {
    fn stop(&mut self) {
        if self.exited().is_some() {
            return;
        }
        // SIGTERM first: the host closes its sessions; SIGKILL if it lingers.
        // SAFETY: signalling our own child by its pid.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
        }
        for _ in 0..50 {
            if self.exited().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_into_built_in_gym_and_url() {
        assert_eq!(
            EnvName::parse("Pendulum-v1").unwrap(),
            EnvName::BuiltIn("Pendulum-v1".into())
        );
        assert_eq!(
            EnvName::parse("gym:my_pkg.envs:Robot-v0").unwrap(),
            EnvName::Gym("my_pkg.envs:Robot-v0".into())
        );
        let u = EnvName::parse("grpc://10.0.0.2:7000/HalfCheetah-v5").unwrap();
        assert_eq!(u.env_id(), "HalfCheetah-v5");
        assert_eq!(env_id("gym:Hopper-v5"), "Hopper-v5");
        assert_eq!(env_id("CartPole-v1"), "CartPole-v1");
        assert!(EnvName::parse("gym:").is_err());
        let e = EnvName::parse("grpc://nohost/Id").unwrap_err();
        assert!(e.to_string().contains("grpc://HOST:PORT/ENV_ID"), "{e}");
    }

    #[test]
    fn the_ready_line_gives_the_address() {
        assert_eq!(
            ready_addr("{\"listening\": \"127.0.0.1:4321\", \"pid\": 9}\n").as_deref(),
            Some("127.0.0.1:4321")
        );
        assert_eq!(ready_addr("Traceback (most recent call last):"), None);
        let line = "{\"listening\": \"127.0.0.1:4321\", \"pid\": 9, \"step_socket\": \"/tmp/d/step.sock\"}";
        assert_eq!(
            ready_field(line, "step_socket").as_deref(),
            Some("/tmp/d/step.sock")
        );
        assert_eq!(
            ready_field(line, "listening").as_deref(),
            Some("127.0.0.1:4321")
        );
        assert_eq!(ready_field("{\"listening\": \"h:1\"}", "step_socket"), None);
    }

    #[test]
    fn a_missing_interpreter_is_a_clear_error() {
        let e = GymHost::start(Path::new("/nonexistent/python3"), "Pendulum-v1")
            .err()
            .unwrap();
        let m = e.to_string();
        assert!(m.contains("cannot start the env host"), "{m}");
        assert!(m.contains("MAXENT_PYTHON"), "{m}");
        // An interpreter without the package: the host's own words come back.
        if Path::new("/bin/sh").exists() {
            let e = GymHost::start(Path::new("/bin/false"), "Pendulum-v1")
                .err()
                .unwrap();
            assert!(e.to_string().contains("exited before it served"), "{e}");
        }
    }

    /// A host gets a fresh token of its own in a 0600 file, never the user's
    /// MAXENT_AUTH_TOKEN, and may import the env id's module alone.
    #[test]
    fn a_started_host_gets_its_own_token_and_only_its_module() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("maxent-fakehost-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (args, env) = (dir.join("args"), dir.join("env"));
        // A stand-in interpreter: records its arguments, environment and token file, then
        // prints the ready line and waits to be killed.
        let fake = dir.join("python");
        std::fs::write(
            &fake,
            format!(
                "#!/bin/sh\nfor a in \"$@\"; do echo \"$a\"; done > {a}\nenv > {e}\n\
                 prev=; for a in \"$@\"; do [ \"$prev\" = --auth-token-file ] && \
                 {{ cat \"$a\"; echo; stat -c %a \"$a\"; }} > {a}.token; prev=$a; done\n\
                 echo '{{\"listening\": \"127.0.0.1:9\", \"pid\": 1}}'\nsleep 30\n",
                a = args.display(),
                e = env.display()
            ),
        )
        .unwrap();
        std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o700)).unwrap();
        std::env::set_var(crate::serving::TOKEN_ENV, "the-users-own-token");
        let host = GymHost::start(&fake, "my_pkg.envs:Thing-v0").unwrap();
        std::env::remove_var(crate::serving::TOKEN_ENV);
        let argv: Vec<String> = std::fs::read_to_string(&args)
            .unwrap()
            .lines()
            .map(String::from)
            .collect();
        let after = |flag: &str| {
            argv.iter()
                .position(|a| a == flag)
                .map(|i| argv[i + 1].clone())
        };
        assert_eq!(
            after("--allow-module").as_deref(),
            Some("my_pkg.envs"),
            "{argv:?}"
        );
        assert_eq!(argv.iter().filter(|a| *a == "--allow-module").count(), 1);
        assert!(after("--auth-token-file").is_some(), "{argv:?}");
        let token_file = std::fs::read_to_string(args.with_extension("token")).unwrap();
        let mut lines = token_file.lines();
        assert_eq!(lines.next(), Some(host.token.as_str()));
        assert_eq!(lines.next(), Some("600"), "the token file's mode");
        assert_eq!(host.token.len(), 64);
        let environ = std::fs::read_to_string(&env).unwrap();
        assert!(!environ.contains("the-users-own-token"), "{environ}");
        let other = GymHost::start(&fake, "Pendulum-v1").unwrap();
        assert_ne!(other.token, host.token);
        let argv = std::fs::read_to_string(&args).unwrap();
        assert!(!argv.contains("--allow-module"), "{argv}");
        drop((host, other));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
