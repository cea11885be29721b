//! `maxent serve`: a trained policy alone behind `PolicyService` (batched `Act`, `GetSpec`,
//! `StreamWeights`) and `LearnerService.Info` (state "serving"), from a checkpoint written by
//! `maxent train` or `maxent learner`. And `maxent act`: one `Act` call, printed.

use anyhow::{bail, Context, Result};
use candle_core::Device;
use maxent_core::sac::{checkpoint, Sac};
use maxent_core::space::Space;
use maxent_learner::inference::InferenceConfig;
use maxent_learner::run_dir;
use maxent_learner::server::{LearnerHandle, LearnerServer, SecurityFlags, ServerOptions};
use maxent_proto::weights_grpc::{policy_spec, PolicyClient};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The `Info` state of a server that serves a fixed policy.

#[derive(clap::Args, Debug)]
pub struct ServeArgs {
    /// A run directory (its checkpoint.safetensors) or a checkpoint file.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Address to serve on.
    #[arg(long, default_value = "127.0.0.1:7072")]
    pub listen: SocketAddr,
    /// Serve on this Unix domain socket too, beside --listen (clients on this host connect to
    /// `unix:PATH`, skipping loopback TCP's kernel work). Plaintext, guarded by the file's
    /// permissions (owner and group); the token, if any, is still required. A stale socket
    /// file is replaced, and the file is removed at exit.
    #[arg(long)]
    pub uds: Option<PathBuf>,
    /// Environment id for the spec, when the checkpoint's metadata has none (or to override it).
    #[arg(long)]
    pub env: Option<String>,
    /// Rows one forward pass takes at most (concurrent Act calls are batched up to this).
    #[arg(long, default_value_t = InferenceConfig::default().max_batch)]
    pub max_batch: usize,
    /// Longest the oldest Act call waits for others to join its batch, in microseconds.
    #[arg(long, default_value_t = InferenceConfig::default().max_wait.as_micros() as u64)]
    pub max_wait_us: u64,
    /// Most observation rows one Act call may carry.
    #[arg(long, default_value_t = InferenceConfig::default().max_request_rows)]
    pub max_request_rows: usize,
    /// Seed of the RNG stochastic actions are drawn from.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Threads handling gRPC calls (the forward passes run on one more thread of their own).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// TLS, and the bearer token that GetSpec, StreamWeights and Act must carry (Info,
    /// health and reflection stay open).
    #[command(flatten)]
    pub security: SecurityFlags,
}

/// The checkpoint file `path` names: the file itself, or `checkpoint.safetensors` in a
/// directory — a `train` run's, or in `learner/` of an `up` run's directory, which holds one
/// run directory per process.
pub fn checkpoint_file(path: &Path) -> PathBuf {
    if !path.is_dir() {
        return path.to_path_buf();
    }
    let own = path.join(run_dir::CHECKPOINT);
    let learner = path.join("learner").join(run_dir::CHECKPOINT);
    if !own.exists() && learner.exists() {
        learner
    } else {
        own
    }
}

/// A policy loaded from a checkpoint, with the env id its metadata names (if any).
pub struct LoadedPolicy {
    pub sac: Sac,
    pub env: Option<String>,
}

/// Loads the agent of a checkpoint (a run directory or a file).
pub fn load_policy(path: &Path) -> Result<LoadedPolicy> {
    let file = checkpoint_file(path);
    let (tensors, meta) = checkpoint::load(&file, &Device::Cpu)
        .with_context(|| format!("loading checkpoint {}", file.display()))?;
    let mut sac = Sac::from_metadata(&meta, &Device::Cpu)
        .with_context(|| format!("checkpoint {}", file.display()))?;
    sac.load_state(&tensors, &meta)
        .with_context(|| format!("checkpoint {}", file.display()))?;
    Ok(LoadedPolicy {
        sac,
        env: meta.get("env").cloned(),
    })
}

