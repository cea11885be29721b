//! Per-actor exploration: how an actor turns its copy of the policy into the actions it takes.
//!
//! Every exploration setting is an [`Arm`] — a pair (ε, scale): with probability ε an env gets a
//! uniformly random action from the action space (for a box that is a uniform point of the box,
//! for discrete actions a uniform index), otherwise the policy's action sampled with its noise
//! scaled by `scale` ([`Sac::act_scaled`]: the Gaussian σ × scale for a box, the softmax
//! temperature for discrete actions; 1 is SAC's own sampling, 0 the deterministic action).
//!
//! An [`ExplorationSpec`] (the `--explore` flag of `maxent actor`) chooses how the arm is set:
//!
//! | spec | arm |
//! |---|---|
//! | `policy` (default) | (0, 1): the SAC policy's own sampling |
//! | `eps:0.1` | (0.1, 1) |
//! | `eps:start=1,end=0.05,steps=20000` | ε decays linearly over this actor's env steps |
//! | `eps:start=1,end=0.05,decay=0.9999` | ε = end + (start − end)·decayᵗ |
//! | `apex` / `apex:eps=0.4,alpha=7` | Ape-X: εᵢ = ε^(1+α·i/(N−1)) for actor i of N |
//! | `bandit:sw-ucb` / `bandit:thompson` | a meta-controller picks an arm per episode |
//!
//! The grammar is `KIND[:ITEM,ITEM,...]`, an item being `key=value` or a bare value:
//!
//! * `policy` — no items.
//! * `eps` — a bare number (or `epsilon=`) is a constant ε; otherwise `start` (default 1),
//!   `end` (default 0.05) and either `steps` (linear) or `decay` (exponential). `eps` alone is
//!   a constant 0.1. The step count t is this actor's env steps, all its envs together and the
//!   uniformly random warm-up steps before the first weights included.
//! * `apex` — `eps` (default 0.4), `alpha` (default 7); needs the actor id and the number of
//!   actors (`--actor-id`, `--num-actors`); N = 1 gives ε itself.
//! * `bandit` — a bare strategy name (or `strategy=`; default `sw-ucb`): `sw-ucb` (Agent57's
//!   sliding-window UCB, τ = 160, β = 1, ε = 0.5), `thompson` (Beta–Bernoulli Thompson
//!   sampling), `thompson-gaussian`, `ucb`, `epsilon-greedy` or `greedy`; `arms=` a
//!   `|`-separated arm list (default [`DEFAULT_ARMS`]), an arm being `eps<ε>`, `scale<s>` or
//!   `eps<ε>+scale<s>`; `reward=rank` (default) or `reward=raw`, with `rank_window=` (default
//!   160); every other key is a parameter of the strategy (`window=80`, `beta=0.5`, `c=2`, ...,
//!   as [`StrategySpec`] parses them).
//! * `eps` and `apex` also take `scale=` (default 1), the noise scale of the non-random actions.
//!
//! Only the bandit draws from its own stream (forked off the actor's [`Rng`] when the
//! [`Exploration`] is made); every other draw comes from the `rng` passed to
//! [`Exploration::actions`], so the default `policy` mode consumes exactly what the actor's plain
//! `policy.act(obs, false, rng)` did.

use std::collections::VecDeque;
use std::fmt;
use std::str::FromStr;

use maxent_core::explore::{
    apex_epsilon, EpsilonSchedule, Strategy, StrategySpec, APEX_ALPHA, APEX_EPSILON,
};
use maxent_core::rng::Rng;
use maxent_core::sac::{Sac, SacError};
use maxent_core::space::Space;
use serde_json::{json, Value};

use crate::collector::{random_action, EpisodeStat};

/// The default bandit arms: the deterministic policy, three noise scales around SAC's own
/// sampling (scale 1, which is also ε = 0), and three ε values of uniform random actions.
pub const DEFAULT_ARMS: &str = "scale0|scale0.5|scale1|scale2|eps0.01|eps0.1|eps0.3";

/// The default window of recent episode returns that a return is ranked against.
pub const DEFAULT_RANK_WINDOW: usize = 160;

/// The default ε of `eps` without a value.
pub const DEFAULT_EPSILON: f64 = 0.1;
/// The default start of a decaying ε.
pub const DEFAULT_EPSILON_START: f64 = 1.0;
/// The default end of a decaying ε.
pub const DEFAULT_EPSILON_END: f64 = 0.05;

/// Why an exploration spec was rejected.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("bad exploration spec {spec:?}: {reason}")]
pub struct ExplorationSpecError {
    /// The spec text.
    pub spec: String,
    /// What is wrong with it.
    pub reason: String,
}

