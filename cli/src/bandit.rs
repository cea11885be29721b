//! `maxent bandit`: the exploration experiments — Sutton & Barto's 10-armed testbed and the
//! Bernoulli regret experiment against the Lai–Robbins and UCB1 bounds. The computation is
//! `maxent_core::explore::bandit`; this module parses flags, prints a table (or JSON lines)
//! and writes the PNG plots.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Result};
use clap::{Args, Subcommand};
use maxent_core::explore::bandit::{
    bernoulli_strategies, epsilon_greedy_exploration_regret, lai_robbins_bound,
    lai_robbins_constant, run_bernoulli, run_testbed, standard_bernoulli_means, testbed_strategies,
    ucb1_regret_bound, BernoulliConfig, RegretCurve, TestbedConfig, TestbedCurve,
};
use maxent_core::explore::{EpsilonSchedule, StrategySpec};
use serde::ser::SerializeMap;
use serde::Serialize;

use maxent_learner::plot::{line_plot, line_plot_with, PlotOptions, Series};

/// The bandit experiments.
#[derive(Subcommand, Debug)]
pub enum BanditCmd {
    /// The 10-armed Gaussian testbed (Sutton & Barto §2.3): q*(a) ~ N(0,1), rewards
    /// N(q*(a),1). Prints the mean reward and % optimal action over the last 100 steps per
    /// strategy and plots both learning curves.
    Testbed(TestbedArgs),
    /// Cumulative regret on Bernoulli arms per strategy, next to the Lai–Robbins lower bound
    /// and the UCB1 upper bound (Auer et al. 2002); printed and plotted.
    Bernoulli(BernoulliArgs),
}

/// Flags of `maxent bandit testbed`.
#[derive(Args, Debug)]
pub struct TestbedArgs {
    /// Independent bandit tasks to average over.
    #[arg(long, default_value_t = 2000)]
    pub runs: usize,
    /// Pulls per task.
    #[arg(long, default_value_t = 1000)]
    pub steps: usize,
    /// Arms per task.
    #[arg(long, default_value_t = 10)]
    pub arms: usize,
    /// A strategy as `name[:key=value,...]`, e.g. `ucb:c=2` or `epsilon_greedy:epsilon=0.01`;
    /// repeat the flag for several. Names: greedy, epsilon_greedy, ucb, thompson_beta,
    /// thompson_gaussian, sw_ucb. Default: greedy, ε=0.01, ε=0.1, ucb c=2, thompson_gaussian,
    /// sw_ucb.
    #[arg(long = "strategy", value_name = "SPEC")]
    pub strategies: Vec<StrategySpec>,
    /// Seed of every random draw; the same seed gives the same numbers.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (0: all cores). The numbers do not depend on it.
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Print one JSON object per strategy on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Directory for the PNG plots (created if missing).
    #[arg(long, value_name = "DIR", default_value = "runs/bandit")]
    pub out: PathBuf,
    /// Do not write the PNG plots.
    #[arg(long)]
    pub no_plot: bool,
}

/// Flags of `maxent bandit bernoulli`.
#[derive(Args, Debug)]
pub struct BernoulliArgs {
    /// The arms' success probabilities, comma-separated. Default: 0.1,0.2,…,0.9,0.95.
    #[arg(long, value_delimiter = ',', value_name = "P,P,...")]
    pub arms: Vec<f64>,
    /// Pulls per run, T.
    #[arg(long, default_value_t = 10_000)]
    pub horizon: usize,
    /// Independent runs to average over.
    #[arg(long, default_value_t = 500)]
    pub runs: usize,
    /// A strategy as `name[:key=value,...]`, e.g. `ucb` (UCB1) or `thompson_beta`; repeat
    /// the flag for several. Names: greedy, epsilon_greedy, ucb, thompson_beta,
    /// thompson_gaussian, sw_ucb. Default: greedy, ε=0.1, UCB1, Beta(1,1) Thompson, Gaussian
    /// Thompson with σ=0.5, sw_ucb.
    #[arg(long = "strategy", value_name = "SPEC")]
    pub strategies: Vec<StrategySpec>,
    /// Seed of every random draw; the same seed gives the same numbers.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (0: all cores). The numbers do not depend on it.
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Print one JSON object per strategy on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Directory for the PNG plots (created if missing).
    #[arg(long, value_name = "DIR", default_value = "runs/bandit")]
    pub out: PathBuf,
    /// Do not write the PNG plots.
    #[arg(long)]
    pub no_plot: bool,
}

