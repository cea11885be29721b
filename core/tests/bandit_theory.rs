//! The exploration strategies against theory and the textbook: Sutton & Barto's 10-armed
//! testbed (Figs. 2.2 and 2.4), UCB1's regret against Auer et al.'s bound, Thompson sampling
//! near the Lai–Robbins rate, ε-greedy's linear regret, and property tests of the building
//! blocks (sliding-window counts, initial pulls, the Ape-X ε, seeded reproducibility).

use maxent_core::explore::bandit::{
    epsilon_greedy_exploration_regret, lai_robbins_bound, run_bernoulli, run_testbed,
    testbed_strategies, ucb1_regret_bound, BernoulliConfig, TestbedConfig,
};
use maxent_core::explore::{
    apex_epsilons, SlidingWindowUcb, Strategy, StrategySpec, Ucb, APEX_ALPHA, APEX_EPSILON,
};
use maxent_core::rng::Rng;

/// The full book setting: 2000 tasks × 1000 steps. Mean reward over steps 901–1000.
#[test]
fn testbed_reproduces_sutton_barto() {
    let specs = [
        StrategySpec::Greedy { initial: 0.0 },
        StrategySpec::epsilon_greedy(0.01),
        StrategySpec::epsilon_greedy(0.1),
        StrategySpec::Ucb { c: 2.0 },
    ];
    let targets = [1.03, 1.31, 1.36, 1.50];
    let curves = run_testbed(&TestbedConfig::default(), &specs);
    let last: Vec<f64> = curves.iter().map(|c| c.mean_reward_last(100)).collect();
    for (c, (&got, &want)) in curves.iter().zip(last.iter().zip(&targets)) {
        eprintln!(
            "{:<16} mean reward last 100 = {got:.4} (book ≈ {want}), optimal = {:.2}%",
            c.spec.label(),
            c.optimal_pct_last(100)
        );
        assert!(
            (got - want).abs() <= 0.05,
            "{}: {got} not within 0.05 of {want}",
            c.spec.label()
        );
    }
    assert!(
        last.windows(2).all(|w| w[0] < w[1]),
        "not in the order greedy < ε=0.01 < ε=0.1 < UCB: {last:?}"
    );
    // ε = 0.1 can pick the best arm at most 90% + 10%/10 = 91% of the time.
    let eps01_opt = curves[2].optimal_pct_last(100);
    assert!(eps01_opt <= 91.0, "ε=0.1 optimal {eps01_opt}%");
    assert!(
        eps01_opt >= 75.0,
        "ε=0.1 optimal {eps01_opt}% is implausibly low"
    );
}

/// K = 10, means (0.1, …, 0.9, 0.95), T = 10⁴, 500 runs.
#[test]
fn bernoulli_regret_against_bounds() {
    let cfg = BernoulliConfig::standard();
    let specs = [
        StrategySpec::default_for("ucb").unwrap(),
        StrategySpec::default_for("thompson_beta").unwrap(),
        StrategySpec::epsilon_greedy(0.1),
    ];
    let curves = run_bernoulli(&cfg, &specs);
    let t = cfg.horizon as f64;
    let auer = ucb1_regret_bound(&cfg.means, t);
    let lr = lai_robbins_bound(&cfg.means, t);
    let eg_linear = epsilon_greedy_exploration_regret(&cfg.means, 0.1, t);
    eprintln!("Auer UCB1 bound {auer:.1}, Lai–Robbins {lr:.1}, ε·mean(Δ)·T {eg_linear:.1}");
    for c in &curves {
        eprintln!(
            "{:<18} R(1e3) = {:.1}, R(1e4) = {:.1} ± {:.1}, ratio {:.3}",
            c.spec.label(),
            c.regret_at(1000),
            c.final_regret(),
            c.final_stderr,
            c.final_regret() / c.regret_at(1000)
        );
    }
    let (ucb, ts, eg) = (&curves[0], &curves[1], &curves[2]);

    let r = ucb.final_regret();
    assert!((320.0..=440.0).contains(&r), "UCB1 regret {r}");
    assert!(r < auer, "UCB1 regret {r} above the Auer bound {auer}");
    // The bound holds at every t, not only at T.
    for tt in [10, 100, 1000, 5000] {
        assert!(ucb.regret_at(tt) < ucb1_regret_bound(&cfg.means, tt as f64));
    }

    let r = ts.final_regret();
    assert!(r <= 60.0, "Thompson regret {r}");

    let r = eg.final_regret();
    assert!(
        (r - eg_linear).abs() <= 0.1 * eg_linear,
        "ε-greedy regret {r} not within 10% of {eg_linear}"
    );

    for c in [ucb, ts] {
        let ratio = c.final_regret() / c.regret_at(1000);
        assert!(ratio <= 3.5, "{}: R(1e4)/R(1e3) = {ratio}", c.spec.label());
    }
}

