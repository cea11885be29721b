//! Conversions between `core` batches and the wire's `TransitionBatch`: structure-of-arrays
//! of little-endian f32 (`bytes` fields), one byte per flag.

use crate::v1::TransitionBatch;
use maxent_core::batch::Batch;

/// Why a wire batch could not be turned into a `Batch`.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BatchError {
    #[error("{field} has {got} bytes, expected {want} for {n} transitions")]
    Length {
        field: &'static str,
        got: usize,
        want: usize,
        n: usize,
    },
    #[error("{field} has {got} values, expected {n}")]
    Count {
        field: &'static str,
        got: usize,
        n: usize,
    },
    #[error("{field} byte {index} is {value}, flags must be 0 or 1")]
    Flag {
        field: &'static str,
        index: usize,
        value: u8,
    },
    #[error("batch holds NaN or infinite values in {0}")]
    NotFinite(&'static str),
    #[error("empty batch")]
    Empty,
}

/// Little-endian bytes of `xs`, written in place (a copy the compiler can vectorize; pushing
/// four bytes at a time made `to_wire` of a 1024-transition batch 8 µs instead of 3).
fn f32_bytes(xs: &[f32]) -> Vec<u8> {
    let mut out = Vec::new();
    append_f32_bytes(&mut out, xs);
    out
}

/// Appends the little-endian bytes of `xs` to `out`, written in place as [`f32_bytes`] does.
pub(crate) fn append_f32_bytes(out: &mut Vec<u8>, xs: &[f32]) {
    let start = out.len();
    out.resize(start + xs.len() * 4, 0);
    for (c, x) in out[start..].chunks_exact_mut(4).zip(xs) {
        c.copy_from_slice(&x.to_le_bytes());
    }
}

fn f32s(field: &'static str, b: &[u8], n: usize, dim: usize) -> Result<Vec<f32>, BatchError> {
    let want = n * dim * 4;
    if b.len() != want {
        return Err(BatchError::Length {
            field,
            got: b.len(),
            want,
            n,
        });
    }
    let v = f32_from_bytes(b);
    if !maxent_core::batch::all_finite(&v) {
        return Err(BatchError::NotFinite(field));
    }
    Ok(v)
}

fn flags(field: &'static str, b: &[u8], n: usize) -> Result<Vec<bool>, BatchError> {
    if b.len() != n {
        return Err(BatchError::Length {
            field,
            got: b.len(),
            want: n,
            n,
        });
    }
    b.iter()
        .enumerate()
        .map(|(index, &value)| match value {
            0 => Ok(false),
            1 => Ok(true),
            _ => Err(BatchError::Flag {
                field,
                index,
                value,
            }),
        })
        .collect()
}

/// The wire form of `b`.
pub fn to_wire(b: &Batch) -> TransitionBatch {
    TransitionBatch {
        n: b.len() as u32,
        obs_dim: b.obs_dim as u32,
        act_dim: b.act_dim as u32,
        obs: f32_bytes(&b.obs),
        action: f32_bytes(&b.action),
        reward: f32_bytes(&b.reward),
        next_obs: f32_bytes(&b.next_obs),
        terminated: b.terminated.iter().map(|&x| x as u8).collect(),
        truncated: b.truncated.iter().map(|&x| x as u8).collect(),
        actor_id: b.actor_id.clone(),
        episode_id: b.episode_id.clone(),
        policy_version: b.policy_version.clone(),
    }
}

/// Checks and converts a wire batch. Missing per-transition tags (actor, episode, version)
/// default to 0; anything else inconsistent is an error that says what was wrong.
pub fn from_wire(w: &TransitionBatch) -> Result<Batch, BatchError> {
    let n = w.n as usize;
    if n == 0 {
        return Err(BatchError::Empty);
    }
    let (od, ad) = (w.obs_dim as usize, w.act_dim as usize);
    let tag = |field: &'static str, got: usize| -> Result<bool, BatchError> {
        match got {
            0 => Ok(false),
            g if g == n => Ok(true),
            got => Err(BatchError::Count { field, got, n }),
        }
    };
    let batch = Batch {
        obs_dim: od,
        act_dim: ad,
        obs: f32s("obs", &w.obs, n, od)?,
        action: f32s("action", &w.action, n, ad)?,
        reward: f32s("reward", &w.reward, n, 1)?,
        next_obs: f32s("next_obs", &w.next_obs, n, od)?,
        terminated: flags("terminated", &w.terminated, n)?,
        truncated: flags("truncated", &w.truncated, n)?,
        actor_id: if tag("actor_id", w.actor_id.len())? {
            w.actor_id.clone()
        } else {
            vec![0; n]
        },
        episode_id: if tag("episode_id", w.episode_id.len())? {
            w.episode_id.clone()
        } else {
            vec![0; n]
        },
        policy_version: if tag("policy_version", w.policy_version.len())? {
            w.policy_version.clone()
        } else {
            vec![0; n]
        },
        weights: Vec::new(),
    };
    Ok(batch)
}

/// Little-endian f32 bytes of `xs` (importance weights and the like).
pub fn f32_to_bytes(xs: &[f32]) -> Vec<u8> {
    f32_bytes(xs)
}

/// The f32s of little-endian bytes (a trailing partial value is dropped; callers check the
/// count they expect).
pub fn f32_from_bytes(b: &[u8]) -> Vec<f32> {
    let mut out = vec![0f32; b.len() / 4];
    for (x, c) in out.iter_mut().zip(b.chunks_exact(4)) {
        *x = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use maxent_core::batch::{BatchSpec, Transition};

    fn batch() -> Batch {
        let mut b = Batch::with_capacity(
            BatchSpec {
                obs_dim: 3,
                act_dim: 1,
            },
            2,
        );
        for i in 0..2 {
            b.push(&Transition {
                obs: vec![i as f32, 0.5, -1.0],
                action: vec![0.25],
                reward: -3.0,
                next_obs: vec![1.0, 2.0, 3.0],
                terminated: i == 0,
                truncated: i == 1,
                actor_id: 4,
                episode_id: 9,
                policy_version: 11,
            });
        }
        b
    }

    #[test]
    fn roundtrip() {
        let b = batch();
        assert_eq!(from_wire(&to_wire(&b)).unwrap(), b);
    }

    #[test]
    fn bad_batches_say_what_is_wrong() {
        let mut w = to_wire(&batch());
        w.obs.pop();
        assert!(from_wire(&w)
            .unwrap_err()
            .to_string()
            .contains("obs has 23 bytes"));
        let mut w = to_wire(&batch());
        w.reward[0..4].copy_from_slice(&f32::NAN.to_le_bytes());
        assert_eq!(from_wire(&w).unwrap_err(), BatchError::NotFinite("reward"));
        let mut w = to_wire(&batch());
        w.terminated[1] = 7;
        assert!(matches!(from_wire(&w), Err(BatchError::Flag { .. })));
        let mut w = to_wire(&batch());
        w.actor_id.push(1);
        assert!(matches!(from_wire(&w), Err(BatchError::Count { .. })));
        let mut w = to_wire(&batch());
        w.actor_id.clear();
        assert_eq!(from_wire(&w).unwrap().actor_id, vec![0, 0]);
        assert_eq!(
            from_wire(&TransitionBatch::default()),
            Err(BatchError::Empty)
        );
    }
}