/// Runs a `maxent bandit` subcommand.
pub fn run(cmd: BanditCmd) -> Result<()> {
    match cmd {
        BanditCmd::Testbed(args) => testbed(args),
        BanditCmd::Bernoulli(args) => bernoulli(args),
    }
}

/// The summary window of the testbed, in steps.
const LAST: usize = 100;

#[derive(Serialize)]
struct TestbedLine<'a> {
    strategy: &'a str,
    params: serde_json::Value,
    mean_reward_last100: f64,
    optimal_pct_last100: f64,
}

fn testbed(args: TestbedArgs) -> Result<()> {
    if args.arms == 0 || args.steps == 0 || args.runs == 0 {
        bail!("--arms, --steps and --runs must be positive");
    }
    let specs = if args.strategies.is_empty() {
        testbed_strategies()
    } else {
        args.strategies.clone()
    };
    let cfg = TestbedConfig {
        arms: args.arms,
        runs: args.runs,
        steps: args.steps,
        seed: args.seed,
        threads: args.threads,
    };
    let started = Instant::now();
    let curves = run_testbed(&cfg, &specs);
    let secs = started.elapsed().as_secs_f64();

    if args.json {
        for c in &curves {
            let line = TestbedLine {
                strategy: c.spec.name(),
                params: c.spec.params_json(),
                mean_reward_last100: c.mean_reward_last(LAST),
                optimal_pct_last100: c.optimal_pct_last(LAST),
            };
            println!("{}", serde_json::to_string(&line)?);
        }
    } else {
        println!(
            "{}-armed Gaussian testbed: {} tasks × {} steps, seed {} ({secs:.1} s)",
            cfg.arms, cfg.runs, cfg.steps, cfg.seed
        );
        let w = label_width(&specs);
        println!(
            "{:<w$}  {:>22}  {:>20}",
            "strategy",
            format!("mean reward, last {LAST}"),
            format!("% optimal, last {LAST}")
        );
        for c in &curves {
            println!(
                "{:<w$}  {:>22.3}  {:>20.1}",
                c.spec.label(),
                c.mean_reward_last(LAST),
                c.optimal_pct_last(LAST)
            );
        }
    }
    if !args.no_plot {
        let written = plot_testbed(&args.out, &cfg, &curves)?;
        report_written(&written, args.json);
    }
    Ok(())
}

fn plot_testbed(out: &Path, cfg: &TestbedConfig, curves: &[TestbedCurve]) -> Result<Vec<PathBuf>> {
    let curve = |f: &dyn Fn(&TestbedCurve) -> &[f64], scale: f64| -> Vec<Series> {
        curves
            .iter()
            .map(|c| {
                Series::new(
                    c.spec.label(),
                    f(c).iter()
                        .enumerate()
                        .map(|(t, &v)| ((t + 1) as f64, scale * v))
                        .collect(),
                )
            })
            .collect()
    };
    let title = format!("{}-armed testbed, {} tasks", cfg.arms, cfg.runs);
    let reward = out.join("testbed_reward.png");
    line_plot(
        &reward,
        &format!("{title}: average reward"),
        "Steps",
        "Average reward",
        &curve(&|c| &c.mean_reward, 1.0),
    )?;
    let optimal = out.join("testbed_optimal.png");
    line_plot_with(
        &optimal,
        &format!("{title}: optimal action"),
        "Steps",
        "% Optimal action",
        &curve(&|c| &c.optimal_frac, 100.0),
        &PlotOptions {
            x_range: Some((1.0, cfg.steps as f64)),
            y_range: Some((0.0, 100.0)),
            ..PlotOptions::default()
        },
    )?;
    Ok(vec![reward, optimal])
}

