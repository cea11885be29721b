//! Demonstrations files: exact round trips, episode iteration, recording from a policy, and
//! corrupt files rejected with errors that say what is wrong.

use candle_core::Device;
use maxent_core::demos::{record, DemoSource, Demos, FORMAT};
use maxent_core::env;
use maxent_core::rng::Rng;
use maxent_core::sac::{Sac, SacConfig};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("maxent-demos-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

/// Three episodes of lengths 3, 1, 4: terminated, truncated, terminated; random values.
fn sample() -> Demos {
    let mut rng = Rng::seed(11);
    let mut d = Demos::new(
        "Test-v0",
        2,
        3,
        Some(DemoSource {
            checkpoint: "/runs/a/checkpoint.safetensors".into(),
            updates: 1234,
            deterministic: true,
            seed: 7,
        }),
    );
    for (len, term) in [(3, true), (1, false), (4, true)] {
        for t in 0..len {
            let o = rng.normal_vec_f32(2);
            let a = rng.normal_vec_f32(3);
            let n = rng.normal_vec_f32(2);
            let last = t == len - 1;
            d.push(&o, &a, &n, rng.normal() as f32, last && term, last && !term)
                .unwrap();
        }
    }
    d.extra.insert("note".into(), "hand-made".into());
    d
}

#[test]
fn save_load_round_trip_is_exact() {
    let d = sample();
    d.validate().unwrap();
    assert_eq!(d.len(), 8);
    assert_eq!(d.episode_starts, vec![0, 3, 4]);
    let path = tmp("round_trip.safetensors");
    d.save(&path).unwrap();
    let back = Demos::load(&path).unwrap();
    assert_eq!(back, d);
    // Bit for bit, not only ==.
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&back.observations), bits(&d.observations));
    assert_eq!(bits(&back.actions), bits(&d.actions));
    assert_eq!(bits(&back.next_observations), bits(&d.next_observations));
    assert_eq!(bits(&back.rewards), bits(&d.rewards));
    // Saving again gives the same tensors (the header's metadata order is a hash map's).
    let (again, file) = (back.to_bytes().unwrap(), std::fs::read(&path).unwrap());
    let (a, b) = (
        SafeTensors::deserialize(&again).unwrap(),
        SafeTensors::deserialize(&file).unwrap(),
    );
    assert_eq!(a.len(), 7);
    for (name, t) in a.tensors() {
        let u = b.tensor(&name).unwrap();
        assert_eq!(
            (t.dtype(), t.shape(), t.data()),
            (u.dtype(), u.shape(), u.data())
        );
    }

    // The documented metadata.
    let bytes = std::fs::read(&path).unwrap();
    let (_, h) = SafeTensors::read_metadata(&bytes).unwrap();
    let m = h.metadata().clone().unwrap();
    assert_eq!(m["format"], FORMAT);
    assert_eq!(m["env"], "Test-v0");
    assert_eq!(m["episodes"], "3");
    assert_eq!(m["transitions"], "8");
    assert_eq!(m["checkpoint"], "/runs/a/checkpoint.safetensors");
    assert_eq!(m["updates"], "1234");
    assert_eq!(m["policy"], "deterministic");
    assert_eq!(m["seed"], "7");
    assert_eq!(m["note"], "hand-made");
    let mean: f64 = m["mean_return"].parse().unwrap();
    assert_eq!(mean, d.return_stats().0);

    // Without a source, and with no transitions at all.
    let mut plain = d.clone();
    plain.source = None;
    assert_eq!(
        Demos::from_bytes(&plain.to_bytes().unwrap()).unwrap(),
        plain
    );
    let empty = Demos::new("Test-v0", 2, 3, None);
    let back = Demos::from_bytes(&empty.to_bytes().unwrap()).unwrap();
    assert_eq!(back, empty);
    assert_eq!(back.episode_returns(), Vec::<f64>::new());
}

