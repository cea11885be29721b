//! `maxent up`: the cluster on one host — a replay service, a learner and N actors as separate
//! processes of this binary on shared memory — supervised: a process that dies is restarted
//! with backoff (the replay restores from its log and snapshots, the learner resumes from its
//! checkpoint, actors start new episodes while their peers go on). It shows a progress line,
//! stops everything in order on Ctrl-C or SIGTERM, and ends with the learner's summary.
//!
//! The run directory holds `replay/` (log and snapshots), `learner/` (metrics, checkpoint,
//! learning curve) and one log per process. Running `maxent up` again with the same `--out`
//! continues the run: replay and learner resume from what is there.

use maxent_proto::client::{ClientError, ReplayClient};
use maxent_proto::stop::{terminate, Stop};
use maxent_proto::weights_grpc::GrpcError;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Every knob of `maxent up`, with its default.
#[derive(clap::Args, Clone, Debug)]
pub struct UpConfig {
    /// The environment: a built-in id, gym:ID (any Gymnasium id; every actor and the learner
    /// start and supervise their own Python env host, see --python), or grpc://HOST:PORT/ID.
    #[arg(long, default_value = "Pendulum-v1")]
    pub env: String,
    /// Actor processes.
    #[arg(long, default_value_t = 4)]
    pub actors: usize,
    /// Env steps to train for (default: the preset's).
    #[arg(long)]
    pub steps: Option<u64>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Run directory (default: runs/up-ENV-sSEED-UNIXTIME). An existing one is continued.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Give up when one process has been restarted this many times.
    #[arg(long, default_value_t = 20)]
    pub max_restarts: u32,
    /// Each actor's exploration (see `maxent actor --help`); `apex` gives actor i of N
    /// ε_i = 0.4^(1 + 7 i / (N − 1)). Default: the preset's (`pink` for
    /// MountainCarContinuous-v0), else `policy`.
    #[arg(long)]
    pub explore: Option<maxent_actor::ExplorationSpec>,
    /// Environments each actor steps together.
    #[arg(long, default_value_t = 1)]
    pub envs: usize,
    /// A TOML preset file (see deploy/presets/): the step budget and SAC hyperparameters,
    /// instead of the embedded preset for --env (or the generic default). Its env must be
    /// --env's (the id inside it).
    #[arg(long)]
    pub preset: Option<PathBuf>,
    /// Env steps between the learner's evaluations (default: a tenth of the run).
    #[arg(long)]
    pub eval_every: Option<u64>,
    #[command(flatten)]
    pub parallel_critics: crate::train::ParallelCritics,
    /// Inverse RL from these expert demonstrations (`maxent demos record`): a reward learner
    /// process (`maxent reward`) joins the cluster, the learner trains on its reward alone and
    /// actors insert reward 0, so the env's reward reaches only the evaluations. The summary
    /// adds the return normalized as (eval − random) / (expert − random).
    #[arg(long, value_name = "DEMOS")]
    pub irl: Option<PathBuf>,
    /// Reward transfer: the learner trains on this frozen reward network (a
    /// `reward.safetensors` from `maxent reward` or an `up --irl` run) and actors insert
    /// reward 0, so the env's reward reaches only the evaluations.
    #[arg(long, value_name = "FILE", conflicts_with = "irl")]
    pub reward: Option<PathBuf>,
    /// The learner's temperature under `--irl`: 1 (default) makes SAC's objective
    /// E[Σ γᵗ (f − α log π)] AIRL's E[Σ γᵗ (f − log π)] (see ARCHITECTURE.md); `preset` keeps
    /// the preset's (Pendulum-v1: α tuned automatically, what runs before this flag did);
    /// `auto`, `auto_INIT` or another number as `train --ent-coef`.
    /// Default: the preset's `[irl] ent_coef`, else 1.
    #[arg(long)]
    pub irl_ent_coef: Option<String>,
    /// The reward learner's discriminator logit: `airl` (f − log π with the learner's
    /// policy) or `logit` (f alone). Default: the preset's `[irl] form`, else `airl`.
    #[arg(long, value_parser = ["airl", "logit"])]
    pub irl_form: Option<String>,
    /// What the learned reward sees: `state` (f(s)) or `state-action` (f(s, a)); see `maxent
    /// reward --help`. Default: the preset's `[irl] inputs`, else `state`.
    #[arg(long, value_parser = ["state", "state-action"])]
    pub irl_inputs: Option<String>,
    /// Env steps per reward-learner step (`maxent reward --steps-per-update`). Default: the
    /// preset's, else 4.
    #[arg(long)]
    pub irl_steps_per_update: Option<u64>,
    /// AIRL's shaping term in the discriminator, f(s) + γh(s′) − h(s) with γ the learner's
    /// (`maxent reward --shaping`): the reward given to the learner is still f. On by default
    /// with --irl-inputs state (the learned rewards then teach a fresh agent: README, Inverse
    /// RL); `--irl-shaping false` turns it off. Needs --irl-inputs state.
    #[arg(long, num_args = 0..=1, default_missing_value = "true", value_name = "BOOL")]
    pub irl_shaping: Option<bool>,
    /// The reward learner draws the agent's transitions from the newest N in replay only
    /// (`maxent reward --recent`), so the discriminator scores what the current policy does;
    /// 0: the whole history.
    /// Default: the preset's, else 10000.
    #[arg(long)]
    pub irl_recent: Option<u64>,
    /// The reward learner's spectral bound on each weight matrix (`maxent reward
    /// --spectral-bound`; 0: off). Default: the preset's, else 0.
    #[arg(long)]
    pub irl_spectral_bound: Option<f64>,
    /// The reward learner's gradient-penalty weight (`maxent reward --grad-penalty`; 0: off).
    /// Default: the preset's, else 10 (on Pendulum-v1 it removed the late dips and made every
    /// learned reward transfer; bench/README.md).
    #[arg(long)]
    pub irl_grad_penalty: Option<f64>,
    /// DAC's absorbing state in the reward (`maxent reward --absorbing`): ending an episode
    /// leads to a state whose reward is learned too, so a reward that is negative where the
    /// agent goes does not teach it to end episodes. For envs that terminate early; not with
    /// --irl-shaping. Default: the preset's, else off.
    #[arg(long, num_args = 0..=1, default_missing_value = "true", value_name = "BOOL")]
    pub irl_absorbing: Option<bool>,
}

