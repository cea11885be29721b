//! Per-environment presets: TOML files in `deploy/presets/`, embedded in the binary, that set
//! the step budget and override SAC defaults (as rl-baselines3-zoo keeps hyperparameters).

use maxent_core::explore::ExplorationSpec;
use maxent_core::sac::SacConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A preset: what to train and with which hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Preset {
    pub env: String,
    /// Env steps to train for.
    pub steps: u64,
    /// How the actors (and `train`) explore, in `--explore`'s text form (e.g. `"pink"`);
    /// none: the policy's own sampling. `--explore` overrides it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub explore: Option<String>,
    #[serde(default)]
    pub sac: SacConfig,
    /// The defaults of `maxent up --irl` for this env (each `--irl-*` flag overrides its
    /// field; a field left out keeps the built-in default).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub irl: Option<IrlPreset>,
}

/// Inverse-RL settings of a preset: the reward learner's discriminator and the learner's
/// temperature under `up --irl`, as its `--irl-*` flags name them.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IrlPreset {
    /// `airl` (f − log π) or `logit` (f alone).
    pub form: Option<String>,
    /// `state` or `state-action`.
    pub inputs: Option<String>,
    /// AIRL's shaping term (needs `inputs = "state"`).
    pub shaping: Option<bool>,
    /// The learner's `--ent-coef` under IRL, or `preset` for the preset's own.
    pub ent_coef: Option<String>,
    /// The reward learner's recency window (0: the whole history).
    pub recent: Option<u64>,
    /// Env steps per reward-learner step.
    pub steps_per_update: Option<u64>,
    /// The reward learner's spectral bound (0: off).
    pub spectral_bound: Option<f64>,
    /// The reward learner's gradient-penalty weight λ (0: off).
    pub grad_penalty: Option<f64>,
    /// DAC's absorbing state in the reward (for envs that terminate early).
    pub absorbing: Option<bool>,
}

impl IrlPreset {
    fn validate(&self) -> Result<(), String> {
        let one_of = |what: &str, v: &Option<String>, ok: &[&str]| match v {
            Some(x) if !ok.contains(&x.as_str()) => {
                Err(format!("irl.{what} is {x:?}, not one of {ok:?}"))
            }
            _ => Ok(()),
        };
        one_of("form", &self.form, &["airl", "logit"])?;
        one_of("inputs", &self.inputs, &["state", "state-action"])?;
        if self.steps_per_update == Some(0) {
            return Err("irl.steps_per_update must be at least 1".into());
        }
        for (what, v) in [
            ("spectral_bound", self.spectral_bound),
            ("grad_penalty", self.grad_penalty),
        ] {
            if v.is_some_and(|b| !(b.is_finite() && b >= 0.0)) {
                return Err(format!("irl.{what} must be a number >= 0"));
            }
        }
        Ok(())
    }
}

impl Preset {
    /// The preset's exploration (parsed when the preset was), `policy` without one.
    pub fn exploration(&self) -> ExplorationSpec {
        self.explore
            .as_deref()
            .map(|t| t.parse().expect("checked when the preset was parsed"))
            .unwrap_or_default()
    }
}

const EMBEDDED: &[(&str, &str)] = &[
    (
        "Pendulum-v1",
        include_str!("../../deploy/presets/Pendulum-v1.toml"),
    ),
    (
        "MountainCarContinuous-v0",
        include_str!("../../deploy/presets/MountainCarContinuous-v0.toml"),
    ),
    (
        "CartPole-v1",
        include_str!("../../deploy/presets/CartPole-v1.toml"),
    ),
    (
        "HalfCheetah-v5",
        include_str!("../../deploy/presets/HalfCheetah-v5.toml"),
    ),
    (
        "Hopper-v5",
        include_str!("../../deploy/presets/Hopper-v5.toml"),
    ),
    (
        "Walker2d-v5",
        include_str!("../../deploy/presets/Walker2d-v5.toml"),
    ),
    ("Ant-v5", include_str!("../../deploy/presets/Ant-v5.toml")),
    (
        "Humanoid-v5",
        include_str!("../../deploy/presets/Humanoid-v5.toml"),
    ),
    (
        "Swimmer-v5",
        include_str!("../../deploy/presets/Swimmer-v5.toml"),
    ),
];

/// The ids with an embedded preset.
pub fn embedded_ids() -> impl Iterator<Item = &'static str> {
    EMBEDDED.iter().map(|(id, _)| *id)
}

