//! Tabular MaxEnt IRL: the soft VI invariants on random MDPs, causal vs non-causal, and the
//! 5×5 gridworld learning bars (exact expert occupancy and 10⁴ sampled demos).

use maxent_core::irl::{
    empirical_occupancy, evaluate, learn_reward, logsumexp, occupancy, sample_demos,
    soft_value_iteration, Backward, Features, LearnConfig, LearnResult, LinearReward, Metrics,
    MlpReward, Optimizer, RewardModel, SoftConfig, TabularMdp,
};
use maxent_core::rng::Rng;

const GAMMAS: [f64; 5] = [0.0, 0.5, 0.9, 0.99, 1.0];

#[test]
fn logsumexp_is_stable() {
    assert_eq!(logsumexp(&[1000.0, 1000.0]), 1000.0 + 2f64.ln());
    assert!((logsumexp(&[-1000.0, -1000.0]) - (-1000.0 + 2f64.ln())).abs() < 1e-12);
    assert_eq!(logsumexp(&[]), f64::NEG_INFINITY);
    assert_eq!(logsumexp(&[f64::NEG_INFINITY, 0.0]), 0.0);
}

#[test]
fn soft_vi_invariants_on_random_mdps() {
    let mut rng = Rng::seed(7);
    for trial in 0..4 {
        let (ns, na) = (6 + trial, 2 + trial % 3);
        let mdp = TabularMdp::random(ns, na, 3, &mut rng).unwrap();
        // Rewards of both signs and a large scale, to exercise logsumexp.
        let r: Vec<f64> = (0..ns * na).map(|_| 5.0 * rng.normal()).collect();
        for &gamma in &GAMMAS {
            for backward in [Backward::Causal, Backward::NonCausal] {
                let cfg = SoftConfig {
                    horizon: 15,
                    gamma,
                    temperature: 0.7,
                };
                let sol = soft_value_iteration(&mdp, &r, &cfg, backward).unwrap();
                assert!(sol.q.iter().chain(&sol.v).all(|x| x.is_finite()));
                assert!(sol.policy.probs.iter().all(|p| p.is_finite() && *p >= 0.0));
                for row in sol.policy.probs.chunks(na) {
                    assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-9);
                }
                let occ = occupancy(&mdp, &sol.policy, gamma);
                let want = if gamma == 1.0 {
                    (cfg.horizon + 1) as f64
                } else {
                    (1.0 - gamma.powi(cfg.horizon as i32 + 1)) / (1.0 - gamma)
                };
                for total in [
                    occ.state.iter().sum::<f64>(),
                    occ.state_action.iter().sum::<f64>(),
                ] {
                    assert!(
                        ((total - want) / want).abs() < 1e-6,
                        "γ={gamma} {backward:?}: occupancy sums to {total}, want {want}"
                    );
                }
                for t in occ.per_time.chunks(ns) {
                    assert!((t.iter().sum::<f64>() - 1.0).abs() < 1e-9);
                }
            }
        }
    }
}

fn state_rewards(theta: &[f64], na: usize) -> Vec<f64> {
    theta
        .iter()
        .flat_map(|&r| std::iter::repeat_n(r, na))
        .collect()
}

#[test]
fn causal_and_noncausal_agree_without_slip_and_differ_with_it() {
    let mut rng = Rng::seed(3);
    for &gamma in &[0.9, 1.0] {
        let cfg = SoftConfig {
            horizon: 20,
            gamma,
            temperature: 1.0,
        };
        let det = TabularMdp::gridworld(5, 0.0).unwrap();
        assert!(det.is_deterministic());
        let theta: Vec<f64> = (0..25).map(|_| rng.normal()).collect();
        let r = state_rewards(&theta, det.n_actions);
        let c = soft_value_iteration(&det, &r, &cfg, Backward::Causal).unwrap();
        let n = soft_value_iteration(&det, &r, &cfg, Backward::NonCausal).unwrap();
        let d = c.policy.max_abs_diff(&n.policy);
        assert!(d < 1e-12, "deterministic grid: policies differ by {d}");

        let slip = TabularMdp::gridworld(5, 0.2).unwrap();
        let c = soft_value_iteration(&slip, &r, &cfg, Backward::Causal).unwrap();
        let n = soft_value_iteration(&slip, &r, &cfg, Backward::NonCausal).unwrap();
        let d = c.policy.max_abs_diff(&n.policy);
        assert!(d > 1e-3, "slip 0.2: policies should differ, max diff {d}");
        // The non-causal value is optimistic: log E exp ≥ E (Jensen).
        assert!(n.v.iter().zip(&c.v).all(|(a, b)| *a >= *b - 1e-9));
    }
}

