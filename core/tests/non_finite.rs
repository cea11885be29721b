//! The non-finite guard: a batch holding a NaN reward skips the update and changes nothing
//! (weights, optimiser moments, α, the update count), for both SAC variants; the next clean
//! batch updates as usual; and weights holding a NaN are never turned into policy bytes or a
//! checkpoint file.

use candle_core::{DType, Device, Tensor};
use maxent_core::batch::{Batch, BatchSpec, Transition};
use maxent_core::rng::Rng;
use maxent_core::sac::{checkpoint, EntCoef, Sac, SacConfig, SacError};
use maxent_core::space::Space;
use std::collections::HashMap;

fn batch(obs_dim: usize, act: impl Fn(&mut Rng) -> Vec<f32>, n: usize, rng: &mut Rng) -> Batch {
    let act_dim = act(&mut rng.clone()).len();
    let mut b = Batch::with_capacity(BatchSpec { obs_dim, act_dim }, n);
    for i in 0..n {
        b.push(&Transition {
            obs: rng.normal_vec_f32(obs_dim),
            action: act(rng),
            reward: rng.normal() as f32,
            next_obs: rng.normal_vec_f32(obs_dim),
            terminated: i % 7 == 0,
            truncated: false,
            actor_id: 0,
            episode_id: 0,
            policy_version: 0,
        });
    }
    b
}

fn state(sac: &Sac) -> Vec<(String, Vec<f64>)> {
    sac.named_tensors()
        .unwrap()
        .into_iter()
        .map(|(k, t)| {
            let v = t.flatten_all().unwrap().to_dtype(DType::F64).unwrap();
            (k, v.to_vec1::<f64>().unwrap())
        })
        .collect()
}

fn agents() -> Vec<(Sac, Batch)> {
    let cfg = SacConfig {
        hidden: vec![16, 16],
        batch_size: 32,
        ent_coef: EntCoef::Auto { init: 1.0 },
        ..SacConfig::default()
    };
    let mut rng = Rng::seed(5);
    let pendulum = Sac::new(
        cfg.clone(),
        &Space::uniform_box(3, -8.0, 8.0),
        &Space::uniform_box(1, -2.0, 2.0),
        &mut rng,
        &Device::Cpu,
    )
    .unwrap();
    let b1 = batch(3, |r| vec![r.uniform_in(-2.0, 2.0) as f32], 32, &mut rng);
    let cartpole = Sac::new(
        cfg,
        &Space::uniform_box(4, -5.0, 5.0),
        &Space::Discrete { n: 2 },
        &mut rng,
        &Device::Cpu,
    )
    .unwrap();
    let b2 = batch(4, |r| vec![r.below(2) as f32], 32, &mut rng);
    vec![(pendulum, b1), (cartpole, b2)]
}

#[test]
fn a_nan_reward_skips_the_update_and_changes_nothing() {
    for (mut sac, clean) in agents() {
        let mut rng = Rng::seed(9);
        // A few real updates first, so the optimiser moments and α are not at their initial values.
        for _ in 0..3 {
            assert_eq!(sac.update(&clean, &mut rng).unwrap().skipped, None);
        }
        let (before, alpha, updates) = (state(&sac), sac.alpha(), sac.updates());
        for bad in [f32::NAN, f32::INFINITY] {
            let mut poisoned = clean.clone();
            poisoned.reward[17] = bad;
            let s = sac.update(&poisoned, &mut rng).unwrap();
            assert_eq!(s.skipped, Some("batch"), "{bad}: {s:?}");
            assert_eq!(s.alpha, alpha);
            assert_eq!(sac.updates(), updates, "a skipped update does not count");
            assert_eq!(sac.alpha(), alpha, "α is unchanged");
            assert!(state(&sac) == before, "no weight or moment changed");
        }
        let mut poisoned = clean.clone();
        poisoned.next_obs[5] = f32::NAN;
        assert_eq!(
            sac.update(&poisoned, &mut rng).unwrap().skipped,
            Some("batch")
        );
        // The next clean batch trains as usual, and everything stays finite.
        let s = sac.update(&clean, &mut rng).unwrap();
        assert_eq!(s.skipped, None);
        assert!(s.critic_loss.is_finite() && s.actor_loss.is_finite());
        assert_eq!(sac.updates(), updates + 1);
        assert!(state(&sac) != before);
        assert!(sac.policy_bytes().is_ok());
    }
}

#[test]
fn weights_with_a_nan_are_never_published_or_checkpointed() {
    let dir = std::env::temp_dir().join(format!("maxent-nonfinite-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (i, (mut sac, _)) in agents().into_iter().enumerate() {
        let path = dir.join(format!("ckpt{i}.safetensors"));
        checkpoint::save(&path, sac.named_tensors().unwrap(), sac.metadata()).unwrap();
        let good = std::fs::read(&path).unwrap();
        // Poison one actor weight through the checkpoint loader.
        let mut tensors: HashMap<String, Tensor> =
            sac.named_tensors().unwrap().into_iter().collect();
        let name = tensors
            .keys()
            .find(|k| k.starts_with("actor."))
            .unwrap()
            .clone();
        let t = &tensors[&name];
        let mut v = t
            .flatten_all()
            .unwrap()
            .to_dtype(DType::F64)
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        v[0] = f64::NAN;
        let poisoned = Tensor::from_vec(v, t.shape(), &Device::Cpu)
            .unwrap()
            .to_dtype(t.dtype())
            .unwrap();
        tensors.insert(name.clone(), poisoned);
        sac.load_state(&tensors, &sac.metadata()).unwrap();
        match sac.policy_bytes() {
            Err(SacError::NonFinite(n)) => assert_eq!(n, name),
            other => panic!("policy bytes of a NaN policy: {:?}", other.map(|b| b.len())),
        }
        let e = checkpoint::save(&path, sac.named_tensors().unwrap(), sac.metadata()).unwrap_err();
        assert!(e.to_string().contains(&name), "{e}");
        assert_eq!(
            std::fs::read(&path).unwrap(),
            good,
            "the last good checkpoint stays"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}
