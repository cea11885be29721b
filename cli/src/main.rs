//! `maxent`: one binary with a subcommand for every maxent process and tool. Each subcommand
//! is thin: its flags build the process's config (declared in the process's library crate),
//! the crate's `run` does the work, and this binary prints the result.

mod actor_cmd;
mod bandit;
mod bench;
mod bench_act;
mod bench_cluster;
mod bench_env;
mod bench_replay;
mod demos_cmd;
mod env_cmd;
mod eval_cmd;
mod health_cmd;
mod irl_cmd;
mod learner_cmd;
mod replay_cmd;
mod reward_cmd;
mod serve_cmd;
mod status_cmd;
mod train_cmd;
mod up_cmd;

use clap::{Parser, Subcommand};

/// Maximum-entropy reinforcement learning: Soft Actor-Critic, exploration and inverse RL.
///
/// Networks run on candle with one thread by default (much faster than more for these small
/// networks); set RAYON_NUM_THREADS to override.
#[derive(Parser, Debug)]
#[command(name = "maxent", version, about, long_about)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
    /// Bearer token: every server requires it when set (replay on every call but Info; the
    /// learner, reward learner and `serve` on every PolicyService call), and every client sends
    /// it (actors, learner, act, status, …). Prefer the environment variable, a file named by
    /// MAXENT_AUTH_TOKEN_FILE (a mounted secret) or the servers' --auth-token-file: a flag's
    /// value shows in the process list.
    #[arg(long, global = true, env = maxent_proto::serving::TOKEN_ENV, hide_env_values = true)]
    auth_token: Option<String>,
    /// PEM CA certificate that https:// clients trust (default: the host's CA store).
    #[arg(long, global = true, env = maxent_proto::serving::CA_ENV)]
    tls_ca: Option<std::path::PathBuf>,
    /// iceoryx2 config file for every shm:// endpoint (default: the settings maxent sets).
    #[arg(long, global = true, env = "MAXENT_IOX2_CONFIG")]
    iox2_config: Option<std::path::PathBuf>,
    /// Python interpreter of the env hosts that `--env gym:ID` starts (it needs maxent_client
    /// and gymnasium: clients/python/setup-venv.sh makes such a venv, found by default when
    /// maxent runs from the checkout; else python3).
    #[arg(long, global = true, env = maxent_proto::envs::PYTHON_VAR)]
    python: Option<std::path::PathBuf>,
    /// Seconds each call to an env host may take before it counts as gone [default: 30].
    #[arg(long, global = true, env = maxent_proto::envs::TIMEOUT_VAR)]
    env_timeout: Option<f64>,
    /// Keyword arguments for remote envs' constructors, a JSON object (as gymnasium.make's
    /// kwargs, e.g. '{"ctrl_cost_weight": 0.05}').
    #[arg(long, global = true, env = maxent_proto::envs::KWARGS_VAR)]
    env_kwargs: Option<String>,
}

/// The global flags as the environment variables the transport layer reads (set before any
/// thread starts), so a child process that `maxent up` starts inherits them too.
fn export_globals(cli: &Cli) {
    let set = |k: &str, v: Option<&std::ffi::OsStr>| {
        if let Some(v) = v {
            std::env::set_var(k, v);
        }
    };
    set(
        maxent_proto::serving::TOKEN_ENV,
        cli.auth_token.as_deref().map(std::ffi::OsStr::new),
    );
    set(
        maxent_proto::serving::CA_ENV,
        cli.tls_ca.as_deref().map(|p| p.as_os_str()),
    );
    set(
        "MAXENT_IOX2_CONFIG",
        cli.iox2_config.as_deref().map(|p| p.as_os_str()),
    );
    set(
        maxent_proto::envs::PYTHON_VAR,
        cli.python.as_deref().map(|p| p.as_os_str()),
    );
    let timeout = cli.env_timeout.map(|t| t.to_string());
    set(
        maxent_proto::envs::TIMEOUT_VAR,
        timeout.as_deref().map(std::ffi::OsStr::new),
    );
    set(
        maxent_proto::envs::KWARGS_VAR,
        cli.env_kwargs.as_deref().map(std::ffi::OsStr::new),
    );
}

/// The environment variable naming a file that holds the bearer token (a Docker or Kubernetes
/// secret mounted as a file): read at start when no token is set otherwise, and exported as
/// MAXENT_AUTH_TOKEN, so servers, clients and the children of `maxent up` all use it.
const TOKEN_FILE_ENV: &str = "MAXENT_AUTH_TOKEN_FILE";

