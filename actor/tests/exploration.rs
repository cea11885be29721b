//! Per-actor exploration: spec parsing and printing, ε-greedy against a stand-in policy, the
//! Ape-X per-actor ε, and the bandit meta-controller learning which arm pays.
//! (The real SAC policy is exercised in `cli/src/actor_cmd.rs`'s tests and in `maxent-core`.)

use std::cell::Cell;

use maxent_actor::exploration::DEFAULT_ARMS;
use maxent_actor::{Arm, BanditReward, Exploration, ExplorationSpec, ScaledPolicy};
use maxent_core::explore::{EpsilonSchedule, StrategySpec};
use maxent_core::rng::Rng;
use maxent_core::sac::SacError;
use maxent_core::space::Space;

const OBS_DIM: usize = 3;

/// A stand-in policy over a box [−2, 2]: a = 2·tanh(obs₀ + scale·z), z ~ N(0, 1) from `rng`
/// (no draw at scale 0). Counts its calls and the observations it saw.
#[derive(Default)]
struct Fake {
    calls: Cell<usize>,
    rows: Cell<usize>,
}

impl ScaledPolicy for Fake {
    fn act_scaled(&self, obs: &[f32], scale: f64, rng: &mut Rng) -> Result<Vec<f32>, SacError> {
        self.calls.set(self.calls.get() + 1);
        self.rows.set(self.rows.get() + obs.len() / OBS_DIM);
        Ok(obs
            .chunks(OBS_DIM)
            .map(|row| {
                let z = if scale == 0.0 { 0.0 } else { rng.normal() };
                (2.0 * (row[0] as f64 + scale * z).tanh()) as f32
            })
            .collect())
    }
}

/// A stand-in policy over 4 discrete actions: always action 1.
struct FakeDiscrete;

impl ScaledPolicy for FakeDiscrete {
    fn act_scaled(&self, obs: &[f32], _scale: f64, _rng: &mut Rng) -> Result<Vec<f32>, SacError> {
        Ok(vec![1.0; obs.len() / OBS_DIM])
    }
}

fn pendulum_box() -> Space {
    Space::uniform_box(1, -2.0, 2.0)
}

fn spec(text: &str) -> ExplorationSpec {
    text.parse()
        .unwrap_or_else(|e| panic!("{text:?} should parse: {e}"))
}

fn err(text: &str) -> String {
    match text.parse::<ExplorationSpec>() {
        Ok(s) => panic!("{text:?} should be rejected, parsed as {s:?}"),
        Err(e) => e.to_string(),
    }
}

fn obs(k: usize, rng: &mut Rng) -> Vec<f32> {
    rng.normal_vec_f32(k * OBS_DIM)
}

