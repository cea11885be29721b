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
    PathBuf::from(format!("runs/{kind}-{}-s{seed}-{t}", path_safe(env)))
}

/// `name` as one path component: every character but ASCII letters, digits, `-`, `_` and `.`
/// becomes `_`, and a leading `.` too, so an env id such as `grpc://h/../../x` cannot climb
/// out of `runs/` or hide the directory (`gym:Hopper-v5` becomes `gym_Hopper-v5`).
pub fn path_safe(name: &str) -> String {
    name.chars()
        .enumerate()
        .map(|(i, c)| match c {
            'a'..='z' | 'A'..='Z' | '0'..='9' | '-' | '_' => c,
            '.' if i > 0 => c,
            _ => '_',
        })
        .collect()
}

/// An open run directory.
pub struct RunDir {
    path: PathBuf,
    metrics: BufWriter<File>,
}

impl RunDir {
    /// Creates (or reopens, appending metrics) the directory at `path`.
    /// The directory (and any parent it makes) is 0700 and the metrics file 0600: a run holds
    /// checkpoints and configs that are nobody else's business.
    pub fn open(path: &Path) -> std::io::Result<Self> {
        use std::os::unix::fs::OpenOptionsExt;
        maxent_core::sac::checkpoint::create_private_dir(path)?;
        let metrics = OpenOptions::new()
            .create(true)
            .append(true)
            .mode(0o600)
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn default_names_stay_inside_runs_and_directories_are_private() {
        assert_eq!(path_safe("Pendulum-v1"), "Pendulum-v1");
        assert_eq!(path_safe("gym:Hopper-v5"), "gym_Hopper-v5");
        assert_eq!(path_safe("grpc://h:1/../../x"), "grpc___h_1_.._.._x");
        assert_eq!(path_safe(".hidden"), "_hidden");
        let p = default_path("train", "grpc://h/../../etc", 3);
        assert_eq!(p.components().count(), 2, "{p:?}");
        assert!(p.starts_with("runs"));
        let dir = std::env::temp_dir().join(format!("maxent-rundir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut r = RunDir::open(&dir.join("a/b")).unwrap();
        r.log(&serde_json::json!({"kind": "x"})).unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&dir.join("a/b")), 0o700);
        assert_eq!(mode(&dir.join("a/b").join(METRICS)), 0o600);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
