//! The log's bytes on disk: segment file names, the segment header, the framing of a record
//! and its payload (see the module docs of `wal` for the layout), and the checks that reading
//! them back applies.

use maxent_core::batch::Batch;

use super::{TailReason, MAX_RECORD_BYTES, MAX_TABLE_NAME_BYTES};
use crate::codec::{read_batch, DecodeError, Reader};
use crate::producers::{ProducerTag, MAX_PRODUCER_ID_BYTES};

const SEGMENT_MAGIC: &[u8; 8] = b"MXWALSG1";
pub(super) const SEGMENT_HEADER_BYTES: usize = 20;
pub(super) const RECORD_MAGIC: u32 = 0x4D58_5752;
pub(super) const RECORD_HEADER_BYTES: usize = 20;

/// Marks the optional producer tag after a record's batch (see [`crate::producers`]).
pub(super) const PRODUCER_TAG_MAGIC: u32 = 0x5044_5231;

/// A record payload, decoded.
pub type Payload = (String, u64, Batch, Option<ProducerTag>);

/// Decodes a record payload: table name, sample count, batch and, when present, the batch's
/// producer tag, filling `bytes` exactly.
pub fn decode_payload(bytes: &[u8]) -> Result<Payload, DecodeError> {
    let mut r = Reader::new(bytes);
    let len = r.u32("table name length")? as usize;
    if len == 0 || len > MAX_TABLE_NAME_BYTES {
        return Err(DecodeError::Invalid(format!(
            "table name length {len} outside 1..={MAX_TABLE_NAME_BYTES}"
        )));
    }
    let name = std::str::from_utf8(r.take(len, "table name")?)
        .map_err(|e| DecodeError::Invalid(format!("table name is not UTF-8: {e}")))?
        .to_owned();
    let sampled = r.u64("sample count")?;
    let batch = read_batch(&mut r)?;
    let producer = if r.remaining() == 0 {
        None
    } else {
        let magic = r.u32("producer tag marker")?;
        if magic != PRODUCER_TAG_MAGIC {
            return Err(DecodeError::Invalid(format!(
                "{} bytes after the batch that are not a producer tag (marker {magic:#010x})",
                r.remaining() + 4
            )));
        }
        let id_len = r.u32("producer id length")? as usize;
        if id_len == 0 || id_len > MAX_PRODUCER_ID_BYTES {
            return Err(DecodeError::Invalid(format!(
                "producer id length {id_len} outside 1..={MAX_PRODUCER_ID_BYTES}"
            )));
        }
        let id = std::str::from_utf8(r.take(id_len, "producer id")?)
            .map_err(|e| DecodeError::Invalid(format!("producer id is not UTF-8: {e}")))?
            .to_owned();
        let epoch = r.u64("producer epoch")?;
        let seq = r.u64("producer seq")?;
        let tag = ProducerTag { id, epoch, seq };
        tag.validate().map_err(DecodeError::Invalid)?;
        Some(tag)
    };
    if r.remaining() != 0 {
        return Err(DecodeError::Invalid(format!(
            "{} bytes left over after the record",
            r.remaining()
        )));
    }
    Ok((name, sampled, batch, producer))
}

/// Appends `tag` in the form [`decode_payload`] reads.
pub(super) fn encode_producer(buf: &mut Vec<u8>, tag: &ProducerTag) {
    buf.extend_from_slice(&PRODUCER_TAG_MAGIC.to_le_bytes());
    buf.extend_from_slice(&(tag.id.len() as u32).to_le_bytes());
    buf.extend_from_slice(tag.id.as_bytes());
    buf.extend_from_slice(&tag.epoch.to_le_bytes());
    buf.extend_from_slice(&tag.seq.to_le_bytes());
}

/// Bytes [`encode_producer`] appends.
pub(super) fn encoded_producer_len(tag: &ProducerTag) -> usize {
    4 + 4 + tag.id.len() + 8 + 8
}

pub(super) fn segment_name(first_seq: u64) -> String {
    format!("wal-{first_seq:020}.log")
}

