//! The docker-compose deployment with real containers: build the image (the registry-free
//! path, `deploy/build-image.sh`, from this build's binary), bring the cluster up with two
//! actors, wait until the learner trains and both actors' transitions are in replay, call `Act`
//! from the host through the published port, crash an actor container (its process SIGKILLed:
//! the restart policy brings it back) and see it contribute again, restart the replay container
//! and find its data, and tear everything down, leaving no container, volume or image.
//!
//! Needs Docker and docker-compose. Without them the test says so and passes, unless
//! MAXENT_REQUIRE_DOCKER=1 (as CI sets), where it fails.

mod common;

use maxent_proto::client::ReplayClient;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn repo() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn have(cmd: &str, arg: &str) -> bool {
    Command::new(cmd)
        .arg(arg)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// `docker-compose -p PROJECT -f deploy/docker-compose.yml ARGS`, with the test's settings.
struct Compose {
    project: String,
    image: String,
    policy_port: u16,
    replay_port: u16,
    /// The `irl` profile with deploy/irl.env and the test's demos.
    irl: bool,
    /// deploy/docker-compose.secure.yml with this token file as the Docker secret.
    token_file: Option<std::path::PathBuf>,
    /// deploy/docker-compose.tls.yml with cert.pem and key.pem in this directory (the
    /// certificate its own CA), and https:// everywhere.
    tls_dir: Option<std::path::PathBuf>,
}

impl Compose {
    /// Project `maxent{tag}{pid}`, image `maxent:{tag}-{pid}`, free host ports, the plain
    /// deployment (no profile, no overrides).
    fn new(tag: &str) -> Self {
        let id = std::process::id();
        Self {
            project: format!("maxent{tag}{id}"),
            image: format!("maxent:{tag}-{id}"),
            policy_port: common::free_port(),
            replay_port: common::free_port(),
            irl: false,
            token_file: None,
            tls_dir: None,
        }
    }

    fn cmd(&self, args: &[&str]) -> Command {
        let mut c = Command::new("docker-compose");
        c.current_dir(repo())
            .args(["-p", &self.project, "-f", "deploy/docker-compose.yml"]);
        if let Some(t) = &self.token_file {
            c.args(["-f", "deploy/docker-compose.secure.yml"])
                .env("MAXENT_TOKEN_FILE", t);
        }
        if let Some(d) = &self.tls_dir {
            c.args(["-f", "deploy/docker-compose.tls.yml"])
                .env("MAXENT_TLS_CERT_FILE", d.join("cert.pem"))
                .env("MAXENT_TLS_KEY_FILE", d.join("key.pem"))
                .env("MAXENT_TLS_CA_FILE", d.join("cert.pem"))
                .env("MAXENT_SCHEME", "https");
        }
        if self.irl {
            c.args(["--env-file", "deploy/irl.env", "--profile", "irl"])
                .env("MAXENT_DEMOS_DIR", repo().join("tests/data"))
                .env("MAXENT_DEMOS_FILE", "pendulum-expert-demos.safetensors");
        }
        c.args(args)
            .env("MAXENT_IMAGE", &self.image)
            .env("MAXENT_POLICY_PORT", self.policy_port.to_string())
            .env("MAXENT_REPLAY_PORT", self.replay_port.to_string())
            .env("MAXENT_UPDATES", "1000000");
        c
    }

    fn run(&self, args: &[&str]) -> String {
        let o = self.cmd(args).output().unwrap();
        assert!(
            o.status.success(),
            "docker-compose {args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8_lossy(&o.stdout).into_owned()
    }

    fn containers(&self, service: &str) -> Vec<String> {
        self.run(&["ps", "-q", service])
            .lines()
            .map(|l| l.trim().to_string())
            .filter(|l| !l.is_empty())
            .collect()
    }
}

impl Drop for Compose {
    fn drop(&mut self) {
        let _ = self
            .cmd(&["down", "-v", "--remove-orphans", "-t", "5"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
        let _ = Command::new("docker")
            .args(["rmi", "-f", &self.image])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
    }
}

fn docker(args: &[&str]) -> String {
    let o = Command::new("docker").args(args).output().unwrap();
    assert!(
        o.status.success(),
        "docker {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).trim().to_string()
}

/// The actor id `--actor-id auto` derives from a host name (FNV-1a mod 10^6), for a container
/// whose host name is its short id.
fn auto_id(container: &str) -> u32 {
    let host = &container[..12];
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in host.bytes() {
        h = (h ^ b as u64).wrapping_mul(0x100_0000_01b3);
    }
    (h % 1_000_000) as u32
}

fn wait_for<T>(what: &str, limit: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let t0 = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(
            t0.elapsed() < limit,
            "timed out after {limit:?} waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// The newest policy version in a large sample of each given actor's transitions.
fn newest_by_actor(c: &mut ReplayClient, ids: &[u32]) -> Option<Vec<u64>> {
    let s = c.sample("replay", 4096, Duration::from_secs(2)).ok()?;
    let v: Vec<Option<u64>> = ids
        .iter()
        .map(|&id| {
            (0..s.batch.len())
                .filter(|&k| s.batch.actor_id[k] == id)
                .map(|k| s.batch.policy_version[k])
                .max()
        })
        .collect();
    v.into_iter().collect()
}

/// Docker and docker-compose are usable; else the test is skipped (a failure when
/// MAXENT_REQUIRE_DOCKER=1).
fn docker_ready() -> bool {
    if have("docker", "version") && have("docker-compose", "version") {
        return true;
    }
    assert!(
        std::env::var("MAXENT_REQUIRE_DOCKER").as_deref() != Ok("1"),
        "MAXENT_REQUIRE_DOCKER=1 but docker or docker-compose is not usable here"
    );
    eprintln!("skipped: docker and docker-compose are needed for the compose test");
    false
}

/// Builds the image the registry-free way from this build's binary.
fn build_image(image: &str) {
    let o = Command::new("bash")
        .arg(repo().join("deploy/build-image.sh"))
        .arg(image)
        .env("MAXENT", env!("CARGO_BIN_EXE_maxent"))
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "build-image.sh: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Nothing of the project is left: containers, volumes, the image.
fn assert_torn_down(compose: Compose) {
    let project = compose.project.clone();
    let image = compose.image.clone();
    drop(compose);
    let left = docker(&[
        "ps",
        "-aq",
        "--filter",
        &format!("label=com.docker.compose.project={project}"),
    ]);
    assert!(left.is_empty(), "containers left: {left}");
    let vols = docker(&["volume", "ls", "-q", "--filter", &format!("name={project}")]);
    assert!(vols.is_empty(), "volumes left: {vols}");
    let imgs = docker(&["images", "-q", &image]);
    assert!(imgs.is_empty(), "image left: {imgs}");
}

fn learner_version(url: &str) -> Option<u64> {
    let mut c = maxent_proto::weights_grpc::LearnerClient::connect(url).ok()?;
    let i = c.info(Duration::from_secs(2)).ok()?;
    (i.updates > 0).then_some(i.policy_version)
}

#[test]
fn compose_cluster_trains_serves_and_recovers() {
    if !docker_ready() {
        return;
    }
    let t_all = Instant::now();
    let compose = Compose::new("test");
    build_image(&compose.image);
    compose.run(&["up", "-d", "--scale", "actor=2"]);
    let limit = Duration::from_secs(180);
    let learner = format!("http://127.0.0.1:{}", compose.policy_port);
    let replay = format!("http://127.0.0.1:{}", compose.replay_port);

    // The learner trains, and both actors' transitions are in replay.
    wait_for("learner updates", limit, || learner_version(&learner));
    let actors = compose.containers("actor");
    assert_eq!(actors.len(), 2, "{actors:?}");
    let ids: Vec<u32> = actors.iter().map(|c| auto_id(c)).collect();
    let mut rc = ReplayClient::connect(&replay).unwrap();
    wait_for("transitions from both actors", limit, || {
        newest_by_actor(&mut rc, &ids)
    });

    // Act from the host through the published port.
    let o = common::run(
        &[
            "act",
            "--addr",
            &learner,
            "--obs",
            "1.0,0.0,0.0",
            "--deterministic",
            "--json",
        ],
        "",
    );
    assert!(o.status.success(), "act: {}", common::stderr(&o));
    let act = common::stdout_lines(&o).pop().unwrap();
    let a = act["actions"].as_array().unwrap();
    assert_eq!(a.len(), 1, "{act}");
    let x = a[0][0].as_f64().unwrap();
    assert!(x.is_finite() && x.abs() <= 2.0, "{act}");

    // An actor crashes (SIGKILL to its container's processes); the restart policy brings it
    // back and it contributes again: transitions acted with a policy newer than any before.
    let victim = &actors[0];
    let restarts = |c: &str| -> u64 {
        docker(&["inspect", "-f", "{{.RestartCount}}", c])
            .parse()
            .unwrap()
    };
    let before = restarts(victim);
    let pid = docker(&["inspect", "-f", "{{.State.Pid}}", victim]);
    let killed = Command::new("kill").args(["-KILL", &pid]).status().unwrap();
    assert!(killed.success());
    let v_kill = learner_version(&learner).unwrap();
    wait_for("the actor container restarted", limit, || {
        (restarts(victim) > before
            && docker(&["inspect", "-f", "{{.State.Status}}", victim]) == "running")
            .then_some(())
    });
    wait_for("the restarted actor contributing", limit, || {
        newest_by_actor(&mut rc, &ids[..1]).filter(|v| v[0] > v_kill)
    });

    // Replay restarts and has its data.
    let held = rc.info(Duration::from_secs(2)).unwrap().tables[0].size;
    compose.run(&["restart", "-t", "20", "replay"]);
    let after = wait_for("replay back", limit, || {
        rc.info(Duration::from_secs(2))
            .ok()
            .map(|i| i.tables[0].size)
    });
    assert!(
        after >= held,
        "replay held {held} before its restart, {after} after"
    );

    // Tear down: nothing of the project is left.
    assert_torn_down(compose);
    assert!(
        t_all.elapsed() < Duration::from_secs(420),
        "took {:?}",
        t_all.elapsed()
    );
}

/// The `irl` profile: a reward learner container trains on the demos (mounted from the host)
/// against the agents' transitions and streams its reward network over gRPC; the learner
/// trains on it (it cannot update before the first version arrives); actors insert reward 0;
/// the policy answers from the host. Then everything is torn down.
#[test]
fn compose_irl_profile_trains_on_the_learned_reward() {
    if !docker_ready() {
        return;
    }
    let t_all = Instant::now();
    let mut compose = Compose::new("irl");
    compose.irl = true;
    build_image(&compose.image);
    compose.run(&["up", "-d", "--scale", "actor=1"]);
    let limit = Duration::from_secs(180);
    let learner = format!("http://127.0.0.1:{}", compose.policy_port);
    let replay = format!("http://127.0.0.1:{}", compose.replay_port);
    assert_eq!(compose.containers("reward").len(), 1);
    // The learner updates only with a reward network from the reward container.
    wait_for("learner updates on the learned reward", limit, || {
        learner_version(&learner)
    });
    // The reward container's discriminator steps, and the learner took its networks.
    wait_for("reward learner progress", limit, || {
        compose
            .run(&["logs", "--no-color", "reward"])
            .contains("reward version=")
            .then_some(())
    });
    let learner_log = compose.run(&["logs", "--no-color", "learner"]);
    assert!(
        learner_log.contains("first reward network: version"),
        "{learner_log}"
    );
    // Replay holds only hidden rewards.
    let mut rc = ReplayClient::connect(&replay).unwrap();
    let s = wait_for("a sample from replay", limit, || {
        rc.sample("replay", 1024, Duration::from_secs(2)).ok()
    });
    assert!(
        s.batch.reward.iter().all(|&r| r == 0.0),
        "replay holds env rewards in IRL mode"
    );
    // The learner's policy answers from the host.
    let o = common::run(
        &["act", "--addr", &learner, "--obs", "1.0,0.0,0.0", "--json"],
        "",
    );
    assert!(o.status.success(), "act: {}", common::stderr(&o));
    assert_torn_down(compose);
    assert!(
        t_all.elapsed() < Duration::from_secs(300),
        "took {:?}",
        t_all.elapsed()
    );
}

/// deploy/docker-compose.secure.yml: the token reaches every container as a Docker secret file.
/// The cluster trains (actors' inserts, the learner's samples and its weight stream all carry
/// it), while calls from the host without it are refused with UNAUTHENTICATED by the learner
/// and by replay, and `act` with the token file is answered.
#[test]
fn compose_secure_override_requires_the_token() {
    if !docker_ready() {
        return;
    }
    let id = std::process::id();
    let dir = common::TempDir::new("compose-token");
    let token = dir.path().join("token");
    std::fs::write(&token, format!("compose-token-{id}\n")).unwrap();
    // Containers run as uid 10001 and read the bind-mounted secret.
    std::fs::set_permissions(&token, std::os::unix::fs::PermissionsExt::from_mode(0o644)).unwrap();
    let mut compose = Compose::new("sec");
    compose.token_file = Some(token.clone());
    build_image(&compose.image);
    compose.run(&["up", "-d", "--scale", "actor=1"]);
    let limit = Duration::from_secs(180);
    let learner = format!("http://127.0.0.1:{}", compose.policy_port);
    let replay = format!("http://127.0.0.1:{}", compose.replay_port);
    // Info is open: the learner's updates show that actors inserted and it sampled, with
    // the token.
    wait_for("learner updates behind the token", limit, || {
        learner_version(&learner)
    });
    let act = |with_token: bool| {
        let mut c = common::maxent();
        c.args(["act", "--addr", &learner, "--obs", "1.0,0.0,0.0", "--json"])
            .env_remove("MAXENT_AUTH_TOKEN");
        if with_token {
            c.env("MAXENT_AUTH_TOKEN_FILE", &token);
        } else {
            c.env_remove("MAXENT_AUTH_TOKEN_FILE");
        }
        c.output().unwrap()
    };
    let o = act(false);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("Unauthenticated"),
        "act without the token: {err}"
    );
    let o = act(true);
    assert!(
        o.status.success(),
        "act with the token: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let mut rc = ReplayClient::connect(&replay).unwrap();
    let e = rc
        .sample("replay", 16, Duration::from_secs(2))
        .expect_err("replay sampled without the token");
    assert!(e.to_string().contains("missing bearer token"), "{e}");
    assert_torn_down(compose);
}

/// deploy/docker-compose.tls.yml: every container serves and calls over TLS with the
/// certificate and CA from Docker secrets (health checks included, or the cluster would not
/// come up healthy). The cluster trains; from the host, `act` over https:// trusting the CA is
/// answered, while plain http:// to the same port and https:// without the CA are not.
#[test]
fn compose_tls_override_serves_tls_between_containers() {
    if !docker_ready() {
        return;
    }
    let dir = common::TempDir::new("compose-tls");
    let names = ["replay", "learner", "reward", "localhost", "127.0.0.1"];
    let ck =
        rcgen::generate_simple_self_signed(names.iter().map(|n| n.to_string()).collect::<Vec<_>>())
            .expect("self-signed certificate");
    let (cert, key) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    std::fs::write(&cert, ck.cert.pem()).unwrap();
    std::fs::write(&key, ck.signing_key.serialize_pem()).unwrap();
    for f in [&cert, &key] {
        // Read by the containers' uid 10001 through the bind-mounted secret.
        std::fs::set_permissions(f, std::os::unix::fs::PermissionsExt::from_mode(0o644)).unwrap();
    }
    let mut compose = Compose::new("tls");
    compose.tls_dir = Some(dir.path().to_path_buf());
    build_image(&compose.image);
    compose.run(&["up", "-d", "--scale", "actor=1"]);
    let port = compose.policy_port;
    let act = |scheme: &str, ca: bool| {
        let mut c = common::maxent();
        c.args(["act", "--addr", &format!("{scheme}://127.0.0.1:{port}")])
            .args(["--obs", "1.0,0.0,0.0", "--timeout-ms", "3000"]);
        if ca {
            c.env("MAXENT_TLS_CA", &cert);
        } else {
            c.env_remove("MAXENT_TLS_CA");
        }
        c.output().unwrap()
    };
    // An answer needs a policy: the actor inserted into replay and the learner sampled and
    // published, all over TLS.
    wait_for(
        "Act over https:// from a trained policy",
        Duration::from_secs(180),
        || act("https", true).status.success().then_some(()),
    );
    assert!(
        !act("http", true).status.success(),
        "plain http reached the TLS port"
    );
    assert!(
        !act("https", false).status.success(),
        "https without the CA was trusted"
    );
    let replay_health = common::maxent()
        .args(["health", "--addr"])
        .arg(format!("https://127.0.0.1:{}", compose.replay_port))
        .env("MAXENT_TLS_CA", &cert)
        .output()
        .unwrap();
    assert!(replay_health.status.success(), "replay over https");
    assert_torn_down(compose);
}
