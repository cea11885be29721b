//! Per-environment presets: TOML files in `deploy/presets/`, embedded in the binary, that set
//! the step budget and override SAC defaults (as rl-baselines3-zoo keeps hyperparameters).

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
    #[serde(default)]
    pub sac: SacConfig,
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
];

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

/// The embedded preset for `env_id`, if there is one.
pub fn embedded(env_id: &str) -> Option<Result<Preset, PresetError>> {
    EMBEDDED
        .iter()
        .find(|(id, _)| *id == env_id)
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

/// Parses a preset from TOML text.
pub fn parse(text: &str) -> Result<Preset, PresetError> {
    let p: Preset = toml::from_str(text)?;
    p.sac.validate().map_err(|e| PresetError::Invalid(e.0))?;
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
            assert!(maxent_core::env::make(id).is_ok());
        }
        let p = embedded("Pendulum-v1").unwrap().unwrap();
        assert_eq!(p.sac.learning_rate, 1e-3);
        assert_eq!(p.sac.batch_size, 256);
        assert_eq!(p.steps, 20_000);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_rejected() {
        assert!(parse("env='Pendulum-v1'\nsteps=1\n[sac]\nlearning_rat=1.0").is_err());
        assert!(parse("env='Pendulum-v1'\nsteps=1\n[sac]\ngamma=2.0").is_err());
    }
}