/// Why exploration could not be set up or could not act.
#[derive(Debug, thiserror::Error)]
pub enum ExplorationError {
    /// Settings that do not fit together (e.g. an Ape-X actor id ≥ the number of actors).
    #[error("exploration: {0}")]
    Config(String),
    /// The policy failed to act.
    #[error(transparent)]
    Policy(#[from] SacError),
}

/// One exploration setting: with probability `epsilon` a uniformly random action, otherwise
/// the policy's action sampled with its noise multiplied by `scale`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Arm {
    /// Probability of a uniformly random action, in [0, 1].
    pub epsilon: f64,
    /// Noise scale of the policy's sample (σ multiplier or softmax temperature), ≥ 0.
    pub scale: f64,
}

impl Arm {
    /// SAC's own sampling: ε = 0, scale 1.
    pub const POLICY: Arm = Arm {
        epsilon: 0.0,
        scale: 1.0,
    };

    fn validate(&self) -> Result<(), String> {
        if !(0.0..=1.0).contains(&self.epsilon) {
            return Err(format!(
                "eps = {} is not a probability in [0, 1]",
                self.epsilon
            ));
        }
        check_scale(self.scale)
    }
}

fn check_scale(scale: f64) -> Result<(), String> {
    if scale.is_finite() && scale >= 0.0 {
        Ok(())
    } else {
        Err(format!("scale = {scale} must be finite and >= 0"))
    }
}

impl fmt::Display for Arm {
    /// `eps0.1`, `scale2` or `eps0.1+scale0` (the form [`FromStr`] parses).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.epsilon == 0.0, self.scale == 1.0) {
            (true, _) => write!(f, "scale{}", self.scale),
            (false, true) => write!(f, "eps{}", self.epsilon),
            (false, false) => write!(f, "eps{}+scale{}", self.epsilon, self.scale),
        }
    }
}

impl FromStr for Arm {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        let text = text.trim();
        if text.is_empty() {
            return Err("an empty arm (arms are eps<ε>, scale<s> or eps<ε>+scale<s>)".into());
        }
        let (mut epsilon, mut scale) = (None, None);
        for part in text.split('+').map(str::trim) {
            let (slot, value) = if let Some(v) = part.strip_prefix("eps") {
                (&mut epsilon, v)
            } else if let Some(v) = part.strip_prefix("scale") {
                (&mut scale, v)
            } else {
                return Err(format!(
                    "arm {text:?}: {part:?} is neither eps<ε> nor scale<s>"
                ));
            };
            if slot.is_some() {
                return Err(format!("arm {text:?} sets {part:?} twice"));
            }
            *slot = Some(
                value
                    .parse::<f64>()
                    .map_err(|_| format!("arm {text:?}: {value:?} is not a number"))?,
            );
        }
        let arm = Arm {
            epsilon: epsilon.unwrap_or(0.0),
            scale: scale.unwrap_or(1.0),
        };
        arm.validate().map_err(|e| format!("arm {text:?}: {e}"))?;
        Ok(arm)
    }
}

/// What the bandit meta-controller is paid for an episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BanditReward {
    /// The return's rank among the last `window` episode returns of this actor (all arms):
    /// (#smaller + ½·#equal) / #returns, in [0, 1]; ½ for the first episode.
    Rank {
        /// How many recent returns a return is ranked against.
        window: usize,
    },
    /// The raw episode return.
    Raw,
}

/// The bandit meta-controller's settings.
#[derive(Clone, Debug, PartialEq)]
pub struct BanditSpec {
    /// The arm-selection rule.
    pub strategy: StrategySpec,
    /// The exploration settings it chooses among.
    pub arms: Vec<Arm>,
    /// How an episode return becomes the bandit's reward.
    pub reward: BanditReward,
}

/// How an actor explores; see the module documentation for the spec grammar.
#[derive(Clone, Debug, PartialEq, Default)]
pub enum ExplorationSpec {
    /// The SAC policy's own sampling.
    #[default]
    Policy,
    /// ε-greedy with a schedule over this actor's env steps.
    Epsilon {
        /// ε as a function of the env steps.
        schedule: EpsilonSchedule,
        /// Noise scale of the non-random actions.
        scale: f64,
    },
    /// The Ape-X per-actor constant εᵢ = ε^(1 + α·i/(N−1)).
    Apex {
        /// The base ε (0.4 in Ape-X).
        epsilon: f64,
        /// The exponent spread α (7 in Ape-X).
        alpha: f64,
        /// Noise scale of the non-random actions.
        scale: f64,
    },
    /// A bandit over arms, one arm per episode per env.
    Bandit(BanditSpec),
}

/// The spec's `KIND[:ITEM,...]` items: bare values and `key=value` pairs, in order.
struct Items<'a> {
    spec: &'a str,
    kind: &'a str,
    bare: Vec<&'a str>,
    pairs: Vec<(&'a str, &'a str)>,
}