#[test]
fn episodes_iterate_in_order_with_their_returns() {
    let d = sample();
    let eps: Vec<_> = d.episodes().collect();
    assert_eq!(eps.len(), 3);
    assert_eq!(
        eps.iter().map(|e| (e.start, e.len())).collect::<Vec<_>>(),
        vec![(0, 3), (3, 1), (4, 4)]
    );
    assert_eq!(
        eps.iter().map(|e| e.ended_terminated()).collect::<Vec<_>>(),
        vec![true, false, true]
    );
    assert_eq!(eps[2].observations, &d.observations[8..16]);
    assert_eq!(eps[2].actions, &d.actions[12..24]);
    assert_eq!(eps[1].next_observations, &d.next_observations[6..8]);
    let returns = d.episode_returns();
    let want: Vec<f64> = [0..3, 3..4, 4..8]
        .into_iter()
        .map(|r| d.rewards[r].iter().map(|&x| x as f64).sum())
        .collect();
    assert_eq!(returns, want);
    let (mean, std) = d.return_stats();
    assert!((mean - want.iter().sum::<f64>() / 3.0).abs() < 1e-12);
    assert!(std > 0.0);
}

#[test]
fn push_and_save_reject_bad_data() {
    let mut d = Demos::new("Test-v0", 2, 1, None);
    let e = d.push(&[0.0; 3], &[0.0], &[0.0; 2], 0.0, false, false);
    assert!(e.unwrap_err().to_string().contains("expected 2"));
    let e = d.push(&[0.0; 2], &[0.0, 1.0], &[0.0; 2], 0.0, false, false);
    assert!(e.unwrap_err().to_string().contains("action has 2 values"));
    // An unfinished last episode cannot be saved, and nothing is written.
    d.push(&[0.0; 2], &[0.0], &[0.0; 2], 0.0, false, false)
        .unwrap();
    let path = tmp("unfinished.safetensors");
    let err = d.save(&path).unwrap_err().to_string();
    assert!(
        err.contains("does not end in terminated or truncated"),
        "{err}"
    );
    assert!(err.contains("unfinished.safetensors"), "{err}");
    assert!(!path.exists());
    // A NaN is refused.
    let mut d = sample();
    d.observations[5] = f32::NAN;
    let err = d.validate().unwrap_err().to_string();
    assert!(
        err.contains("observations row 2 has a non-finite value"),
        "{err}"
    );
}

/// The tensors of a file as (dtype, shape, bytes), to corrupt and write back.
type Raw = BTreeMap<String, (Dtype, Vec<usize>, Vec<u8>)>;

fn raw(d: &Demos) -> (Raw, HashMap<String, String>) {
    let bytes = d.to_bytes().unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let t = st
        .tensors()
        .into_iter()
        .map(|(k, v)| (k, (v.dtype(), v.shape().to_vec(), v.data().to_vec())))
        .collect();
    (t, d.metadata())
}

