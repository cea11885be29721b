//! Bandit experiments and their theory: the k-armed Gaussian testbed (Sutton & Barto §2.3),
//! the Bernoulli regret experiment, and the bounds it is judged against — Auer et al.'s
//! finite-time UCB1 upper bound, the Lai–Robbins asymptotic lower bound, and ε-greedy's
//! linear forced-exploration regret.
//!
//! The runners are pure and deterministic given their seed: run r draws from streams forked
//! off the seed by r alone, every strategy in a run sees the same task and the same stream
//! seeds (common random numbers), and runs are summed in fixed blocks in a fixed order, so
//! the result does not depend on the thread count.

use std::ops::Range;

use super::StrategySpec;
use crate::rng::Rng;

/// Runs per unit of parallel work. Fixed so that results do not depend on the thread count.
const BLOCK_RUNS: usize = 20;

/// A stochastic multi-armed bandit: arms with known true means that pay random rewards.
pub trait BanditEnv {
    /// The number of arms.
    fn n_arms(&self) -> usize;
    /// The true mean reward of `arm`.
    fn mean(&self, arm: usize) -> f64;
    /// One reward from `arm`.
    fn pull(&self, arm: usize, rng: &mut Rng) -> f64;

    /// The arm with the largest mean (the lowest index among equals).
    fn best_arm(&self) -> usize {
        (0..self.n_arms()).fold(0, |b, a| if self.mean(a) > self.mean(b) { a } else { b })
    }
}

/// Arms paying N(meanᵢ, std²).
#[derive(Clone, Debug, PartialEq)]
pub struct GaussianBandit {
    /// The true mean of each arm.
    pub means: Vec<f64>,
    /// The reward noise standard deviation, common to all arms.
    pub std: f64,
}

impl GaussianBandit {
    /// A testbed task: `n_arms` means drawn from N(0, 1), unit reward noise.
    pub fn testbed_task(n_arms: usize, rng: &mut Rng) -> Self {
        Self {
            means: (0..n_arms).map(|_| rng.normal()).collect(),
            std: 1.0,
        }
    }
}

impl BanditEnv for GaussianBandit {
    fn n_arms(&self) -> usize {
        self.means.len()
    }
    fn mean(&self, arm: usize) -> f64 {
        self.means[arm]
    }
    fn pull(&self, arm: usize, rng: &mut Rng) -> f64 {
        rng.normal_with(self.means[arm], self.std)
    }
}

/// Arms paying 1 with probability meanᵢ and 0 otherwise.
#[derive(Clone, Debug, PartialEq)]
pub struct BernoulliBandit {
    /// Success probability of each arm, in [0, 1].
    pub means: Vec<f64>,
}

impl BanditEnv for BernoulliBandit {
    fn n_arms(&self) -> usize {
        self.means.len()
    }
    fn mean(&self, arm: usize) -> f64 {
        self.means[arm]
    }
    fn pull(&self, arm: usize, rng: &mut Rng) -> f64 {
        if rng.uniform() < self.means[arm] {
            1.0
        } else {
            0.0
        }
    }
}

/// The random streams of one run: the task, and the seeds of the reward and strategy streams
/// (each strategy gets fresh generators from the same seeds).
struct RunStreams {
    task: Rng,
    rewards_seed: u64,
    strategy_seed: u64,
}

impl RunStreams {
    fn new(seed: u64, run: usize) -> Self {
        let mut run_rng = Rng::seed(seed).fork(run as u64);
        Self {
            task: run_rng.fork(0),
            rewards_seed: run_rng.next_u64(),
            strategy_seed: run_rng.next_u64(),
        }
    }

    fn rewards(&self) -> Rng {
        Rng::seed(self.rewards_seed)
    }

    fn strategy(&self) -> Rng {
        Rng::seed(self.strategy_seed)
    }
}

