//! The run directory every training process writes: `config.json`, `metrics.jsonl` (one JSON
//! object per line), `checkpoint.safetensors` (the agent) and `replay.safetensors` (the
//! in-process replay table, for `--resume`), and `learning_curve.png`.

use serde::Serialize;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

pub const CONFIG: &str = "config.json";
pub const METRICS: &str = "metrics.jsonl";
pub const CHECKPOINT: &str = "checkpoint.safetensors";
pub const REPLAY: &str = "replay.safetensors";

/// `runs/KIND-ENV-sSEED-UNIXTIME`: the default run directory of a process.
pub fn default_path(kind: &str, env: &str, seed: u64) -> PathBuf {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    PathBuf::from(format!("runs/{kind}-{env}-s{seed}-{t}"))
}

/// An open run directory.
pub struct RunDir {
    path: PathBuf,
    metrics: BufWriter<File>,
}

impl RunDir {
    /// Creates (or reopens, appending metrics) the directory at `path`.
    pub fn open(path: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(path)?;
        let metrics = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path.join(METRICS))?;
        Ok(Self {
            path: path.to_path_buf(),
            metrics: BufWriter::new(metrics),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn file(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    /// Writes `config.json` atomically.
    pub fn write_config<T: Serialize>(&self, config: &T) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(config).map_err(std::io::Error::other)?;
        maxent_core::sac::checkpoint::write_atomic(&self.file(CONFIG), text.as_bytes())
            .map_err(std::io::Error::other)
    }

    /// Appends one metrics record and flushes it.
    pub fn log(&mut self, record: &serde_json::Value) -> std::io::Result<()> {
        serde_json::to_writer(&mut self.metrics, record).map_err(std::io::Error::other)?;
        self.metrics.write_all(b"\n")?;
        self.metrics.flush()
    }
}