impl<'a> Items<'a> {
    fn parse(spec: &'a str, kind: &'a str, rest: &'a str) -> Result<Self, ExplorationSpecError> {
        let mut items = Items {
            spec,
            kind,
            bare: Vec::new(),
            pairs: Vec::new(),
        };
        for item in rest.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            match item.split_once('=') {
                Some((k, v)) => {
                    let (k, v) = (k.trim(), v.trim());
                    if k.is_empty() {
                        return Err(items.err(format!("{item:?} has no key")));
                    }
                    if items.pairs.iter().any(|(pk, _)| *pk == k) {
                        return Err(items.err(format!("{k} is given twice")));
                    }
                    items.pairs.push((k, v));
                }
                None => items.bare.push(item),
            }
        }
        Ok(items)
    }

    fn err(&self, reason: impl Into<String>) -> ExplorationSpecError {
        ExplorationSpecError {
            spec: self.spec.to_string(),
            reason: reason.into(),
        }
    }

    /// Fails on any key outside `known`.
    fn only(&self, known: &[&str]) -> Result<(), ExplorationSpecError> {
        match self.pairs.iter().find(|(k, _)| !known.contains(k)) {
            Some((k, _)) => Err(self.err(format!(
                "{} has no parameter {k:?} (it has: {})",
                self.kind,
                known.join(", ")
            ))),
            None => Ok(()),
        }
    }

    fn at_most_one_bare(&self, what: &str) -> Result<Option<&'a str>, ExplorationSpecError> {
        match self.bare.as_slice() {
            [] => Ok(None),
            [one] => Ok(Some(one)),
            [_, two, ..] => Err(self.err(format!(
                "{two:?} is not key=value ({} takes one bare {what} at most)",
                self.kind
            ))),
        }
    }

    fn get(&self, key: &str) -> Option<&'a str> {
        self.pairs.iter().find(|(k, _)| *k == key).map(|(_, v)| *v)
    }

    fn num(&self, key: &str, text: &str) -> Result<f64, ExplorationSpecError> {
        match text.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(self.err(format!("{key} = {text:?} is not a finite number"))),
        }
    }

    fn num_or(&self, key: &str, default: f64) -> Result<f64, ExplorationSpecError> {
        self.get(key).map_or(Ok(default), |t| self.num(key, t))
    }

    /// A count: a non-negative integer (written as an integer or as e.g. `2e4`).
    fn count(&self, key: &str, text: &str) -> Result<u64, ExplorationSpecError> {
        if let Ok(n) = text.parse::<u64>() {
            return Ok(n);
        }
        match text.parse::<f64>() {
            Ok(v) if v >= 0.0 && v.fract() == 0.0 && v < 1.8e19 => Ok(v as u64),
            _ => Err(self.err(format!("{key} = {text:?} is not a whole number"))),
        }
    }

    fn scale(&self) -> Result<f64, ExplorationSpecError> {
        let scale = self.num_or("scale", 1.0)?;
        check_scale(scale).map_err(|e| self.err(e))?;
        Ok(scale)
    }
}

/// Strategy names accepted after `bandit:` and the [`StrategySpec`] name each stands for.
const STRATEGY_ALIASES: [(&str, &str); 12] = [
    ("sw-ucb", "sw_ucb"),
    ("sw_ucb", "sw_ucb"),
    ("thompson", "thompson_beta"),
    ("thompson-beta", "thompson_beta"),
    ("thompson_beta", "thompson_beta"),
    ("thompson-gaussian", "thompson_gaussian"),
    ("thompson_gaussian", "thompson_gaussian"),
    ("ucb", "ucb"),
    ("epsilon-greedy", "epsilon_greedy"),
    ("epsilon_greedy", "epsilon_greedy"),
    ("greedy", "greedy"),
    ("ucb1", "ucb"),
];

