//! [`StrategySpec`]: a bandit strategy named with its parameters. It serialises as
//! `{"strategy": "ucb", "params": {"c": 2.0}}`, parses from and prints as
//! `ucb:c=2` (`name[:key=value,...]`, unspecified keys taking the defaults of
//! [`StrategySpec::default_for`]), and builds the [`Strategy`].

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use super::epsilon::{EpsilonGreedy, EpsilonSchedule};
use super::grammar;
use super::sw_ucb::{SlidingWindowUcb, AGENT57_BETA, AGENT57_EPSILON, AGENT57_WINDOW};
use super::thompson::{ThompsonBeta, ThompsonGaussian};
use super::ucb::Ucb;
use super::Strategy;

/// A bandit strategy and its parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "strategy", content = "params", rename_all = "snake_case")]
pub enum StrategySpec {
    /// Always the arm with the best sample mean (ties at random); [`EpsilonGreedy::greedy`].
    Greedy {
        /// The initial estimate of every arm.
        initial: f64,
    },
    /// Sample-average ε-greedy; [`EpsilonGreedy`].
    EpsilonGreedy {
        /// How ε evolves with the number of pulls.
        #[serde(flatten)]
        schedule: EpsilonSchedule,
        /// The initial estimate of every arm.
        initial: f64,
    },
    /// UCB with index x̄ + c·sqrt(ln t / n); [`Ucb`]. c = √2 is UCB1.
    Ucb {
        /// The exploration constant.
        c: f64,
    },
    /// Beta–Bernoulli Thompson sampling; [`ThompsonBeta`].
    ThompsonBeta {
        /// Prior successes + 0 (Beta α).
        alpha: f64,
        /// Prior failures + 0 (Beta β).
        beta: f64,
    },
    /// Gaussian Thompson sampling with known noise; [`ThompsonGaussian`].
    ThompsonGaussian {
        /// Prior mean of each arm's mean.
        prior_mean: f64,
        /// Prior weight, in observations.
        prior_strength: f64,
        /// Reward noise standard deviation assumed by the model.
        noise_std: f64,
    },
    /// Agent57's sliding-window UCB with ε-uniform pulls; [`SlidingWindowUcb`].
    SwUcb {
        /// Window τ, in pulls.
        window: usize,
        /// Bonus weight β.
        beta: f64,
        /// Probability ε of a uniformly random pull.
        epsilon: f64,
    },
}

/// Why a strategy spec was rejected.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SpecError {
    /// The name is not one of [`StrategySpec::NAMES`].
    #[error("unknown strategy {0:?} (expected one of: {names})", names = StrategySpec::NAMES.join(", "))]
    UnknownStrategy(String),
    /// A `key=value` whose key the strategy does not have.
    #[error("strategy {strategy} has no parameter {param:?} (it has: {known})")]
    UnknownParam {
        /// The strategy name.
        strategy: String,
        /// The offending key.
        param: String,
        /// The keys it does have, comma-separated.
        known: String,
    },
    /// Malformed text or a value of the wrong type.
    #[error("bad strategy spec {spec:?}: {reason}")]
    Syntax {
        /// The spec text.
        spec: String,
        /// What is wrong with it.
        reason: String,
    },
    /// Well-formed but out of range (e.g. ε > 1).
    #[error("invalid {strategy} parameters: {reason}")]
    Invalid {
        /// The strategy name.
        strategy: String,
        /// What is wrong.
        reason: String,
    },
}

impl StrategySpec {
    /// Every strategy name, as used in specs and JSON.
    pub const NAMES: [&'static str; 6] = [
        "greedy",
        "epsilon_greedy",
        "ucb",
        "thompson_beta",
        "thompson_gaussian",
        "sw_ucb",
    ];

    /// The defaults for `name`: greedy from 0; ε = 0.1 constant; UCB1 (c = √2); a uniform
    /// Beta(1, 1) prior; a N(0, 1) prior with unit noise; Agent57's τ = 160, β = 1, ε = 0.5.
    pub fn default_for(name: &str) -> Option<Self> {
        Some(match name {
            "greedy" => Self::Greedy { initial: 0.0 },
            "epsilon_greedy" => Self::EpsilonGreedy {
                schedule: EpsilonSchedule::constant(0.1),
                initial: 0.0,
            },
            "ucb" => Self::Ucb {
                c: std::f64::consts::SQRT_2,
            },
            "thompson_beta" => Self::ThompsonBeta {
                alpha: 1.0,
                beta: 1.0,
            },
            "thompson_gaussian" => Self::ThompsonGaussian {
                prior_mean: 0.0,
                prior_strength: 1.0,
                noise_std: 1.0,
            },
            "sw_ucb" => Self::SwUcb {
                window: AGENT57_WINDOW,
                beta: AGENT57_BETA,
                epsilon: AGENT57_EPSILON,
            },
            _ => return None,
        })
    }

