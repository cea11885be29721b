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
    /// tests/data/compose-replay-tmpfs.yml (replay's volume a 160 MiB tmpfs) and a 32 MiB
    /// free-space reserve.
    small_replay_disk: bool,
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
            small_replay_disk: false,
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
        if self.small_replay_disk {
            c.args(["-f", "tests/data/compose-replay-tmpfs.yml"])
                .env("MAXENT_MIN_FREE_MB", "32");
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
    std::fs::write(
        &token,
        format!("compose-token-{id}-0123456789abcdef0123456789\n"),
    )
    .unwrap();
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

/// Replay's `inserted` counter, read from the host.
fn replay_inserted(rc: &mut ReplayClient) -> Option<u64> {
    rc.info(Duration::from_secs(2))
        .ok()
        .map(|i| i.tables[0].inserted)
}

/// Seconds until replay's `inserted` passes `from` (the fault's recovery time).
fn recovery_s(rc: &mut ReplayClient, from: u64, what: &str) -> f64 {
    let t0 = Instant::now();
    wait_for(what, Duration::from_secs(120), || {
        replay_inserted(rc).filter(|&n| n > from)
    });
    t0.elapsed().as_secs_f64()
}

fn restart_count(container: &str) -> u64 {
    docker(&["inspect", "-f", "{{.RestartCount}}", container])
        .parse()
        .unwrap()
}

/// Container faults, one actor, each for 20 s: the actor's container cut off the network
/// (`docker network disconnect`), the replay container frozen (`docker pause`), replay's data
/// volume filled (a tmpfs, filled from the host). After each the cluster goes on by itself —
/// no container restarts — and at the end, the actor stopped, everything it stepped is in
/// replay exactly once: its summary's env steps = its acknowledged transitions = replay's
/// inserted count. Recovery times are printed (`--nocapture`).
#[test]
fn compose_container_faults_lose_nothing() {
    if !docker_ready() {
        return;
    }
    let mut compose = Compose::new("faults");
    compose.small_replay_disk = true;
    build_image(&compose.image);
    compose.run(&["up", "-d", "--scale", "actor=1"]);
    let limit = Duration::from_secs(180);
    let learner = format!("http://127.0.0.1:{}", compose.policy_port);
    let mut rc =
        ReplayClient::connect(&format!("http://127.0.0.1:{}", compose.replay_port)).unwrap();
    wait_for("learner updates", limit, || learner_version(&learner));
    wait_for("500 transitions", limit, || {
        replay_inserted(&mut rc).filter(|&n| n >= 500)
    });
    let actor = compose.containers("actor").remove(0);
    let replay = compose.containers("replay").remove(0);
    let learner_c = compose.containers("learner").remove(0);
    let restarts_before: Vec<u64> = [&actor, &replay, &learner_c]
        .iter()
        .map(|c| restart_count(c))
        .collect();
    let hold = Duration::from_secs(20);

    // 1. The actor cut off the network: nothing of it arrives; reconnected, it delivers.
    let net = format!("{}_default", compose.project);
    docker(&["network", "disconnect", &net, &actor]);
    // What was in flight as the link went lands within a second.
    std::thread::sleep(Duration::from_secs(1));
    let at_cut = replay_inserted(&mut rc).unwrap();
    std::thread::sleep(hold - Duration::from_secs(1));
    let during = replay_inserted(&mut rc).unwrap();
    assert!(
        during == at_cut,
        "the partitioned actor still inserted: {at_cut} -> {during}"
    );
    docker(&["network", "connect", &net, &actor]);
    let partition_s = recovery_s(&mut rc, during, "the actor delivering after the partition");

    // 2. Replay frozen: actor and learner wait it out, no restart.
    let updates = |u: &str| {
        maxent_proto::weights_grpc::LearnerClient::connect(u)
            .ok()?
            .info(Duration::from_secs(2))
            .ok()
            .map(|i| i.updates)
    };
    let at_pause = replay_inserted(&mut rc).unwrap();
    docker(&["pause", &replay]);
    std::thread::sleep(hold);
    let learner_at_unpause = updates(&learner).unwrap();
    docker(&["unpause", &replay]);
    let unpaused = Instant::now();
    let from = at_pause.max(replay_inserted(&mut rc).unwrap_or(0));
    let pause_s = recovery_s(&mut rc, from, "inserts after the pause");
    wait_for("learner updates after the pause", limit, || {
        updates(&learner).filter(|&u| u > learner_at_unpause + 10)
    });
    // From the unpause to 10 more updates.
    let pause_learner_s = unpaused.elapsed().as_secs_f64();

    // 3. Replay's volume full: inserts refused (RESOURCE_EXHAUSTED) while replay serves
    // samples; space back, inserts resume.
    let volume = format!("{}_replay-data", compose.project);
    let mount = docker(&["volume", "inspect", "-f", "{{.Mountpoint}}", &volume]);
    let avail = |p: &str| -> u64 {
        let o = Command::new("df")
            .args(["-B1", "--output=avail,size", p])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&o.stdout).into_owned();
        let nums: Vec<u64> = text
            .split_whitespace()
            .filter_map(|w| w.parse().ok())
            .collect();
        assert!(
            nums.len() == 2 && nums[1] <= 200 << 20,
            "{p} is not the 160 MiB tmpfs of replay's volume as seen from here: {text}"
        );
        nums[0]
    };
    let fill = std::path::Path::new(&mount).join("fill");
    {
        use std::io::Write;
        let mut f = std::fs::File::create(&fill).unwrap();
        let chunk = vec![0u8; 1 << 20];
        while avail(&mount) > 16 << 20 {
            f.write_all(&chunk).unwrap();
        }
        f.sync_all().unwrap();
    }
    // The reserve is looked up every 100 ms; inserts in flight may finish.
    std::thread::sleep(Duration::from_millis(500));
    let at_full = replay_inserted(&mut rc).unwrap();
    let spec = maxent_core::batch::BatchSpec {
        obs_dim: 3,
        act_dim: 1,
    };
    let mut b = maxent_core::batch::Batch::with_capacity(spec, 1);
    b.push(&maxent_core::batch::Transition {
        obs: vec![0.0; 3],
        action: vec![0.0],
        reward: 0.0,
        next_obs: vec![0.0; 3],
        terminated: false,
        truncated: false,
        actor_id: 999_999,
        episode_id: 0,
        policy_version: 0,
    });
    let e = rc
        .insert("replay", &b, Duration::from_secs(2))
        .expect_err("an insert onto a full disk was accepted");
    assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e}");
    // Replay still serves: Info answers, and a sample is answered as its rate limiter says —
    // a batch, or (once the learner has used the samples-per-insert slack the stalled inserts
    // left) the limiter's wait for inserts, not an error of the disk.
    match rc.sample("replay", 64, Duration::from_secs(2)) {
        Ok(s) => assert_eq!(s.batch.len(), 64),
        Err(e) => assert!(
            e.code() == tonic::Code::DeadlineExceeded
                && e.to_string().contains("waiting for inserts"),
            "sampling on a full disk: {e}"
        ),
    }
    let health = common::maxent()
        .args(["health", "--addr"])
        .arg(format!("http://127.0.0.1:{}", compose.replay_port))
        .output()
        .unwrap();
    assert!(health.status.success(), "replay not SERVING on a full disk");
    std::thread::sleep(hold);
    let still = replay_inserted(&mut rc).unwrap();
    assert!(
        still <= at_full + 2,
        "inserts went on on a full disk: {at_full} -> {still}"
    );
    std::fs::remove_file(&fill).unwrap();
    let disk_s = recovery_s(&mut rc, still, "inserts after space returned");

    // No container was restarted by any of it.
    let restarts_after: Vec<u64> = [&actor, &replay, &learner_c]
        .iter()
        .map(|c| restart_count(c))
        .collect();
    assert_eq!(
        restarts_before, restarts_after,
        "actor, replay, learner restart counts"
    );

    // Stop the actor: it ships what it holds and reports. Exactly once, nothing lost.
    compose.run(&["stop", "-t", "20", "actor"]);
    let logs = Command::new("docker")
        .args(["logs", &actor])
        .output()
        .unwrap();
    let summary: serde_json::Value = String::from_utf8_lossy(&logs.stdout)
        .lines()
        .rev()
        .find_map(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .filter(|v| v.get("env_steps").is_some())
        })
        .expect("the actor's summary line");
    let inserted = replay_inserted(&mut rc).unwrap();
    assert_eq!(summary["acked"], summary["env_steps"], "{summary}");
    assert_eq!(
        summary["acked"].as_u64().unwrap(),
        inserted,
        "replay holds {inserted} transitions for the actor's {summary}"
    );
    eprintln!(
        "container faults: recovery after a 20 s partition {partition_s:.1} s, after a 20 s pause \
         {pause_s:.1} s (learner {pause_learner_s:.1} s), after a full disk {disk_s:.1} s; \
         actor stepped {} and replay holds {inserted} (duplicates recognised: {}, insert failures: {})",
        summary["env_steps"], summary["duplicates"], summary["insert_failures"]
    );
    assert_torn_down(compose);
}
