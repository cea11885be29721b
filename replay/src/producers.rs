//! Exactly-once inserts: what a table remembers of each producer that tags its batches.
//!
//! A producer (an actor) names itself with an id, an epoch (one per incarnation: the actor takes
//! its start time, so a restarted actor comes back with a larger one) and numbers its batches
//! 1, 2, 3, … within the epoch, resending a batch with the same number until it is acknowledged.
//! The table keeps, per producer, the newest epoch and the highest number it stored, and admits
//! a tagged batch as follows:
//!
//! | incoming | answer |
//! |---|---|
//! | epoch below the stored one | refused: a newer incarnation of this producer exists (fenced) |
//! | same epoch, number ≤ the stored one | a duplicate: acknowledged, not stored again |
//! | same epoch and a higher number, or a newer epoch | stored; the producer's entry moves on |
//!
//! Numbers may skip (a batch the service refused as invalid is never resent), so a gap is not an
//! error. The entries are part of the table's durable state: each tagged insert's log record
//! carries its tag and each snapshot carries the entries, so after a crash a resent batch whose
//! first copy was durable is still recognised. A table remembers at most [`MAX_PRODUCERS`]
//! producers; past that the one not heard from the longest is forgotten (a producer with a
//! stable id reuses its entry across restarts, so only ever-new ids can reach the bound).

use std::collections::HashMap;

/// Producers a table remembers.
pub const MAX_PRODUCERS: usize = 4096;
/// The longest producer id, in bytes.
pub const MAX_PRODUCER_ID_BYTES: usize = 256;

/// A batch's producer tag.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct ProducerTag {
    pub id: String,
    pub epoch: u64,
    /// The batch's number within the epoch, from 1.
    pub seq: u64,
}

impl ProducerTag {
    /// Checks the tag's own shape (not against any table).
    pub fn validate(&self) -> Result<(), String> {
        if self.id.is_empty() || self.id.len() > MAX_PRODUCER_ID_BYTES {
            return Err(format!(
                "producer id of {} bytes, must be 1..={MAX_PRODUCER_ID_BYTES}",
                self.id.len()
            ));
        }
        if self.seq == 0 {
            return Err(format!(
                "producer {:?}: batch numbers start at 1, got 0",
                self.id
            ));
        }
        Ok(())
    }
}

/// What a table does with a tagged batch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Admit {
    /// Store it.
    New,
    /// Already stored; its log record (or a later one of the same producer) has this seq, so
    /// acknowledging after that seq is durable acknowledges only durable data.
    Duplicate { wal_seq: u64 },
    /// A newer incarnation of the producer exists.
    Fenced { current_epoch: u64 },
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Last {
    epoch: u64,
    seq: u64,
    wal_seq: u64,
    /// When it was last heard from, in admissions (for forgetting the stalest).
    touched: u64,
}

/// Per-producer state of one table.
#[derive(Clone, Debug, Default)]
pub struct Producers {
    last: HashMap<String, Last>,
    clock: u64,
}

impl Producers {
    pub fn len(&self) -> usize {
        self.last.len()
    }

    pub fn is_empty(&self) -> bool {
        self.last.is_empty()
    }

    /// How `tag` would be admitted; changes nothing.
    pub fn admit(&self, tag: &ProducerTag) -> Admit {
        match self.last.get(&tag.id) {
            None => Admit::New,
            Some(l) if tag.epoch < l.epoch => Admit::Fenced {
                current_epoch: l.epoch,
            },
            Some(l) if tag.epoch == l.epoch && tag.seq <= l.seq => {
                Admit::Duplicate { wal_seq: l.wal_seq }
            }
            Some(_) => Admit::New,
        }
    }

    /// Records that `tag`'s batch was stored with log seq `wal_seq` (0 where there is no log).
    /// Only ever moves an entry forward, so replaying the log in any overlap is harmless.
    pub fn record(&mut self, tag: &ProducerTag, wal_seq: u64) {
        self.clock += 1;
        let touched = self.clock;
        match self.last.get_mut(&tag.id) {
            Some(l) => {
                if (tag.epoch, tag.seq) > (l.epoch, l.seq) {
                    *l = Last {
                        epoch: tag.epoch,
                        seq: tag.seq,
                        wal_seq: wal_seq.max(l.wal_seq),
                        touched,
                    };
                } else {
                    l.touched = touched;
                }
            }
            None => {
                if self.last.len() >= MAX_PRODUCERS {
                    self.forget_stalest();
                }
                self.last.insert(
                    tag.id.clone(),
                    Last {
                        epoch: tag.epoch,
                        seq: tag.seq,
                        wal_seq,
                        touched,
                    },
                );
            }
        }
    }