impl ExplorationSpec {
    /// The spec's kind: `policy`, `eps`, `apex` or `bandit`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Policy => "policy",
            Self::Epsilon { .. } => "eps",
            Self::Apex { .. } => "apex",
            Self::Bandit(_) => "bandit",
        }
    }

    fn parse_eps(items: &Items) -> Result<Self, ExplorationSpecError> {
        items.only(&["epsilon", "eps", "start", "end", "steps", "decay", "scale"])?;
        let bare = items.at_most_one_bare("ε")?;
        let constant = match (bare, items.get("epsilon"), items.get("eps")) {
            (None, None, None) => None,
            (Some(v), None, None) => Some(("eps", v)),
            (None, Some(v), None) => Some(("epsilon", v)),
            (None, None, Some(v)) => Some(("eps", v)),
            _ => return Err(items.err("ε is given more than once")),
        };
        let decaying = ["start", "end", "steps", "decay"]
            .into_iter()
            .find(|k| items.get(k).is_some());
        let schedule = match (constant, decaying) {
            (Some(_), Some(k)) => {
                return Err(items.err(format!(
                    "a constant ε and {k}= do not go together (use start, end and steps or decay)"
                )))
            }
            (Some((k, v)), None) => EpsilonSchedule::constant(items.num(k, v)?),
            (None, None) => EpsilonSchedule::constant(DEFAULT_EPSILON),
            (None, Some(_)) => {
                let start = items.num_or("start", DEFAULT_EPSILON_START)?;
                let end = items.num_or("end", DEFAULT_EPSILON_END)?;
                match (items.get("steps"), items.get("decay")) {
                    (Some(_), Some(_)) => {
                        return Err(items.err(
                            "steps= (linear decay) and decay= (exponential) exclude each other",
                        ))
                    }
                    (Some(s), None) => {
                        let steps = items.count("steps", s)?;
                        if steps == 0 {
                            return Err(items.err("steps must be >= 1"));
                        }
                        EpsilonSchedule::Linear { start, end, steps }
                    }
                    (None, Some(d)) => EpsilonSchedule::Exponential {
                        start,
                        end,
                        decay: items.num("decay", d)?,
                    },
                    (None, None) => {
                        return Err(
                            items.err("a decaying ε needs steps= (linear) or decay= (exponential)")
                        )
                    }
                }
            }
        };
        schedule.validate().map_err(|e| items.err(e))?;
        Ok(Self::Epsilon {
            schedule,
            scale: items.scale()?,
        })
    }

    fn parse_apex(items: &Items) -> Result<Self, ExplorationSpecError> {
        items.only(&["eps", "epsilon", "alpha", "scale"])?;
        if let Some(b) = items.bare.first() {
            return Err(items.err(format!(
                "{b:?} is not key=value (apex takes eps=, alpha=, scale=)"
            )));
        }
        let epsilon = match (items.get("eps"), items.get("epsilon")) {
            (Some(_), Some(_)) => return Err(items.err("ε is given more than once")),
            (Some(v), None) => items.num("eps", v)?,
            (None, Some(v)) => items.num("epsilon", v)?,
            (None, None) => APEX_EPSILON,
        };
        if !(0.0..=1.0).contains(&epsilon) {
            return Err(items.err(format!("eps = {epsilon} is not a probability in [0, 1]")));
        }
        let alpha = items.num_or("alpha", APEX_ALPHA)?;
        if alpha < 0.0 {
            return Err(items.err(format!("alpha = {alpha} must be >= 0")));
        }
        Ok(Self::Apex {
            epsilon,
            alpha,
            scale: items.scale()?,
        })
    }

    fn parse_bandit(items: &Items) -> Result<Self, ExplorationSpecError> {
        let name = match (
            items.at_most_one_bare("strategy name")?,
            items.get("strategy"),
        ) {
            (Some(_), Some(_)) => return Err(items.err("the strategy is given twice")),
            (Some(n), None) | (None, Some(n)) => n,
            (None, None) => "sw-ucb",
        };
        let strategy_name = STRATEGY_ALIASES
            .iter()
            .find(|(alias, _)| *alias == name)
            .map(|(_, n)| *n)
            .ok_or_else(|| {
                items.err(format!(
                    "unknown bandit strategy {name:?} (expected one of: sw-ucb, thompson, \
                     thompson-gaussian, ucb, epsilon-greedy, greedy)"
                ))
            })?;
        let arms_text = items.get("arms").unwrap_or(DEFAULT_ARMS);
        let arms = arms_text
            .split('|')
            .map(Arm::from_str)
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| items.err(e))?;
        let reward = match items.get("reward").unwrap_or("rank") {
            "rank" => {
                let window = match items.get("rank_window") {
                    Some(t) => items.count("rank_window", t)?,
                    None => DEFAULT_RANK_WINDOW as u64,
                };
                if window == 0 {
                    return Err(items.err("rank_window must be >= 1"));
                }
                BanditReward::Rank {
                    window: usize::try_from(window)
                        .map_err(|_| items.err("rank_window is too large"))?,
                }
            }
            "raw" => {
                if items.get("rank_window").is_some() {
                    return Err(items.err("rank_window= needs reward=rank"));
                }
                BanditReward::Raw
            }
            other => return Err(items.err(format!("reward = {other:?} is neither rank nor raw"))),
        };
        // Everything else is the strategy's.
        let own = ["strategy", "arms", "reward", "rank_window"];
        let params: Vec<String> = items
            .pairs
            .iter()
            .filter(|(k, _)| !own.contains(k))
            .map(|(k, v)| format!("{k}={v}"))
            .collect();
        let strategy_text = if params.is_empty() {
            strategy_name.to_string()
        } else {
            format!("{strategy_name}:{}", params.join(","))
        };
        let strategy: StrategySpec = strategy_text
            .parse()
            .map_err(|e| items.err(format!("{e}")))?;
        Ok(Self::Bandit(BanditSpec {
            strategy,
            arms,
            reward,
        }))
    }
}

