//! The shm insert request encoded straight from a [`Batch`]: the same bytes prost writes for
//! `ShmRequest { op: Insert(InsertRequest { batch: to_wire(batch), .. }) }`, without building
//! the wire batch first and without prost's encoder, which sums the varint lengths of every
//! packed tag (actor, episode, version) once per level of nesting it writes a length for.
//!
//! The bytes are checked against prost's in the tests below; the server decodes them with
//! prost like any other request.

use maxent_core::batch::Batch;
use prost::encoding::{encode_varint, encoded_len_varint};

const VARINT: u32 = 0;
const LEN: u32 = 2;

/// What an insert request carries besides its table and batch.
#[derive(Clone, Copy, Debug, Default)]
pub struct InsertHeader<'a> {
    pub request_id: u64,
    pub timeout_ms: u64,
    /// Exactly-once tag: producer name, epoch, seq (see `InsertRequest.producer`).
    pub producer: Option<(&'a str, u64, u64)>,
}

fn key_len(tag: u32) -> usize {
    encoded_len_varint(u64::from(tag << 3))
}

fn put_key(out: &mut Vec<u8>, tag: u32, wire_type: u32) {
    encode_varint(u64::from(tag << 3 | wire_type), out);
}

/// A scalar field's length on the wire (proto3 leaves zeros out).
fn varint_field_len(tag: u32, v: u64) -> usize {
    if v == 0 {
        0
    } else {
        key_len(tag) + encoded_len_varint(v)
    }
}

fn put_varint_field(out: &mut Vec<u8>, tag: u32, v: u64) {
    if v != 0 {
        put_key(out, tag, VARINT);
        encode_varint(v, out);
    }
}

/// A bytes, string or packed field's length on the wire, its content being `len` bytes
/// (left out when empty).
fn len_field_len(tag: u32, len: usize) -> usize {
    if len == 0 {
        0
    } else {
        key_len(tag) + encoded_len_varint(len as u64) + len
    }
}

fn put_len_prefix(out: &mut Vec<u8>, tag: u32, len: usize) {
    put_key(out, tag, LEN);
    encode_varint(len as u64, out);
}

fn put_bytes_field(out: &mut Vec<u8>, tag: u32, bytes: &[u8]) {
    if !bytes.is_empty() {
        put_len_prefix(out, tag, bytes.len());
        out.extend_from_slice(bytes);
    }
}

fn put_f32_field(out: &mut Vec<u8>, tag: u32, xs: &[f32]) {
    if xs.is_empty() {
        return;
    }
    put_len_prefix(out, tag, xs.len() * 4);
    crate::convert::append_f32_bytes(out, xs);
}

fn put_flags_field(out: &mut Vec<u8>, tag: u32, xs: &[bool]) {
    if xs.is_empty() {
        return;
    }
    put_len_prefix(out, tag, xs.len());
    out.extend(xs.iter().map(|&x| x as u8));
}

fn put_packed_field(out: &mut Vec<u8>, tag: u32, body_len: usize, xs: impl Iterator<Item = u64>) {
    if body_len == 0 {
        return;
    }
    put_len_prefix(out, tag, body_len);
    // Into a slice sized once (`body_len` is the sum of the values' varint lengths), not a
    // push per byte.
    let start = out.len();
    out.resize(start + body_len, 0);
    let mut at = start;
    for mut x in xs {
        while x >= 0x80 {
            out[at] = x as u8 | 0x80;
            x >>= 7;
            at += 1;
        }
        out[at] = x as u8;
        at += 1;
    }
    debug_assert_eq!(at, start + body_len);
}

fn packed_len(xs: impl Iterator<Item = u64>) -> usize {
    xs.map(encoded_len_varint).sum()
}