/// Runs `work` on consecutive blocks of `0..n` on up to `threads` threads (0: all cores) and
/// hands the results to `merge` in block order.
fn for_blocks<R: Send>(
    n: usize,
    threads: usize,
    work: impl Fn(Range<usize>) -> R + Sync,
    mut merge: impl FnMut(R),
) {
    let blocks: Vec<Range<usize>> = (0..n)
        .step_by(BLOCK_RUNS)
        .map(|s| s..(s + BLOCK_RUNS).min(n))
        .collect();
    let threads = if threads == 0 {
        std::thread::available_parallelism().map_or(1, |t| t.get())
    } else {
        threads
    }
    .clamp(1, blocks.len().max(1));
    if threads == 1 {
        blocks.into_iter().for_each(|b| merge(work(b)));
        return;
    }
    for wave in blocks.chunks(threads) {
        std::thread::scope(|s| {
            let handles: Vec<_> = wave
                .iter()
                .map(|b| {
                    let work = &work;
                    let b = b.clone();
                    s.spawn(move || work(b))
                })
                .collect();
            for h in handles {
                merge(h.join().expect("bandit worker panicked"));
            }
        });
    }
}

fn add_into(acc: &mut [f64], x: &[f64]) {
    acc.iter_mut().zip(x).for_each(|(a, b)| *a += b);
}

// ---------------------------------------------------------------------------------------------
// The Gaussian testbed.

/// The k-armed testbed: `runs` tasks with qₐ ~ N(0, 1), rewards N(qₐ, 1), `steps` pulls each.
#[derive(Clone, Debug, PartialEq)]
pub struct TestbedConfig {
    /// Arms per task (10 in the book).
    pub arms: usize,
    /// Independent tasks averaged over (2000 in the book).
    pub runs: usize,
    /// Pulls per task (1000 in the book).
    pub steps: usize,
    /// The seed every draw derives from.
    pub seed: u64,
    /// Worker threads; 0 uses all cores. Does not change the result.
    pub threads: usize,
}

impl Default for TestbedConfig {
    fn default() -> Self {
        Self {
            arms: 10,
            runs: 2000,
            steps: 1000,
            seed: 0,
            threads: 0,
        }
    }
}

/// One strategy's testbed learning curves, averaged over runs.
#[derive(Clone, Debug, PartialEq)]
pub struct TestbedCurve {
    /// The strategy.
    pub spec: StrategySpec,
    /// Average reward received at each step (index 0 is step 1).
    pub mean_reward: Vec<f64>,
    /// Fraction of runs that pulled the task's optimal arm at each step.
    pub optimal_frac: Vec<f64>,
}

impl TestbedCurve {
    /// Average reward over the last `n` steps (all steps if there are fewer).
    pub fn mean_reward_last(&self, n: usize) -> f64 {
        tail_mean(&self.mean_reward, n)
    }

    /// Percentage of optimal pulls over the last `n` steps.
    pub fn optimal_pct_last(&self, n: usize) -> f64 {
        100.0 * tail_mean(&self.optimal_frac, n)
    }
}

fn tail_mean(v: &[f64], n: usize) -> f64 {
    let tail = &v[v.len().saturating_sub(n)..];
    if tail.is_empty() {
        f64::NAN
    } else {
        tail.iter().sum::<f64>() / tail.len() as f64
    }
}

/// The testbed's default strategies: greedy, ε = 0.01, ε = 0.1 (Fig. 2.2), UCB c = 2
/// (Fig. 2.4), Gaussian Thompson sampling with the true N(0, 1) prior and unit noise, and
/// Agent57's sliding-window UCB.
pub fn testbed_strategies() -> Vec<StrategySpec> {
    vec![
        StrategySpec::Greedy { initial: 0.0 },
        StrategySpec::epsilon_greedy(0.01),
        StrategySpec::epsilon_greedy(0.1),
        StrategySpec::Ucb { c: 2.0 },
        StrategySpec::default_for("thompson_gaussian").expect("known strategy"),
        StrategySpec::default_for("sw_ucb").expect("known strategy"),
    ]
}