/// The window counts equal a brute-force count of the last τ pulls at every step, also long
/// after the window has wrapped, and the window means are the means of those pulls.
#[test]
fn sliding_window_counts_match_brute_force() {
    let mut rng = Rng::seed(2024);
    for &(n_arms, window) in &[(1, 1), (3, 1), (4, 7), (10, 160), (32, 160), (5, 64)] {
        let mut s = SlidingWindowUcb::new(n_arms, window, 1.0, 0.3);
        let mut pulls: Vec<(usize, f64)> = Vec::new();
        for step in 0..(5 * window + 300) {
            // Mix the strategy's own choices with arbitrary arms.
            let arm = if step % 3 == 0 {
                rng.below(n_arms)
            } else {
                s.select(&mut rng)
            };
            let reward = rng.normal_with(arm as f64, 1.0);
            s.update(arm, reward);
            pulls.push((arm, reward));

            let recent = &pulls[pulls.len().saturating_sub(window)..];
            let mut counts = vec![0usize; n_arms];
            let mut sums = vec![0.0f64; n_arms];
            for &(a, r) in recent {
                counts[a] += 1;
                sums[a] += r;
            }
            assert_eq!(s.window_counts(), &counts[..], "step {step}, τ={window}");
            let sum: usize = s.window_counts().iter().sum();
            assert_eq!(sum, recent.len());
            for (a, m) in s.window_means().into_iter().enumerate() {
                if counts[a] == 0 {
                    assert!(m.is_nan());
                } else {
                    let want = sums[a] / counts[a] as f64;
                    assert!((m - want).abs() < 1e-9, "mean arm {a}: {m} vs {want}");
                }
            }
        }
        assert_eq!(s.steps() as usize, pulls.len());
    }
}

/// UCB and sliding-window UCB start by pulling each arm once, in order — even with ε = 1.
#[test]
fn first_pulls_are_each_arm_in_order() {
    let mut rng = Rng::seed(9);
    for n in [1, 2, 5, 10, 32] {
        let mut strategies: Vec<Box<dyn Strategy>> = vec![
            Box::new(Ucb::ucb1(n)),
            Box::new(Ucb::new(n, 2.0)),
            Box::new(SlidingWindowUcb::agent57(n)),
            Box::new(SlidingWindowUcb::new(n, 3, 1.0, 1.0)),
        ];
        for s in strategies.iter_mut() {
            for expect in 0..n {
                let arm = s.select(&mut rng);
                assert_eq!(arm, expect, "n = {n}");
                s.update(arm, rng.normal());
            }
            // And after that the choices are still valid arms.
            for _ in 0..50 {
                let arm = s.select(&mut rng);
                assert!(arm < n);
                s.update(arm, rng.normal());
            }
        }
    }
}

#[test]
fn apex_epsilons_match_formula() {
    let n = 8;
    let eps = apex_epsilons(n, APEX_EPSILON, APEX_ALPHA);
    assert_eq!(eps.len(), n);
    for (i, &e) in eps.iter().enumerate() {
        let want = 0.4f64.powf(1.0 + 7.0 * i as f64 / 7.0);
        assert!((e - want).abs() < 1e-12, "ε_{i} = {e}, want {want}");
    }
    // Here α = N − 1, so εᵢ = 0.4^(1+i) exactly.
    assert!((eps[3] - 0.4f64.powi(4)).abs() < 1e-12);

    let one = apex_epsilons(1, APEX_EPSILON, APEX_ALPHA);
    assert_eq!(one.len(), 1);
    assert!(one[0].is_finite());
    assert!((one[0] - APEX_EPSILON).abs() < 1e-12);
}

#[test]
fn seeded_runs_are_reproducible() {
    let small_testbed = |seed, threads| TestbedConfig {
        runs: 50,
        steps: 200,
        seed,
        threads,
        ..TestbedConfig::default()
    };
    let specs = testbed_strategies();
    let a = run_testbed(&small_testbed(5, 0), &specs);
    let b = run_testbed(&small_testbed(5, 1), &specs);
    let c = run_testbed(&small_testbed(6, 0), &specs);
    assert_eq!(a, b, "same seed, different thread count");
    assert_ne!(
        a[0].mean_reward, c[0].mean_reward,
        "a different seed changes the runs"
    );

    let small_bern = |seed| BernoulliConfig {
        horizon: 500,
        runs: 40,
        seed,
        ..BernoulliConfig::standard()
    };
    let all: Vec<StrategySpec> = StrategySpec::NAMES
        .iter()
        .map(|n| StrategySpec::default_for(n).unwrap())
        .collect();
    let x = run_bernoulli(&small_bern(1), &all);
    let y = run_bernoulli(&small_bern(1), &all);
    assert_eq!(x, y);
    let z = run_bernoulli(&small_bern(2), &all);
    assert_ne!(x[2].mean_regret, z[2].mean_regret);

    // A strategy's result does not depend on which other strategies share the run.
    let alone = run_bernoulli(&small_bern(1), &all[3..4]);
    assert_eq!(alone[0], x[3]);
}