#[test]
fn parses_every_kind_with_defaults() {
    assert_eq!(spec("policy"), ExplorationSpec::Policy);
    assert_eq!(ExplorationSpec::default(), ExplorationSpec::Policy);
    assert_eq!(
        spec("eps:0.1"),
        ExplorationSpec::Epsilon {
            schedule: EpsilonSchedule::constant(0.1),
            scale: 1.0
        }
    );
    assert_eq!(spec("eps"), spec("eps:0.1"));
    assert_eq!(spec("eps:epsilon=0.1"), spec("eps:0.1"));
    assert_eq!(
        spec("eps:start=1.0,end=0.05,steps=20000"),
        ExplorationSpec::Epsilon {
            schedule: EpsilonSchedule::Linear {
                start: 1.0,
                end: 0.05,
                steps: 20_000
            },
            scale: 1.0
        }
    );
    assert_eq!(
        spec("eps:steps=2e4"),
        spec("eps:start=1,end=0.05,steps=20000")
    );
    assert_eq!(
        spec(" eps : start=0.5 , end=0.01, decay=0.999 , scale=0 "),
        ExplorationSpec::Epsilon {
            schedule: EpsilonSchedule::Exponential {
                start: 0.5,
                end: 0.01,
                decay: 0.999
            },
            scale: 0.0
        }
    );
    assert_eq!(
        spec("apex"),
        ExplorationSpec::Apex {
            epsilon: 0.4,
            alpha: 7.0,
            scale: 1.0
        }
    );
    assert_eq!(spec("apex:eps=0.4,alpha=7"), spec("apex"));
    assert_eq!(
        spec("apex:epsilon=0.3,alpha=5,scale=0.5"),
        ExplorationSpec::Apex {
            epsilon: 0.3,
            alpha: 5.0,
            scale: 0.5
        }
    );

    let ExplorationSpec::Bandit(b) = spec("bandit") else {
        panic!("bandit")
    };
    assert_eq!(b.strategy, StrategySpec::default_for("sw_ucb").unwrap());
    assert_eq!(b.reward, BanditReward::Rank { window: 160 });
    let default_arms: Vec<Arm> = DEFAULT_ARMS
        .split('|')
        .map(|a| a.parse().unwrap())
        .collect();
    assert_eq!(b.arms, default_arms);
    assert!(b.arms.iter().any(|a| a.epsilon > 0.0) && b.arms.iter().any(|a| a.scale != 1.0));
    assert_eq!(spec("bandit:sw-ucb"), spec("bandit"));

    let ExplorationSpec::Bandit(t) = spec("bandit:thompson,arms=eps0|eps0.1|scale2|eps0.2+scale0")
    else {
        panic!("thompson")
    };
    assert_eq!(
        t.strategy,
        StrategySpec::default_for("thompson_beta").unwrap()
    );
    assert_eq!(
        t.arms,
        vec![
            Arm {
                epsilon: 0.0,
                scale: 1.0
            },
            Arm {
                epsilon: 0.1,
                scale: 1.0
            },
            Arm {
                epsilon: 0.0,
                scale: 2.0
            },
            Arm {
                epsilon: 0.2,
                scale: 0.0
            },
        ]
    );
    let ExplorationSpec::Bandit(w) =
        spec("bandit:strategy=sw-ucb,window=50,beta=0.5,epsilon=0.1,reward=raw")
    else {
        panic!("sw-ucb params")
    };
    assert_eq!(
        w.strategy,
        StrategySpec::SwUcb {
            window: 50,
            beta: 0.5,
            epsilon: 0.1
        }
    );
    assert_eq!(w.reward, BanditReward::Raw);
    let ExplorationSpec::Bandit(u) = spec("bandit:ucb,c=2,rank_window=20") else {
        panic!("ucb")
    };
    assert_eq!(u.strategy, StrategySpec::Ucb { c: 2.0 });
    assert_eq!(u.reward, BanditReward::Rank { window: 20 });
}

#[test]
fn display_parses_back() {
    for text in [
        "policy",
        "eps:0.1",
        "eps:0.25,scale=0",
        "eps:start=1.0,end=0.05,steps=20000",
        "eps:start=1,end=0,decay=0.9999",
        "apex",
        "apex:eps=0.3,alpha=2.5,scale=1.5",
        "bandit",
        "bandit:thompson,arms=eps0|eps0.01|eps0.1|scale0.5|scale1|scale2",
        "bandit:thompson-gaussian,noise_std=0.25,reward=raw",
        "bandit:sw-ucb,window=80,arms=eps0.05+scale0.5|scale0",
        "bandit:epsilon-greedy,epsilon=0.2",
        "bandit:greedy",
        "bandit:ucb1",
        "pink",
        "pink:scale=0.5,len=256",
        "colored:beta=2",
        "colored:0.5,len=64",
    ] {
        let s = spec(text);
        let shown = s.to_string();
        assert_eq!(spec(&shown), s, "{text:?} printed as {shown:?}");
    }
    assert_eq!(spec("eps:0.1").to_string(), "eps:0.1");
    assert_eq!(
        spec("eps:start=1,end=0.05,steps=20000").to_string(),
        "eps:start=1,end=0.05,steps=20000"
    );
    assert_eq!(spec("apex").to_string(), "apex:eps=0.4,alpha=7");
    assert_eq!(spec("colored:beta=1").to_string(), "pink");
    assert_eq!(
        spec("colored:2,scale=0.5").to_string(),
        "colored:beta=2,scale=0.5"
    );
    assert_eq!(
        spec("pink"),
        ExplorationSpec::Colored {
            beta: 1.0,
            scale: 1.0,
            len: 1024
        }
    );
}