/// Runs every strategy on the same `cfg.runs` testbed tasks.
pub fn run_testbed(cfg: &TestbedConfig, specs: &[StrategySpec]) -> Vec<TestbedCurve> {
    assert!(
        cfg.arms > 0 && cfg.steps > 0,
        "the testbed needs arms and steps"
    );
    let steps = cfg.steps;
    let mut reward_sum = vec![vec![0.0; steps]; specs.len()];
    let mut optimal_sum = vec![vec![0.0; steps]; specs.len()];
    for_blocks(
        cfg.runs,
        cfg.threads,
        |block| {
            let mut rewards = vec![vec![0.0; steps]; specs.len()];
            let mut optimal = vec![vec![0u32; steps]; specs.len()];
            for run in block {
                let mut streams = RunStreams::new(cfg.seed, run);
                let task = GaussianBandit::testbed_task(cfg.arms, &mut streams.task);
                let best = task.best_arm();
                for (si, spec) in specs.iter().enumerate() {
                    let mut strategy = spec.build(cfg.arms);
                    let mut env_rng = streams.rewards();
                    let mut s_rng = streams.strategy();
                    let (rw, op) = (&mut rewards[si], &mut optimal[si]);
                    for t in 0..steps {
                        let arm = strategy.select(&mut s_rng);
                        let r = task.pull(arm, &mut env_rng);
                        strategy.update(arm, r);
                        rw[t] += r;
                        op[t] += u32::from(arm == best);
                    }
                }
            }
            (rewards, optimal)
        },
        |(rewards, optimal)| {
            for si in 0..specs.len() {
                add_into(&mut reward_sum[si], &rewards[si]);
                for (acc, &c) in optimal_sum[si].iter_mut().zip(&optimal[si]) {
                    *acc += f64::from(c);
                }
            }
        },
    );
    let n = cfg.runs.max(1) as f64;
    specs
        .iter()
        .zip(reward_sum.into_iter().zip(optimal_sum))
        .map(|(spec, (mut r, mut o))| {
            r.iter_mut().for_each(|x| *x /= n);
            o.iter_mut().for_each(|x| *x /= n);
            TestbedCurve {
                spec: spec.clone(),
                mean_reward: r,
                optimal_frac: o,
            }
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// The Bernoulli regret experiment.

/// Bernoulli arms with the given means, `runs` runs of `horizon` pulls.
#[derive(Clone, Debug, PartialEq)]
pub struct BernoulliConfig {
    /// Success probability of each arm.
    pub means: Vec<f64>,
    /// Pulls per run, T.
    pub horizon: usize,
    /// Independent runs averaged over.
    pub runs: usize,
    /// The seed every draw derives from.
    pub seed: u64,
    /// Worker threads; 0 uses all cores. Does not change the result.
    pub threads: usize,
}

impl BernoulliConfig {
    /// The standard experiment: means (0.1, 0.2, …, 0.9, 0.95), T = 10⁴, 500 runs.
    pub fn standard() -> Self {
        Self {
            means: standard_bernoulli_means(),
            horizon: 10_000,
            runs: 500,
            seed: 0,
            threads: 0,
        }
    }
}

/// The means (0.1, 0.2, …, 0.9, 0.95).
pub fn standard_bernoulli_means() -> Vec<f64> {
    let mut m: Vec<f64> = (1..=9).map(|i| f64::from(i) / 10.0).collect();
    m.push(0.95);
    m
}

/// The Bernoulli experiment's default strategies: greedy, ε = 0.1, UCB1, Beta(1, 1) Thompson,
/// Gaussian Thompson with noise σ = ½ (Bernoulli rewards are ½-sub-Gaussian), and Agent57's
/// sliding-window UCB.
pub fn bernoulli_strategies() -> Vec<StrategySpec> {
    vec![
        StrategySpec::Greedy { initial: 0.0 },
        StrategySpec::epsilon_greedy(0.1),
        StrategySpec::default_for("ucb").expect("known strategy"),
        StrategySpec::default_for("thompson_beta").expect("known strategy"),
        StrategySpec::ThompsonGaussian {
            prior_mean: 0.0,
            prior_strength: 1.0,
            noise_std: 0.5,
        },
        StrategySpec::default_for("sw_ucb").expect("known strategy"),
    ]
}

/// One strategy's cumulative pseudo-regret R(t) = Σₛ≤ₜ Δ(Aₛ), averaged over runs.
#[derive(Clone, Debug, PartialEq)]
pub struct RegretCurve {
    /// The strategy.
    pub spec: StrategySpec,
    /// Mean R(t) for t = 1..=T (index t − 1).
    pub mean_regret: Vec<f64>,
    /// Standard error of the mean of R(T) across runs.
    pub final_stderr: f64,
    /// Mean number of pulls of each arm per run.
    pub mean_pulls: Vec<f64>,
}

impl RegretCurve {
    /// Mean R(t) after `t` pulls (R(0) = 0; t is clamped to the horizon).
    pub fn regret_at(&self, t: usize) -> f64 {
        if t == 0 {
            0.0
        } else {
            self.mean_regret[t.min(self.mean_regret.len()) - 1]
        }
    }

    /// Mean R(T).
    pub fn final_regret(&self) -> f64 {
        self.mean_regret.last().copied().unwrap_or(0.0)
    }
}

/// Runs every strategy on the same Bernoulli arms. The regret counted is the pseudo-regret
/// Σ Δ(Aₜ) with Δ(a) = μ* − μₐ (the expectation of the realised regret given the pulls).
pub fn run_bernoulli(cfg: &BernoulliConfig, specs: &[StrategySpec]) -> Vec<RegretCurve> {
    assert!(!cfg.means.is_empty(), "a bandit needs at least one arm");
    assert!(
        cfg.means.iter().all(|m| (0.0..=1.0).contains(m)),
        "Bernoulli means must be in [0, 1]"
    );
    let env = BernoulliBandit {
        means: cfg.means.clone(),
    };
    let k = env.n_arms();
    let gaps = gaps(&cfg.means);
    let horizon = cfg.horizon;
    struct Acc {
        regret: Vec<f64>,
        final_sum: f64,
        final_sq: f64,
        pulls: Vec<f64>,
    }
    let new_acc = || Acc {
        regret: vec![0.0; horizon],
        final_sum: 0.0,
        final_sq: 0.0,
        pulls: vec![0.0; k],
    };
    let mut total: Vec<Acc> = specs.iter().map(|_| new_acc()).collect();
    for_blocks(
        cfg.runs,
        cfg.threads,
        |block| {
            let mut accs: Vec<Acc> = specs.iter().map(|_| new_acc()).collect();
            for run in block {
                let streams = RunStreams::new(cfg.seed, run);
                for (spec, acc) in specs.iter().zip(accs.iter_mut()) {
                    let mut strategy = spec.build(k);
                    let mut env_rng = streams.rewards();
                    let mut s_rng = streams.strategy();
                    let mut regret = 0.0;
                    for slot in acc.regret.iter_mut() {
                        let arm = strategy.select(&mut s_rng);
                        let r = env.pull(arm, &mut env_rng);
                        strategy.update(arm, r);
                        regret += gaps[arm];
                        acc.pulls[arm] += 1.0;
                        *slot += regret;
                    }
                    acc.final_sum += regret;
                    acc.final_sq += regret * regret;
                }
            }
            accs
        },
        |accs| {
            for (t, a) in total.iter_mut().zip(accs) {
                add_into(&mut t.regret, &a.regret);
                add_into(&mut t.pulls, &a.pulls);
                t.final_sum += a.final_sum;
                t.final_sq += a.final_sq;
            }
        },
    );
    let n = cfg.runs.max(1) as f64;
    specs
        .iter()
        .zip(total)
        .map(|(spec, mut acc)| {
            acc.regret.iter_mut().for_each(|x| *x /= n);
            acc.pulls.iter_mut().for_each(|x| *x /= n);
            let mean = acc.final_sum / n;
            let var = if cfg.runs > 1 {
                ((acc.final_sq - n * mean * mean) / (n - 1.0)).max(0.0)
            } else {
                0.0
            };
            RegretCurve {
                spec: spec.clone(),
                mean_regret: acc.regret,
                final_stderr: (var / n).sqrt(),
                mean_pulls: acc.pulls,
            }
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Theory.

/// The gaps Δᵢ = μ* − μᵢ.
pub fn gaps(means: &[f64]) -> Vec<f64> {
    let best = means.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    means.iter().map(|m| best - m).collect()
}

/// The Bernoulli KL divergence KL(p ‖ q) = p ln(p/q) + (1−p) ln((1−p)/(1−q)), with 0 ln 0 = 0
/// (infinite when q ∈ {0, 1} and p ≠ q).
pub fn kl_bernoulli(p: f64, q: f64) -> f64 {
    let term = |a: f64, b: f64| {
        if a == 0.0 {
            0.0
        } else if b == 0.0 {
            f64::INFINITY
        } else {
            a * (a / b).ln()
        }
    };
    term(p, q) + term(1.0 - p, 1.0 - q)
}

/// The Lai–Robbins constant Σ_{Δᵢ>0} Δᵢ / KL(μᵢ ‖ μ*) for Bernoulli arms: any uniformly good
/// strategy has lim inf R(T)/ln T ≥ this.
pub fn lai_robbins_constant(means: &[f64]) -> f64 {
    let best = means.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    means
        .iter()
        .filter(|&&m| m < best)
        .map(|&m| (best - m) / kl_bernoulli(m, best))
        .sum()
}

/// The Lai–Robbins asymptotic lower bound at horizon t: constant · ln t. An asymptotic
/// statement: finite-horizon regret may fall below it.
pub fn lai_robbins_bound(means: &[f64], t: f64) -> f64 {
    lai_robbins_constant(means) * t.ln()
}

/// Auer, Cesa-Bianchi & Fischer (2002), Theorem 1: UCB1's expected regret after t pulls is at
/// most 8·Σ_{Δᵢ>0} ln t / Δᵢ + (1 + π²/3)·Σ Δᵢ (rewards in [0, 1]).
pub fn ucb1_regret_bound(means: &[f64], t: f64) -> f64 {
    let g = gaps(means);
    let log_term: f64 = g.iter().filter(|&&d| d > 0.0).map(|d| t.ln() / d).sum();
    let const_term: f64 = g.iter().sum();
    8.0 * log_term + (1.0 + std::f64::consts::PI.powi(2) / 3.0) * const_term
}

/// The forced-exploration regret of constant-ε greedy, ε·mean(Δ)·t: the ε-fraction of pulls
/// is uniform over all K arms. It is a lower bound on ε-greedy's regret (the greedy pulls add
/// whatever they lose before locking onto the best arm).
pub fn epsilon_greedy_exploration_regret(means: &[f64], epsilon: f64, t: f64) -> f64 {
    let g = gaps(means);
    epsilon * g.iter().sum::<f64>() / g.len() as f64 * t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kl_values() {
        assert_eq!(kl_bernoulli(0.3, 0.3), 0.0);
        let v = kl_bernoulli(0.9, 0.95);
        let want = 0.9 * (0.9f64 / 0.95).ln() + 0.1 * (0.1f64 / 0.05).ln();
        assert!((v - want).abs() < 1e-15);
        assert_eq!(kl_bernoulli(0.0, 0.5), 2f64.ln());
        assert!(kl_bernoulli(0.5, 1.0).is_infinite());
    }

    #[test]
    fn bounds_on_two_arms() {
        let m = [0.5, 0.75];
        let t = 1000.0f64;
        let ucb = ucb1_regret_bound(&m, t);
        let want = 8.0 * t.ln() / 0.25 + (1.0 + std::f64::consts::PI.powi(2) / 3.0) * 0.25;
        assert!((ucb - want).abs() < 1e-9);
        let lr = lai_robbins_bound(&m, t);
        assert!((lr - 0.25 / kl_bernoulli(0.5, 0.75) * t.ln()).abs() < 1e-12);
        let eg = epsilon_greedy_exploration_regret(&m, 0.1, t);
        assert!((eg - 0.1 * 0.125 * 1000.0).abs() < 1e-12);
    }

    #[test]
    fn block_order_is_thread_independent() {
        let cfg = |threads| TestbedConfig {
            runs: 45,
            steps: 50,
            threads,
            ..TestbedConfig::default()
        };
        let specs = testbed_strategies();
        let a = run_testbed(&cfg(1), &specs);
        let b = run_testbed(&cfg(3), &specs);
        assert_eq!(a, b);
    }

    #[test]
    fn bernoulli_regret_is_monotone_and_gaps_right() {
        let cfg = BernoulliConfig {
            horizon: 300,
            runs: 30,
            ..BernoulliConfig::standard()
        };
        let curves = run_bernoulli(&cfg, &bernoulli_strategies());
        for c in &curves {
            assert!(c.mean_regret.windows(2).all(|w| w[1] >= w[0]));
            assert!((c.mean_pulls.iter().sum::<f64>() - 300.0).abs() < 1e-9);
            // R(T) = Σ Δₐ · pullsₐ.
            let from_pulls: f64 = gaps(&cfg.means)
                .iter()
                .zip(&c.mean_pulls)
                .map(|(d, n)| d * n)
                .sum();
            assert!((from_pulls - c.final_regret()).abs() < 1e-6);
        }
    }
}