#[test]
fn bad_input_is_an_error() {
    assert!(TabularMdp::gridworld(0, 0.2).is_err());
    assert!(TabularMdp::gridworld(5, 1.5).is_err());
    assert!(TabularMdp::gridworld(5, -0.1).is_err());
    let mdp = TabularMdp::gridworld(3, 0.1).unwrap();
    let r = vec![0.0; 9 * 5];
    let bad_h = SoftConfig {
        horizon: 0,
        ..SoftConfig::default()
    };
    assert!(soft_value_iteration(&mdp, &r, &bad_h, Backward::Causal).is_err());
    assert!(
        soft_value_iteration(&mdp, &r[..10], &SoftConfig::default(), Backward::Causal).is_err()
    );
    assert!(empirical_occupancy(&mdp, &[], 1.0).is_err());
}

#[test]
fn dual_gradient_matches_finite_differences() {
    // f(θ) = p0·V_0(θ) − D_E·r; ∂f/∂θ_s = D_θ(s) − D_E(s).
    let mdp = TabularMdp::gridworld(3, 0.2).unwrap();
    let cfg = SoftConfig {
        horizon: 6,
        gamma: 0.9,
        temperature: 1.0,
    };
    let mut rng = Rng::seed(11);
    let theta: Vec<f64> = (0..9).map(|_| rng.normal()).collect();
    let f = |th: &[f64]| {
        let sol =
            soft_value_iteration(&mdp, &state_rewards(th, 5), &cfg, Backward::Causal).unwrap();
        sol.start_value(&mdp)
    };
    let sol =
        soft_value_iteration(&mdp, &state_rewards(&theta, 5), &cfg, Backward::Causal).unwrap();
    let occ = occupancy(&mdp, &sol.policy, cfg.gamma);
    for s in 0..9 {
        let mut a = theta.clone();
        let mut b = theta.clone();
        a[s] += 1e-5;
        b[s] -= 1e-5;
        let fd = (f(&a) - f(&b)) / 2e-5;
        assert!(
            (fd - occ.state[s]).abs() < 1e-7,
            "s={s}: {fd} vs {}",
            occ.state[s]
        );
    }
}

struct Run {
    result: LearnResult,
    metrics: Metrics,
}

/// The 5×5, slip 0.2, H = 20 problem with N(0,1) state rewards from `seed`; `demos = None`
/// fits the expert's exact occupancy.
fn grid_run(
    seed: u64,
    demos: Option<usize>,
    model: &mut dyn RewardModel,
    cfg: &LearnConfig,
) -> Run {
    let mdp = TabularMdp::gridworld(5, 0.2).unwrap();
    let mut rng = Rng::seed(seed);
    let theta: Vec<f64> = (0..25).map(|_| rng.normal()).collect();
    let r_true = state_rewards(&theta, mdp.n_actions);
    let expert = soft_value_iteration(&mdp, &r_true, &cfg.soft, Backward::Causal).unwrap();
    let d_e = match demos {
        None => occupancy(&mdp, &expert.policy, cfg.soft.gamma).state_action,
        Some(n) => {
            let mut demo_rng = rng.fork(1);
            let demos = sample_demos(&mdp, &expert.policy, n, &mut demo_rng);
            empirical_occupancy(&mdp, &demos, cfg.soft.gamma).unwrap()
        }
    };
    let features = Features::one_hot_states(mdp.n_states, mdp.n_actions);
    let result = learn_reward(&mdp, &features, &d_e, model, cfg, &mut |_, _, _| {}).unwrap();
    let learned = model.rewards(&features);
    let metrics = evaluate(&mdp, &features, &cfg.soft, &r_true, &learned, &d_e).unwrap();
    Run { result, metrics }
}