impl FromStr for ExplorationSpec {
    type Err = ExplorationSpecError;

    fn from_str(text: &str) -> Result<Self, ExplorationSpecError> {
        let spec = text.trim();
        let (kind, rest) = spec.split_once(':').unwrap_or((spec, ""));
        let kind = kind.trim();
        let items = Items::parse(text, kind, rest)?;
        match kind {
            "policy" => {
                if rest.trim().is_empty() {
                    Ok(Self::Policy)
                } else {
                    Err(items.err("policy takes no parameters"))
                }
            }
            "eps" | "epsilon" => Self::parse_eps(&items),
            "apex" => Self::parse_apex(&items),
            "bandit" => Self::parse_bandit(&items),
            "" => Err(items.err("empty (expected policy, eps, apex or bandit)")),
            other => Err(items.err(format!(
                "unknown kind {other:?} (expected policy, eps, apex or bandit)"
            ))),
        }
    }
}

impl fmt::Display for ExplorationSpec {
    /// The canonical form, which [`FromStr`] parses back to an equal spec.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Policy => write!(f, "policy"),
            Self::Epsilon { schedule, scale } => {
                match *schedule {
                    EpsilonSchedule::Constant { epsilon } => write!(f, "eps:{epsilon}")?,
                    EpsilonSchedule::Linear { start, end, steps } => {
                        write!(f, "eps:start={start},end={end},steps={steps}")?
                    }
                    EpsilonSchedule::Exponential { start, end, decay } => {
                        write!(f, "eps:start={start},end={end},decay={decay}")?
                    }
                }
                if *scale != 1.0 {
                    write!(f, ",scale={scale}")?;
                }
                Ok(())
            }
            Self::Apex {
                epsilon,
                alpha,
                scale,
            } => {
                write!(f, "apex:eps={epsilon},alpha={alpha}")?;
                if *scale != 1.0 {
                    write!(f, ",scale={scale}")?;
                }
                Ok(())
            }
            Self::Bandit(b) => {
                // StrategySpec prints `name:k=v,...`; its items follow ours after a comma.
                let strategy = b.strategy.to_string().replacen(':', ",", 1);
                let arms: Vec<String> = b.arms.iter().map(Arm::to_string).collect();
                write!(f, "bandit:{strategy},arms={}", arms.join("|"))?;
                match b.reward {
                    BanditReward::Rank { window } => {
                        write!(f, ",reward=rank,rank_window={window}")
                    }
                    BanditReward::Raw => write!(f, ",reward=raw"),
                }
            }
        }
    }
}

/// A policy an actor can act with: actions (`n × act_dim`, in the env's action space) for `n`
/// observations, the exploration noise scaled by `scale` (1: the policy's own sampling, 0:
/// deterministic). Implemented by [`Sac`] through [`Sac::act_scaled`]; tests use stand-ins.
pub trait ScaledPolicy {
    /// See the trait documentation.
    fn act_scaled(&self, obs: &[f32], scale: f64, rng: &mut Rng) -> Result<Vec<f32>, SacError>;
}

impl ScaledPolicy for Sac {
    fn act_scaled(&self, obs: &[f32], scale: f64, rng: &mut Rng) -> Result<Vec<f32>, SacError> {
        Sac::act_scaled(self, obs, scale, rng)
    }
}

/// The bandit meta-controller's state (Agent57-style: one arm per episode, paid with the
/// episode's return).
///
/// **Reward.** [`Strategy::update`] takes one reward per pull, and the strategies' scales are
/// fixed: SW-UCB's bonus β·sqrt(1/N) and Gaussian Thompson's noise σ = 1 assume rewards of
/// order 1, Beta Thompson needs rewards in [0, 1]. Raw returns (Pendulum: about −1500 to 0)
/// would make the bonus vanish and the posteriors collapse, and min–max normalisation shifts
/// under the rewards already recorded. So by default ([`BanditReward::Rank`]) an episode pays
/// its return's rank among this actor's last `window` returns (of any arm) — in [0, 1], free of
/// the env's reward scale and robust to outliers, and tracking an improving policy the way
/// SW-UCB's window tracks a non-stationary bandit. `reward=raw` passes the return through, for
/// returns already of order 1.
///
/// **Several envs.** Each env runs its own episode with its own arm, so several pulls can be
/// outstanding at once; the first `n_arms` selections go round-robin over the arms (so each is
/// tried even while the first episodes run), after that the strategy chooses. An episode that
/// had uniformly random warm-up steps (before the first weights) does not say anything about
/// its arm and is not reported to the strategy.
struct Meta {
    arms: Vec<Arm>,
    strategy: Box<dyn Strategy>,
    label: String,
    reward: BanditReward,
    rng: Rng,
    /// The arm of each env's running episode.
    current: Vec<usize>,
    /// Whether each env's running episode had warm-up steps.
    warm: Vec<bool>,
    /// Episodes started per arm.
    pulls: Vec<u64>,
    /// Finished episodes reported to the strategy, per arm, and the sum of their returns.
    finished: Vec<u64>,
    return_sums: Vec<f64>,
    selections: u64,
    skipped: u64,
    recent: VecDeque<f64>,
}

