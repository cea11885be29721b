//! `maxent bench`: throughput measurements, one JSON line each with `--json`.
//!
//! `sac`: SAC updates per second at Pendulum's dimensions (obs 3, action 1), batch 256,
//! 256-256 networks, from a replay table of random transitions; the GFLOP/s those updates
//! achieve (matmul FLOPs counted from the layer shapes) and, for reference, the GFLOP/s of a
//! plain 256×256×256 matmul on the same thread (candle's, and gemm called directly), one window
//! of each in every round, with the update's fraction of it round by round. `--autograd` adds the same update with
//! candle's autograd computing the gradients, the evidence for the hand-written backward passes.

use anyhow::Result;
use candle_core::{Device, Tensor};
use maxent_core::batch::{Batch, BatchSpec, Transition};
use maxent_core::rng::Rng;
use maxent_core::sac::{Sac, SacConfig};
use maxent_core::space::Space;
use maxent_replay::Table;
use std::time::Instant;

#[derive(clap::Subcommand, Debug)]
pub enum BenchCmd {
    /// SAC update throughput and achieved GFLOP/s against a plain matmul.
    Sac(SacBenchArgs),
    /// Replay service insert/sample throughput and latency over shm and gRPC, and snapshot time.
    Replay(crate::bench_replay::ReplayBenchArgs),
    /// Cluster plumbing with real processes: env steps/s collected by 1, 2, 4, 8 actors and
    /// weight broadcast latency to every actor over shm and gRPC.
    Cluster(crate::bench_cluster::ClusterBenchArgs),
    /// PolicyService Act throughput and latency with 1, 16 and 64 concurrent clients.
    Act(crate::bench_act::ActBenchArgs),
    /// Env steps/s through the environment protocol (1, 2, 4 actor processes; K = 1, 8, 32
    /// copies per session) next to the raw gymnasium.vector rate.
    Env(crate::bench_env::EnvBenchArgs),
}

#[derive(clap::Args, Debug)]
pub struct SacBenchArgs {
    /// Print one JSON line.
    #[arg(long)]
    json: bool,
    /// Batch size.
    #[arg(long, default_value_t = 256)]
    batch: usize,
    /// Hidden width (two hidden layers).
    #[arg(long, default_value_t = 256)]
    hidden: usize,
    /// Measurement windows; the median window is reported.
    #[arg(long, default_value_t = 5)]
    windows: usize,
    /// Updates per window.
    #[arg(long, default_value_t = 200)]
    updates: usize,
    /// Skip the comparison runs on two threads (the twin critics on two threads, and the
    /// overlapped update: the policy's gradient beside the critics').
    #[arg(long)]
    one_thread: bool,
    /// Also time the same update with candle's autograd computing the gradients instead of
    /// the hand-written backward passes (one thread; windows alternate with the others).
    #[arg(long)]
    autograd: bool,
}

pub fn run(cmd: BenchCmd) -> Result<()> {
    match cmd {
        BenchCmd::Sac(a) => bench_sac(a),
        BenchCmd::Replay(a) => crate::bench_replay::run(a),
        BenchCmd::Cluster(a) => crate::bench_cluster::run(a),
        BenchCmd::Act(a) => crate::bench_act::run(a),
        BenchCmd::Env(a) => crate::bench_env::run(a),
    }
}

/// The `p` quantile (nearest rank) of ascending `sorted`; NaN when empty.
pub fn percentile<T: Copy + Into<f64>>(sorted: &[T], p: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        n => sorted[((n - 1) as f64 * p).round() as usize].into(),
    }
}

/// A loopback port that was free a moment ago.
pub fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(|a, b| a.total_cmp(b));
    xs[xs.len() / 2]
}