#[test]
fn bad_specs_say_what_is_wrong() {
    let cases: &[(&str, &str)] = &[
        ("", "empty"),
        ("greedy", "unknown kind \"greedy\""),
        ("policy:scale=2", "policy takes no parameters"),
        ("eps:1.5", "is not a probability in [0, 1]"),
        ("eps:-0.1", "is not a probability"),
        ("eps:abc", "\"abc\" is not a finite number"),
        ("eps:0.1,0.2", "one bare ε"),
        ("eps:0.1,epsilon=0.2", "more than once"),
        ("eps:0.1,steps=100", "do not go together"),
        (
            "eps:start=1,end=0.1",
            "needs steps= (linear) or decay= (exponential)",
        ),
        ("eps:steps=100,decay=0.9", "exclude each other"),
        ("eps:steps=0", "steps must be >= 1"),
        ("eps:steps=1.5", "not a whole number"),
        ("eps:steps=100,end=2", "end = 2 is not a probability"),
        ("eps:start=1,decay=1.5", "decay = 1.5 must be in (0, 1]"),
        ("eps:scale=-1", "scale = -1 must be finite and >= 0"),
        ("eps:scale=inf", "not a finite number"),
        ("eps:0.1,temp=2", "eps has no parameter \"temp\""),
        ("eps:0.1,scale=1,scale=2", "scale is given twice"),
        ("eps:=3", "has no key"),
        ("apex:eps=1.2", "eps = 1.2 is not a probability"),
        ("apex:alpha=-1", "alpha = -1 must be >= 0"),
        ("apex:beta=1", "apex has no parameter \"beta\""),
        ("apex:0.4", "apex takes eps=, alpha=, scale="),
        ("bandit:nope", "unknown bandit strategy \"nope\""),
        ("bandit:sw-ucb,thompson", "one bare strategy name"),
        ("bandit:sw-ucb,strategy=ucb", "the strategy is given twice"),
        ("bandit:sw-ucb,window=0", "window must be >= 1"),
        ("bandit:sw-ucb,c=2", "has no parameter \"c\""),
        ("bandit:ucb,c=abc", "bad strategy spec"),
        ("bandit:arms=", "an empty arm"),
        ("bandit:arms=eps0.1||scale1", "an empty arm"),
        ("bandit:arms=eps2", "eps = 2 is not a probability"),
        ("bandit:arms=scale-1", "scale = -1 must be finite"),
        ("bandit:arms=temp2", "neither eps<ε> nor scale<s>"),
        ("bandit:arms=epsx", "\"x\" is not a number"),
        ("bandit:arms=eps0.1+eps0.2", "sets \"eps0.2\" twice"),
        ("bandit:reward=sum", "neither rank nor raw"),
        ("pink:2", "pink takes scale= and len="),
        ("pink:beta=2", "pink has no parameter \"beta\""),
        ("colored", "needs its exponent"),
        ("colored:1,beta=2", "beta is given twice"),
        ("colored:beta=5", "beta = 5 must be in [0, 4]"),
        ("pink:len=1000", "len = 1000 must be a power of two"),
        ("pink:len=2.5", "not a whole number"),
        ("pink:scale=-1", "scale = -1 must be finite and >= 0"),
        (
            "bandit:reward=rank,rank_window=0",
            "rank_window must be >= 1",
        ),
        (
            "bandit:reward=raw,rank_window=5",
            "rank_window= needs reward=rank",
        ),
    ];
    for (text, want) in cases {
        let e = err(text);
        assert!(
            e.starts_with(&format!("bad exploration spec {text:?}: ")),
            "{text:?}: {e}"
        );
        assert!(e.contains(want), "{text:?}: {e:?} should mention {want:?}");
    }
}