    /// Constant-ε greedy with initial estimates 0.
    pub fn epsilon_greedy(epsilon: f64) -> Self {
        Self::EpsilonGreedy {
            schedule: EpsilonSchedule::constant(epsilon),
            initial: 0.0,
        }
    }

    /// The strategy's name (the JSON `"strategy"` field).
    pub fn name(&self) -> &'static str {
        match self {
            Self::Greedy { .. } => "greedy",
            Self::EpsilonGreedy { .. } => "epsilon_greedy",
            Self::Ucb { .. } => "ucb",
            Self::ThompsonBeta { .. } => "thompson_beta",
            Self::ThompsonGaussian { .. } => "thompson_gaussian",
            Self::SwUcb { .. } => "sw_ucb",
        }
    }

    /// The parameters as a JSON object (the JSON `"params"` field).
    pub fn params_json(&self) -> Value {
        match serde_json::to_value(self) {
            Ok(Value::Object(mut m)) => m.remove("params").unwrap_or(Value::Object(Map::new())),
            _ => Value::Object(Map::new()),
        }
    }

    /// A short human label for tables and plot legends, e.g. `UCB c=2`, `ε-greedy ε=0.1`.
    pub fn label(&self) -> String {
        match self {
            Self::Greedy { initial } if *initial == 0.0 => "greedy".to_string(),
            Self::Greedy { initial } => format!("greedy Q0={}", num(*initial)),
            Self::EpsilonGreedy { schedule, initial } => {
                let s = match schedule {
                    EpsilonSchedule::Constant { epsilon } => format!("ε={}", num(*epsilon)),
                    EpsilonSchedule::Linear { start, end, steps } => {
                        format!("ε={}→{} lin {steps}", num(*start), num(*end))
                    }
                    EpsilonSchedule::Exponential { start, end, decay } => {
                        format!("ε={}→{} ×{}", num(*start), num(*end), num(*decay))
                    }
                };
                if *initial == 0.0 {
                    format!("ε-greedy {s}")
                } else {
                    format!("ε-greedy {s} Q0={}", num(*initial))
                }
            }
            Self::Ucb { c } if *c == std::f64::consts::SQRT_2 => "UCB1 c=√2".to_string(),
            Self::Ucb { c } => format!("UCB c={}", num(*c)),
            Self::ThompsonBeta { alpha, beta } => {
                format!("Thompson Beta({},{})", num(*alpha), num(*beta))
            }
            Self::ThompsonGaussian {
                prior_mean,
                prior_strength,
                noise_std,
            } => {
                let mut s = format!("Thompson Gauss σ={}", num(*noise_std));
                if *prior_mean != 0.0 || *prior_strength != 1.0 {
                    s += &format!(" μ0={} κ0={}", num(*prior_mean), num(*prior_strength));
                }
                s
            }
            Self::SwUcb {
                window,
                beta,
                epsilon,
            } => format!("SW-UCB τ={window} β={} ε={}", num(*beta), num(*epsilon)),
        }
    }

    /// Checks parameter ranges.
    pub fn validate(&self) -> Result<(), SpecError> {
        let invalid = |reason: String| SpecError::Invalid {
            strategy: self.name().to_string(),
            reason,
        };
        let finite = |name: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(invalid(format!("{name} = {v} is not finite")))
            }
        };
        match *self {
            Self::Greedy { initial } => finite("initial", initial),
            Self::EpsilonGreedy {
                ref schedule,
                initial,
            } => {
                finite("initial", initial)?;
                schedule.validate().map_err(|e| invalid(e.0))
            }
            Self::Ucb { c } => {
                if c >= 0.0 && c.is_finite() {
                    Ok(())
                } else {
                    Err(invalid(format!("c = {c} must be finite and >= 0")))
                }
            }
            Self::ThompsonBeta { alpha, beta } => {
                if alpha > 0.0 && beta > 0.0 && alpha.is_finite() && beta.is_finite() {
                    Ok(())
                } else {
                    Err(invalid(format!(
                        "alpha = {alpha}, beta = {beta} must be positive"
                    )))
                }
            }
            Self::ThompsonGaussian {
                prior_mean,
                prior_strength,
                noise_std,
            } => {
                finite("prior_mean", prior_mean)?;
                if prior_strength > 0.0
                    && noise_std > 0.0
                    && prior_strength.is_finite()
                    && noise_std.is_finite()
                {
                    Ok(())
                } else {
                    Err(invalid(format!(
                        "prior_strength = {prior_strength}, noise_std = {noise_std} must be positive"
                    )))
                }
            }
            Self::SwUcb {
                window,
                beta,
                epsilon,
            } => {
                if window == 0 {
                    return Err(invalid("window must be >= 1".to_string()));
                }
                if !(beta >= 0.0 && beta.is_finite()) {
                    return Err(invalid(format!("beta = {beta} must be finite and >= 0")));
                }
                if !(0.0..=1.0).contains(&epsilon) {
                    return Err(invalid(format!("epsilon = {epsilon} must be in [0, 1]")));
                }
                Ok(())
            }
        }
    }

    /// A fresh strategy over `n_arms` arms. Panics on parameters [`Self::validate`] rejects.
    pub fn build(&self, n_arms: usize) -> Box<dyn Strategy> {
        match *self {
            Self::Greedy { initial } => Box::new(EpsilonGreedy::greedy(n_arms, initial)),
            Self::EpsilonGreedy {
                ref schedule,
                initial,
            } => Box::new(EpsilonGreedy::new(n_arms, schedule.clone(), initial)),
            Self::Ucb { c } => Box::new(Ucb::new(n_arms, c)),
            Self::ThompsonBeta { alpha, beta } => Box::new(ThompsonBeta::new(n_arms, alpha, beta)),
            Self::ThompsonGaussian {
                prior_mean,
                prior_strength,
                noise_std,
            } => Box::new(ThompsonGaussian::new(
                n_arms,
                prior_mean,
                prior_strength,
                noise_std,
            )),
            Self::SwUcb {
                window,
                beta,
                epsilon,
            } => Box::new(SlidingWindowUcb::new(n_arms, window, beta, epsilon)),
        }
    }
}