/// The inverse-RL settings of a run: each `--irl-*` flag given, else the preset's `[irl]`
/// field, else the built-in default (what Pendulum-v1 was tuned with).
#[derive(Clone, Debug, PartialEq)]
struct IrlChoice {
    form: String,
    inputs: String,
    /// AIRL's shaping term: as asked, else on for a state-only reward.
    shaping: bool,
    ent_coef: String,
    recent: u64,
    steps_per_update: u64,
    spectral_bound: f64,
    grad_penalty: f64,
    absorbing: bool,
}

fn irl_choice(a: &UpConfig, preset: Option<&maxent_learner::preset::IrlPreset>) -> IrlChoice {
    let p = preset.cloned().unwrap_or_default();
    let inputs = a
        .irl_inputs
        .clone()
        .or(p.inputs)
        .unwrap_or_else(|| "state".into());
    IrlChoice {
        form: a
            .irl_form
            .clone()
            .or(p.form)
            .unwrap_or_else(|| "airl".into()),
        shaping: a.irl_shaping.or(p.shaping).unwrap_or(inputs == "state"),
        inputs,
        ent_coef: a
            .irl_ent_coef
            .clone()
            .or(p.ent_coef)
            .unwrap_or_else(|| "1".into()),
        recent: a.irl_recent.or(p.recent).unwrap_or(10_000),
        steps_per_update: a.irl_steps_per_update.or(p.steps_per_update).unwrap_or(4),
        spectral_bound: a.irl_spectral_bound.or(p.spectral_bound).unwrap_or(0.0),
        grad_penalty: a.irl_grad_penalty.or(p.grad_penalty).unwrap_or(10.0),
        absorbing: a.irl_absorbing.or(p.absorbing).unwrap_or(false),
    }
}

#[derive(Clone, Copy, PartialEq, Debug)]
enum Kind {
    Replay,
    Learner,
    Reward,
    Actor(usize),
}

/// One supervised child process.
struct Proc {
    kind: Kind,
    name: String,
    child: Option<Child>,
    started: Instant,
    restarts: u32,
    /// When a dead process may be started again.
    restart_at: Option<Instant>,
}

/// Everything `up` needs to start a process again.
struct Spec {
    exe: PathBuf,
    dir: PathBuf,
    env: String,
    obs_dim: usize,
    act_dim: usize,
    seed: u64,
    port: u16,
    replay_shm: String,
    weights: String,
    min_size: u64,
    samples_per_insert: usize,
    updates: u64,
    learner_port: u16,
    eval_every: Option<u64>,
    parallel_critics: bool,
    /// The learner's policy gradient beside its critics' (`--overlap-policy`).
    overlap_policy: bool,
    /// The preset file the learner reads (absolute).
    preset: Option<PathBuf>,
    actors: usize,
    envs: usize,
    explore: String,
    /// Inverse RL: the reward learner's settings.
    irl: Option<IrlSpec>,
    /// Reward transfer: the frozen reward network the learner reads (absolute).
    reward_file: Option<PathBuf>,
    /// Prometheus port of each process, by name.
    metrics: std::collections::BTreeMap<String, u16>,
}

/// The reward learner of `up --irl`.
struct IrlSpec {
    demos: PathBuf,
    form: String,
    inputs: String,
    steps_per_update: u64,
    /// The learner's `--ent-coef`, or `preset`.
    ent_coef: String,
    /// AIRL's shaping term with this discount (the learner's γ).
    shaping_gamma: Option<f64>,
    /// The reward learner's recency window (0: all).
    recent: u64,
    /// The reward learner's spectral bound (0: off).
    spectral_bound: f64,
    /// The reward learner's gradient-penalty weight (0: off).
    grad_penalty: f64,
    /// DAC's absorbing state with this discount (the learner's γ).
    absorbing_gamma: Option<f64>,
}