    fn forget_stalest(&mut self) {
        if let Some(id) = self
            .last
            .iter()
            .min_by_key(|(_, l)| l.touched)
            .map(|(id, _)| id.clone())
        {
            tracing::warn!(producer = %id, "a table remembers at most {MAX_PRODUCERS} producers: forgetting the one heard from longest ago");
            self.last.remove(&id);
        }
    }

    /// The newest (epoch, seq) stored for producer `id`.
    pub fn get(&self, id: &str) -> Option<(u64, u64)> {
        self.last.get(id).map(|l| (l.epoch, l.seq))
    }

    /// The entries as JSON for a snapshot: `[[id, epoch, seq], …]`, stalest first.
    pub fn to_json(&self) -> serde_json::Value {
        let mut v: Vec<_> = self.last.iter().collect();
        v.sort_by_key(|(_, l)| l.touched);
        serde_json::Value::Array(
            v.into_iter()
                .map(|(id, l)| serde_json::json!([id, l.epoch, l.seq]))
                .collect(),
        )
    }

    /// Restores entries from [`Producers::to_json`]'s form (restored entries are durable: their
    /// log seq is 0). Malformed entries are an error, so a damaged snapshot is not half-trusted.
    pub fn from_json(v: &serde_json::Value) -> Result<Self, String> {
        let mut p = Self::default();
        let Some(items) = v.as_array() else {
            return Err("producers: expected an array".into());
        };
        for item in items {
            let parsed = item.as_array().and_then(|a| match a.as_slice() {
                [id, e, s] => Some((id.as_str()?, e.as_u64()?, s.as_u64()?)),
                _ => None,
            });
            let Some((id, epoch, seq)) = parsed else {
                return Err(format!("producers: bad entry {item}"));
            };
            let tag = ProducerTag {
                id: id.to_owned(),
                epoch,
                seq,
            };
            tag.validate().map_err(|e| format!("producers: {e}"))?;
            p.record(&tag, 0);
        }
        Ok(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tag(id: &str, epoch: u64, seq: u64) -> ProducerTag {
        ProducerTag {
            id: id.into(),
            epoch,
            seq,
        }
    }

    #[test]
    fn admits_new_numbers_dedupes_old_ones_and_fences_old_epochs() {
        let mut p = Producers::default();
        assert_eq!(p.admit(&tag("a", 5, 1)), Admit::New);
        p.record(&tag("a", 5, 1), 10);
        p.record(&tag("a", 5, 2), 11);
        assert_eq!(p.admit(&tag("a", 5, 2)), Admit::Duplicate { wal_seq: 11 });
        assert_eq!(p.admit(&tag("a", 5, 1)), Admit::Duplicate { wal_seq: 11 });
        // A gap is allowed.
        assert_eq!(p.admit(&tag("a", 5, 9)), Admit::New);
        // Another producer is independent.
        assert_eq!(p.admit(&tag("b", 1, 1)), Admit::New);
        // A restarted producer (newer epoch) starts over at 1 and fences the old incarnation.
        assert_eq!(p.admit(&tag("a", 6, 1)), Admit::New);
        p.record(&tag("a", 6, 1), 12);
        assert_eq!(p.admit(&tag("a", 5, 3)), Admit::Fenced { current_epoch: 6 });
        // Recording an older tag again (log replay over a snapshot) never moves back.
        p.record(&tag("a", 5, 2), 11);
        assert_eq!(p.get("a"), Some((6, 1)));
    }

    #[test]
    fn json_round_trip_and_bad_entries() {
        let mut p = Producers::default();
        p.record(&tag("x", 3, 7), 1);
        p.record(&tag("y/actor-2", 9, 1), 2);
        let back = Producers::from_json(&p.to_json()).unwrap();
        assert_eq!(back.get("x"), Some((3, 7)));
        assert_eq!(back.get("y/actor-2"), Some((9, 1)));
        assert_eq!(back.admit(&tag("x", 3, 7)), Admit::Duplicate { wal_seq: 0 });
        for bad in [
            serde_json::json!({}),
            serde_json::json!([["x", 1]]),
            serde_json::json!([["x", -1, 2]]),
            serde_json::json!([["", 1, 2]]),
            serde_json::json!([["x", 1, 0]]),
        ] {
            assert!(Producers::from_json(&bad).is_err(), "{bad} accepted");
        }
    }

    #[test]
    fn forgets_the_stalest_past_the_bound() {
        let mut p = Producers::default();
        for i in 0..MAX_PRODUCERS {
            p.record(&tag(&format!("p{i}"), 1, 1), 0);
        }
        // p0 heard from again: p1 is now the stalest.
        p.record(&tag("p0", 1, 2), 0);
        p.record(&tag("new", 1, 1), 0);
        assert_eq!(p.len(), MAX_PRODUCERS);
        assert!(p.get("p1").is_none());
        assert_eq!(p.get("p0"), Some((1, 2)));
        assert_eq!(p.get("new"), Some((1, 1)));
    }
}