/// Prints a float compactly: integers without a fraction, others with Rust's shortest form.
fn num(v: f64) -> String {
    if v == v.trunc() && v.abs() < 1e15 {
        format!("{}", v as i64)
    } else {
        format!("{v}")
    }
}

/// Parses a spec value: an integer, a float, `sqrt2`, or (for `kind`) a bare word.
fn parse_value(text: &str) -> Value {
    if let Ok(u) = text.parse::<u64>() {
        return Value::from(u);
    }
    if let Ok(i) = text.parse::<i64>() {
        return Value::from(i);
    }
    if text == "sqrt2" || text == "√2" {
        return Value::from(std::f64::consts::SQRT_2);
    }
    match text.parse::<f64>() {
        Ok(f) => Value::from(f),
        Err(_) => Value::from(text),
    }
}

impl StrategySpec {
    /// `self` with the parameters `pairs` (`key=value` items, keys and values trimmed) put
    /// over its own, as [`FromStr`] does with the items after the name; `text` is the spec as
    /// written, for error messages. For `epsilon_greedy`, `kind=linear` or `kind=exponential`
    /// drops the constant ε of `self`.
    pub(crate) fn with_params(self, text: &str, pairs: &[(&str, &str)]) -> Result<Self, SpecError> {
        let syntax = |reason: &str| SpecError::Syntax {
            spec: text.to_string(),
            reason: reason.to_string(),
        };
        let name = self.name();
        let mut params = match self.params_json() {
            Value::Object(m) => m,
            _ => Map::new(),
        };
        let known: Vec<String> = params.keys().cloned().collect();
        let mut given = Vec::new();
        for &(k, v) in pairs {
            if k == "kind" && name == "epsilon_greedy" && v != "constant" {
                // A decaying schedule: drop the constant default's `epsilon`.
                params.remove("epsilon");
            }
            given.push(k.to_string());
            params.insert(k.to_string(), parse_value(v));
        }
        let mut obj = Map::new();
        obj.insert("strategy".into(), Value::from(name));
        obj.insert("params".into(), Value::Object(params));
        let spec: Self =
            serde_json::from_value(Value::Object(obj)).map_err(|e| syntax(&e.to_string()))?;
        // Every given key must be one the parsed strategy actually has.
        if let Value::Object(actual) = spec.params_json() {
            for k in &given {
                if !actual.contains_key(k) {
                    let mut all: Vec<String> = known.clone();
                    if name == "epsilon_greedy" {
                        all.extend(["kind", "start", "end", "steps", "decay"].map(String::from));
                    }
                    return Err(SpecError::UnknownParam {
                        strategy: name.to_string(),
                        param: k.clone(),
                        known: all.join(", "),
                    });
                }
            }
        }
        spec.validate()?;
        Ok(spec)
    }
}

impl FromStr for StrategySpec {
    type Err = SpecError;

