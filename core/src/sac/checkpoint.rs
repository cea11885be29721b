//! Checkpoints: one safetensors file with every tensor of the agent and its scalar state as
//! string metadata, written atomically (temporary file, fsync, rename).
//!
//! # Tensor names (PyTorch layout)
//!
//! Each MLP is saved as the state dict of `torch.nn.Sequential(Linear, ReLU, Linear, ReLU,
//! Linear)`, so layer `i` has index `2i`:
//!
//! | name | shape | what |
//! |---|---|---|
//! | `actor.{0,2,4}.weight` / `.bias` | `(out, in)` / `(out,)` | policy; continuous: output columns `0..A` are μ, `A..2A` raw log σ (clamp to [−20, 2]); discrete: logits |
//! | `q{0,1}.{0,2,4}.*` | | twin critics: input `[obs, a]` with `a` in [−1, 1] (continuous), or obs → one Q per action (discrete) |
//! | `q{0,1}_target.*` | | their Polyak targets |
//! | `adam.{actor,q0,q1}.{m,v}.{0,2,4}.{weight,bias}` | as the parameter | Adam moments |
//!
//! Metadata: `format` (`maxent-sac-v1`), `kind`, dims, `action_low`/`action_high` (JSON),
//! `updates`, `temperature` (log α, whether learned, target entropy and its Adam state, JSON),
//! `sac_config` (JSON), `adam.*.t` (step counts), plus whatever the caller adds (env id, env
//! steps, seed, ...).
//!
//! In PyTorch: `sd = safetensors.torch.load_file(path)`, then
//! `policy.load_state_dict({k[6:]: v for k, v in sd.items() if k.startswith("actor.")})`.

use super::{Result, SacError};
use crate::nn::{Adam, Mlp};
use candle_core::{Device, Tensor};
use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

pub const FORMAT: &str = "maxent-sac-v1";

/// The tensors of `mlp` under `prefix`, in PyTorch layout.
pub fn mlp_tensors(prefix: &str, mlp: &Mlp) -> Result<Vec<(String, Tensor)>> {
    let mut out = Vec::new();
    for (i, l) in mlp.layers.iter().enumerate() {
        out.push((format!("{prefix}.{}.weight", 2 * i), l.w.t()?.contiguous()?));
        out.push((format!("{prefix}.{}.bias", 2 * i), l.b.copy()?));
    }
    Ok(out)
}

fn take(tensors: &HashMap<String, Tensor>, name: &str, want: &[usize]) -> Result<Tensor> {
    let t = tensors
        .get(name)
        .ok_or_else(|| SacError::Checkpoint(format!("missing tensor {name}")))?;
    if t.dims() != want {
        return Err(SacError::Checkpoint(format!(
            "tensor {name} has shape {:?}, expected {want:?}",
            t.dims()
        )));
    }
    Ok(t.to_dtype(candle_core::DType::F32)?.copy()?)
}

/// Loads `mlp`'s parameters from `prefix.*` (PyTorch layout), checking every shape.
pub fn load_mlp(prefix: &str, mlp: &mut Mlp, tensors: &HashMap<String, Tensor>) -> Result<()> {
    for (i, l) in mlp.layers.iter_mut().enumerate() {
        let (inp, out) = (l.in_dim(), l.out_dim());
        l.w = take(tensors, &format!("{prefix}.{}.weight", 2 * i), &[out, inp])?
            .t()?
            .contiguous()?;
        l.b = take(tensors, &format!("{prefix}.{}.bias", 2 * i), &[out])?;
    }
    Ok(())
}

/// Adam moments for `mlp`'s parameters under `prefix.{m,v}.*`, in PyTorch layout, and the step
/// count as a one-element tensor `prefix.t` (f64 bits would need metadata; u32 range suffices).
pub fn adam_tensors(prefix: &str, opt: &Adam, mlp: &Mlp) -> Result<Vec<(String, Tensor)>> {
    let mut out = Vec::new();
    for (which, moments) in [("m", &opt.m), ("v", &opt.v)] {
        for (i, l) in mlp.layers.iter().enumerate() {
            let (w, b) = (&moments[2 * i], &moments[2 * i + 1]);
            debug_assert_eq!(w.dims(), l.w.dims());
            out.push((
                format!("{prefix}.{which}.{}.weight", 2 * i),
                w.t()?.contiguous()?,
            ));
            out.push((format!("{prefix}.{which}.{}.bias", 2 * i), b.copy()?));
        }
    }
    let t = Tensor::new(&[opt.t as i64], &Device::Cpu)?;
    out.push((format!("{prefix}.t"), t));
    Ok(out)
}

/// Restores what [`adam_tensors`] wrote.
pub fn load_adam(prefix: &str, opt: &mut Adam, tensors: &HashMap<String, Tensor>) -> Result<()> {
    let n = opt.m.len();
    for (which, moments) in [("m", &mut opt.m), ("v", &mut opt.v)] {
        for i in 0..n / 2 {
            let (inp, out) = (moments[2 * i].dims()[0], moments[2 * i].dims()[1]);
            let dev = moments[2 * i].device().clone();
            moments[2 * i] = take(
                tensors,
                &format!("{prefix}.{which}.{}.weight", 2 * i),
                &[out, inp],
            )?
            .t()?
            .contiguous()?
            .to_device(&dev)?;
            moments[2 * i + 1] =
                take(tensors, &format!("{prefix}.{which}.{}.bias", 2 * i), &[out])?
                    .to_device(&dev)?;
        }
    }
    let t = tensors
        .get(&format!("{prefix}.t"))
        .ok_or_else(|| SacError::Checkpoint(format!("missing tensor {prefix}.t")))?;
    opt.t = t.to_vec1::<i64>()?.first().copied().unwrap_or(0).max(0) as u64;
    Ok(())
}