fn bytes_of(t: &Raw, meta: &HashMap<String, String>) -> Vec<u8> {
    let views: Vec<(String, TensorView<'_>)> = t
        .iter()
        .map(|(k, (dt, sh, b))| (k.clone(), TensorView::new(*dt, sh.clone(), b).unwrap()))
        .collect();
    safetensors::serialize(views, Some(meta.clone())).unwrap()
}

/// `corrupt` applied to `sample()`'s file must fail to load with a message containing `want`.
fn rejects(what: &str, want: &str, corrupt: impl FnOnce(&mut Raw, &mut HashMap<String, String>)) {
    let (mut t, mut m) = raw(&sample());
    corrupt(&mut t, &mut m);
    let path = tmp(&format!("corrupt-{}.safetensors", what.replace(' ', "_")));
    std::fs::write(&path, bytes_of(&t, &m)).unwrap();
    let err = Demos::load(&path)
        .err()
        .unwrap_or_else(|| panic!("{what}: loaded"))
        .to_string();
    assert!(err.contains(want), "{what}: {err:?} lacks {want:?}");
    assert!(
        err.contains(path.to_str().unwrap()),
        "{what}: {err:?} names no file"
    );
}

fn starts(v: &[i64]) -> (Dtype, Vec<usize>, Vec<u8>) {
    (
        Dtype::I64,
        vec![v.len()],
        v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    )
}

#[test]
fn corrupt_files_are_rejected_with_clear_errors() {
    // The untouched file loads.
    let (t, m) = raw(&sample());
    assert_eq!(Demos::from_bytes(&bytes_of(&t, &m)).unwrap(), sample());

    // Shapes.
    rejects(
        "actions rows",
        "tensor actions has shape [7, 3], expected [8, 3]",
        |t, _| {
            let a = t.get_mut("actions").unwrap();
            a.1 = vec![7, 3];
            a.2.truncate(7 * 3 * 4);
        },
    );
    rejects(
        "next obs columns",
        "tensor next_observations has shape [8, 1], expected [8, 2]",
        |t, _| {
            let a = t.get_mut("next_observations").unwrap();
            a.1 = vec![8, 1];
            a.2.truncate(8 * 4);
        },
    );
    rejects(
        "rewards rank",
        "tensor rewards has shape [8, 1], expected 1 dimensions",
        |t, _| t.get_mut("rewards").unwrap().1 = vec![8, 1],
    );
    rejects(
        "truncated rows",
        "tensor truncated has shape [9], expected [8]",
        |t, _| {
            let a = t.get_mut("truncated").unwrap();
            a.1 = vec![9];
            a.2.push(0);
        },
    );
    rejects(
        "terminated dtype",
        "tensor terminated has dtype F32, expected U8",
        |t, _| {
            let a = t.get_mut("terminated").unwrap();
            a.0 = Dtype::F32;
            a.2 = a.2.iter().flat_map(|&b| (b as f32).to_le_bytes()).collect();
        },
    );
    rejects("missing tensor", "missing tensor rewards", |t, _| {
        t.remove("rewards");
    });
    rejects(
        "flag value",
        "terminated row 2 is 2, expected 0 or 1",
        |t, _| {
            t.get_mut("terminated").unwrap().2[2] = 2;
        },
    );

    // Episode boundaries.
    rejects(
        "starts out of range",
        "episode_starts[2] = 8 is out of range: there are 8 transitions",
        |t, _| {
            t.insert("episode_starts".into(), starts(&[0, 3, 8]));
        },
    );
    rejects(
        "starts not increasing",
        "episode_starts is not increasing: [1] = 4 then [2] = 3",
        |t, _| {
            t.insert("episode_starts".into(), starts(&[0, 4, 3]));
        },
    );
    rejects(
        "starts not at 0",
        "episode_starts[0] is 1: the first episode must start at row 0",
        |t, _| {
            t.insert("episode_starts".into(), starts(&[1, 3, 4]));
        },
    );
    rejects("negative start", "episode_starts[1] = -3 < 0", |t, _| {
        t.insert("episode_starts".into(), starts(&[0, -3, 4]));
    });
    rejects(
        "no starts",
        "8 transitions but episode_starts is empty",
        |t, _| {
            t.insert("episode_starts".into(), starts(&[]));
        },
    );
    rejects(
        "episode without end",
        "episode 2 (rows 4..8) does not end in terminated or truncated",
        |t, _| {
            t.get_mut("terminated").unwrap().2[7] = 0;
        },
    );
    rejects(
        "end flag mid-episode",
        "episode 0 (rows 0..3) has terminated or truncated set at row 1",
        |t, _| {
            t.get_mut("truncated").unwrap().2[1] = 1;
        },
    );
    rejects(
        "starts miss a boundary",
        "episode 0 (rows 0..4) has terminated or truncated set at row 2",
        |t, _| {
            t.insert("episode_starts".into(), starts(&[0, 4]));
        },
    );

    // Metadata.
    rejects("wrong format", "format is \"maxent-sac-v1\"", |_, m| {
        m.insert("format".into(), "maxent-sac-v1".into());
    });
    rejects("no format", "no \"format\" metadata", |_, m| {
        m.remove("format");
    });
    rejects("no env", "metadata has no \"env\"", |_, m| {
        m.remove("env");
    });
    rejects(
        "episodes mismatch",
        "metadata says episodes = 4 but the tensors hold 3",
        |_, m| {
            m.insert("episodes".into(), "4".into());
        },
    );
    rejects(
        "bad policy",
        "metadata \"policy\" is \"greedy\", expected",
        |_, m| {
            m.insert("policy".into(), "greedy".into());
        },
    );

    // Not safetensors at all, and no file.
    let path = tmp("garbage.safetensors");
    std::fs::write(&path, b"definitely not safetensors").unwrap();
    let err = Demos::load(&path).unwrap_err().to_string();
    assert!(err.contains("not a safetensors file"), "{err}");
    let err = Demos::load(&tmp("absent.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("absent.safetensors") && err.contains("io"),
        "{err}"
    );
}

fn agent(env_id: &str) -> Sac {
    let e = env::make(env_id).unwrap();
    let cfg = SacConfig {
        hidden: vec![16, 16],
        ..Default::default()
    };
    Sac::new(
        cfg,
        &e.observation_space(),
        &e.action_space(),
        &mut Rng::seed(1),
        &Device::Cpu,
    )
    .unwrap()
}

#[test]
fn record_keeps_gymnasium_semantics() {
    // Pendulum never terminates: every episode is 200 steps, truncated at its last.
    let sac = agent("Pendulum-v1");
    let mut e: Box<dyn env::VecEnv> = Box::new(env::Local::new("Pendulum-v1", 1).unwrap());
    let mut seen = Vec::new();
    let d = record(&sac, e.as_mut(), 3, true, &mut Rng::seed(5), None, |ep| {
        seen.push((ep.index, ep.len(), ep.ret()))
    })
    .unwrap();
    d.validate().unwrap();
    assert_eq!((d.len(), d.num_episodes()), (600, 3));
    assert_eq!(d.episode_starts, vec![0, 200, 400]);
    assert_eq!(
        (d.obs_dim, d.act_dim, d.env_id.as_str()),
        (3, 1, "Pendulum-v1")
    );
    assert!(d.terminated.iter().all(|&t| !t));
    let trunc: Vec<usize> = (0..600).filter(|&i| d.truncated[i]).collect();
    assert_eq!(trunc, vec![199, 399, 599]);
    // Within an episode, each next observation is the following row's observation.
    for ep in d.episodes() {
        for i in 0..ep.len() - 1 {
            assert_eq!(
                ep.next_observations[i * 3..i * 3 + 3],
                ep.observations[(i + 1) * 3..(i + 2) * 3]
            );
        }
    }
    assert_eq!(
        seen,
        d.episodes()
            .map(|e| (e.index, e.len(), e.ret()))
            .collect::<Vec<_>>()
    );
    assert!(d.actions.iter().all(|a| (-2.0..=2.0).contains(a)));

    // Same seed, same demos; stochastic actions start from the same reset states.
    let again = record(&sac, e.as_mut(), 3, true, &mut Rng::seed(5), None, |_| {}).unwrap();
    assert_eq!(again, d);
    let stoch = record(&sac, e.as_mut(), 3, false, &mut Rng::seed(5), None, |_| {}).unwrap();
    assert_ne!(stoch.actions, d.actions);
    for k in 0..3 {
        let r = 600 / 3 * k * 3;
        assert_eq!(stoch.observations[r..r + 3], d.observations[r..r + 3]);
    }
    let path = tmp("recorded.safetensors");
    d.save(&path).unwrap();
    assert_eq!(Demos::load(&path).unwrap(), d);

    // CartPole: an untrained policy falls, so episodes end terminated; actions are indices.
    let sac = agent("CartPole-v1");
    let mut e: Box<dyn env::VecEnv> = Box::new(env::Local::new("CartPole-v1", 1).unwrap());
    let d = record(&sac, e.as_mut(), 4, true, &mut Rng::seed(2), None, |_| {}).unwrap();
    assert_eq!(d.num_episodes(), 4);
    assert!(d
        .episodes()
        .all(|ep| ep.ended_terminated() && ep.len() < 500));
    assert!(d.actions.iter().all(|&a| a == 0.0 || a == 1.0));
    assert_eq!(Demos::from_bytes(&d.to_bytes().unwrap()).unwrap(), d);

    // A policy for another env is refused.
    let mut e: Box<dyn env::VecEnv> = Box::new(env::Local::new("CartPole-v1", 1).unwrap());
    let err = record(
        &agent("Pendulum-v1"),
        e.as_mut(),
        1,
        true,
        &mut Rng::seed(0),
        None,
        |_| {},
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("CartPole-v1 has 4 and 1"), "{err}");
}