/// Why `maxent up` stopped.
#[derive(Debug, thiserror::Error)]
pub enum UpError {
    /// Flags that do not fit together.
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Env(#[from] maxent_core::env::EnvError),
    #[error("preset: {0}")]
    Preset(#[from] maxent_learner::preset::PresetError),
    /// The demos file could not be used; the message names the file (no source chain, so
    /// the path and the reason are printed once).
    #[error("--irl: {0}")]
    Demos(String),
    #[error("starting {name}: {source}")]
    Spawn {
        name: String,
        source: std::io::Error,
    },
    #[error("replay did not start; see {0}")]
    ReplayDidNotStart(PathBuf),
    #[error("{name} died ({status}) after {restarts} restarts; see {log}")]
    GaveUp {
        name: String,
        status: ExitStatus,
        restarts: u32,
        log: PathBuf,
    },
    #[error("interrupted; `maxent up --out {0}` continues the run")]
    Interrupted(PathBuf),
    #[error("the learner's summary: {0}")]
    LearnerSummary(serde_json::Error),
    #[error(transparent)]
    Replay(#[from] ClientError),
    #[error(transparent)]
    Learner(#[from] GrpcError),
    #[error(transparent)]
    Eval(#[from] maxent_learner::eval::EvalError),
}

type Result<T> = std::result::Result<T, UpError>;

/// Returns [`UpError::Invalid`] with a formatted message.
macro_rules! invalid {
    ($($t:tt)*) => {
        return Err(UpError::Invalid(format!($($t)*)))
    };
}

/// Agent transitions per reward-learner step in `up --irl`.
const REWARD_BATCH: usize = 256;

impl Spec {
    fn reward_shm(&self) -> String {
        format!("{}-reward", self.weights)
    }

    fn log(&self, name: &str) -> Result<Stdio> {
        let f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.dir.join(format!("{name}.log")))?;
        Ok(f.into())
    }

    /// The command of process `name`; `restarts`: how often it was restarted before (actors
    /// get it as `--incarnation`, so a restarted actor does not repeat its predecessor's
    /// episodes).
    fn command(&self, kind: Kind, name: &str, restarts: u32) -> Command {
        let mut c = Command::new(&self.exe);
        let shm = format!("shm://{}", self.replay_shm);
        match kind {
            Kind::Replay => {
                c.args(["replay", "--env", &self.env])
                    .args(["--obs-dim", &self.obs_dim.to_string()])
                    .args(["--act-dim", &self.act_dim.to_string()])
                    .args(["--listen", &format!("127.0.0.1:{}", self.port)])
                    .args(["--shm", &self.replay_shm])
                    .args(["--min-size", &self.min_size.to_string()])
                    .args(["--samples-per-insert", &self.samples_per_insert.to_string()])
                    .arg("--data-dir")
                    .arg(self.dir.join("replay"));
                if let Some(p) = self.metrics.get(name) {
                    c.args(["--metrics-listen", &format!("127.0.0.1:{p}")]);
                }
            }
            Kind::Learner => {
                c.args(["learner", "--replay", &shm, "--publish", &self.weights])
                    .args(["--env", &self.env, "--json"])
                    .args(["--updates", &self.updates.to_string()])
                    .args(["--seed", &self.seed.to_string()])
                    .args(["--listen", &format!("127.0.0.1:{}", self.learner_port)]);
                // One update per env step past the warm-up: the learner counts evaluations in
                // updates, so they are offset by the warm-up to fall on multiples of env steps.
                if let Some(e) = self.eval_every {
                    c.args(["--eval-every", &e.to_string()]);
                    c.args(["--eval-offset", &self.min_size.to_string()]);
                }
                if let Some(p) = &self.preset {
                    c.arg("--preset").arg(p);
                }
                // Resolved here and passed explicitly: the learner's own `auto` would look at
                // its own CPUs, which `up`'s choice already did.
                let on_off = |b: bool| if b { "on" } else { "off" };
                c.args(["--parallel-critics", on_off(self.parallel_critics)]);
                c.args(["--overlap-policy", on_off(self.overlap_policy)]);
                if let Some(irl) = &self.irl {
                    c.args(["--reward", &format!("shm://{}", self.reward_shm())]);
                    if irl.ent_coef != "preset" {
                        c.args(["--ent-coef", &irl.ent_coef]);
                    }
                }
                if let Some(f) = &self.reward_file {
                    c.args(["--reward", &format!("file://{}", f.display())]);
                }
                c.arg("--out").arg(self.dir.join("learner"));
            }
            Kind::Actor(i) => {
                c.args(["actor", "--replay", &shm, "--weights", &self.weights])
                    .args(["--env", &self.env, "--actor-id", &i.to_string()])
                    .args(["--seed", &self.seed.to_string(), "--ship-every", "1"])
                    .args(["--envs", &self.envs.to_string()])
                    .args(["--explore", &self.explore])
                    .args(["--num-actors", &self.actors.to_string()])
                    .args(["--incarnation", &restarts.to_string()]);
                if self.irl.is_some() || self.reward_file.is_some() {
                    c.arg("--hide-reward");
                }
            }
            Kind::Reward => {
                let irl = self.irl.as_ref().expect("a reward process needs --irl");
                c.arg("reward")
                    .arg("--demos")
                    .arg(&irl.demos)
                    .args(["--replay", &shm, "--publish", &self.reward_shm()])
                    .args(["--inputs", &irl.inputs])
                    .args(["--steps-per-update", &irl.steps_per_update.to_string()])
                    .args(["--batch", &REWARD_BATCH.to_string()])
                    .args(["--min-steps", &self.min_size.to_string()])
                    .args(["--seed", &self.seed.to_string()]);
                if irl.form == "airl" {
                    c.args(["--policy", &format!("shm://{}", self.weights)]);
                }
                if let Some(g) = irl.shaping_gamma {
                    c.args(["--shaping", "--gamma", &g.to_string()]);
                }
                if irl.recent > 0 {
                    c.args(["--recent", &irl.recent.to_string()]);
                }
                if irl.spectral_bound > 0.0 {
                    c.args(["--spectral-bound", &irl.spectral_bound.to_string()]);
                }
                if irl.grad_penalty > 0.0 {
                    c.args(["--grad-penalty", &irl.grad_penalty.to_string()]);
                }
                if let Some(g) = irl.absorbing_gamma {
                    c.args(["--absorbing", "--gamma", &g.to_string()]);
                }
                c.arg("--out").arg(self.dir.join("reward"));
            }
        }
        if kind != Kind::Replay {
            if let Some(p) = self.metrics.get(name) {
                c.args(["--metrics-listen", &format!("127.0.0.1:{p}")]);
            }
        }
        // Their own process group: a Ctrl-C in the terminal reaches `up` alone, which then
        // stops the children in order.
        c.process_group(0);
        c
    }

    fn spawn(&self, kind: Kind, name: &str, restarts: u32) -> Result<Child> {
        let stdout = if kind == Kind::Learner {
            Stdio::piped()
        } else {
            Stdio::null()
        };
        self.command(kind, name, restarts)
            .stdout(stdout)
            .stderr(self.log(name)?)
            .spawn()
            .map_err(|source| UpError::Spawn {
                name: name.to_string(),
                source,
            })
    }
}

/// The children; dropping it stops them (SIGTERM, a grace period, then SIGKILL).
struct Cluster {
    procs: Vec<Proc>,
}

impl Cluster {
    /// `procs.json` in the run dir: each process's current pid and the endpoints (for
    /// `maxent status`, scripts and the fault tests).
    fn write_pids(&self, spec: &Spec) -> Result<()> {
        let pids: serde_json::Map<String, serde_json::Value> = self
            .procs
            .iter()
            .map(|p| {
                let pid = p.child.as_ref().map(|c| c.id());
                (p.name.clone(), serde_json::json!(pid))
            })
            .collect();
        let doc = serde_json::json!({
            "up_pid": std::process::id(), "pids": pids,
            "replay": format!("http://127.0.0.1:{}", spec.port),
            "replay_shm": format!("shm://{}", spec.replay_shm), "weights_shm": spec.weights,
            "learner": format!("http://127.0.0.1:{}", spec.learner_port),
            "metrics": spec.metrics.iter()
                .map(|(n, p)| (n.clone(), serde_json::json!(format!("http://127.0.0.1:{p}/metrics"))))
                .collect::<serde_json::Map<_, _>>(),
        });
        let text = serde_json::to_string_pretty(&doc).map_err(std::io::Error::other)?;
        maxent_core::sac::checkpoint::write_atomic(&spec.dir.join("procs.json"), text.as_bytes())
            .map_err(std::io::Error::other)?;
        Ok(())
    }

    fn get(&mut self, kind: Kind) -> &mut Proc {
        self.procs.iter_mut().find(|p| p.kind == kind).unwrap()
    }

    /// SIGTERM to every child, in three waves — the actors together, then the learner, then
    /// replay, so the actors' last shipments and the learner's last checkpoint happen while
    /// replay is up — each wave with its grace period, then SIGKILL for stragglers.
    fn stop(&mut self, actor_grace: Duration, grace: Duration) {
        let wave = |k: Kind| match k {
            Kind::Actor(_) => 0,
            Kind::Learner | Kind::Reward => 1,
            Kind::Replay => 2,
        };
        for w in 0..3 {
            let mut procs: Vec<&mut Proc> = self
                .procs
                .iter_mut()
                .filter(|p| wave(p.kind) == w)
                .collect();
            for p in procs.iter_mut() {
                if let Some(c) = p.child.as_mut() {
                    if matches!(c.try_wait(), Ok(None)) {
                        terminate(c.id());
                    }
                }
            }
            let t0 = Instant::now();
            let grace = if w == 0 { actor_grace } else { grace };
            for p in procs.iter_mut() {
                if let Some(c) = p.child.as_mut() {
                    while matches!(c.try_wait(), Ok(None)) && t0.elapsed() < grace {
                        std::thread::sleep(Duration::from_millis(20));
                    }
                    let _ = c.kill();
                    let _ = c.wait();
                }
                p.child = None;
            }
        }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(6), Duration::from_secs(10));
    }
}

/// The restart delay after the n-th consecutive quick death: 0.5 s doubling to 10 s.
fn backoff(n: u32) -> Duration {
    Duration::from_millis((500u64 << n.min(5)).min(10_000))
}

/// The last JSON record of a `metrics.jsonl` (read from its last 4 KiB).
fn last_record(path: &Path) -> Option<serde_json::Value> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = std::fs::File::open(path).ok()?;
    let len = f.metadata().ok()?.len();
    f.seek(SeekFrom::Start(len.saturating_sub(4096))).ok()?;
    let mut tail = Vec::new();
    f.read_to_end(&mut tail).ok()?;
    // The cut may fall inside a character; the first (partial) line does not parse anyway.
    String::from_utf8_lossy(&tail)
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
}

fn wait_replay(info: &mut ReplayClient, t0: Instant, dir: &Path) -> Result<()> {
    while info.info(Duration::from_millis(300)).is_err() {
        if t0.elapsed() > Duration::from_secs(30) {
            return Err(UpError::ReplayDidNotStart(dir.join("replay.log")));
        }
        std::thread::sleep(Duration::from_millis(30));
    }
    Ok(())
}

/// Runs the cluster until the learner finishes, with `exe` (the `maxent` binary) for every
/// process, and returns the run's summary (the keys of `maxent train --json`, plus the cluster's
/// own). A stop request stops the children in waves and returns [`UpError::Interrupted`].
pub fn run(a: &UpConfig, exe: &Path, stop: &Stop) -> Result<serde_json::Value> {
    let t0 = Instant::now();
    let exe = exe.to_path_buf();
    let preset = match &a.preset {
        Some(path) => {
            let p = maxent_learner::preset::read(path)?;
            let (ours, theirs) = (
                maxent_proto::envs::env_id(&a.env),
                maxent_proto::envs::env_id(&p.env),
            );
            if ours != theirs {
                return Err(UpError::Invalid(format!(
                    "--env {} disagrees with the preset's env {}",
                    a.env, p.env
                )));
            }
            Some(p)
        }
        None => maxent_learner::preset::embedded(&a.env).transpose()?,
    };
    // Opened once here: a bad id (or a host that cannot start) fails before anything starts,
    // and its spaces size the replay table and, without a preset, the generic default.
    let explore = a
        .explore
        .clone()
        .unwrap_or_else(|| preset.as_ref().map(|p| p.exploration()).unwrap_or_default());
    let (obs_dim, act_dim, discrete, generic) = {
        let env = maxent_proto::envs::open_default(&a.env, 1)?;
        let act = env.action_space();
        maxent_actor::check_exploration_space(&explore, &act)
            .map_err(|e| UpError::Invalid(format!("--explore {explore}: {e}")))?;
        (
            env.observation_space().flat_dim(),
            act.flat_dim(),
            act.is_discrete(),
            maxent_learner::preset::generic(&a.env, &act),
        )
    };
    let choice = irl_choice(a, preset.as_ref().and_then(|p| p.irl.as_ref()));
    let (steps, sac) = match preset {
        Some(p) => (a.steps.unwrap_or(p.steps), p.sac),
        None => (a.steps.unwrap_or(generic.steps), generic.sac),
    };
    if a.actors == 0 || steps == 0 {
        return Err(UpError::Invalid(
            "--actors and --steps must be at least 1".into(),
        ));
    }
    let starts = sac.learning_starts.max(1) as u64;
    if steps <= starts {
        return Err(UpError::Invalid(format!(
            "--steps must exceed the preset's learning_starts ({starts})"
        )));
    }
    let dir = a
        .out
        .clone()
        .unwrap_or_else(|| maxent_learner::run_dir::default_path("up", &a.env, a.seed));
    let tag = format!("up-{}", std::process::id());
    if a.envs == 0 {
        return Err(UpError::Invalid("--envs must be at least 1".into()));
    }
    let irl = match &a.irl {
        Some(path) => {
            let demos =
                maxent_core::demos::Demos::load(path).map_err(|e| UpError::Demos(e.to_string()))?;
            if demos.env_id != a.env {
                invalid!(
                    "--irl {}: demos of {}, the cluster runs {}",
                    path.display(),
                    demos.env_id,
                    a.env
                );
            }
            if (demos.obs_dim, demos.act_dim) != (obs_dim, act_dim) {
                invalid!(
                    "--irl {}: the demos hold transitions of {} observation and {} action \
                     values, {} has {obs_dim} and {act_dim}",
                    path.display(),
                    demos.obs_dim,
                    demos.act_dim,
                    a.env
                );
            }
            if demos.is_empty() {
                invalid!("--irl {}: the demos hold no transitions", path.display());
            }
            if discrete {
                invalid!(
                    "--irl: {} has discrete actions, and the reward learner is for box actions \
                     (its discriminator scores continuous (s, a)); for a discrete MDP with known \
                     dynamics, `maxent irl` runs exact tabular MaxEnt IRL",
                    a.env
                );
            }
            if matches!(explore, maxent_actor::ExplorationSpec::Bandit(_)) {
                invalid!(
                    "--explore bandit:… is paid by episode returns of the env's reward, which \
                     --irl hides; use policy, eps:… or apex"
                );
            }
            if choice.ent_coef != "preset" {
                choice
                    .ent_coef
                    .parse::<maxent_core::sac::EntCoef>()
                    .map_err(|e| UpError::Invalid(format!("--irl-ent-coef {e}")))?;
            }
            if choice.shaping && choice.inputs != "state" {
                invalid!("--irl-shaping needs --irl-inputs state (a state-only reward)");
            }
            if choice.steps_per_update == 0 {
                invalid!("--irl-steps-per-update must be at least 1");
            }
            if !(choice.spectral_bound.is_finite() && choice.spectral_bound >= 0.0) {
                invalid!("--irl-spectral-bound must be a number >= 0 (0: off)");
            }
            if !(choice.grad_penalty.is_finite() && choice.grad_penalty >= 0.0) {
                invalid!("--irl-grad-penalty must be a number >= 0 (0: off)");
            }
            if choice.absorbing && choice.shaping {
                invalid!(
                    "--irl-absorbing does not go with --irl-shaping (give --irl-shaping false)"
                );
            }
            // An absolute path: the reward process may not share our working directory.
            let abs = std::fs::canonicalize(path)?;
            Some((abs, demos.return_stats().0))
        }
        None => None,
    };
    // Reward transfer: the file must hold a reward network for this env's transitions.
    let reward_file = match &a.reward {
        Some(path) => {
            crate::read_reward(path, &a.env, obs_dim, act_dim).map_err(UpError::Invalid)?;
            if matches!(explore, maxent_actor::ExplorationSpec::Bandit(_)) {
                return Err(UpError::Invalid(format!(
                    "--reward {}: --explore bandit:… is paid by episode returns of the env's \
                     reward, which --reward hides; use policy, eps:…, apex or pink",
                    path.display()
                )));
            }
            Some(std::fs::canonicalize(path)?)
        }
        None => None,
    };
    // Made only now: a run that fails its checks leaves no directory behind.
    std::fs::create_dir_all(&dir)?;
    // Fails here, before any process starts, if an actor id would not fit the spec.
    for i in 0..a.actors {
        maxent_actor::Exploration::new(
            &explore,
            i,
            a.actors,
            a.envs,
            &mut maxent_core::rng::Rng::seed(0),
        )
        .map_err(|e| UpError::Invalid(format!("--explore {explore}: {e}")))?;
    }
    // Ports for every server, held together so they differ, released just before the start.
    let mut held = Vec::new();
    let mut free = || -> Result<u16> {
        let l = std::net::TcpListener::bind("127.0.0.1:0")?;
        let p = l.local_addr()?.port();
        held.push(l);
        Ok(p)
    };
    let (port, learner_port) = (free()?, free()?);
    let mut metrics = std::collections::BTreeMap::new();
    metrics.insert("replay".to_string(), free()?);
    metrics.insert("learner".to_string(), free()?);
    if irl.is_some() {
        metrics.insert("reward".to_string(), free()?);
    }
    for i in 0..a.actors {
        metrics.insert(format!("actor{i}"), free()?);
    }
    drop(held);
    // One update (batch_size samples) per env step once learning starts, as `maxent train`.
    let spec = Spec {
        exe,
        dir: dir.clone(),
        env: a.env.clone(),
        obs_dim,
        act_dim,
        seed: a.seed,
        port,
        replay_shm: format!("{tag}-replay"),
        weights: format!("{tag}-weights"),
        min_size: starts,
        // The reward learner's samples share the limiter: one batch per its steps per update.
        samples_per_insert: sac.batch_size
            + if irl.is_some() {
                REWARD_BATCH.div_ceil(choice.steps_per_update as usize)
            } else {
                0
            },
        updates: steps - starts,
        learner_port,
        eval_every: a.eval_every,
        parallel_critics: a.parallel_critics.resolve(),
        overlap_policy: a.parallel_critics.overlap().map_err(UpError::Invalid)?,
        preset: match &a.preset {
            Some(p) => Some(std::fs::canonicalize(p)?),
            None => None,
        },
        actors: a.actors,
        envs: a.envs,
        explore: explore.to_string(),
        irl: irl.as_ref().map(|(p, _)| IrlSpec {
            demos: p.clone(),
            form: choice.form.clone(),
            inputs: choice.inputs.clone(),
            steps_per_update: choice.steps_per_update,
            ent_coef: choice.ent_coef.clone(),
            shaping_gamma: choice.shaping.then_some(sac.gamma),
            recent: choice.recent,
            spectral_bound: choice.spectral_bound,
            grad_penalty: choice.grad_penalty,
            absorbing_gamma: choice.absorbing.then_some(sac.gamma),
        }),
        reward_file,
        metrics,
    };
    let mut kinds = vec![Kind::Replay, Kind::Learner];
    if irl.is_some() {
        kinds.push(Kind::Reward);
    }
    kinds.extend((0..a.actors).map(Kind::Actor));
    let mut cluster = Cluster {
        procs: kinds
            .into_iter()
            .map(|kind| Proc {
                kind,
                name: match kind {
                    Kind::Replay => "replay".into(),
                    Kind::Learner => "learner".into(),
                    Kind::Reward => "reward".into(),
                    Kind::Actor(i) => format!("actor{i}"),
                },
                child: None,
                started: Instant::now(),
                restarts: 0,
                restart_at: Some(Instant::now()),
            })
            .collect(),
    };
    // Replay first: the others need it.
    let p = cluster.get(Kind::Replay);
    p.child = Some(spec.spawn(Kind::Replay, "replay", 0)?);
    p.restart_at = None;
    cluster.write_pids(&spec)?;
    let mut info = ReplayClient::connect(&format!("http://127.0.0.1:{port}"))?;
    wait_replay(&mut info, t0, &dir)?;
    let mut learner_info = maxent_proto::weights_grpc::LearnerClient::connect(&format!(
        "http://127.0.0.1:{learner_port}"
    ))?;

    let mut last = Instant::now();
    let learner_out = loop {
        if stop.requested() {
            tracing::info!("stopping…");
            drop(info);
            drop(learner_info);
            cluster.stop(Duration::from_secs(6), Duration::from_secs(10));
            return Err(UpError::Interrupted(dir));
        }
        let mut finished: Option<(Child, ExitStatus)> = None;
        let mut started = false;
        for p in &mut cluster.procs {
            let exited = match p.child.as_mut() {
                Some(c) => c.try_wait()?,
                None => None,
            };
            if let Some(status) = exited {
                if p.kind == Kind::Learner && status.success() {
                    finished = Some((p.child.take().unwrap(), status));
                    break;
                }
                p.child = None; // reaped by try_wait
                if p.restarts >= a.max_restarts {
                    return Err(UpError::GaveUp {
                        name: p.name.clone(),
                        status,
                        restarts: p.restarts,
                        log: dir.join(format!("{}.log", p.name)),
                    });
                }
                // A process that ran a while is restarted quickly; one that keeps dying
                // waits longer each time.
                let quick = p.started.elapsed() < Duration::from_secs(30);
                let delay = if quick {
                    backoff(p.restarts)
                } else {
                    backoff(0)
                };
                tracing::warn!(
                    "{} exited ({status}); restarting in {:.1} s",
                    p.name,
                    delay.as_secs_f64()
                );
                p.restart_at = Some(Instant::now() + delay);
                p.restarts += 1;
            }
            if p.child.is_none() && p.restart_at.is_some_and(|t| Instant::now() >= t) {
                p.child = Some(spec.spawn(p.kind, &p.name, p.restarts)?);
                p.started = Instant::now();
                p.restart_at = None;
                started = true;
            }
        }
        if started {
            cluster.write_pids(&spec)?;
        }
        if let Some(f) = finished {
            break f;
        }
        if last.elapsed() >= Duration::from_secs(2) {
            last = Instant::now();
            let restarts: u32 = cluster.procs.iter().map(|p| p.restarts).sum();
            let env_steps = match info.info(Duration::from_millis(500)) {
                Ok(i) => format!("{}/{steps}", i.tables[0].inserted),
                Err(_) => "? (replay unreachable)".into(),
            };
            let learner = match learner_info.info(Duration::from_millis(500)) {
                Ok(l) => format!(
                    "updates {}/{} ({:.0}/s) | policy lag {:.0} | eval {} | {}",
                    l.updates,
                    spec.updates,
                    l.updates_per_s,
                    l.policy_lag_mean,
                    l.last_eval_return.map_or("-".into(), |r| format!("{r:.1}")),
                    maxent_learner::server::state::name_of(&l)
                ),
                Err(_) => "learner unreachable".into(),
            };
            let reward = match &spec.irl {
                Some(_) => match last_record(&dir.join("reward").join("metrics.jsonl")) {
                    Some(r) => format!(
                        " | reward v{} (expert/agent acc {:.2}/{:.2})",
                        r["version"],
                        r["expert_acc"].as_f64().unwrap_or(f64::NAN),
                        r["agent_acc"].as_f64().unwrap_or(f64::NAN)
                    ),
                    None => " | reward -".into(),
                },
                None => String::new(),
            };
            tracing::info!(
                "[{:>6.1}s] env steps {env_steps} | {learner}{reward} | actors {} | restarts {restarts}",
                t0.elapsed().as_secs_f64(),
                a.actors
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let (mut learner, _) = learner_out;
    let mut out = String::new();
    if let Some(mut o) = learner.stdout.take() {
        use std::io::Read;
        o.read_to_string(&mut out)?;
    }
    let inserted = info.info(Duration::from_secs(2))?.tables[0].inserted;
    let restarts: Vec<(String, u32)> = cluster
        .procs
        .iter()
        .map(|p| (p.name.clone(), p.restarts))
        .collect();
    // Our own connections would hold replay's graceful drain open.
    drop(info);
    drop(learner_info);
    // The run is over: what the actors still hold is not needed.
    cluster.stop(Duration::from_secs(1), Duration::from_secs(10));
    // The learner's curve is the run's.
    let _ = std::fs::copy(
        dir.join("learner").join("learning_curve.png"),
        dir.join("learning_curve.png"),
    );
    let learner: serde_json::Value = serde_json::from_str(out.lines().last().unwrap_or("{}"))
        .map_err(UpError::LearnerSummary)?;
    let actor_restarts: u32 = restarts
        .iter()
        .filter(|(n, _)| n.starts_with("actor"))
        .map(|(_, r)| r)
        .sum();
    let by_name = |n: &str| restarts.iter().find(|(m, _)| m == n).map_or(0, |r| r.1);
    let summary = serde_json::json!({
        "env": a.env, "steps": inserted, "seed": a.seed,
        "eval_return_mean": learner["eval_return_mean"], "eval_return_std": learner["eval_return_std"],
        "updates_per_s": learner["updates_per_s"], "wall_s": t0.elapsed().as_secs_f64(),
        "updates": learner["updates"], "actors": a.actors, "actor_restarts": actor_restarts,
        "learner_restarts": by_name("learner"), "replay_restarts": by_name("replay"),
        "run_dir": dir.display().to_string(),
    });
    let mut summary = summary;
    if let Some((path, expert)) = &irl {
        // The random end of the scale: uniform actions, on the learner's evaluation episodes.
        let eval_episodes = 10;
        let random = maxent_learner::evaluate_random(
            &a.env,
            eval_episodes,
            maxent_learner::eval::eval_seed(a.seed),
        )?
        .mean;
        let score = learner["eval_return_mean"].as_f64();
        summary["irl"] = serde_json::json!({
            "demos": path.display().to_string(), "form": choice.form, "inputs": choice.inputs,
            "shaping": choice.shaping, "recent": choice.recent, "ent_coef": choice.ent_coef,
            "steps_per_update": choice.steps_per_update, "spectral_bound": choice.spectral_bound,
            "grad_penalty": choice.grad_penalty, "absorbing": choice.absorbing,
            "expert_return": expert, "random_return": random,
            "normalized_return": score.map(|s| (s - random) / (expert - random)),
            "reward_restarts": by_name("reward"),
        });
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(clap::Parser)]
    struct Up {
        #[command(flatten)]
        up: UpConfig,
    }

    fn parse(args: &[&str]) -> UpConfig {
        Up::try_parse_from(std::iter::once("up").chain(args.iter().copied()))
            .unwrap()
            .up
    }

    /// `--irl`'s defaults: shaping for a state-only reward and a 10k recency window; both
    /// can be turned off.
    #[test]
    fn irl_shaping_and_window_are_on_by_default() {
        let shaping = |args: &[&str]| irl_choice(&parse(args), None).shaping;
        let d = irl_choice(&parse(&[]), None);
        assert!(d.shaping);
        assert_eq!(
            (d.recent, d.form.as_str(), d.ent_coef.as_str()),
            (10_000, "airl", "1")
        );
        assert!(!shaping(&["--irl-inputs", "state-action"]));
        assert!(!shaping(&["--irl-shaping", "false"]));
        assert!(shaping(&["--irl-shaping"]));
        assert!(shaping(&["--irl-shaping", "--irl-recent", "0"]));
        assert_eq!(irl_choice(&parse(&["--irl-recent", "0"]), None).recent, 0);
    }

    /// A preset's `[irl]` sets the defaults; flags override them field by field.
    #[test]
    fn irl_defaults_come_from_the_preset_and_flags_win() {
        let mujoco = maxent_learner::preset::embedded("HalfCheetah-v5")
            .unwrap()
            .unwrap()
            .irl
            .expect("the MuJoCo presets carry [irl]");
        let c = irl_choice(&parse(&[]), Some(&mujoco));
        assert_eq!(
            (
                c.form.as_str(),
                c.inputs.as_str(),
                c.shaping,
                c.ent_coef.as_str()
            ),
            ("logit", "state-action", false, "preset")
        );
        assert_eq!((c.grad_penalty, c.absorbing), (10.0, false));
        let c = irl_choice(
            &parse(&["--irl-grad-penalty", "0", "--irl-absorbing"]),
            Some(&mujoco),
        );
        assert_eq!((c.grad_penalty, c.absorbing), (0.0, true));
        let d = irl_choice(&parse(&[]), None);
        assert_eq!((d.grad_penalty, d.absorbing), (10.0, false));
        let c = irl_choice(
            &parse(&["--irl-form", "airl", "--irl-ent-coef", "1"]),
            Some(&mujoco),
        );
        assert_eq!(
            (c.form.as_str(), c.ent_coef.as_str(), c.inputs.as_str()),
            ("airl", "1", "state-action")
        );
        assert!(maxent_learner::preset::embedded("Pendulum-v1")
            .unwrap()
            .unwrap()
            .irl
            .is_none());
    }

    /// The learner's twin critics: `auto` by default, plain `--parallel-critics` is `on`.
    #[test]
    fn parallel_critics_default_to_auto() {
        use crate::train::Toggle;
        assert_eq!(parse(&[]).parallel_critics.when, Toggle::Auto);
        assert_eq!(
            parse(&["--parallel-critics"]).parallel_critics.when,
            Toggle::On
        );
        assert_eq!(
            parse(&["--parallel-critics", "off"]).parallel_critics.when,
            Toggle::Off
        );
        assert!(!Toggle::Off.resolve());
        assert!(Toggle::On.resolve());
        // The policy's gradient beside the critics': wherever they run on two threads, unless
        // turned off.
        assert_eq!(parse(&[]).parallel_critics.overlap_policy, Toggle::Auto);
        let overlap = |args: &[&str]| parse(args).parallel_critics.overlap();
        assert_eq!(overlap(&["--parallel-critics", "on"]), Ok(true));
        assert_eq!(overlap(&["--parallel-critics", "off"]), Ok(false));
        assert_eq!(
            overlap(&["--parallel-critics", "on", "--overlap-policy", "off"]),
            Ok(false)
        );
        // Asked for where the critics run on one thread: an error, not silently ignored.
        let err = overlap(&["--parallel-critics", "off", "--overlap-policy", "on"]).unwrap_err();
        assert!(err.contains("--parallel-critics off"), "{err}");
    }
}
