//! `maxent eval`: a checkpoint's deterministic policy on any env (built in, `gym:ID` or
//! `grpc://`), as rl-zoo's `enjoy.py` evaluates a saved agent: N episodes, copy i reset from
//! seed `--seed + i`, stepped together; per-episode returns and lengths, then a summary line.

use anyhow::{bail, Context, Result};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// A run directory (its checkpoint.safetensors) or a checkpoint file.
    #[arg(long)]
    checkpoint: PathBuf,
    /// The env to evaluate on (default: the one the checkpoint was trained on).
    #[arg(long)]
    env: Option<String>,
    /// Episodes (one per copy of the env, stepped together).
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Seed of the first episode's reset; episode i uses seed + i.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print one JSON line (the summary) instead of text.
    #[arg(long)]
    json: bool,
    /// Write the first episode as an animated GIF (remote envs that render `rgb_array`; the
    /// built-in ones do not render).
    #[arg(long)]
    video: Option<PathBuf>,
    /// Keep every Nth frame of the video.
    #[arg(long, default_value_t = 2)]
    video_every: usize,
    /// Frames per second the GIF plays at (before --video-every thins them).
    #[arg(long, default_value_t = 30)]
    fps: u32,
}

pub fn run(a: EvalArgs) -> Result<()> {
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let loaded = crate::serve_cmd::load_policy(&a.checkpoint)?;
    let env = crate::serve_cmd::env_to_run(a.env, loaded.env, &a.checkpoint)?;
    if let Some(path) = &a.video {
        record_video(
            &loaded.sac,
            &env,
            a.seed,
            path,
            a.video_every.max(1),
            a.fps.max(1),
        )?;
    }
    let mut evaluator = maxent_learner::Evaluator::new(&env, a.episodes);
    let (obs, act) = evaluator.spaces()?;
    if obs.flat_dim() != loaded.sac.obs_dim() || act.flat_dim() != loaded.sac.act_dim() {
        bail!(
            "the policy takes {} observation values and gives {} action values, but {env} has \
             {} and {}",
            loaded.sac.obs_dim(),
            loaded.sac.act_dim(),
            obs.flat_dim(),
            act.flat_dim()
        );
    }
    let r = evaluator
        .evaluate(&loaded.sac, a.seed)
        .with_context(|| format!("evaluating on {env}"))?;
    let summary = serde_json::json!({
        "env": env, "checkpoint": a.checkpoint.display().to_string(),
        "updates": loaded.sac.updates(), "episodes": r.returns.len(), "seed": a.seed,
        "return_mean": r.mean, "return_std": r.std, "length_mean": r.mean_length,
        "returns": r.returns, "lengths": r.lengths,
    });
    if a.json {
        println!("{summary}");
    } else {
        for (i, (ret, len)) in r.returns.iter().zip(&r.lengths).enumerate() {
            println!(
                "episode {i} (seed {}): return {ret:.1}, {len} steps",
                a.seed + i as u64
            );
        }
        println!(
            "{env}: {} episodes, return {:.1} ± {:.1}, length {:.0} (deterministic policy after {} updates)",
            r.returns.len(),
            r.mean,
            r.std,
            r.mean_length,
            loaded.sac.updates()
        );
    }
    Ok(())
}

/// Runs one deterministic episode (reset from `seed`, the evaluation's first) on a rendering
/// copy of `env` and writes its frames to `path` as an animated GIF.
fn record_video(
    sac: &maxent_core::sac::Sac,
    env: &str,
    seed: u64,
    path: &std::path::Path,
    every: usize,
    fps: u32,
) -> Result<()> {
    let mut opts = maxent_proto::envs::EnvOptions::from_env()?;
    opts.render = true;
    let mut e = maxent_proto::envs::open(env, 1, &opts)?;
    let mut obs = e.reset(&[seed])?;
    let mut frames = Vec::new();
    let mut rng = maxent_core::rng::Rng::seed(seed);
    let mut ret = 0.0f64;
    for t in 0.. {
        if t % every == 0 {
            match e.render(0)? {
                Some(f) => frames.push(f),
                None => bail!(
                    "{env} does not render frames (the built-in envs do not; a gym: or grpc:// \
                     env with render_mode rgb_array does)"
                ),
            }
        }
        let s = e.step(&sac.act(&obs, true, &mut rng)?)?;
        ret += s.rewards[0] as f64;
        if s.done(0) {
            break;
        }
        obs = s.obs;
    }
    let first = &frames[0];
    let (w, h) = (first.width, first.height);
    // Wide frames are halved (a box filter) to keep the file small.
    let half = w > 320;
    let (ow, oh) = if half { (w / 2, h / 2) } else { (w, h) };
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let delay = ((100 * every as u32) / fps).max(2) as u16;
    let mut gif = maxent_learner::gif::GifWriter::new(
        std::io::BufWriter::new(file),
        ow as u16,
        oh as u16,
        delay,
    )?;
    for f in &frames {
        if (f.width, f.height) != (w, h) {
            bail!("frame sizes changed mid-episode");
        }
        let rgb = if half {
            halve(&f.rgb, w, h)
        } else {
            f.rgb.clone()
        };
        gif.frame(&rgb)?;
    }
    gif.finish()?;
    eprintln!(
        "wrote {} ({} frames of {ow}×{oh}, one episode, return {ret:.1})",
        path.display(),
        frames.len()
    );
    Ok(())
}

/// `w × h` RGB halved in each direction by averaging 2 × 2 blocks.
fn halve(rgb: &[u8], w: usize, h: usize) -> Vec<u8> {
    let (ow, oh) = (w / 2, h / 2);
    let mut out = Vec::with_capacity(ow * oh * 3);
    for y in 0..oh {
        for x in 0..ow {
            for c in 0..3 {
                let at = |yy: usize, xx: usize| rgb[(yy * w + xx) * 3 + c] as u32;
                let s = at(2 * y, 2 * x)
                    + at(2 * y, 2 * x + 1)
                    + at(2 * y + 1, 2 * x)
                    + at(2 * y + 1, 2 * x + 1);
                out.push(((s + 2) / 4) as u8);
            }
        }
    }
    out
}