/// Starts a server at `addr` that serves `sac` as version max(updates, 1).
pub fn serve_policy(
    addr: SocketAddr,
    sac: &Sac,
    env: &str,
    opts: ServerOptions,
) -> Result<LearnerHandle> {
    // The spec's spaces: the env's own when it is a built-in one, else what the policy knows.
    let (obs_space, act_space) = match maxent_core::env::make(env) {
        Ok(e) => (e.observation_space(), e.action_space()),
        Err(_) => {
            let obs_space = Space::Box {
                low: vec![f32::NEG_INFINITY; sac.obs_dim()],
                high: vec![f32::INFINITY; sac.obs_dim()],
            };
            let act_space = match sac {
                Sac::Continuous(c) => Space::Box {
                    low: c.low.clone(),
                    high: c.high.clone(),
                },
                Sac::Discrete(d) => Space::Discrete { n: d.n_actions },
            };
            (obs_space, act_space)
        }
    };
    let spec = policy_spec(env, &obs_space, &act_space);
    let h = LearnerServer::start_with(addr, spec, opts)
        .with_context(|| format!("serving on {addr}"))?;
    let version = sac.updates().max(1);
    h.publish(version, sac.policy_bytes()?)?;
    h.update_info(|i| {
        i.env = env.to_string();
        i.updates = sac.updates();
        i.target_updates = sac.updates();
    });
    h.set_state(maxent_learner::server::state::SERVING);
    Ok(h)
}

/// The env to run a checkpoint's policy on: `--env` when given, else the one its metadata
/// names, unless running it would import a module or dial a host that only the file names
/// (`gym:module:ID`, `grpc://…`): a checkpoint is data, and data does not choose code to run
/// or hosts to reach. Those need `--env` said by the user.
pub fn env_to_run(
    flag: Option<String>,
    named: Option<String>,
    checkpoint: &Path,
) -> Result<String> {
    let e = match (flag, named) {
        (Some(e), _) => return Ok(e),
        (None, Some(e)) => e,
        (None, None) => bail!(
            "{} names no env in its metadata: pass --env ID",
            checkpoint.display()
        ),
    };
    let imports = e.strip_prefix("gym:").is_some_and(|id| id.contains(':'));
    if imports || e.starts_with("grpc://") || e.starts_with("grpcs://") {
        bail!(
            "{} names the env {e:?}, which {} only because the file says so: pass --env {e} to \
             run it",
            checkpoint.display(),
            if imports {
                "would import a Python module"
            } else {
                "would connect to a host"
            }
        );
    }
    Ok(e)
}

pub fn run(a: ServeArgs) -> Result<()> {
    let stop = maxent_proto::stop::Stop::on_signals();
    let loaded = load_policy(&a.checkpoint)?;
    let env = match (a.env, loaded.env) {
        (Some(e), _) | (None, Some(e)) => e,
        (None, None) => bail!(
            "{} names no env in its metadata: pass --env ID",
            a.checkpoint.display()
        ),
    };
    let inference = InferenceConfig {
        max_batch: a.max_batch,
        max_wait: Duration::from_micros(a.max_wait_us),
        max_request_rows: a.max_request_rows,
        seed: a.seed,
    };
    let opts = ServerOptions {
        inference,
        security: a.security.security()?,
        threads: a.threads,
        no_act: None,
        uds: a.uds.clone(),
    };
    let h = serve_policy(a.listen, &loaded.sac, &env, opts)?;
    tracing::info!(
        env,
        version = h.policy_version(),
        "serving the policy of {} at {}",
        a.checkpoint.display(),
        h.url()
    );
    // Machine-readable for scripts and tests that start us on port 0.
    println!("listening {}", h.url());
    if let Some(u) = h.uds_url() {
        println!("listening {u}");
    }
    while !stop.sleep(Duration::from_millis(50)) {}
    tracing::info!("stopping");
    h.shutdown();
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct ActArgs {
    /// Policy server URL (`maxent serve`'s or a learner's --listen), or `unix:PATH` for a
    /// server's Unix socket (--uds).
    #[arg(long, default_value = "http://127.0.0.1:7072")]
    pub addr: String,
    /// One observation, comma-separated; repeat for a batch.
    #[arg(long, required = true, allow_hyphen_values = true)]
    pub obs: Vec<String>,
    /// The policy's mode instead of a sample.
    #[arg(long)]
    pub deterministic: bool,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// How long to wait for the answer, in milliseconds.
    #[arg(long, default_value_t = 5000)]
    pub timeout_ms: u64,
}

/// `1.0,0.0,-2` as floats; a row that does not parse is an error naming it.
fn parse_row(s: &str) -> Result<Vec<f32>> {
    s.split(',')
        .map(|v| {
            v.trim()
                .parse::<f32>()
                .with_context(|| format!("--obs {s:?}: {v:?} is not a number"))
        })
        .collect()
}

pub fn run_act(a: ActArgs) -> Result<()> {
    let rows: Vec<Vec<f32>> = a.obs.iter().map(|s| parse_row(s)).collect::<Result<_>>()?;
    let obs: Vec<f32> = rows.concat();
    let url = if a.addr.contains("://") || a.addr.starts_with("unix:") {
        a.addr.clone()
    } else {
        format!("http://{}", a.addr)
    };
    let mut client = PolicyClient::connect(&url)?;
    let r = client
        .act(
            &obs,
            rows.len() as u32,
            a.deterministic,
            Duration::from_millis(a.timeout_ms.max(1)),
        )
        .with_context(|| format!("Act at {url}"))?;
    let dim = (r.action_dim as usize).max(1);
    let actions: Vec<&[f32]> = r.actions.chunks(dim).collect();
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "actions": actions,
                "log_probs": r.log_probs,
                "policy_version": r.policy_version,
                "action_dim": r.action_dim,
            })
        );
    } else {
        for (k, act) in actions.iter().enumerate() {
            let act: Vec<String> = act.iter().map(|v| v.to_string()).collect();
            let lp = r.log_probs.get(k).copied().unwrap_or(f32::NAN);
            println!("{}\tlog_prob={lp}", act.join(","));
        }
        println!("policy_version={}", r.policy_version);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_parse_and_bad_ones_are_named() {
        assert_eq!(parse_row("1.0, 0,-2.5").unwrap(), vec![1.0, 0.0, -2.5]);
        let e = parse_row("1.0,x").unwrap_err().to_string();
        assert!(e.contains("\"x\""), "{e}");
    }
}