impl Meta {
    fn new(spec: &BanditSpec, num_envs: usize, rng: &mut Rng) -> Result<Self, ExplorationError> {
        if spec.arms.is_empty() {
            return Err(ExplorationError::Config("a bandit needs arms".into()));
        }
        if let Some(e) = spec
            .arms
            .iter()
            .find_map(|a| a.validate().err())
            .or_else(|| spec.strategy.validate().err().map(|e| e.to_string()))
        {
            return Err(ExplorationError::Config(e));
        }
        let n = spec.arms.len();
        let mut meta = Self {
            arms: spec.arms.clone(),
            strategy: spec.strategy.build(n),
            label: spec.strategy.label(),
            reward: spec.reward,
            rng: rng.fork(0x6d65_7461),
            current: Vec::with_capacity(num_envs),
            warm: vec![false; num_envs],
            pulls: vec![0; n],
            finished: vec![0; n],
            return_sums: vec![0.0; n],
            selections: 0,
            skipped: 0,
            recent: VecDeque::new(),
        };
        for _ in 0..num_envs {
            let arm = meta.select();
            meta.current.push(arm);
        }
        Ok(meta)
    }

    fn select(&mut self) -> usize {
        let n = self.arms.len();
        let arm = if self.selections < n as u64 {
            self.selections as usize
        } else {
            self.strategy.select(&mut self.rng).min(n - 1)
        };
        self.selections += 1;
        self.pulls[arm] += 1;
        arm
    }

    /// The bandit reward for `ret` (see the type's documentation); records `ret`.
    fn reward(&mut self, ret: f64) -> f64 {
        match self.reward {
            BanditReward::Raw => ret,
            BanditReward::Rank { window } => {
                let r = if self.recent.is_empty() {
                    0.5
                } else {
                    let (mut below, mut equal) = (0usize, 0usize);
                    for &h in &self.recent {
                        if h < ret {
                            below += 1;
                        } else if h == ret {
                            equal += 1;
                        }
                    }
                    (below as f64 + 0.5 * equal as f64) / self.recent.len() as f64
                };
                self.recent.push_back(ret);
                while self.recent.len() > window {
                    self.recent.pop_front();
                }
                r
            }
        }
    }

    fn episode_end(&mut self, env: usize, ret: f64) {
        let arm = self.current[env];
        if self.warm[env] || !ret.is_finite() {
            self.skipped += 1;
        } else {
            let r = self.reward(ret);
            self.strategy.update(arm, r);
            self.finished[arm] += 1;
            self.return_sums[arm] += ret;
        }
        self.warm[env] = false;
        self.current[env] = self.select();
    }
}

enum Mode {
    Policy,
    /// ε-greedy or Ape-X: one schedule for all envs (Ape-X's is constant).
    Fixed {
        schedule: EpsilonSchedule,
        scale: f64,
    },
    Bandit(Box<Meta>),
}

/// One actor's exploration state for its `num_envs` envs stepped together; see the module
/// documentation.
pub struct Exploration {
    spec: ExplorationSpec,
    mode: Mode,
    num_envs: usize,
    actor_id: usize,
    num_actors: usize,
    env_steps: u64,
}

impl Exploration {
    /// Exploration for actor `actor_id` of `num_actors` (used by Ape-X only) stepping
    /// `num_envs` envs. The bandit forks its own stream off `rng` here (the other modes leave
    /// `rng` untouched) and picks each env's first arm.
    pub fn new(
        spec: &ExplorationSpec,
        actor_id: usize,
        num_actors: usize,
        num_envs: usize,
        rng: &mut Rng,
    ) -> Result<Self, ExplorationError> {
        if num_envs == 0 {
            return Err(ExplorationError::Config(
                "an actor needs at least one env".into(),
            ));
        }
        if num_actors == 0 {
            return Err(ExplorationError::Config(
                "the number of actors must be at least 1".into(),
            ));
        }
        let mode = match spec {
            ExplorationSpec::Policy => Mode::Policy,
            ExplorationSpec::Epsilon { schedule, scale } => {
                schedule.validate().map_err(ExplorationError::Config)?;
                check_scale(*scale).map_err(ExplorationError::Config)?;
                Mode::Fixed {
                    schedule: schedule.clone(),
                    scale: *scale,
                }
            }
            ExplorationSpec::Apex {
                epsilon,
                alpha,
                scale,
            } => {
                if actor_id >= num_actors {
                    return Err(ExplorationError::Config(format!(
                        "Ape-X exploration needs the actor id below the number of actors \
                         (actor {actor_id} of {num_actors}; set --num-actors)"
                    )));
                }
                let schedule =
                    EpsilonSchedule::constant(apex_epsilon(actor_id, num_actors, *epsilon, *alpha));
                schedule.validate().map_err(ExplorationError::Config)?;
                check_scale(*scale).map_err(ExplorationError::Config)?;
                Mode::Fixed {
                    schedule,
                    scale: *scale,
                }
            }
            ExplorationSpec::Bandit(b) => Mode::Bandit(Box::new(Meta::new(b, num_envs, rng)?)),
        };
        Ok(Self {
            spec: spec.clone(),
            mode,
            num_envs,
            actor_id,
            num_actors,
            env_steps: 0,
        })
    }