/// `regret_at` in increasing t order (a map with numeric keys as strings).
struct Checkpoints(Vec<(usize, f64)>);

impl Serialize for Checkpoints {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (t, r) in &self.0 {
            m.serialize_entry(&t.to_string(), r)?;
        }
        m.end()
    }
}

#[derive(Serialize)]
struct BernoulliLine<'a> {
    strategy: &'a str,
    params: serde_json::Value,
    horizon: usize,
    regret: f64,
    regret_at: Checkpoints,
}

/// 10, 100, 1000, … up to the horizon, and the horizon itself.
fn checkpoints(horizon: usize) -> Vec<usize> {
    let mut v: Vec<usize> = std::iter::successors(Some(10usize), |t| t.checked_mul(10))
        .take_while(|&t| t <= horizon)
        .collect();
    if v.last() != Some(&horizon) {
        v.push(horizon);
    }
    v
}

fn bernoulli(args: BernoulliArgs) -> Result<()> {
    let means = if args.arms.is_empty() {
        standard_bernoulli_means()
    } else {
        args.arms.clone()
    };
    if let Some(bad) = means.iter().find(|m| !(0.0..=1.0).contains(*m)) {
        bail!("--arms: {bad} is not a probability in [0, 1]");
    }
    if args.horizon == 0 || args.runs == 0 {
        bail!("--horizon and --runs must be positive");
    }
    let specs = if args.strategies.is_empty() {
        bernoulli_strategies()
    } else {
        args.strategies.clone()
    };
    let cfg = BernoulliConfig {
        means,
        horizon: args.horizon,
        runs: args.runs,
        seed: args.seed,
        threads: args.threads,
    };
    let started = Instant::now();
    let curves = run_bernoulli(&cfg, &specs);
    let secs = started.elapsed().as_secs_f64();
    let marks = checkpoints(cfg.horizon);

    if args.json {
        for c in &curves {
            let line = BernoulliLine {
                strategy: c.spec.name(),
                params: c.spec.params_json(),
                horizon: cfg.horizon,
                regret: c.final_regret(),
                regret_at: Checkpoints(marks.iter().map(|&t| (t, c.regret_at(t))).collect()),
            };
            println!("{}", serde_json::to_string(&line)?);
        }
    } else {
        print_bernoulli_table(&cfg, &curves, &marks, secs);
    }
    if !args.no_plot {
        let written = plot_bernoulli(&args.out, &cfg, &curves)?;
        report_written(&written, args.json);
    }
    Ok(())
}

fn print_bernoulli_table(
    cfg: &BernoulliConfig,
    curves: &[RegretCurve],
    marks: &[usize],
    secs: f64,
) {
    let means: Vec<String> = cfg.means.iter().map(|m| format!("{m}")).collect();
    println!(
        "Bernoulli bandit: K={} means ({}), T={}, {} runs, seed {} ({secs:.1} s)",
        cfg.means.len(),
        means.join(", "),
        cfg.horizon,
        cfg.runs,
        cfg.seed
    );
    println!("cumulative pseudo-regret R(t) = Σ Δ(A_s), mean over runs (± standard error at T)");
    let specs: Vec<StrategySpec> = curves.iter().map(|c| c.spec.clone()).collect();
    let w = label_width(&specs).max("UCB1 upper bound (Auer)".len());
    let mut header = format!("{:<w$}", "strategy");
    for t in marks {
        header += &format!("  {:>9}", format!("R({t})"));
    }
    header += &format!("  {:>7}", "± se");
    println!("{header}");
    for c in curves {
        let mut row = format!("{:<w$}", c.spec.label());
        for &t in marks {
            row += &format!("  {:>9.1}", c.regret_at(t));
        }
        row += &format!("  {:>7.1}", c.final_stderr);
        println!("{row}");
    }
    let bound_row = |name: &str, f: &dyn Fn(f64) -> f64| {
        let mut row = format!("{name:<w$}");
        for &t in marks {
            row += &format!("  {:>9.1}", f(t as f64));
        }
        println!("{row}");
    };
    bound_row("Lai–Robbins lower bound", &|t| {
        lai_robbins_bound(&cfg.means, t)
    });
    bound_row("UCB1 upper bound (Auer)", &|t| {
        ucb1_regret_bound(&cfg.means, t)
    });
    println!(
        "Lai–Robbins: Σ Δ/KL(μ,μ*) = {:.3} times ln t (asymptotic; finite-T regret may be below it)",
        lai_robbins_constant(&cfg.means)
    );
    for c in curves {
        if let StrategySpec::EpsilonGreedy {
            schedule: EpsilonSchedule::Constant { epsilon },
            ..
        } = c.spec
        {
            let lin = epsilon_greedy_exploration_regret(&cfg.means, epsilon, cfg.horizon as f64);
            println!(
                "{}: forced-exploration regret ε·mean(Δ)·T = {lin:.1}, measured {:.1} ({:+.1}%)",
                c.spec.label(),
                c.final_regret(),
                100.0 * (c.final_regret() / lin - 1.0)
            );
        }
    }
}

