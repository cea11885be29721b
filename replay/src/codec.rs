//! The batch codec: a [`Batch`] as little-endian structure-of-arrays bytes, and back. The
//! write-ahead log's records and the snapshots' tables both hold batches in this form.

use std::io::{self, Write};

use maxent_core::batch::Batch;

/// Why decoding bytes from disk failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("{what} needs {need} bytes, only {have} remain")]
    Truncated {
        what: &'static str,
        need: usize,
        have: usize,
    },
    #[error("{0}")]
    Invalid(String),
}

/// Writes `batch` as little-endian structure-of-arrays:
///
/// ```text
/// obs_dim u32 | act_dim u32 | len u64 | n_weights u64 (0 or len)
/// obs f32[len*obs_dim] | action f32[len*act_dim] | reward f32[len] | next_obs f32[len*obs_dim]
/// terminated u8[len] (0/1) | truncated u8[len] | actor_id u32[len] | episode_id u64[len]
/// policy_version u64[len] | weights f32[n_weights]
/// ```
///
/// Fails with `InvalidInput` when the arrays disagree in length (see [`Batch::validate`]).
pub fn encode_batch<W: Write>(w: &mut W, b: &Batch) -> io::Result<()> {
    let n = b.len();
    let lengths_ok = b.obs.len() == n * b.obs_dim
        && b.next_obs.len() == n * b.obs_dim
        && b.action.len() == n * b.act_dim
        && b.terminated.len() == n
        && b.truncated.len() == n
        && b.actor_id.len() == n
        && b.episode_id.len() == n
        && b.policy_version.len() == n
        && (b.weights.is_empty() || b.weights.len() == n);
    let dims_ok = u32::try_from(b.obs_dim).is_ok() && u32::try_from(b.act_dim).is_ok();
    if !lengths_ok || !dims_ok {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "batch arrays disagree in length with each other or the dimensions",
        ));
    }
    w.write_all(&(b.obs_dim as u32).to_le_bytes())?;
    w.write_all(&(b.act_dim as u32).to_le_bytes())?;
    w.write_all(&(n as u64).to_le_bytes())?;
    w.write_all(&(b.weights.len() as u64).to_le_bytes())?;
    put_le(w, &b.obs, |x| x.to_le_bytes())?;
    put_le(w, &b.action, |x| x.to_le_bytes())?;
    put_le(w, &b.reward, |x| x.to_le_bytes())?;
    put_le(w, &b.next_obs, |x| x.to_le_bytes())?;
    put_le(w, &b.terminated, |x| [u8::from(*x)])?;
    put_le(w, &b.truncated, |x| [u8::from(*x)])?;
    put_le(w, &b.actor_id, |x| x.to_le_bytes())?;
    put_le(w, &b.episode_id, |x| x.to_le_bytes())?;
    put_le(w, &b.policy_version, |x| x.to_le_bytes())?;
    put_le(w, &b.weights, |x| x.to_le_bytes())?;
    Ok(())
}

/// Bytes [`encode_batch`] writes for `batch`.
pub fn encoded_batch_len(b: &Batch) -> usize {
    let n = b.len();
    24 + 4 * (b.obs.len() + b.action.len() + b.reward.len() + b.next_obs.len() + b.weights.len())
        + 2 * n
        + 4 * n
        + 16 * n
}

/// Writes `xs` through a small staging buffer, `N` bytes per element.
fn put_le<W: Write, T, const N: usize>(
    w: &mut W,
    xs: &[T],
    to_bytes: impl Fn(&T) -> [u8; N],
) -> io::Result<()> {
    let mut stage = [0u8; 8192];
    let per = stage.len() / N;
    for chunk in xs.chunks(per) {
        for (dst, x) in stage.chunks_exact_mut(N).zip(chunk) {
            dst.copy_from_slice(&to_bytes(x));
        }
        w.write_all(&stage[..chunk.len() * N])?;
    }
    Ok(())
}