#[cfg(test)]
mod env_choice_tests {
    use super::{checkpoint_file, env_to_run};
    use std::path::Path;

    /// A file is itself; a `train` run directory gives its checkpoint; an `up` run directory
    /// (no checkpoint of its own) gives its learner's.
    #[test]
    fn checkpoint_file_finds_the_learner_of_an_up_run() {
        let dir = std::env::temp_dir().join(format!("maxent-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("up/learner")).unwrap();
        std::fs::create_dir_all(dir.join("train")).unwrap();
        std::fs::write(dir.join("up/learner/checkpoint.safetensors"), b"x").unwrap();
        std::fs::write(dir.join("train/checkpoint.safetensors"), b"x").unwrap();
        assert_eq!(
            checkpoint_file(&dir.join("up")),
            dir.join("up/learner/checkpoint.safetensors")
        );
        assert_eq!(
            checkpoint_file(&dir.join("train")),
            dir.join("train/checkpoint.safetensors")
        );
        let f = dir.join("train/checkpoint.safetensors");
        assert_eq!(checkpoint_file(&f), f);
        // A directory with neither still names its own (the error then says which file).
        std::fs::create_dir_all(dir.join("empty")).unwrap();
        assert_eq!(
            checkpoint_file(&dir.join("empty")),
            dir.join("empty/checkpoint.safetensors")
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_checkpoint_alone_cannot_name_a_module_or_a_host() {
        let ck = Path::new("run/checkpoint.safetensors");
        let named = |e: &str| env_to_run(None, Some(e.to_string()), ck);
        assert_eq!(named("Pendulum-v1").unwrap(), "Pendulum-v1");
        assert_eq!(named("gym:HalfCheetah-v5").unwrap(), "gym:HalfCheetah-v5");
        let e = named("gym:evil_mod:Pendulum-v1").unwrap_err().to_string();
        assert!(
            e.contains("import a Python module") && e.contains("--env gym:evil_mod:Pendulum-v1"),
            "{e}"
        );
        let e = named("grpc://10.0.0.1:50061/Pendulum-v1")
            .unwrap_err()
            .to_string();
        assert!(e.contains("connect to a host"), "{e}");
        // Said by the user, it runs.
        let flag = Some("gym:my_pkg:Thing-v0".to_string());
        assert_eq!(
            env_to_run(flag, Some("grpc://h:1/X".into()), ck).unwrap(),
            "gym:my_pkg:Thing-v0"
        );
        assert!(env_to_run(None, None, ck)
            .unwrap_err()
            .to_string()
            .contains("pass --env"));
    }
}