/// About `n` points of a curve, log-spaced (for log-x plots) or evenly spaced, always with
/// the first and last.
fn subsample(len: usize, n: usize, log: bool) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..n)
        .map(|i| {
            let f = i as f64 / (n - 1) as f64;
            if log {
                ((len as f64).powf(f).round() as usize).clamp(1, len) - 1
            } else {
                (f * (len - 1) as f64).round() as usize
            }
        })
        .collect();
    idx.dedup();
    idx
}

fn plot_bernoulli(
    out: &Path,
    cfg: &BernoulliConfig,
    curves: &[RegretCurve],
) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let lr_at_t = lai_robbins_bound(&cfg.means, cfg.horizon as f64);
    let all_max = curves
        .iter()
        .map(RegretCurve::final_regret)
        .fold(lr_at_t, f64::max);
    // The log-t plot is about the logarithmic-regret strategies: scale it to those whose
    // regret grew less than 5× over the last decade of t (linear regret grows 10×), so the
    // linear-regret ones run off the top instead of flattening the rest.
    let sublinear_max = curves
        .iter()
        .filter(|c| c.final_regret() <= 5.0 * c.regret_at(cfg.horizon / 10).max(1e-9))
        .map(RegretCurve::final_regret)
        .fold(lr_at_t, f64::max);
    for log in [false, true] {
        let y_max = if log {
            1.2 * sublinear_max
        } else {
            1.05 * all_max
        };
        let idx = subsample(cfg.horizon, 800, log);
        let mut series: Vec<Series> = curves
            .iter()
            .map(|c| {
                Series::new(
                    c.spec.label(),
                    idx.iter()
                        .map(|&i| ((i + 1) as f64, c.mean_regret[i]))
                        .collect(),
                )
            })
            .collect();
        // The bounds are dashed.
        let bound = |label: &str, f: &dyn Fn(f64) -> f64| {
            Series::new(
                label,
                idx.iter()
                    .map(|&i| {
                        let t = (i + 1) as f64;
                        (t, f(t))
                    })
                    .collect(),
            )
            .dashed()
        };
        series.push(bound("Lai–Robbins lower bound", &|t| {
            lai_robbins_bound(&cfg.means, t)
        }));
        series.push(bound("UCB1 upper bound (Auer)", &|t| {
            ucb1_regret_bound(&cfg.means, t)
        }));
        let path = out.join(if log {
            "bernoulli_regret_logx.png"
        } else {
            "bernoulli_regret.png"
        });
        line_plot_with(
            &path,
            &format!(
                "Bernoulli bandit, K={}, {} runs: regret{}",
                cfg.means.len(),
                cfg.runs,
                if log { " vs log t" } else { "" }
            ),
            if log { "t (log scale)" } else { "t" },
            "Regret R(t)",
            &series,
            &PlotOptions {
                log_x: log,
                x_range: Some((1.0, cfg.horizon as f64)),
                // Scaled to the strategies and the lower bound: the UCB1 bound, often far
                // above every curve, runs off the top rather than flattening them.
                y_range: Some((0.0, y_max)),
                ..PlotOptions::default()
            },
        )?;
        written.push(path);
    }
    Ok(written)
}

