//! Prioritized replay's side of the SAC update: importance weights scale each transition's
//! critic loss (weights of 1 are exactly the unweighted update), and every completed update
//! leaves the |TD error| of each transition for the priorities. Both variants.

use candle_core::{DType, Device};
use maxent_core::batch::{Batch, BatchSpec, Transition};
use maxent_core::rng::Rng;
use maxent_core::sac::{Sac, SacConfig};
use maxent_core::space::Space;

fn batch(obs_dim: usize, discrete: bool, n: usize, rng: &mut Rng) -> Batch {
    let mut b = Batch::with_capacity(
        BatchSpec {
            obs_dim,
            act_dim: 1,
        },
        n,
    );
    for i in 0..n {
        b.push(&Transition {
            obs: rng.normal_vec_f32(obs_dim),
            action: vec![if discrete {
                rng.below(2) as f32
            } else {
                rng.uniform_in(-2.0, 2.0) as f32
            }],
            reward: rng.normal() as f32,
            next_obs: rng.normal_vec_f32(obs_dim),
            terminated: i % 5 == 0,
            truncated: false,
            actor_id: 0,
            episode_id: 0,
            policy_version: 0,
        });
    }
    b
}

fn agent(discrete: bool) -> Sac {
    let cfg = SacConfig {
        hidden: vec![16, 16],
        ..SacConfig::default()
    };
    let (obs, act) = if discrete {
        (Space::uniform_box(4, -5.0, 5.0), Space::Discrete { n: 2 })
    } else {
        (
            Space::uniform_box(3, -8.0, 8.0),
            Space::uniform_box(1, -2.0, 2.0),
        )
    };
    Sac::new(cfg, &obs, &act, &mut Rng::seed(1), &Device::Cpu).unwrap()
}

fn state(sac: &Sac) -> Vec<Vec<f64>> {
    sac.named_tensors()
        .unwrap()
        .into_iter()
        .map(|(_, t)| {
            let t = t.flatten_all().unwrap().to_dtype(DType::F64).unwrap();
            t.to_vec1::<f64>().unwrap()
        })
        .collect()
}

#[test]
fn importance_weights_scale_the_critic_loss_and_td_errors_come_back() {
    for discrete in [false, true] {
        let obs_dim = if discrete { 4 } else { 3 };
        let plain = batch(obs_dim, discrete, 32, &mut Rng::seed(2));
        let with = |w: f32| {
            let mut b = plain.clone();
            b.weights = vec![w; 32];
            b
        };
        let run = |b: &Batch| {
            let mut s = agent(discrete);
            assert!(s.td_errors().is_empty());
            let stats = s.update(b, &mut Rng::seed(3)).unwrap();
            (stats, state(&s), s.td_errors().to_vec())
        };
        let (u, su, tu) = run(&plain);
        let (o, so, to) = run(&with(1.0));
        assert_eq!(u, o, "weights of 1 are the unweighted update");
        assert!(su == so && tu == to);
        assert_eq!(tu.len(), 32);
        assert!(tu.iter().all(|d| d.is_finite() && *d >= 0.0) && tu.iter().any(|d| *d > 0.0));
        // Twice the weight, twice the critic loss (the target does not depend on the weights).
        let (t, _, tt) = run(&with(2.0));
        let ratio = t.critic_loss / u.critic_loss;
        assert!(
            (ratio - 2.0).abs() < 1e-6,
            "discrete {discrete}: ratio {ratio}"
        );
        assert_eq!(tt, tu, "TD errors are measured before the step, unweighted");
        // Weights that do not fit are refused as a bad batch, before anything changes.
        let mut bad = plain.clone();
        bad.weights = vec![1.0; 31];
        let mut s = agent(discrete);
        assert_eq!(
            s.update(&bad, &mut Rng::seed(3)).unwrap().skipped,
            Some("batch")
        );
        bad.weights = vec![f32::NAN; 32];
        assert_eq!(
            s.update(&bad, &mut Rng::seed(3)).unwrap().skipped,
            Some("batch")
        );
        assert_eq!(s.updates(), 0);
    }
}