fn token_from_file() -> Result<(), maxent_proto::serving::SecurityError> {
    let has_token =
        std::env::var(maxent_proto::serving::TOKEN_ENV).is_ok_and(|t| !t.trim().is_empty());
    match std::env::var_os(TOKEN_FILE_ENV) {
        Some(path) if !has_token && !path.is_empty() => {
            let t = maxent_proto::serving::read_token_file(std::path::Path::new(&path))?;
            std::env::set_var(maxent_proto::serving::TOKEN_ENV, t);
            Ok(())
        }
        _ => Ok(()),
    }
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// The cluster on this host: replay, learner and N actors as processes on shared memory.
    Up(up_cmd::UpArgs),
    /// Train SAC in one process (in-process replay), write a run directory, evaluate.
    Train(train_cmd::TrainCmd),
    /// An actor: steps environments and ships transitions to the replay service (buffered,
    /// retried, nothing lost while the service is away).
    Actor(maxent_actor::ActorConfig),
    /// The learner: samples from replay, runs SAC, broadcasts policy weights to actors.
    Learner(learner_cmd::LearnerArgs),
    /// The replay service: tables of transitions over gRPC and shared memory, durable.
    Replay(maxent_replay::process::ReplayProcessConfig),
    /// Serve a trained policy from a checkpoint: PolicyService (batched Act, GetSpec,
    /// StreamWeights) and LearnerService Info, until SIGINT/SIGTERM.
    Serve(serve_cmd::ServeArgs),
    /// Evaluate a checkpoint's deterministic policy on any env (built in, gym:ID, grpc://):
    /// returns and lengths of N episodes.
    Eval(eval_cmd::EvalArgs),
    /// Ask a policy server for actions (one Act call) and print them.
    Act(serve_cmd::ActArgs),
    /// What the replay service and the learner are doing (their Info RPCs); non-zero exit when
    /// one does not answer.
    Status(status_cmd::StatusArgs),
    /// Drive an environment (built in, gym:ID or grpc://) from stdin, to check it against a
    /// reference; list the built-in ones.
    Env {
        #[command(subcommand)]
        cmd: env_cmd::EnvCmd,
    },
    /// Ask a maxent server's gRPC health service whether it is SERVING (exit 0) or not (1).
    Health(health_cmd::HealthArgs),
    /// Benchmarks (one JSON line per measurement with --json).
    Bench {
        #[command(subcommand)]
        cmd: bench::BenchCmd,
    },
    /// Multi-armed bandit experiments: the 10-armed testbed and Bernoulli regret.
    Bandit {
        #[command(subcommand)]
        cmd: bandit::BanditCmd,
    },
    /// Tabular maximum-entropy inverse RL (Ziebart's MaxEnt IRL, causal and non-causal).
    Irl {
        #[command(subcommand)]
        cmd: irl_cmd::IrlCmd,
    },
    /// The reward learner of inverse RL: an AIRL-style discriminator trained on expert demos
    /// against the agent's transitions in replay, publishing the reward network with versions
    /// to the learner (`maxent learner --reward`, `maxent up --irl`).
    Reward(maxent_learner::reward_learner::RewardConfig),
    /// Expert demonstrations from a trained policy: record them to a safetensors file, inspect
    /// one.
    Demos {
        #[command(subcommand)]
        cmd: demos_cmd::DemosCmd,
    },
    /// Bearer tokens for the servers' --auth-token-file, MAXENT_AUTH_TOKEN and the env host.
    Token {
        #[command(subcommand)]
        cmd: TokenCmd,
    },
}

#[derive(Subcommand, Debug)]
enum TokenCmd {
    /// Print a fresh random token (32 bytes from the kernel's CSPRNG, 64 hex digits), e.g.
    /// `maxent token new > deploy/token && chmod 600 deploy/token`.
    New,
}

/// glibc's malloc serves blocks from 128 KiB up with fresh `mmap`s and gives freed memory at
/// the top of the heap back to the kernel. A SAC update allocates and frees dozens of
/// activation-sized tensors (256 KiB for a 256-wide layer at batch 256), so every one of them
/// was page-faulted in and zeroed by the kernel again: about a fifth of `bench sac`'s time.
/// Serving blocks up to 32 MiB (glibc's maximum) from the heap and trimming only above 512 MiB
/// keeps those pages mapped; the process holds on to what it has freed, up to that much.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; it is called before any other thread
    // exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
    }
}

fn main() {
    // candle's CPU matmul is several times faster on one thread for these network sizes; the
    // default run must be the fast one. An explicit RAYON_NUM_THREADS wins.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    keep_freed_memory();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        // Colour only on a terminal: logs in files and containers stay plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    export_globals(&cli);
    if let Err(e) = token_from_file() {
        eprintln!("error: {e}");
        std::process::exit(2);
    }
    let result = match cli.cmd {
        Cmd::Train(args) => train_cmd::run(args),
        Cmd::Up(args) => up_cmd::run(args),
        Cmd::Env { cmd } => env_cmd::run(cmd),
        Cmd::Replay(args) => replay_cmd::run(args),
        Cmd::Status(args) => status_cmd::run(args),
        Cmd::Actor(args) => actor_cmd::run(args),
        Cmd::Learner(args) => learner_cmd::run(args),
        Cmd::Health(args) => health_cmd::run(args),
        Cmd::Bench { cmd } => bench::run(cmd),
        Cmd::Serve(args) => serve_cmd::run(args),
        Cmd::Act(args) => serve_cmd::run_act(args),
        Cmd::Eval(args) => eval_cmd::run(args),
        Cmd::Bandit { cmd } => bandit::run(cmd),
        Cmd::Irl { cmd } => irl_cmd::run(cmd),
        Cmd::Demos { cmd } => demos_cmd::run(cmd),
        Cmd::Reward(args) => reward_cmd::run(args),
        Cmd::Token { cmd: TokenCmd::New } => maxent_proto::serving::new_token()
            .map(|t| println!("{t}"))
            .map_err(|e| anyhow::anyhow!("cannot read /dev/urandom: {e}")),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