#[test]
fn epsilon_one_acts_uniformly_at_random_in_bounds() {
    let mut rng = Rng::seed(1);
    let k = 4;
    let mut ex = Exploration::new(&spec("eps:1"), 0, 1, k, &mut rng).unwrap();
    let policy = Fake::default();
    let space = Space::Box {
        low: vec![-2.0, 0.0],
        high: vec![2.0, 0.5],
    };
    let mut all = Vec::new();
    for _ in 0..500 {
        let o = obs(k, &mut rng);
        let a = ex.actions(&o, &policy, &space, &mut rng).unwrap();
        assert_eq!(a.len(), k * 2);
        assert!(a.chunks(2).all(|x| space.contains(x)), "{a:?}");
        all.extend(a.chunks(2).map(|x| x[0]));
    }
    assert_eq!(policy.calls.get(), 0, "ε = 1 never asks the policy");
    assert_eq!(ex.env_steps(), 2000);
    // Uniform on [−2, 2]: mean 0, a quarter below −1.
    let mean = all.iter().map(|&x| x as f64).sum::<f64>() / all.len() as f64;
    let low = all.iter().filter(|&&x| x < -1.0).count() as f64 / all.len() as f64;
    assert!(
        mean.abs() < 0.1 && (low - 0.25).abs() < 0.03,
        "{mean} {low}"
    );

    // Discrete actions: uniform over the indices.
    let d = Space::Discrete { n: 4 };
    let mut counts = [0usize; 4];
    for _ in 0..1000 {
        let o = obs(k, &mut rng);
        for a in ex.actions(&o, &FakeDiscrete, &d, &mut rng).unwrap() {
            assert!(d.contains(&[a]));
            counts[a as usize] += 1;
        }
    }
    assert!(
        counts.iter().all(|&c| (850..1150).contains(&c)),
        "{counts:?}"
    );
}

#[test]
fn epsilon_zero_and_policy_mode_match_the_policy() {
    let k = 5;
    let space = pendulum_box();
    let policy = Fake::default();
    for text in ["policy", "eps:0", "eps:0,scale=1", "apex:eps=0"] {
        let mut ex = Exploration::new(&spec(text), 0, 1, k, &mut Rng::seed(0)).unwrap();
        let (mut r1, mut r2) = (Rng::seed(3), Rng::seed(3));
        for _ in 0..20 {
            let o = obs(k, &mut Rng::seed(r1.next_u64()));
            r2.next_u64();
            let a = ex.actions(&o, &policy, &space, &mut r1).unwrap();
            let want = policy.act_scaled(&o, 1.0, &mut r2).unwrap();
            assert_eq!(a, want, "{text}");
        }
        assert_eq!(r1, r2, "{text}: no extra draws");
    }
    // scale 0 is the deterministic action.
    let mut ex = Exploration::new(&spec("eps:0,scale=0"), 0, 1, k, &mut Rng::seed(0)).unwrap();
    let o = obs(k, &mut Rng::seed(4));
    let a = ex.actions(&o, &policy, &space, &mut Rng::seed(5)).unwrap();
    assert_eq!(a, policy.act_scaled(&o, 0.0, &mut Rng::seed(0)).unwrap());
}

#[test]
fn policy_mode_leaves_the_rng_alone_when_built() {
    let mut rng = Rng::seed(9);
    for text in ["policy", "eps:0.3", "apex"] {
        Exploration::new(&spec(text), 0, 1, 3, &mut rng).unwrap();
    }
    assert_eq!(rng, Rng::seed(9));
}