/// Matmul FLOPs of one continuous SAC update (see `ContinuousSac::update`).
fn sac_update_flops(obs: usize, act: usize, hidden: usize, batch: usize) -> f64 {
    let b = batch as f64;
    let mm = |i: usize, o: usize| 2.0 * b * i as f64 * o as f64;
    let layers = |inp: usize, out: usize| vec![(inp, hidden), (hidden, hidden), (hidden, out)];
    let actor = layers(obs, 2 * act);
    let critic = layers(obs + act, 1);
    let fwd = |l: &[(usize, usize)]| l.iter().map(|&(i, o)| mm(i, o)).sum::<f64>();
    // Parameter gradients (plus the bias column sums) and the gradient to each layer's input.
    let dparams = |l: &[(usize, usize)]| l.iter().map(|&(i, o)| mm(i, o) + mm(1, o)).sum::<f64>();
    let dinputs_hidden =
        |l: &[(usize, usize)]| l.iter().skip(1).map(|&(i, o)| mm(i, o)).sum::<f64>();
    let dinputs_all = |l: &[(usize, usize)]| l.iter().map(|&(i, o)| mm(i, o)).sum::<f64>();
    2.0 * fwd(&actor)                                        // π on s and on s′
        + 2.0 * fwd(&critic)                                 // target critics on s′
        + 2.0 * (fwd(&critic) + dparams(&critic) + dinputs_hidden(&critic)) // critic step
        + 2.0 * (fwd(&critic) + dinputs_all(&critic))        // critics on (s, a~π), ∂/∂a
        + dparams(&actor) + dinputs_hidden(&actor) // policy step
}