pub(super) fn parse_segment_name(name: &str) -> Option<u64> {
    let digits = name.strip_prefix("wal-")?.strip_suffix(".log")?;
    if digits.len() != 20 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

pub(super) fn segment_header(first_seq: u64) -> [u8; SEGMENT_HEADER_BYTES] {
    let mut h = [0u8; SEGMENT_HEADER_BYTES];
    h[..8].copy_from_slice(SEGMENT_MAGIC);
    h[8..16].copy_from_slice(&first_seq.to_le_bytes());
    let crc = crc32fast::hash(&h[..16]);
    h[16..].copy_from_slice(&crc.to_le_bytes());
    h
}

pub(super) fn check_segment_header(bytes: &[u8], name_seq: u64) -> Result<u64, TailReason> {
    if bytes.len() < SEGMENT_HEADER_BYTES {
        return Err(TailReason::BadHeader(format!(
            "{} bytes, a header needs {SEGMENT_HEADER_BYTES}",
            bytes.len()
        )));
    }
    if &bytes[..8] != SEGMENT_MAGIC {
        return Err(TailReason::BadHeader("wrong magic".into()));
    }
    let stored = u32::from_le_bytes([bytes[16], bytes[17], bytes[18], bytes[19]]);
    let computed = crc32fast::hash(&bytes[..16]);
    if stored != computed {
        return Err(TailReason::BadHeader(format!(
            "checksum {stored:#010x}, computed {computed:#010x}"
        )));
    }
    let mut s = [0u8; 8];
    s.copy_from_slice(&bytes[8..16]);
    let first = u64::from_le_bytes(s);
    if first != name_seq {
        return Err(TailReason::BadHeader(format!(
            "header says first seq {first}, file name says {name_seq}"
        )));
    }
    Ok(first)
}

/// Checks the record at the start of `buf`; returns its seq, payload and framed length.
pub(super) fn check_record(
    buf: &[u8],
    expected_seq: u64,
) -> Result<(u64, &[u8], usize), TailReason> {
    if buf.iter().all(|&b| b == 0) {
        return Err(TailReason::ZeroFilled);
    }
    if buf.len() < RECORD_HEADER_BYTES {
        return Err(TailReason::Torn {
            need: RECORD_HEADER_BYTES,
            have: buf.len(),
        });
    }
    let word = |i: usize| u32::from_le_bytes([buf[i], buf[i + 1], buf[i + 2], buf[i + 3]]);
    let magic = word(0);
    if magic != RECORD_MAGIC {
        return Err(TailReason::BadMagic { found: magic });
    }
    let len = word(4) as usize;
    if len > MAX_RECORD_BYTES {
        return Err(TailReason::BadLength { len: len as u64 });
    }
    let total = RECORD_HEADER_BYTES + len;
    if buf.len() < total {
        return Err(TailReason::Torn {
            need: total,
            have: buf.len(),
        });
    }
    let stored = word(8);
    let mut h = crc32fast::Hasher::new();
    h.update(&buf[..8]);
    h.update(&buf[12..total]);
    let computed = h.finalize();
    if stored != computed {
        return Err(TailReason::Checksum { stored, computed });
    }
    let mut s = [0u8; 8];
    s.copy_from_slice(&buf[12..20]);
    let seq = u64::from_le_bytes(s);
    if seq != expected_seq {
        return Err(TailReason::BadSeq {
            expected: expected_seq,
            found: seq,
        });
    }
    Ok((seq, &buf[RECORD_HEADER_BYTES..total], total))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::encode_batch;
    use crate::testing::batch;
    use maxent_core::rng::Rng;

    #[test]
    fn decoding_every_prefix_and_random_mutations_never_panics() {
        let b = batch(3, 9, 3, 1);
        let mut payload = Vec::new();
        payload.extend_from_slice(&3u32.to_le_bytes());
        payload.extend_from_slice(b"abc");
        payload.extend_from_slice(&5u64.to_le_bytes());
        encode_batch(&mut payload, &b).unwrap();
        assert_eq!(
            decode_payload(&payload).unwrap(),
            ("abc".to_string(), 5, b, None)
        );
        for cut in 0..payload.len() {
            assert!(decode_payload(&payload[..cut]).is_err(), "prefix {cut}");
        }
        let mut rng = Rng::seed(9);
        for _ in 0..2000 {
            let mut p = payload.clone();
            for _ in 0..1 + rng.below(4) {
                let i = rng.below(p.len());
                p[i] = rng.next_u64() as u8;
            }
            let _ = decode_payload(&p);
        }
        // Huge claimed lengths must fail before allocating.
        let mut huge = Vec::new();
        huge.extend_from_slice(&1u32.to_le_bytes());
        huge.extend_from_slice(b"t");
        huge.extend_from_slice(&0u64.to_le_bytes());
        huge.extend_from_slice(&u32::MAX.to_le_bytes());
        huge.extend_from_slice(&u32::MAX.to_le_bytes());
        huge.extend_from_slice(&u64::MAX.to_le_bytes());
        huge.extend_from_slice(&0u64.to_le_bytes());
        assert!(matches!(
            decode_payload(&huge),
            Err(DecodeError::Truncated { .. })
        ));
    }

    #[test]
    fn a_producer_tag_after_the_batch_round_trips_and_its_prefixes_fail() {
        let b = batch(2, 3, 1, 4);
        let mut payload = Vec::new();
        payload.extend_from_slice(&1u32.to_le_bytes());
        payload.extend_from_slice(b"t");
        payload.extend_from_slice(&0u64.to_le_bytes());
        encode_batch(&mut payload, &b).unwrap();
        let untagged = payload.len();
        let tag = ProducerTag {
            id: "host/actor-3".into(),
            epoch: 17,
            seq: 4,
        };
        encode_producer(&mut payload, &tag);
        assert_eq!(payload.len(), untagged + encoded_producer_len(&tag));
        assert_eq!(
            decode_payload(&payload).unwrap(),
            ("t".to_string(), 0, b, Some(tag))
        );
        for cut in untagged + 1..payload.len() {
            assert!(decode_payload(&payload[..cut]).is_err(), "prefix {cut}");
        }
        // A wrong marker, or a tag with batch number 0, is refused.
        let mut wrong = payload.clone();
        wrong[untagged] ^= 1;
        assert!(decode_payload(&wrong).is_err());
        let mut zero = payload.clone();
        let n = zero.len();
        zero[n - 8..].copy_from_slice(&0u64.to_le_bytes());
        assert!(decode_payload(&zero).is_err());
    }

    #[test]
    fn segment_names_parse_strictly() {
        assert_eq!(parse_segment_name(&segment_name(42)), Some(42));
        assert_eq!(parse_segment_name("wal-42.log"), None);
        assert_eq!(parse_segment_name("wal-0000000000000000004x.log"), None);
        assert_eq!(
            parse_segment_name("wal-00000000000000000042.log.corrupt"),
            None
        );
    }
}