#[test]
fn gridworld_exact_occupancy_recovers_the_reward() {
    for seed in 0..3 {
        let mut model = LinearReward::zeros(25);
        let run = grid_run(seed, None, &mut model, &LearnConfig::default());
        let (r, m) = (&run.result, &run.metrics);
        eprintln!("exact seed {seed}: {r:?} {m:?}");
        assert!(r.iterations <= 1000);
        assert!(r.visitation_gap_inf < 1e-3, "gap {}", r.visitation_gap_inf);
        assert!(m.pearson > 0.99, "pearson {}", m.pearson);
        assert!(
            m.normalized_return >= 0.999,
            "normalized {}",
            m.normalized_return
        );
    }
}

#[test]
fn gridworld_sampled_demos_recover_the_reward() {
    for seed in 0..2 {
        let mut model = LinearReward::zeros(25);
        let run = grid_run(seed, Some(10_000), &mut model, &LearnConfig::default());
        let (r, m) = (&run.result, &run.metrics);
        eprintln!("demos seed {seed}: {r:?} {m:?}");
        assert!(m.pearson > 0.98, "pearson {}", m.pearson);
        assert!(
            m.normalized_return >= 0.98,
            "normalized {}",
            m.normalized_return
        );
    }
}

#[test]
fn adam_also_converges_on_the_exact_problem() {
    let mut model = LinearReward::zeros(25);
    let cfg = LearnConfig {
        optimizer: Optimizer::Adam { lr: 0.05 },
        ..LearnConfig::default()
    };
    let run = grid_run(0, None, &mut model, &cfg);
    eprintln!("adam: {:?} {:?}", run.result, run.metrics);
    assert!(run.result.visitation_gap_inf < 1e-3);
    assert!(run.metrics.pearson > 0.999);
}

#[test]
fn mlp_reward_reduces_the_gap() {
    let mut rng = Rng::seed(5);
    let mut model = MlpReward::new(25, 16, &mut rng);
    let cfg = LearnConfig {
        max_iters: 300,
        ..LearnConfig::default()
    };
    let mut first = None;
    let mdp = TabularMdp::gridworld(5, 0.2).unwrap();
    let features = Features::one_hot_states(25, 5);
    let mut trng = Rng::seed(0);
    let theta: Vec<f64> = (0..25).map(|_| trng.normal()).collect();
    let r_true = state_rewards(&theta, 5);
    let expert = soft_value_iteration(&mdp, &r_true, &cfg.soft, Backward::Causal).unwrap();
    let d_e = occupancy(&mdp, &expert.policy, 1.0).state_action;
    let res = learn_reward(
        &mdp,
        &features,
        &d_e,
        &mut model,
        &cfg,
        &mut |it, gap, _| {
            if it == 0 {
                first = Some(gap);
            }
        },
    )
    .unwrap();
    let first = first.unwrap();
    let m = evaluate(
        &mdp,
        &features,
        &cfg.soft,
        &r_true,
        &model.rewards(&features),
        &d_e,
    )
    .unwrap();
    eprintln!("mlp: first gap {first}, {res:?} {m:?}");
    assert!(res.visitation_gap_inf < first / 10.0);
    assert!(m.pearson > 0.9);
}

#[test]
fn mlp_vjp_matches_finite_differences() {
    let mut rng = Rng::seed(9);
    let f = Features::new(4, 3, (0..12).map(|_| rng.normal()).collect::<Vec<f64>>()).unwrap();
    let mut m = MlpReward::new(3, 5, &mut rng);
    let w = [0.3, -1.2, 0.7, 2.0];
    let g = m.vjp(&f, &w);
    let p0 = m.params.clone();
    for i in 0..p0.len() {
        let mut p = p0.clone();
        p[i] += 1e-6;
        m.set_params(&p);
        let up: f64 = m.rewards(&f).iter().zip(&w).map(|(r, w)| r * w).sum();
        p[i] -= 2e-6;
        m.set_params(&p);
        let dn: f64 = m.rewards(&f).iter().zip(&w).map(|(r, w)| r * w).sum();
        let fd = (up - dn) / 2e-6;
        assert!((fd - g[i]).abs() < 1e-6, "param {i}: {fd} vs {}", g[i]);
    }
}
