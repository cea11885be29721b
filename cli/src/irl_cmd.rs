//! `maxent irl`: tabular maximum-entropy inverse RL experiments. The computation is
//! `maxent_core::irl`; this module parses flags, runs the gridworld experiment, prints progress
//! and the metrics (and a JSON line), and writes the true and recovered reward heatmaps.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use maxent_core::irl::{
    empirical_occupancy, evaluate, learn_reward, occupancy, sample_demos, soft_value_iteration,
    Backward, Features, LearnConfig, LinearReward, MlpReward, Optimizer, RewardModel, SoftConfig,
    TabularMdp,
};
use maxent_core::rng::Rng;
use serde::Serialize;

/// The tabular IRL experiments.
#[derive(Subcommand, Debug)]
pub enum IrlCmd {
    /// Learn a state reward on a slippery gridworld from demos of a soft-optimal expert.
    ///
    /// The true reward is one N(0,1) draw per cell (from --seed); the expert is the causal
    /// soft-optimal policy for it (temperature --temperature); demos are sampled from the
    /// expert with the slip dynamics, or --exact-expert uses its exact visitation frequencies.
    /// The learned reward is linear on one-hot state features (or an MLP on them), fitted by
    /// MaxEnt IRL (gradient = expert minus expected visitation). Metrics: visitation/feature
    /// gap ‖D_E − D_θ‖∞; Pearson correlation of true vs learned state rewards (the reward is
    /// identifiable only up to a constant, which Pearson ignores); normalized return = (J(π_L) −
    /// J(random)) / (J(expert) − J(random)) where π_L is the soft-optimal policy of the learned
    /// reward, "expert" the soft-optimal policy of the true reward (same temperature), random
    /// the uniform policy, all returns exact under the true reward; EVD = J(expert) − J(π_L).
    Gridworld(GridworldArgs),
}

/// The reward model to learn.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum RewardKind {
    /// θ·φ(s): one weight per cell.
    Linear,
    /// A one-hidden-layer tanh MLP on the one-hot state features.
    Mlp,
}

/// The optimiser.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum OptimizerKind {
    /// L-BFGS(10) with Armijo backtracking on the MaxEnt dual.
    Lbfgs,
    /// Adam with --lr.
    Adam,
}

/// Flags of `maxent irl gridworld`.
#[derive(Args, Debug)]
pub struct GridworldArgs {
    /// Side of the square grid (states = size²).
    #[arg(long, default_value_t = 5)]
    pub size: usize,
    /// Probability that a move is replaced by one drawn uniformly from all 5 actions.
    #[arg(long, default_value_t = 0.2)]
    pub slip: f64,
    /// Horizon H: decisions at t = 0..=H.
    #[arg(long, default_value_t = 20)]
    pub horizon: usize,
    /// Discount γ in [0, 1].
    #[arg(long, default_value_t = 1.0)]
    pub gamma: f64,
    /// Entropy temperature α of the expert and of the learner's soft VI.
    #[arg(long, default_value_t = 1.0)]
    pub temperature: f64,
    /// Number of sampled expert demonstrations (ignored with --exact-expert).
    #[arg(long, default_value_t = 10_000)]
    pub demos: usize,
    /// Fit the expert's exact visitation frequencies instead of sampled demos.
    #[arg(long)]
    pub exact_expert: bool,
    /// Seed of every random draw (true reward, demos, MLP init).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Iteration cap.
    #[arg(long, default_value_t = 1000)]
    pub iters: usize,
    /// Stop when the visitation gap ‖D_E − D_θ‖∞ is below this.
    #[arg(long, default_value_t = 1e-4)]
    pub tol: f64,
    /// L2 weight on the reward parameters (0: none).
    #[arg(long, default_value_t = 0.0)]
    pub l2: f64,
    /// Reward model.
    #[arg(long, value_enum, default_value_t = RewardKind::Linear)]
    pub reward: RewardKind,
    /// Hidden width of the MLP reward.
    #[arg(long, default_value_t = 16)]
    pub hidden: usize,
    /// Optimiser.
    #[arg(long, value_enum, default_value_t = OptimizerKind::Lbfgs)]
    pub optimizer: OptimizerKind,
    /// Adam learning rate.
    #[arg(long, default_value_t = 0.05)]
    pub lr: f64,
    /// Output directory for the heatmaps and metrics.json (default:
    /// runs/irl-gridworld-sSEED-UNIXTIME).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print the metrics as one JSON object on the last line of stdout.
    #[arg(long)]
    pub json: bool,
}