/// A bounds-checked little-endian cursor over bytes from disk.
pub(crate) struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    pub(crate) fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }
    pub(crate) fn pos(&self) -> usize {
        self.pos
    }
    pub(crate) fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }
    pub(crate) fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], DecodeError> {
        let have = self.remaining();
        if n > have {
            return Err(DecodeError::Truncated {
                what,
                need: n,
                have,
            });
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], DecodeError> {
        let s = self.take(N, what)?;
        let mut out = [0u8; N];
        out.copy_from_slice(s);
        Ok(out)
    }
    pub(crate) fn u32(&mut self, what: &'static str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }
    pub(crate) fn u64(&mut self, what: &'static str) -> Result<u64, DecodeError> {
        Ok(u64::from_le_bytes(self.array(what)?))
    }
    /// `n` elements of `N` bytes each, converted by `from`.
    fn vec<T, const N: usize>(
        &mut self,
        n: usize,
        what: &'static str,
        from: impl Fn([u8; N]) -> Result<T, DecodeError>,
    ) -> Result<Vec<T>, DecodeError> {
        let bytes = n
            .checked_mul(N)
            .ok_or_else(|| DecodeError::Invalid(format!("{what}: {n} elements overflow")))?;
        let s = self.take(bytes, what)?;
        s.chunks_exact(N)
            .map(|c| {
                let mut a = [0u8; N];
                a.copy_from_slice(c);
                from(a)
            })
            .collect()
    }
}

fn to_usize(x: u64, what: &str) -> Result<usize, DecodeError> {
    usize::try_from(x).map_err(|_| DecodeError::Invalid(format!("{what} {x} does not fit")))
}

/// Reads one batch written by [`encode_batch`] from `r`, checking every length against the
/// bytes that remain before allocating anything.
pub(crate) fn read_batch(r: &mut Reader<'_>) -> Result<Batch, DecodeError> {
    let obs_dim = r.u32("batch obs_dim")? as usize;
    let act_dim = r.u32("batch act_dim")? as usize;
    let n = to_usize(r.u64("batch len")?, "batch len")?;
    let n_weights = to_usize(r.u64("batch weight count")?, "batch weight count")?;
    if n_weights != 0 && n_weights != n {
        return Err(DecodeError::Invalid(format!(
            "batch of {n} transitions carries {n_weights} weights"
        )));
    }
    // Bytes per transition: obs + next_obs + action + reward + weight (f32), two flags,
    // actor_id, episode_id, policy_version.
    let per_row = (2 * obs_dim as u128 + act_dim as u128 + 1) * 4 + 2 + 4 + 8 + 8;
    let need = per_row * n as u128 + 4 * n_weights as u128;
    if need > r.remaining() as u128 {
        return Err(DecodeError::Truncated {
            what: "batch arrays",
            need: usize::try_from(need).unwrap_or(usize::MAX),
            have: r.remaining(),
        });
    }
    let f = |a: [u8; 4]| Ok(f32::from_le_bytes(a));
    let flag = |what: &'static str| {
        move |a: [u8; 1]| match a[0] {
            0 => Ok(false),
            1 => Ok(true),
            v => Err(DecodeError::Invalid(format!(
                "{what} flag holds {v}, not 0 or 1"
            ))),
        }
    };
    let obs = r.vec(n * obs_dim, "batch obs", f)?;
    let action = r.vec(n * act_dim, "batch action", f)?;
    let reward = r.vec(n, "batch reward", f)?;
    let next_obs = r.vec(n * obs_dim, "batch next_obs", f)?;
    let terminated = r.vec(n, "batch terminated", flag("terminated"))?;
    let truncated = r.vec(n, "batch truncated", flag("truncated"))?;
    let actor_id = r.vec(n, "batch actor_id", |a| Ok(u32::from_le_bytes(a)))?;
    let episode_id = r.vec(n, "batch episode_id", |a| Ok(u64::from_le_bytes(a)))?;
    let policy_version = r.vec(n, "batch policy_version", |a| Ok(u64::from_le_bytes(a)))?;
    let weights = r.vec(n_weights, "batch weights", f)?;
    Ok(Batch {
        obs_dim,
        act_dim,
        obs,
        action,
        reward,
        next_obs,
        terminated,
        truncated,
        actor_id,
        episode_id,
        policy_version,
        weights,
    })
}

/// Decodes a batch that fills `bytes` exactly.
pub fn decode_batch(bytes: &[u8]) -> Result<Batch, DecodeError> {
    let mut r = Reader::new(bytes);
    let b = read_batch(&mut r)?;
    if r.remaining() != 0 {
        return Err(DecodeError::Invalid(format!(
            "{} bytes left over after the batch",
            r.remaining()
        )));
    }
    Ok(b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::batch;
    use maxent_core::batch::BatchSpec;

    #[test]
    fn batch_codec_round_trips_including_weights() {
        let mut b = batch(1, 37, 3, 2);
        let mut bytes = Vec::new();
        encode_batch(&mut bytes, &b).unwrap();
        assert_eq!(bytes.len(), encoded_batch_len(&b));
        assert_eq!(decode_batch(&bytes).unwrap(), b);
        b.weights = (0..37).map(|i| i as f32 * 0.5).collect();
        bytes.clear();
        encode_batch(&mut bytes, &b).unwrap();
        assert_eq!(bytes.len(), encoded_batch_len(&b));
        assert_eq!(decode_batch(&bytes).unwrap(), b);
        // An empty batch too.
        let e = Batch::with_capacity(
            BatchSpec {
                obs_dim: 3,
                act_dim: 1,
            },
            0,
        );
        bytes.clear();
        encode_batch(&mut bytes, &e).unwrap();
        assert_eq!(decode_batch(&bytes).unwrap(), e);
    }

    #[test]
    fn encode_rejects_inconsistent_arrays() {
        let mut b = batch(2, 4, 3, 1);
        b.obs.pop();
        assert!(encode_batch(&mut Vec::new(), &b).is_err());
    }

    #[test]
    fn bad_flag_byte_is_rejected() {
        let b = batch(4, 2, 1, 1);
        let mut bytes = Vec::new();
        encode_batch(&mut bytes, &b).unwrap();
        let flag_at = 24 + 4 * (2 + 2 + 2 + 2);
        bytes[flag_at] = 7;
        assert!(decode_batch(&bytes)
            .unwrap_err()
            .to_string()
            .contains("flag"));
    }
}