    /// The spec this was built from.
    pub fn spec(&self) -> &ExplorationSpec {
        &self.spec
    }

    /// The number of envs.
    pub fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// Env steps acted so far (all envs, warm-up steps included): the t of a decaying ε.
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// The setting env `env` acts with on its next step.
    pub fn arm(&self, env: usize) -> Arm {
        assert!(env < self.num_envs, "env {env} of {}", self.num_envs);
        match &self.mode {
            Mode::Policy => Arm::POLICY,
            Mode::Fixed { schedule, scale } => Arm {
                epsilon: schedule.value(self.env_steps),
                scale: *scale,
            },
            Mode::Bandit(m) => m.arms[m.current[env]],
        }
    }

    /// The bandit's arm index for env `env`'s running episode (`None` without a bandit).
    pub fn arm_index(&self, env: usize) -> Option<usize> {
        match &self.mode {
            Mode::Bandit(m) => m.current.get(env).copied(),
            _ => None,
        }
    }

    /// The bandit's arms (`None` without a bandit).
    pub fn arms(&self) -> Option<&[Arm]> {
        match &self.mode {
            Mode::Bandit(m) => Some(&m.arms),
            _ => None,
        }
    }

    /// Episodes started per bandit arm, the running ones included (`None` without a bandit).
    pub fn pulls(&self) -> Option<&[u64]> {
        match &self.mode {
            Mode::Bandit(m) => Some(&m.pulls),
            _ => None,
        }
    }

    /// Actions (`num_envs × act_dim`) for the `num_envs × obs_dim` observations `obs`: per env,
    /// with probability ε a uniformly random element of `space`, else `policy`'s action at the
    /// env's noise scale (one batched policy call per distinct scale, over the envs that do
    /// not act randomly). All draws come from `rng`; with ε = 0 and scale s this is exactly
    /// `policy.act_scaled(obs, s, rng)`.
    pub fn actions<P: ScaledPolicy + ?Sized>(
        &mut self,
        obs: &[f32],
        policy: &P,
        space: &Space,
        rng: &mut Rng,
    ) -> Result<Vec<f32>, ExplorationError> {
        let k = self.num_envs;
        if obs.is_empty() || !obs.len().is_multiple_of(k) {
            return Err(ExplorationError::Config(format!(
                "{} observation values for {k} envs",
                obs.len()
            )));
        }
        let obs_dim = obs.len() / k;
        let act_dim = space.flat_dim();
        let arms: Vec<Arm> = (0..k).map(|i| self.arm(i)).collect();
        self.env_steps += k as u64;
        let mut out = vec![0.0f32; k * act_dim];
        // Which envs act with the policy, grouped by noise scale (in order of first env).
        let mut groups: Vec<(f64, Vec<usize>)> = Vec::new();
        for (i, arm) in arms.iter().enumerate() {
            if arm.epsilon > 0.0 && rng.uniform() < arm.epsilon {
                out[i * act_dim..(i + 1) * act_dim].copy_from_slice(&random_action(space, rng));
            } else {
                match groups.iter_mut().find(|(s, _)| *s == arm.scale) {
                    Some((_, envs)) => envs.push(i),
                    None => groups.push((arm.scale, vec![i])),
                }
            }
        }
        for (scale, envs) in groups {
            let acts = if envs.len() == k {
                policy.act_scaled(obs, scale, rng)?
            } else {
                let sub: Vec<f32> = envs
                    .iter()
                    .flat_map(|&i| obs[i * obs_dim..(i + 1) * obs_dim].iter().copied())
                    .collect();
                policy.act_scaled(&sub, scale, rng)?
            };
            if acts.len() != envs.len() * act_dim {
                return Err(ExplorationError::Config(format!(
                    "the policy returned {} action values for {} envs of action dim {act_dim}",
                    acts.len(),
                    envs.len()
                )));
            }
            for (j, &i) in envs.iter().enumerate() {
                out[i * act_dim..(i + 1) * act_dim]
                    .copy_from_slice(&acts[j * act_dim..(j + 1) * act_dim]);
            }
        }
        Ok(out)
    }