/// The JSON summary line, in this key order.
#[derive(Serialize, Debug)]
struct Summary {
    iterations: usize,
    visitation_gap_inf: f64,
    pearson: f64,
    normalized_return: f64,
    evd: f64,
}

/// Runs an IRL subcommand.
pub fn run(cmd: IrlCmd) -> Result<()> {
    match cmd {
        IrlCmd::Gridworld(a) => gridworld(a),
    }
}

fn gridworld(a: GridworldArgs) -> Result<()> {
    if a.size == 0 {
        bail!("--size must be at least 1");
    }
    if !(0.0..=1.0).contains(&a.slip) {
        bail!("--slip must be in [0, 1], got {}", a.slip);
    }
    if a.horizon == 0 {
        bail!("--horizon must be at least 1");
    }
    if !a.exact_expert && a.demos == 0 {
        bail!("--demos must be at least 1 (or pass --exact-expert)");
    }
    if a.reward == RewardKind::Mlp && a.hidden == 0 {
        bail!("--hidden must be at least 1");
    }
    let soft = SoftConfig {
        horizon: a.horizon,
        gamma: a.gamma,
        temperature: a.temperature,
    };
    soft.validate().context("invalid flags")?;
    let mdp = TabularMdp::gridworld(a.size, a.slip).context("invalid flags")?;
    let (ns, na) = (mdp.n_states, mdp.n_actions);
    let mut rng = Rng::seed(a.seed);
    let theta: Vec<f64> = (0..ns).map(|_| rng.normal()).collect();
    let r_true = per_action(&theta, na);
    let expert = soft_value_iteration(&mdp, &r_true, &soft, Backward::Causal)?;
    let d_e = if a.exact_expert {
        occupancy(&mdp, &expert.policy, soft.gamma).state_action
    } else {
        let mut demo_rng = rng.fork(1);
        let demos = sample_demos(&mdp, &expert.policy, a.demos, &mut demo_rng);
        empirical_occupancy(&mdp, &demos, soft.gamma)?
    };
    let features = Features::one_hot_states(ns, na);
    let mut model: Box<dyn RewardModel> = match a.reward {
        RewardKind::Linear => Box::new(LinearReward::zeros(ns)),
        RewardKind::Mlp => Box::new(MlpReward::new(ns, a.hidden, &mut rng.fork(2))),
    };
    let cfg = LearnConfig {
        soft,
        max_iters: a.iters,
        tol: a.tol,
        l2: a.l2,
        optimizer: match a.optimizer {
            OptimizerKind::Lbfgs => Optimizer::Lbfgs { memory: 10 },
            OptimizerKind::Adam => Optimizer::Adam { lr: a.lr },
        },
    };
    let source = if a.exact_expert {
        "exact expert occupancy".to_string()
    } else {
        format!("{} sampled demos", a.demos)
    };
    println!(
        "irl gridworld {0}x{0}, slip {1}, H={2}, γ={3}, α={4}, seed {5}: {6}, {7:?} reward, {8:?}",
        a.size, a.slip, a.horizon, a.gamma, a.temperature, a.seed, source, a.reward, a.optimizer
    );
    let mut last = (0, f64::NAN, f64::NAN);
    let result = learn_reward(
        &mdp,
        &features,
        &d_e,
        model.as_mut(),
        &cfg,
        &mut |it, gap, f| {
            if it % 100 == 0 {
                println!("iter {it:>5}  visitation gap {gap:.3e}  dual objective {f:.9}");
            }
            last = (it, gap, f);
        },
    )?;
    if last.0 % 100 != 0 {
        println!(
            "iter {:>5}  visitation gap {:.3e}  dual objective {:.9}",
            last.0, last.1, last.2
        );
    }
    let learned = model.rewards(&features);
    let m = evaluate(&mdp, &features, &soft, &r_true, &learned, &d_e)?;
    println!(
        "{} after {} iterations ({} evaluations)",
        if result.converged {
            "converged"
        } else {
            "stopped"
        },
        result.iterations,
        result.evaluations
    );
    println!(
        "feature-expectation gap ‖μ_E − μ_θ‖∞   {:.3e}",
        m.feature_gap_inf
    );
    println!(
        "visitation gap ‖D_E − D_θ‖∞          {:.3e}",
        m.visitation_gap_inf
    );
    println!("Pearson(true, learned state reward)  {:.6}", m.pearson);
    println!(
        "normalized true return               {:.6}  (J learned {:.4}, soft-optimal expert {:.4}, uniform random {:.4}; hard-optimal {:.4})",
        m.normalized_return, m.j_learned, m.j_expert, m.j_random, m.j_optimal
    );
    println!(
        "EVD (soft-optimal expert − soft-optimal for learned reward) {:.4e}; with hard-optimal policies {:.4e}",
        m.evd, m.evd_optimal
    );

    let out = a.out.clone().unwrap_or_else(|| {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        PathBuf::from(format!("runs/irl-gridworld-s{}-{t}", a.seed))
    });
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    // Both maps are standardised (z-scores) and share one colour scale: the reward is
    // identifiable only up to a constant (and we compare shapes), so raw levels mean nothing.
    let learned_s: Vec<f64> = learned.iter().step_by(na).copied().collect();
    let (zt, zl) = (standardise(&theta), standardise(&learned_s));
    let scale = zt.iter().chain(&zl).map(|v| v.abs()).fold(1e-12, f64::max);
    let true_png = out.join("irl_true_reward.png");
    let learned_png = out.join("irl_learned_reward.png");
    heatmap(&true_png, "true reward", a.size, &zt, scale)?;
    heatmap(&learned_png, "learned reward", a.size, &zl, scale)?;
    let summary = Summary {
        iterations: result.iterations,
        visitation_gap_inf: m.visitation_gap_inf,
        pearson: m.pearson,
        normalized_return: m.normalized_return,
        evd: m.evd,
    };
    let record = serde_json::json!({
        "size": a.size, "slip": a.slip, "horizon": a.horizon, "gamma": a.gamma,
        "temperature": a.temperature, "seed": a.seed, "exact_expert": a.exact_expert,
        "demos": if a.exact_expert { 0 } else { a.demos },
        "iterations": result.iterations, "evaluations": result.evaluations,
        "converged": result.converged,
        "visitation_gap_inf": m.visitation_gap_inf, "feature_gap_inf": m.feature_gap_inf,
        "pearson": m.pearson, "normalized_return": m.normalized_return, "evd": m.evd,
        "evd_optimal": m.evd_optimal, "j_expert": m.j_expert, "j_learned": m.j_learned,
        "j_random": m.j_random, "j_optimal": m.j_optimal,
        "true_reward": theta, "learned_reward": learned_s,
    });
    let metrics_path = out.join("metrics.json");
    std::fs::write(&metrics_path, format!("{record}\n"))
        .with_context(|| format!("writing {}", metrics_path.display()))?;
    println!(
        "wrote {} and {} (z-scored, shared colour scale ±{scale:.2}: blue low, red high) and {}",
        true_png.display(),
        learned_png.display(),
        metrics_path.display()
    );
    if a.json {
        println!("{}", serde_json::to_string(&summary)?);
    }
    Ok(())
}

fn per_action(theta: &[f64], na: usize) -> Vec<f64> {
    theta
        .iter()
        .flat_map(|&r| std::iter::repeat_n(r, na))
        .collect()
}

fn standardise(x: &[f64]) -> Vec<f64> {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    let sd = (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / n).sqrt();
    let sd = if sd > 0.0 { sd } else { 1.0 };
    x.iter().map(|v| (v - m) / sd).collect()
}

/// Writes a `size × size` heatmap of `values` (row-major, row 0 on top): blue (−scale) –
/// white (0) – red (+scale), the value in each cell, a colour bar.
fn heatmap(path: &Path, title: &str, size: usize, values: &[f64], scale: f64) -> Result<()> {
    use maxent_learner::plot::{ColourScale, Heatmap};
    Heatmap {
        scale: ColourScale::Diverging { limit: scale },
        colour_bar_label: "reward (z-score)".into(),
        ..Heatmap::new(title, size, size, values.to_vec())
    }
    .write(path)?;
    Ok(())
}