#[test]
fn epsilon_mixes_random_and_policy_actions_and_decays_over_env_steps() {
    let k = 4;
    let space = pendulum_box();
    let policy = Fake::default();
    let mut rng = Rng::seed(2);
    let mut ex = Exploration::new(&spec("eps:0.25,scale=0"), 0, 1, k, &mut rng).unwrap();
    let mut random = 0usize;
    let n = 2000;
    for _ in 0..n {
        let o = obs(k, &mut rng);
        let det = policy.act_scaled(&o, 0.0, &mut Rng::seed(0)).unwrap();
        let a = ex.actions(&o, &policy, &space, &mut rng).unwrap();
        random += a.iter().zip(&det).filter(|(x, d)| x != d).count();
    }
    let frac = random as f64 / (n * k) as f64;
    assert!((frac - 0.25).abs() < 0.02, "{frac}");
    // Only the envs that did not explore reached the policy.
    assert_eq!(policy.rows.get() - n * k, n * k - random);

    // Linear decay over this actor's env steps (all envs together, warm-up included).
    let mut ex = Exploration::new(
        &spec("eps:start=1,end=0.1,steps=100"),
        0,
        1,
        k,
        &mut Rng::seed(0),
    )
    .unwrap();
    assert_eq!(ex.arm(0).epsilon, 1.0);
    ex.warmup_actions(&space, &mut rng);
    let o = obs(k, &mut rng);
    for _ in 0..4 {
        ex.actions(&o, &policy, &space, &mut rng).unwrap();
    }
    assert_eq!(ex.env_steps(), 20);
    assert!((ex.arm(3).epsilon - 0.82).abs() < 1e-12);
    for _ in 0..100 {
        ex.actions(&o, &policy, &space, &mut rng).unwrap();
    }
    assert_eq!(ex.arm(0).epsilon, 0.1);
    let d = ex.describe();
    assert_eq!(d["mode"], "eps");
    assert_eq!(d["epsilon"], 0.1);
    assert_eq!(d["env_steps"], 420);
    assert!(ex.summary().starts_with("eps ε=0.1000"), "{}", ex.summary());
}

#[test]
fn apex_epsilons_follow_the_formula() {
    let n = 8;
    let eps: Vec<f64> = (0..n)
        .map(|i| {
            let ex = Exploration::new(&spec("apex"), i, n, 2, &mut Rng::seed(0)).unwrap();
            assert_eq!(ex.arm(0), ex.arm(1), "all envs of one actor share εᵢ");
            ex.arm(0).epsilon
        })
        .collect();
    for (i, &e) in eps.iter().enumerate() {
        let want = 0.4f64.powf(1.0 + 7.0 * i as f64 / 7.0);
        assert!((e - want).abs() < 1e-15, "actor {i}: {e} vs {want}");
    }
    assert!((eps[0] - 0.4).abs() < 1e-15);
    assert!((eps[7] - 0.4f64.powi(8)).abs() < 1e-15);
    // One actor gets ε itself; other parameters follow the same formula.
    let one = Exploration::new(&spec("apex"), 0, 1, 1, &mut Rng::seed(0)).unwrap();
    assert_eq!(one.arm(0).epsilon, 0.4);
    let custom =
        Exploration::new(&spec("apex:eps=0.5,alpha=2"), 3, 4, 1, &mut Rng::seed(0)).unwrap();
    assert!((custom.arm(0).epsilon - 0.5f64.powf(3.0)).abs() < 1e-15);
    let d = custom.describe();
    assert_eq!(
        (d["mode"].as_str(), d["actor_id"].as_u64()),
        (Some("apex"), Some(3))
    );
    assert_eq!(d["num_actors"], 4);
    // The actor id must be one of the N.
    let e = Exploration::new(&spec("apex"), 5, 1, 1, &mut Rng::seed(0))
        .err()
        .expect("actor 5 of 1");
    assert!(e.to_string().contains("actor 5 of 1"), "{e}");
    // ...but only Ape-X cares.
    assert!(Exploration::new(&spec("eps:0.1"), 5, 1, 1, &mut Rng::seed(0)).is_ok());
    assert!(Exploration::new(&spec("policy"), 0, 0, 1, &mut Rng::seed(0)).is_err());
    assert!(Exploration::new(&spec("policy"), 0, 1, 0, &mut Rng::seed(0)).is_err());
}

/// Runs `episodes` episodes spread over `k` envs, paying the arm `best` about 1 more than the
/// others (plus noise), and returns the pulls per arm.
fn run_bandit(text: &str, k: usize, episodes: usize, best: usize, seed: u64) -> Vec<u64> {
    let mut ex = Exploration::new(&spec(text), 0, 1, k, &mut Rng::seed(seed)).unwrap();
    let mut noise = Rng::seed(seed + 100);
    for e in 0..episodes {
        let env = e % k;
        let arm = ex.arm_index(env).unwrap();
        let base = if arm == best { -150.0 } else { -400.0 };
        ex.episode_end(env, base + 100.0 * noise.normal());
    }
    ex.pulls().unwrap().to_vec()
}

