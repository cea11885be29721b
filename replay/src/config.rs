//! The replay service's configuration: its tables (dims, capacity, sampler, rate limits) and
//! durability settings, from a TOML file (`maxent replay --config FILE`) or built from flags.

use crate::sampler::SamplerKind;
use serde::{Deserialize, Serialize};

/// One table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableConfig {
    pub name: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    #[serde(default = "default_capacity")]
    pub capacity: usize,
    #[serde(default)]
    pub sampler: SamplerKind,
    /// Items sampled this many times are removed from sampling (none by default).
    #[serde(default)]
    pub max_times_sampled: Option<u32>,
    /// Transitions the table must hold before sampling is allowed.
    #[serde(default = "default_min_size")]
    pub min_size_to_sample: usize,
    /// Samples per inserted transition the limiter holds (none: only the minimum size).
    #[serde(default)]
    pub samples_per_insert: Option<f64>,
    /// Slack of the samples-per-insert ratio, in sampled transitions (as Reverb's error buffer).
    #[serde(default = "default_error_buffer")]
    pub error_buffer: f64,
}

fn default_capacity() -> usize {
    1_000_000
}
fn default_min_size() -> usize {
    1
}
fn default_error_buffer() -> f64 {
    100.0
}

impl TableConfig {
    /// A table with defaults for transitions of these dims.
    pub fn new(name: &str, obs_dim: usize, act_dim: usize) -> Self {
        Self {
            name: name.into(),
            obs_dim,
            act_dim,
            capacity: default_capacity(),
            sampler: SamplerKind::default(),
            max_times_sampled: None,
            min_size_to_sample: default_min_size(),
            samples_per_insert: None,
            error_buffer: default_error_buffer(),
        }
    }

    pub fn validate(&self) -> Result<(), maxent_core::Invalid> {
        self.validate_problems().map_err(maxent_core::Invalid)
    }

    fn validate_problems(&self) -> Result<(), String> {
        if self.name.is_empty() {
            return Err("table name must not be empty".into());
        }
        if self.obs_dim == 0 || self.act_dim == 0 {
            return Err(format!(
                "table {:?}: obs_dim and act_dim must be positive",
                self.name
            ));
        }
        if self.capacity == 0 {
            return Err(format!("table {:?}: capacity must be positive", self.name));
        }
        if let Some(spi) = self.samples_per_insert {
            if spi.is_nan() || spi <= 0.0 || spi.is_infinite() {
                return Err(format!(
                    "table {:?}: samples_per_insert must be positive",
                    self.name
                ));
            }
        }
        if self.error_buffer.is_nan() || self.error_buffer < 0.0 {
            return Err(format!("table {:?}: error_buffer must be ≥ 0", self.name));
        }
        Ok(())
    }
}

/// The whole service.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayConfig {
    pub tables: Vec<TableConfig>,
    /// Seconds between background snapshots (0 = only on request and at shutdown).
    #[serde(default = "default_snapshot_every")]
    pub snapshot_every_s: u64,
    /// fsync the write-ahead log before acknowledging (turning it off loses durability).
    #[serde(default = "default_true")]
    pub sync: bool,
    /// The largest batch one insert may carry.
    #[serde(default = "default_max_batch")]
    pub max_batch: usize,
    /// Free bytes the data dir's file system must keep: below it inserts are refused with
    /// RESOURCE_EXHAUSTED (sampling goes on) until space returns, so the log never meets a
    /// full disk mid-write. 0 = no reserve.
    #[serde(default = "default_min_free_bytes")]
    pub min_free_bytes: u64,
}

fn default_snapshot_every() -> u64 {
    60
}
fn default_true() -> bool {
    true
}
fn default_max_batch() -> usize {
    65_536
}
/// 256 MiB: room for the largest records and a snapshot's temporary file of a modest table.
pub const DEFAULT_MIN_FREE_BYTES: u64 = 256 << 20;
fn default_min_free_bytes() -> u64 {
    DEFAULT_MIN_FREE_BYTES
}

impl ReplayConfig {
    pub fn single(table: TableConfig) -> Self {
        Self {
            tables: vec![table],
            snapshot_every_s: default_snapshot_every(),
            sync: true,
            max_batch: default_max_batch(),
            min_free_bytes: default_min_free_bytes(),
        }
    }

    pub fn parse(text: &str) -> Result<Self, maxent_core::Invalid> {
        Self::parse_problems(text).map_err(maxent_core::Invalid)
    }

    fn parse_problems(text: &str) -> Result<Self, String> {
        let c: Self = toml::from_str(text).map_err(|e| e.to_string())?;
        c.validate().map_err(|e| e.0)?;
        Ok(c)
    }

    pub fn validate(&self) -> Result<(), maxent_core::Invalid> {
        self.validate_problems().map_err(maxent_core::Invalid)
    }

    fn validate_problems(&self) -> Result<(), String> {
        if self.tables.is_empty() {
            return Err("the replay service needs at least one table".into());
        }
        let mut names = std::collections::HashSet::new();
        for t in &self.tables {
            t.validate().map_err(|e| e.0)?;
            if !names.insert(&t.name) {
                return Err(format!("table {:?} is defined twice", t.name));
            }
        }
        if self.max_batch == 0 {
            return Err("max_batch must be positive".into());
        }
        Ok(())
    }
}