/// Why a preset could not be had.
#[derive(Debug, thiserror::Error)]
pub enum PresetError {
    /// Not TOML of the preset's shape (an unknown key, a wrong type).
    #[error("{0}")]
    Toml(#[from] toml::de::Error),
    /// A value out of its range.
    #[error("{0}")]
    Invalid(String),
    /// The file could not be read.
    #[error("{path}: {source}")]
    Read {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    /// Something wrong in a named preset (a file, or an embedded one).
    #[error("{name}: {source}")]
    In {
        name: String,
        source: Box<PresetError>,
    },
}

/// The embedded preset for `env_id`, if there is one. `env_id` may be an env name
/// (`gym:HalfCheetah-v5`, `grpc://host:port/Hopper-v5`): the Gymnasium id inside it is looked up.
pub fn embedded(env_id: &str) -> Option<Result<Preset, PresetError>> {
    let bare = maxent_proto::envs::env_id(env_id);
    EMBEDDED
        .iter()
        .find(|(id, _)| *id == bare)
        .map(|(id, text)| {
            parse(text).map_err(|e| PresetError::In {
                name: format!("embedded preset {id}"),
                source: Box::new(e),
            })
        })
}

/// The SAC config for `env_id`: its embedded preset's, else the defaults.
pub fn sac_for(env_id: &str) -> Result<SacConfig, PresetError> {
    Ok(embedded(env_id)
        .transpose()?
        .map(|p| p.sac)
        .unwrap_or_default())
}

/// The SAC config for `env`: its embedded preset's, else [`generic`]'s for its action space.
pub fn sac_for_spaces(
    env: &str,
    action_space: &maxent_core::space::Space,
) -> Result<SacConfig, PresetError> {
    Ok(match embedded(env).transpose()? {
        Some(p) => p.sac,
        None => generic(env, action_space).sac,
    })
}

/// The generic default for an id without a preset, sized from its spaces: SB3's SAC defaults
/// (the [`SacConfig`] defaults) for 1e6 steps, with rl-baselines3-zoo's `learning_starts` of
/// 10000 where the action has more than one dimension (every multi-joint MuJoCo entry there
/// has it) and SB3's 100 otherwise; the target entropy is −dim(A) either way.
pub fn generic(env: &str, action_space: &maxent_core::space::Space) -> Preset {
    let mut sac = SacConfig::default();
    if action_space.flat_dim() > 1 {
        sac.learning_starts = 10_000;
    }
    Preset {
        env: env.to_string(),
        steps: 1_000_000,
        explore: None,
        sac,
        irl: None,
    }
}

/// Parses a preset from TOML text.
pub fn parse(text: &str) -> Result<Preset, PresetError> {
    let p: Preset = toml::from_str(text)?;
    p.sac.validate().map_err(|e| PresetError::Invalid(e.0))?;
    if let Some(irl) = &p.irl {
        irl.validate().map_err(PresetError::Invalid)?;
    }
    if let Some(e) = &p.explore {
        e.parse::<ExplorationSpec>()
            .map_err(|e| PresetError::Invalid(format!("explore: {e}")))?;
    }
    Ok(p)
}

/// Reads a preset file.
pub fn read(path: &Path) -> Result<Preset, PresetError> {
    let text = std::fs::read_to_string(path).map_err(|source| PresetError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text).map_err(|e| PresetError::In {
        name: path.display().to_string(),
        source: Box::new(e),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_embedded_preset_parses_and_names_its_env() {
        for (id, _) in EMBEDDED {
            let p = embedded(id).unwrap().unwrap();
            assert_eq!(p.env, *id);
            // The built-in ones name an env this binary has; the MuJoCo ones are v5 ids.
            assert!(
                maxent_core::env::make(id).is_ok() || id.ends_with("-v5"),
                "{id}"
            );
        }
        // Looked up by the id inside a remote name, with rl-zoo's values.
        let p = embedded("gym:HalfCheetah-v5").unwrap().unwrap();
        assert_eq!((p.sac.learning_starts, p.steps), (10_000, 1_000_000));
        let p = embedded("grpc://127.0.0.1:1/Swimmer-v5").unwrap().unwrap();
        assert_eq!(p.sac.gamma, 0.9999);
        assert!(embedded("gym:MyRobot-v0").is_none());
        let six = maxent_core::space::Space::Box {
            low: vec![-1.0; 6],
            high: vec![1.0; 6],
        };
        let g = generic("gym:MyRobot-v0", &six);
        assert_eq!((g.sac.learning_starts, g.sac.batch_size), (10_000, 256));
        let one = maxent_core::space::Space::Discrete { n: 3 };
        assert_eq!(generic("x", &one).sac.learning_starts, 100);
        let p = embedded("Pendulum-v1").unwrap().unwrap();
        assert_eq!(p.sac.learning_rate, 1e-3);
        assert_eq!(p.sac.batch_size, 256);
        assert_eq!(p.steps, 20_000);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_rejected() {
        assert!(parse("env='Pendulum-v1'\nsteps=1\n[sac]\nlearning_rat=1.0").is_err());
        assert!(parse("env='Pendulum-v1'\nsteps=1\n[sac]\ngamma=2.0").is_err());
        let e = parse("env='Pendulum-v1'\nsteps=1\nexplore='pinkish'")
            .unwrap_err()
            .to_string();
        assert!(e.contains("explore") && e.contains("pinkish"), "{e}");
        let p = parse("env='Pendulum-v1'\nsteps=1\nexplore='colored:beta=2'").unwrap();
        assert_eq!(p.exploration().to_string(), "colored:beta=2");
        assert_eq!(
            parse("env='Pendulum-v1'\nsteps=1").unwrap().exploration(),
            ExplorationSpec::Policy
        );
    }
}