#[test]
fn bandit_learns_to_pull_the_arm_that_pays() {
    let arms = "arms=eps0|eps0.1|eps0.3|scale0|scale2";
    for strategy in [
        "sw-ucb",
        "thompson",
        "thompson-gaussian,noise_std=0.5",
        "ucb",
    ] {
        let text = format!("bandit:{strategy},{arms}");
        for best in [1, 3] {
            let pulls = run_bandit(&text, 3, 600, best, 7);
            let total: u64 = pulls.iter().sum();
            assert_eq!(total, 600 + 3, "each finished episode starts one more");
            let top = (0..pulls.len()).max_by_key(|&a| pulls[a]).unwrap();
            assert_eq!(top, best, "{text}: {pulls:?}");
            // SW-UCB pulls uniformly half the time (Agent57's ε = 0.5); the others commit.
            let floor = if strategy == "sw-ucb" { 0.45 } else { 0.7 };
            assert!(
                pulls[best] as f64 > floor * total as f64,
                "{text}: {pulls:?}"
            );
            assert_eq!(pulls, run_bandit(&text, 3, 600, best, 7), "deterministic");
        }
    }
    // Raw rewards of order 1 work too.
    let pulls = run_bandit(
        "bandit:sw-ucb,reward=raw,beta=100,arms=eps0|scale0|scale2",
        2,
        400,
        2,
        1,
    );
    assert_eq!((0..3).max_by_key(|&a| pulls[a]), Some(2), "{pulls:?}");
}

#[test]
fn bandit_arms_drive_the_actions_and_warmup_episodes_are_not_counted() {
    let k = 2;
    let space = pendulum_box();
    let policy = Fake::default();
    let mut rng = Rng::seed(4);
    let mut ex =
        Exploration::new(&spec("bandit:thompson,arms=eps1|scale0"), 0, 1, k, &mut rng).unwrap();
    // Round-robin first: env 0 runs arm 0, env 1 arm 1.
    assert_eq!((ex.arm_index(0), ex.arm_index(1)), (Some(0), Some(1)));
    assert_eq!(
        ex.arm(0),
        Arm {
            epsilon: 1.0,
            scale: 1.0
        }
    );
    let o = obs(k, &mut rng);
    let a = ex.actions(&o, &policy, &space, &mut rng).unwrap();
    assert_eq!(policy.rows.get(), 1, "only env 1 asks the policy");
    // Env 1 acts deterministically with the policy (scale 0), env 0 at random.
    let det = policy.act_scaled(&o, 0.0, &mut Rng::seed(0)).unwrap();
    assert_eq!(a[1], det[1]);
    assert_ne!(a[0], det[0]);

    // An episode with warm-up steps says nothing about its arm.
    let mut ex = Exploration::new(&spec("bandit:sw-ucb"), 0, 1, k, &mut Rng::seed(0)).unwrap();
    ex.warmup_actions(&space, &mut rng);
    ex.episode_end(0, -100.0);
    let d = ex.describe();
    assert_eq!(
        (d["skipped"].as_u64(), d["episodes"].as_u64()),
        (Some(1), Some(0))
    );
    // The next episode of env 0 ran with the policy only: counted.
    ex.actions(&o, &policy, &space, &mut rng).unwrap();
    ex.episode_end(0, -90.0);
    let d = ex.describe();
    assert_eq!(
        (d["skipped"].as_u64(), d["episodes"].as_u64()),
        (Some(1), Some(1))
    );
    // Env 1's episode still had warm-up steps.
    ex.episode_end(1, -50.0);
    assert_eq!(ex.describe()["skipped"], 2);
    assert_eq!(d["mode"], "bandit");
    assert_eq!(d["arms"].as_array().unwrap().len(), 7);
    assert_eq!(d["current"].as_array().unwrap().len(), k);
    assert!(
        ex.summary().starts_with("bandit SW-UCB"),
        "{}",
        ex.summary()
    );
}