fn label_width(specs: &[StrategySpec]) -> usize {
    specs
        .iter()
        .map(|s| s.label().chars().count())
        .max()
        .unwrap_or(0)
        .max("strategy".len())
}

fn report_written(paths: &[PathBuf], json: bool) {
    let list: Vec<String> = paths.iter().map(|p| p.display().to_string()).collect();
    // In JSON mode stdout carries only the result lines.
    if json {
        eprintln!("wrote {}", list.join(", "));
    } else {
        println!("wrote {}", list.join(", "));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser, Debug)]
    struct Cli {
        #[command(subcommand)]
        cmd: BanditCmd,
    }

    #[test]
    fn cli_is_well_formed_and_parses() {
        use clap::CommandFactory;
        Cli::command().debug_assert();

        let cli = Cli::try_parse_from(["x", "testbed"]).unwrap();
        let BanditCmd::Testbed(a) = cli.cmd else {
            panic!("not testbed")
        };
        assert_eq!((a.runs, a.steps, a.arms), (2000, 1000, 10));
        assert!(a.strategies.is_empty() && !a.json);
        assert_eq!(a.out, PathBuf::from("runs/bandit"));

        let cli = Cli::try_parse_from([
            "x",
            "bernoulli",
            "--arms",
            "0.2,0.8",
            "--horizon",
            "50",
            "--strategy",
            "ucb:c=2",
            "--strategy",
            "sw_ucb:window=20,epsilon=0.1",
            "--json",
        ])
        .unwrap();
        let BanditCmd::Bernoulli(b) = cli.cmd else {
            panic!("not bernoulli")
        };
        assert_eq!(b.arms, vec![0.2, 0.8]);
        assert_eq!(b.horizon, 50);
        assert_eq!(
            b.strategies,
            vec![
                StrategySpec::Ucb { c: 2.0 },
                StrategySpec::SwUcb {
                    window: 20,
                    beta: 1.0,
                    epsilon: 0.1
                }
            ]
        );
        assert!(Cli::try_parse_from(["x", "testbed", "--strategy", "ucb:q=1"]).is_err());
    }

    #[test]
    fn checkpoint_marks() {
        assert_eq!(checkpoints(10_000), [10, 100, 1000, 10_000]);
        assert_eq!(checkpoints(5000), [10, 100, 1000, 5000]);
        assert_eq!(checkpoints(7), [7]);
        let json = serde_json::to_string(&Checkpoints(vec![(10, 1.5), (100, 2.0), (5000, 3.0)]));
        assert_eq!(json.unwrap(), r#"{"10":1.5,"100":2.0,"5000":3.0}"#);
    }

    #[test]
    fn subsample_keeps_ends() {
        for log in [false, true] {
            let idx = subsample(10_000, 800, log);
            assert_eq!(idx[0], 0);
            assert_eq!(*idx.last().unwrap(), 9999);
            assert!(idx.windows(2).all(|w| w[0] < w[1]));
        }
        assert_eq!(subsample(3, 800, false), [0, 1, 2]);
    }

    #[test]
    fn small_runs_write_plots() {
        let dir = std::env::temp_dir().join(format!("maxent-bandit-cli-{}", std::process::id()));
        let out = dir.to_string_lossy().to_string();
        let cli = Cli::try_parse_from([
            "x", "testbed", "--runs", "20", "--steps", "50", "--json", "--out", &out,
        ])
        .unwrap();
        run(cli.cmd).unwrap();
        let cli = Cli::try_parse_from([
            "x",
            "bernoulli",
            "--runs",
            "10",
            "--horizon",
            "200",
            "--out",
            &out,
        ])
        .unwrap();
        run(cli.cmd).unwrap();
        for f in [
            "testbed_reward.png",
            "testbed_optimal.png",
            "bernoulli_regret.png",
            "bernoulli_regret_logx.png",
        ] {
            let bytes = std::fs::read(dir.join(f)).unwrap();
            assert_eq!(&bytes[..4], b"\x89PNG", "{f}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
