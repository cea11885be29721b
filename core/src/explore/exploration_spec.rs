//! [`ExplorationSpec`]: how an actor explores, as a value and as text. The actor crate runs it
//! (`maxent_actor::Exploration`), and its text is the `--explore` flag of `maxent actor`.
//!
//! An [`ExplorationSpec`] chooses how each env's [`Arm`] (ε, noise scale) is set:
//!
//! | spec | arm |
//! |---|---|
//! | `policy` (default) | (0, 1): the SAC policy's own sampling |
//! | `eps:0.1` | (0.1, 1) |
//! | `eps:start=1,end=0.05,steps=20000` | ε decays linearly over this actor's env steps |
//! | `eps:start=1,end=0.05,decay=0.9999` | ε = end + (start − end)·decayᵗ |
//! | `apex` / `apex:eps=0.4,alpha=7` | Ape-X: εᵢ = ε^(1+α·i/(N−1)) for actor i of N |
//! | `bandit:sw-ucb` / `bandit:thompson` | a meta-controller picks an arm per episode |
//! | `pink` / `colored:beta=2,scale=0.5,len=1024` | the policy's ε is 1/f^β noise (β = 1: pink) |
//!
//! The grammar is `KIND[:ITEM,ITEM,...]`, an item being `key=value` or a bare value (the text
//! form [`StrategySpec`] is written in too):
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
//! * `pink` — the policy's Gaussian sample u = μ + scale·σ·ε with ε temporally correlated,
//!   spectrum 1/f (Eberhard et al. 2023; [`super::colored`]), one sequence per env and action
//!   dimension, a fresh one each episode; `scale=` (default 1) and `len=` (the chunk length, a
//!   power of two, default 1024). `colored` is the same with its exponent as `beta=` or a bare
//!   number (0 white, 1 pink, 2 red). Box action spaces only.

use std::fmt;
use std::str::FromStr;

use super::apex::{APEX_ALPHA, APEX_EPSILON};
use super::arm::{check_scale, Arm};
use super::epsilon::EpsilonSchedule;
use super::grammar;
use super::spec::{SpecError, StrategySpec};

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
    /// The policy's sample with colored noise ε (spectrum 1/f^β) in place of white noise.
    Colored {
        /// The spectrum's exponent: 0 white, 1 pink, 2 red.
        beta: f64,
        /// Noise scale: u = μ + scale·σ·ε.
        scale: f64,
        /// Steps per drawn chunk (a power of two).
        len: usize,
    },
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
        for item in grammar::items(rest) {
            match item.pair {
                Some((k, v)) => {
                    if k.is_empty() {
                        return Err(items.err(format!("{:?} has no key", item.text)));
                    }
                    if items.pairs.iter().any(|(pk, _)| *pk == k) {
                        return Err(items.err(format!("{k} is given twice")));
                    }
                    items.pairs.push((k, v));
                }
                None => items.bare.push(item.text),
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
            Self::Colored { .. } => "colored",
        }
    }

    fn parse_colored(items: &Items, pink: bool) -> Result<Self, ExplorationSpecError> {
        let beta = if pink {
            items.only(&["scale", "len"])?;
            if let Some(b) = items.bare.first() {
                return Err(items.err(format!(
                    "{b:?} is not key=value (pink takes scale= and len=; colored:beta=B sets \
                     the exponent)"
                )));
            }
            1.0
        } else {
            items.only(&["beta", "scale", "len"])?;
            match (items.at_most_one_bare("exponent")?, items.get("beta")) {
                (Some(_), Some(_)) => return Err(items.err("beta is given twice")),
                (Some(v), None) | (None, Some(v)) => items.num("beta", v)?,
                (None, None) => {
                    return Err(items.err("colored needs its exponent: colored:beta=B (1 is pink)"))
                }
            }
        };
        let len = match items.get("len") {
            Some(t) => usize::try_from(items.count("len", t)?)
                .map_err(|_| items.err("len is too large"))?,
            None => super::colored::DEFAULT_LEN,
        };
        super::colored::check(beta, len).map_err(|e| items.err(e.0))?;
        Ok(Self::Colored {
            beta,
            scale: items.scale()?,
            len,
        })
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
        schedule.validate().map_err(|e| items.err(e.0))?;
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
        let params: Vec<(&str, &str)> = items
            .pairs
            .iter()
            .copied()
            .filter(|(k, _)| !own.contains(k))
            .collect();
        // The strategy's spec as it would be written alone, which its errors quote.
        let strategy_text = if params.is_empty() {
            strategy_name.to_string()
        } else {
            let pairs: Vec<String> = params.iter().map(|(k, v)| format!("{k}={v}")).collect();
            format!("{strategy_name}:{}", pairs.join(","))
        };
        let strategy = StrategySpec::default_for(strategy_name)
            .ok_or_else(|| SpecError::UnknownStrategy(strategy_name.to_string()))
            .and_then(|default| default.with_params(&strategy_text, &params))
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
        let (kind, rest) = grammar::split_name(text);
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
            "pink" => Self::parse_colored(&items, true),
            "colored" => Self::parse_colored(&items, false),
            "" => Err(items.err("empty (expected policy, eps, apex, bandit, pink or colored)")),
            other => Err(items.err(format!(
                "unknown kind {other:?} (expected policy, eps, apex, bandit, pink or colored)"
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
            Self::Colored { beta, scale, len } => {
                if *beta == 1.0 {
                    write!(f, "pink")?;
                } else {
                    write!(f, "colored:beta={beta}")?;
                }
                let mut sep = if *beta == 1.0 { ':' } else { ',' };
                if *scale != 1.0 {
                    write!(f, "{sep}scale={scale}")?;
                    sep = ',';
                }
                if *len != super::colored::DEFAULT_LEN {
                    write!(f, "{sep}len={len}")?;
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