    /// Uniformly random actions for every env, for the steps before the first policy weights
    /// arrive (the same draws as one [`random_action`] per env). They count as env steps, and
    /// the episodes they are part of are not reported to a bandit.
    pub fn warmup_actions(&mut self, space: &Space, rng: &mut Rng) -> Vec<f32> {
        self.env_steps += self.num_envs as u64;
        if let Mode::Bandit(m) = &mut self.mode {
            m.warm.iter_mut().for_each(|w| *w = true);
        }
        (0..self.num_envs)
            .flat_map(|_| random_action(space, rng))
            .collect()
    }

    /// Env `env_index`'s episode ended with return `episode_return`. The bandit pays the
    /// episode's arm (see the reward note on the meta-controller) and picks the arm of the
    /// env's next episode; the other modes ignore it. Panics if `env_index` is out of range.
    pub fn episode_end(&mut self, env_index: usize, episode_return: f64) {
        assert!(
            env_index < self.num_envs,
            "env {env_index} of {}",
            self.num_envs
        );
        if let Mode::Bandit(m) = &mut self.mode {
            m.episode_end(env_index, episode_return);
        }
    }

    /// [`Exploration::episode_end`] for each of `finished`, its env found by episode id in
    /// `step_episode_ids` (the episode id of each env's transition of the step that finished
    /// them, in env order, i.e. the last `num_envs` entries of the batch's `episode_id`).
    pub fn episodes_finished(&mut self, step_episode_ids: &[u64], finished: &[EpisodeStat]) {
        for e in finished {
            if let Some(i) = step_episode_ids
                .iter()
                .take(self.num_envs)
                .position(|&id| id == e.episode_id)
            {
                self.episode_end(i, e.ret);
            }
        }
    }

    /// The current state as JSON, for the actor's log and summary line: the mode and spec; the
    /// current ε (ε-greedy, Ape-X); per arm the pulls, episodes reported, mean return and the
    /// strategy's estimate, and each env's current arm (bandit).
    pub fn describe(&self) -> Value {
        let spec = self.spec.to_string();
        match &self.mode {
            Mode::Policy => json!({"mode": "policy", "spec": spec}),
            Mode::Fixed { scale, .. } => {
                let mut v = json!({
                    "mode": self.spec.kind(), "spec": spec,
                    "epsilon": self.arm(0).epsilon, "scale": scale, "env_steps": self.env_steps,
                });
                if let ExplorationSpec::Apex { .. } = self.spec {
                    v["actor_id"] = json!(self.actor_id);
                    v["num_actors"] = json!(self.num_actors);
                }
                v
            }
            Mode::Bandit(m) => {
                let estimates = m.strategy.estimates();
                let arms: Vec<Value> = m
                    .arms
                    .iter()
                    .enumerate()
                    .map(|(i, a)| {
                        let mean = if m.finished[i] > 0 {
                            Some(m.return_sums[i] / m.finished[i] as f64)
                        } else {
                            None
                        };
                        json!({
                            "arm": a.to_string(), "pulls": m.pulls[i], "episodes": m.finished[i],
                            "mean_return": mean,
                            "estimate": estimates.get(i).copied().filter(|e| e.is_finite()),
                        })
                    })
                    .collect();
                let current: Vec<String> =
                    m.current.iter().map(|&i| m.arms[i].to_string()).collect();
                json!({
                    "mode": "bandit", "spec": spec, "strategy": m.label,
                    "episodes": m.finished.iter().sum::<u64>(), "skipped": m.skipped,
                    "arms": arms, "current": current,
                })
            }
        }
    }

    /// A one-line summary for the periodic log, e.g. `eps ε=0.53`, `apex ε=0.0164 (actor 3/8)`
    /// or `bandit SW-UCB … pulls scale0=4 eps0.1=9 … now [eps0.1 scale2]`.
    pub fn summary(&self) -> String {
        match &self.mode {
            Mode::Policy => "policy".to_string(),
            Mode::Fixed { scale, .. } => {
                let mut s = format!("{} ε={:.4}", self.spec.kind(), self.arm(0).epsilon);
                if *scale != 1.0 {
                    s += &format!(" scale={scale}");
                }
                if let ExplorationSpec::Apex { .. } = self.spec {
                    s += &format!(" (actor {}/{})", self.actor_id, self.num_actors);
                }
                s
            }
            Mode::Bandit(m) => {
                let pulls: Vec<String> = m
                    .arms
                    .iter()
                    .zip(&m.pulls)
                    .map(|(a, n)| format!("{a}={n}"))
                    .collect();
                let now: Vec<String> = m.current.iter().map(|&i| m.arms[i].to_string()).collect();
                format!(
                    "bandit {} pulls {} now [{}]",
                    m.label,
                    pulls.join(" "),
                    now.join(" ")
                )
            }
        }
    }
}