#[test]
fn episodes_finished_maps_episode_ids_to_envs() {
    let mut ex = Exploration::new(
        &spec("bandit:ucb,arms=eps0|eps0.5|scale2"),
        0,
        1,
        3,
        &mut Rng::seed(0),
    )
    .unwrap();
    assert_eq!(
        (0..3).map(|i| ex.arm_index(i).unwrap()).collect::<Vec<_>>(),
        vec![0, 1, 2]
    );
    let finished = [maxent_actor::EpisodeStat {
        episode_id: 11,
        ret: -5.0,
        len: 200,
        terminated: false,
    }];
    ex.episodes_finished(&[10, 11, 12], &finished);
    let d = ex.describe();
    assert_eq!(d["episodes"], 1);
    assert_eq!(d["arms"][1]["episodes"], 1);
    assert_eq!(d["arms"][1]["mean_return"], -5.0);
    assert_eq!(ex.pulls().unwrap().iter().sum::<u64>(), 4);
}

/// A stand-in policy over a box [−2, 2] that acts with given noise: a = 2·tanh(obs₀ + ε).
struct FakeNoise;

impl ScaledPolicy for FakeNoise {
    fn act_scaled(&self, _: &[f32], _: f64, _: &mut Rng) -> Result<Vec<f32>, SacError> {
        panic!("colored exploration acts through act_with_noise")
    }

    fn act_with_noise(&self, obs: &[f32], eps: &[f32]) -> Result<Vec<f32>, SacError> {
        Ok(obs
            .chunks(OBS_DIM)
            .zip(eps)
            .map(|(row, e)| 2.0 * (row[0] + e).tanh())
            .collect())
    }
}

/// Pink exploration hands the policy correlated unit-variance draws, one sequence per env,
/// scaled by `scale`; an episode's end restarts that env's sequence; discrete actions are
/// refused before anything runs.
#[test]
fn colored_noise_drives_the_policy_sample_per_env() {
    let k = 2;
    let mut x =
        Exploration::new(&spec("pink:scale=0.5,len=256"), 0, 1, k, &mut Rng::seed(1)).unwrap();
    let zeros = vec![0.0f32; k * OBS_DIM];
    let mut rng = Rng::seed(2);
    let before = rng.clone();
    // With obs₀ = 0 the action is 2·tanh(0.5·ε): invert it to read the draws back.
    let mut eps: Vec<Vec<f64>> = vec![Vec::new(); k];
    for _ in 0..256 * 20 {
        let a = x
            .actions(&zeros, &FakeNoise, &pendulum_box(), &mut rng)
            .unwrap();
        for (i, v) in a.iter().enumerate() {
            eps[i].push(((*v as f64) / 2.0).atanh() / 0.5);
        }
    }
    assert_eq!(rng, before, "colored noise draws from its own stream");
    assert_eq!(x.env_steps(), (256 * 20 * k) as u64);
    for e in &eps {
        let var = e.iter().map(|v| v * v).sum::<f64>() / e.len() as f64;
        let lag1 =
            e.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / e.iter().map(|v| v * v).sum::<f64>();
        assert!((var - 1.0).abs() < 0.25, "variance {var}");
        assert!(lag1 > 0.4, "pink noise is correlated in time: lag-1 {lag1}");
    }
    assert_ne!(eps[0][..10], eps[1][..10], "each env has its own sequence");
    // An episode end restarts that env's sequence (ColoredNoise::reset, tested in core).
    x.episode_end(0, 0.0);
    let a = x
        .actions(&zeros, &FakeNoise, &pendulum_box(), &mut rng)
        .unwrap();
    assert_eq!(a.len(), k);
    assert!(x.summary().contains("pink"), "{}", x.summary());
    assert_eq!(x.describe()["mode"], "colored");
    // Discrete actions have no Gaussian to color.
    let four = Space::Discrete { n: 4 };
    let e = maxent_actor::check_exploration_space(&spec("pink"), &four)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("box action space") && e.contains("4 discrete"),
        "{e}"
    );
    let e = x
        .actions(&zeros, &FakeDiscrete, &four, &mut rng)
        .unwrap_err()
        .to_string();
    assert!(e.contains("box action space"), "{e}");
    assert!(maxent_actor::check_exploration_space(&spec("eps:0.1"), &four).is_ok());
}