    /// Parses `name` or `name:key=value,key=value`, unspecified keys taking the defaults of
    /// [`StrategySpec::default_for`]. For
    /// `epsilon_greedy`, `kind=linear` or `kind=exponential` switches the schedule (then give
    /// `start`, `end` and `steps` or `decay`); otherwise `epsilon=` sets a constant ε.
    fn from_str(text: &str) -> Result<Self, SpecError> {
        let (name, rest) = grammar::split_name(text);
        let default =
            Self::default_for(name).ok_or_else(|| SpecError::UnknownStrategy(name.to_string()))?;
        let pairs = grammar::items(rest)
            .map(|item| {
                item.pair.ok_or_else(|| SpecError::Syntax {
                    spec: text.to_string(),
                    reason: format!("{:?} is not key=value", item.text),
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        default.with_params(text, &pairs)
    }
}

impl fmt::Display for StrategySpec {
    /// The canonical `name:key=value,...` form, which [`FromStr`] parses back.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.name())?;
        if let Value::Object(m) = self.params_json() {
            for (i, (k, v)) in m.iter().enumerate() {
                let v = match v {
                    Value::String(s) => s.clone(),
                    other => other.to_string(),
                };
                write!(f, "{}{k}={v}", if i == 0 { ':' } else { ',' })?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_shape() {
        let s = StrategySpec::Ucb { c: 2.0 };
        assert_eq!(
            serde_json::to_string(&s).unwrap(),
            r#"{"strategy":"ucb","params":{"c":2.0}}"#
        );
        let e = StrategySpec::epsilon_greedy(0.1);
        assert_eq!(
            e.params_json(),
            serde_json::json!({"kind": "constant", "epsilon": 0.1, "initial": 0.0})
        );
        let back: StrategySpec = serde_json::from_str(&serde_json::to_string(&e).unwrap()).unwrap();
        assert_eq!(back, e);
    }

    #[test]
    fn parse_defaults_and_overrides() {
        assert_eq!(
            "ucb".parse::<StrategySpec>().unwrap(),
            StrategySpec::Ucb {
                c: std::f64::consts::SQRT_2
            }
        );
        assert_eq!(
            "ucb:c=2".parse::<StrategySpec>().unwrap(),
            StrategySpec::Ucb { c: 2.0 }
        );
        assert_eq!(
            "epsilon_greedy:epsilon=0.01"
                .parse::<StrategySpec>()
                .unwrap(),
            StrategySpec::epsilon_greedy(0.01)
        );
        assert_eq!(
            "epsilon_greedy:kind=linear,start=1,end=0.05,steps=500"
                .parse::<StrategySpec>()
                .unwrap(),
            StrategySpec::EpsilonGreedy {
                schedule: EpsilonSchedule::Linear {
                    start: 1.0,
                    end: 0.05,
                    steps: 500
                },
                initial: 0.0
            }
        );
        assert_eq!(
            "sw_ucb:window=50".parse::<StrategySpec>().unwrap(),
            StrategySpec::SwUcb {
                window: 50,
                beta: 1.0,
                epsilon: 0.5
            }
        );
    }

    #[test]
    fn parse_errors() {
        assert!(matches!(
            "nope".parse::<StrategySpec>(),
            Err(SpecError::UnknownStrategy(_))
        ));
        assert!(matches!(
            "ucb:d=1".parse::<StrategySpec>(),
            Err(SpecError::UnknownParam { .. })
        ));
        assert!(matches!(
            "ucb:c".parse::<StrategySpec>(),
            Err(SpecError::Syntax { .. })
        ));
        assert!(matches!(
            "sw_ucb:window=1.5".parse::<StrategySpec>(),
            Err(SpecError::Syntax { .. })
        ));
        assert!(matches!(
            "epsilon_greedy:epsilon=2".parse::<StrategySpec>(),
            Err(SpecError::Invalid { .. })
        ));
        assert!(matches!(
            "epsilon_greedy:kind=linear,start=1".parse::<StrategySpec>(),
            Err(SpecError::Syntax { .. })
        ));
    }

    #[test]
    fn display_round_trips() {
        for name in StrategySpec::NAMES {
            let s = StrategySpec::default_for(name).unwrap();
            assert_eq!(s.to_string().parse::<StrategySpec>().unwrap(), s, "{s}");
            assert_eq!(s.name(), name);
            assert!(s.validate().is_ok());
            assert_eq!(s.build(4).n_arms(), 4);
        }
        let lin = StrategySpec::EpsilonGreedy {
            schedule: EpsilonSchedule::Exponential {
                start: 1.0,
                end: 0.01,
                decay: 0.999,
            },
            initial: 5.0,
        };
        assert_eq!(lin.to_string().parse::<StrategySpec>().unwrap(), lin);
    }

    #[test]
    fn labels() {
        assert_eq!(StrategySpec::Ucb { c: 2.0 }.label(), "UCB c=2");
        assert_eq!(
            StrategySpec::default_for("ucb").unwrap().label(),
            "UCB1 c=√2"
        );
        assert_eq!(StrategySpec::epsilon_greedy(0.1).label(), "ε-greedy ε=0.1");
    }
}