fn bench_sac(a: SacBenchArgs) -> Result<()> {
    let dev = Device::Cpu;
    let mut rng = Rng::seed(0);
    let cfg = SacConfig {
        batch_size: a.batch,
        hidden: vec![a.hidden, a.hidden],
        ..Default::default()
    };
    let obs_space = Space::uniform_box(3, -8.0, 8.0);
    let act_space = Space::uniform_box(1, -2.0, 2.0);
    let mut sac = Sac::new(cfg, &obs_space, &act_space, &mut rng, &dev)?;
    let spec = BatchSpec {
        obs_dim: 3,
        act_dim: 1,
    };
    let mut table = Table::new("bench", spec, 10_000);
    let mut b = Batch::with_capacity(spec, 10_000);
    for _ in 0..10_000 {
        let th = rng.uniform_in(-std::f64::consts::PI, std::f64::consts::PI) as f32;
        b.push(&Transition {
            obs: vec![th.cos(), th.sin(), rng.uniform_in(-8.0, 8.0) as f32],
            action: vec![rng.uniform_in(-2.0, 2.0) as f32],
            reward: -th * th,
            next_obs: vec![th.cos(), th.sin(), rng.uniform_in(-8.0, 8.0) as f32],
            terminated: false,
            truncated: false,
            actor_id: 0,
            episode_id: 0,
            policy_version: 0,
        });
    }
    table.insert(&b)?;
    let mut sample = Batch::default();
    for _ in 0..20 {
        table.sample_uniform(a.batch, &mut rng, &mut sample)?;
        sac.update(&sample, &mut rng)?;
    }
    // Windows alternate between twin critics on two threads and everything on one thread, so
    // both see the same machine state.
    #[derive(Clone, Copy, PartialEq)]
    enum Mode {
        TwoThreads,
        Overlap,
        OneThread,
        Autograd,
    }
    let mut modes = vec![Mode::OneThread];
    if !a.one_thread {
        modes.insert(0, Mode::TwoThreads);
        modes.insert(1, Mode::Overlap);
    }
    if a.autograd {
        modes.push(Mode::Autograd);
    }
    let mut rates = Vec::new();
    let mut rates_ov = Vec::new();
    let mut rates_1t = Vec::new();
    let mut rates_ag = Vec::new();
    // The roofline: a plain 256³ matmul on the same thread, one window of it in every round
    // beside the update windows (the machine's speed drifts between rounds): candle's
    // `matmul`, which zero-fills its output first, and `nn::matmul`, gemm called directly
    // without the fill, the kernel the update's layers run on.
    let x = Tensor::from_vec(rng.normal_vec_f32(256 * 256), (256, 256), &dev)?;
    let y = Tensor::from_vec(rng.normal_vec_f32(256 * 256), (256, 256), &dev)?;
    let mm_window = |direct: bool| -> Result<f64> {
        let n = 1000;
        let t = Instant::now();
        for _ in 0..n {
            if direct {
                std::hint::black_box(maxent_core::nn::matmul(&x, &y)?);
            } else {
                std::hint::black_box(x.matmul(&y)?);
            }
        }
        Ok(n as f64 * 2.0 * 256f64.powi(3) / t.elapsed().as_secs_f64() / 1e9)
    };
    let (mut mm_rates, mut gemm_rates) = (Vec::new(), Vec::new());
    for _ in 0..a.windows.max(1) {
        mm_rates.push(mm_window(false)?);
        gemm_rates.push(mm_window(true)?);
        for &mode in &modes {
            let out = match mode {
                Mode::TwoThreads => &mut rates,
                Mode::Overlap => &mut rates_ov,
                Mode::OneThread => &mut rates_1t,
                Mode::Autograd => &mut rates_ag,
            };
            sac.set_parallel(matches!(mode, Mode::TwoThreads | Mode::Overlap));
            sac.set_overlap(mode == Mode::Overlap);
            let t = Instant::now();
            for _ in 0..a.updates {
                table.sample_uniform(a.batch, &mut rng, &mut sample)?;
                if mode == Mode::Autograd {
                    sac.update_autograd(&sample, &mut rng)?;
                } else {
                    sac.update(&sample, &mut rng)?;
                }
            }
            out.push(a.updates as f64 / t.elapsed().as_secs_f64());
        }
    }
    let ups_1t = median(rates_1t.clone());
    let ups_2t = (!a.one_thread).then(|| median(rates.clone()));
    let ups_ov = (!a.one_thread).then(|| median(rates_ov.clone()));
    let ups_ag = a.autograd.then(|| median(rates_ag.clone()));
    // The headline number is the default schedule: one thread.
    let ups = ups_1t;
    let flops = sac_update_flops(3, 1, a.hidden, a.batch);
    let gflops = ups * flops / 1e9;

    // The fraction of the roofline, round by round (each update window against the matmul
    // windows of its own round), then the median.
    let fraction = |reference: &[f64]| {
        median(
            rates_1t
                .iter()
                .zip(reference)
                .map(|(u, m)| u * flops / 1e9 / m)
                .collect(),
        )
    };
    let (roofline, roofline_gemm) = (fraction(&mm_rates), fraction(&gemm_rates));
    let mm = median(mm_rates.clone());
    let gemm = median(gemm_rates.clone());
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_default();
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "bench": "sac", "batch": a.batch, "hidden": a.hidden,
                "updates_per_s": ups, "gflops": gflops, "matmul_gflops": mm,
                "gemm_gflops": gemm, "roofline_fraction": roofline,
                "roofline_fraction_gemm": roofline_gemm,
                "windows_matmul_gflops": mm_rates, "windows_gemm_gflops": gemm_rates,
                "updates_per_s_2critic_threads": ups_2t,
                "updates_per_s_overlap": ups_ov,
                "windows_updates_per_s_overlap": rates_ov,
                "updates_per_s_autograd": ups_ag,
                "gflops_autograd": ups_ag.map(|u| u * flops / 1e9),
                "windows_updates_per_s_autograd": rates_ag,
                "mflop_per_update": flops / 1e6,
                "windows_updates_per_s": rates_1t, "windows_updates_per_s_2critic_threads": rates,
                "rayon_num_threads": threads,
            })
        );
    } else {
        println!(
            "SAC update: {ups:.1} updates/s on one thread = {gflops:.1} GFLOP/s (batch {}, {}-{} nets, \
             {:.0} MFLOP/update, median of {} windows); with the twin critics on two threads: {}; \
             overlapped (the policy's gradient beside the critics'): {}; through candle's \
             autograd: {}; plain 256³ matmul: {mm:.1} GFLOP/s on one thread (gemm without the \
             zero fill: {gemm:.1}), the update at {:.0}% of it ({:.0}% of the direct gemm; \
             medians of the rounds' ratios)",
            a.batch,
            a.hidden,
            a.hidden,
            flops / 1e6,
            rates_1t.len(),
            ups_2t.map_or("not measured".to_string(), |u| format!("{u:.1} updates/s")),
            ups_ov.map_or("not measured".to_string(), |u| format!("{u:.1} updates/s")),
            ups_ag.map_or("not measured (--autograd)".to_string(), |u| format!(
                "{u:.1} updates/s = {:.1} GFLOP/s",
                u * flops / 1e9
            )),
            100.0 * roofline,
            100.0 * roofline_gemm,
        );
    }
    Ok(())
}