/// Typed access to checkpoint metadata with clear errors.
pub struct MetaReader<'a>(pub &'a HashMap<String, String>);

impl MetaReader<'_> {
    pub fn get(&self, key: &str) -> Result<&str> {
        self.0
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| SacError::Checkpoint(format!("metadata has no {key:?}")))
    }
}

/// Parses metadata value `key`.
pub fn parse_meta<T: std::str::FromStr>(r: &MetaReader<'_>, key: &str) -> Result<T> {
    r.get(key)?
        .parse()
        .map_err(|_| SacError::Checkpoint(format!("metadata {key:?} does not parse")))
}

/// Writes tensors and metadata to `path` atomically: a reader sees the old file or the new one.
pub fn save(
    path: &Path,
    tensors: Vec<(String, Tensor)>,
    mut meta: HashMap<String, String>,
) -> Result<()> {
    meta.insert("format".into(), FORMAT.into());
    // Never a checkpoint that a resume would load NaNs from: the last good one stays.
    if let Some(name) = super::first_non_finite(&tensors)? {
        return Err(SacError::NonFinite(name));
    }
    let tensors: Vec<(String, Tensor)> = tensors
        .into_iter()
        .map(|(k, t)| Ok((k, t.to_device(&Device::Cpu)?)))
        .collect::<Result<_>>()?;
    let bytes = safetensors::serialize(tensors, Some(meta))
        .map_err(|e| SacError::Checkpoint(e.to_string()))?;
    write_atomic(path, &bytes)
}

/// Writes `bytes` to `path` through a temporary file in the same directory, fsynced, renamed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("checkpoint");
    // The temporary file is created exclusively (O_EXCL: never an existing file, never through
    // a symlink someone planted at the name), 0600, under a name not guessed in advance.
    let (tmp, mut f) = exclusive_temp(dir, name)?;
    let written = f.write_all(bytes).and_then(|_| f.sync_all());
    drop(f);
    if let Err(e) = written.and_then(|_| std::fs::rename(&tmp, path)) {
        let _ = std::fs::remove_file(&tmp);
        return Err(e.into());
    }
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Creates `dir` and any missing parents with mode 0700: for run directories and replay data,
/// which are nobody else's business.
pub fn create_private_dir(dir: &Path) -> std::io::Result<()> {
    use std::os::unix::fs::DirBuilderExt;
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(dir)
}

/// A new file `dir/.NAME.tmpPID-N-NANOS` opened with O_CREAT|O_EXCL and mode 0600, retried
/// under another name if one exists.
fn exclusive_temp(dir: &Path, name: &str) -> std::io::Result<(std::path::PathBuf, std::fs::File)> {
    use std::os::unix::fs::OpenOptionsExt;
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let mut last = None;
    for _ in 0..16 {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let tmp = dir.join(format!(".{name}.tmp{}-{n}-{nanos}", std::process::id()));
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&tmp)
        {
            Ok(f) => return Ok((tmp, f)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => last = Some(e),
            Err(e) => return Err(e),
        }
    }
    Err(last.unwrap_or_else(|| std::io::Error::other("no temporary file name was free")))
}

/// Reads a checkpoint written by [`save`]: its tensors (on `device`) and metadata.
pub fn load(
    path: &Path,
    device: &Device,
) -> Result<(HashMap<String, Tensor>, HashMap<String, String>)> {
    let bytes = std::fs::read(path)?;
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| SacError::Checkpoint(format!("{}: {e}", path.display())))?;
    let meta = header.metadata().clone().unwrap_or_default();
    if meta.get("format").map(String::as_str) != Some(FORMAT) {
        return Err(SacError::Checkpoint(format!(
            "{} is not a {FORMAT} checkpoint",
            path.display()
        )));
    }
    let tensors = candle_core::safetensors::load_buffer(&bytes, device)?;
    Ok((tensors, meta))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn atomic_writes_are_private_and_follow_no_planted_link() {
        let dir = std::env::temp_dir().join(format!("maxent-atomic-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        // A link where the temporary file used to go, pointing at a victim file.
        let victim = dir.join("victim");
        std::fs::write(&victim, b"keep").unwrap();
        let planted = dir.join(format!(".out.tmp{}", std::process::id()));
        std::os::unix::fs::symlink(&victim, &planted).unwrap();
        let out = dir.join("out");
        write_atomic(&out, b"new bytes").unwrap();
        write_atomic(&out, b"newer bytes").unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), b"newer bytes");
        assert_eq!(std::fs::read(&victim).unwrap(), b"keep");
        let mode = std::fs::metadata(&out).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        let left: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .filter(|n| n.contains(".tmp") && !n.ends_with(&std::process::id().to_string()))
            .collect();
        assert!(left.is_empty(), "temporary files left: {left:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