/// Appends to `out` the encoded `ShmRequest` inserting `batch` into `table`.
pub fn encode_shm_insert(out: &mut Vec<u8>, table: &str, batch: &Batch, h: &InsertHeader<'_>) {
    let b = batch;
    // TransitionBatch, field by field (numbers as in common.proto).
    let actor_len = packed_len(b.actor_id.iter().map(|&x| u64::from(x)));
    let episode_len = packed_len(b.episode_id.iter().copied());
    let version_len = packed_len(b.policy_version.iter().copied());
    let batch_len = varint_field_len(1, b.len() as u64)
        + varint_field_len(2, b.obs_dim as u64)
        + varint_field_len(3, b.act_dim as u64)
        + len_field_len(4, b.obs.len() * 4)
        + len_field_len(5, b.action.len() * 4)
        + len_field_len(6, b.reward.len() * 4)
        + len_field_len(7, b.next_obs.len() * 4)
        + len_field_len(8, b.terminated.len())
        + len_field_len(9, b.truncated.len())
        + len_field_len(10, actor_len)
        + len_field_len(11, episode_len)
        + len_field_len(12, version_len);
    // InsertRequest (replay.proto); the batch is always present.
    let (producer, epoch, seq) = h.producer.unwrap_or(("", 0, 0));
    let insert_len = len_field_len(1, table.len())
        + key_len(2)
        + encoded_len_varint(batch_len as u64)
        + batch_len
        + varint_field_len(3, h.request_id)
        + varint_field_len(4, h.timeout_ms)
        + len_field_len(5, producer.len())
        + varint_field_len(6, epoch)
        + varint_field_len(7, seq);
    out.reserve(key_len(1) + encoded_len_varint(insert_len as u64) + insert_len);

    // ShmRequest.op = insert (field 1): a oneof member is written even when empty.
    put_len_prefix(out, 1, insert_len);
    put_bytes_field(out, 1, table.as_bytes());
    put_len_prefix(out, 2, batch_len);
    put_varint_field(out, 1, b.len() as u64);
    put_varint_field(out, 2, b.obs_dim as u64);
    put_varint_field(out, 3, b.act_dim as u64);
    put_f32_field(out, 4, &b.obs);
    put_f32_field(out, 5, &b.action);
    put_f32_field(out, 6, &b.reward);
    put_f32_field(out, 7, &b.next_obs);
    put_flags_field(out, 8, &b.terminated);
    put_flags_field(out, 9, &b.truncated);
    put_packed_field(out, 10, actor_len, b.actor_id.iter().map(|&x| u64::from(x)));
    put_packed_field(out, 11, episode_len, b.episode_id.iter().copied());
    put_packed_field(out, 12, version_len, b.policy_version.iter().copied());
    put_varint_field(out, 3, h.request_id);
    put_varint_field(out, 4, h.timeout_ms);
    put_bytes_field(out, 5, producer.as_bytes());
    put_varint_field(out, 6, epoch);
    put_varint_field(out, 7, seq);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::convert::to_wire;
    use crate::v1::{shm_request, InsertRequest, ShmRequest};
    use maxent_core::batch::{BatchSpec, Transition};
    use maxent_core::rng::Rng;
    use prost::Message;

    fn prost_bytes(table: &str, b: &Batch, h: &InsertHeader<'_>) -> Vec<u8> {
        let (producer, epoch, producer_seq) = h.producer.unwrap_or(("", 0, 0));
        ShmRequest {
            op: Some(shm_request::Op::Insert(InsertRequest {
                table: table.into(),
                batch: Some(to_wire(b)),
                request_id: h.request_id,
                timeout_ms: h.timeout_ms,
                producer: producer.into(),
                epoch,
                producer_seq,
            })),
        }
        .encode_to_vec()
    }

    fn random_batch(rng: &mut Rng, n: usize, od: usize, ad: usize) -> Batch {
        let mut b = Batch::with_capacity(
            BatchSpec {
                obs_dim: od,
                act_dim: ad,
            },
            n,
        );
        // Tags of every varint length, zeros included.
        let tag = |rng: &mut Rng| match rng.below(4) {
            0 => 0,
            1 => rng.below(128) as u64,
            2 => rng.below(1 << 20) as u64,
            _ => rng.next_u64(),
        };
        for _ in 0..n {
            b.push(&Transition {
                obs: rng.normal_vec_f32(od),
                action: rng.normal_vec_f32(ad),
                reward: rng.normal() as f32,
                next_obs: rng.normal_vec_f32(od),
                terminated: rng.below(5) == 0,
                truncated: rng.below(7) == 0,
                actor_id: tag(rng) as u32,
                episode_id: tag(rng),
                policy_version: tag(rng),
            });
        }
        b
    }

    #[test]
    fn gives_prosts_bytes_for_every_shape_and_header() {
        let mut rng = Rng::seed(11);
        let mut out = Vec::new();
        for case in 0..300 {
            let n = [0, 1, 2, 7, 127, 128, 1024][case % 7];
            let (od, ad) = [(3, 1), (0, 1), (17, 6), (1, 0)][case % 4];
            let mut b = random_batch(&mut rng, n, od, ad);
            if case % 5 == 0 {
                // All-zero tags: packed fields present, every value one byte.
                b.actor_id.iter_mut().for_each(|x| *x = 0);
                b.episode_id.iter_mut().for_each(|x| *x = 0);
            }
            let table = ["replay", "", "t\u{e9}ble"][case % 3];
            let h = InsertHeader {
                request_id: [0, 1, 300, u64::MAX][case % 4],
                timeout_ms: [10_000, 0, 1][case % 3],
                producer: match case % 3 {
                    0 => None,
                    1 => Some(("host/actor-3", rng.next_u64(), rng.below(1000) as u64)),
                    _ => Some(("", 0, 0)),
                },
            };
            out.clear();
            out.extend_from_slice(b"kept");
            encode_shm_insert(&mut out, table, &b, &h);
            let want = prost_bytes(table, &b, &h);
            assert_eq!(&out[..4], b"kept", "case {case}: what was in the buffer");
            assert_eq!(out[4..], want[..], "case {case}: n {n}, dims {od}/{ad}");
        }
    }
}
