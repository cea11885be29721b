//! Ships an actor's transitions to the replay service without losing any: batches wait in a
//! bounded queue and are retried with exponential backoff while the service is away. When the
//! queue is full the actor stops stepping (backpressure) instead of dropping data.
//!
//! With a producer id ([`Shipper::with_producer`]) every batch is tagged with the id, this
//! incarnation's epoch and its own number, and a resend (after an insert whose ack was lost)
//! carries the same number, so the service stores each batch exactly once.

use maxent_core::batch::Batch;
use maxent_proto::client::{new_epoch, ClientError, ProducerTag, ReplayClient};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// Counters of a [`Shipper`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ShipStats {
    /// Transitions the service acknowledged.
    pub acked: u64,
    /// Failed insert attempts (each retried later).
    pub failures: u64,
    /// Resends the service recognised as already stored (acknowledged, not stored again).
    pub duplicates: u64,
}

/// A bounded queue of batches in front of a [`ReplayClient`].
pub struct Shipper {
    client: ReplayClient,
    table: String,
    /// Batches with their numbers (0 when untagged).
    queue: VecDeque<(u64, Batch)>,
    /// Producer id and epoch, when tagging.
    producer: Option<(String, u64)>,
    next_seq: u64,
    queued: usize,
    limit: usize,
    backoff: Duration,
    retry_at: Option<Instant>,
    pub stats: ShipStats,
}

const MIN_BACKOFF: Duration = Duration::from_millis(10);
const MAX_BACKOFF: Duration = Duration::from_secs(1);
const CALL_TIMEOUT: Duration = Duration::from_secs(2);

impl Shipper {
    /// Ships to `table` at `url`, holding at most `limit` transitions while the service is away.
    pub fn new(url: &str, table: &str, limit: usize) -> Result<Self, ClientError> {
        Ok(Self {
            client: ReplayClient::connect(url)?,
            table: table.into(),
            queue: VecDeque::new(),
            producer: None,
            next_seq: 1,
            queued: 0,
            limit: limit.max(1),
            backoff: MIN_BACKOFF,
            retry_at: None,
            stats: ShipStats::default(),
        })
    }

    /// Tags every batch from now on as producer `id` in a new epoch (exactly-once inserts).
    pub fn with_producer(mut self, id: impl Into<String>) -> Self {
        self.producer = Some((id.into(), new_epoch()));
        self
    }

    /// The producer id and epoch batches are tagged with.
    pub fn producer(&self) -> Option<(&str, u64)> {
        self.producer.as_ref().map(|(id, e)| (id.as_str(), *e))
    }

    /// Transitions waiting to be acknowledged.
    pub fn queued(&self) -> usize {
        self.queued
    }

    /// Whether the last insert failed and the service has not acknowledged one since (the caller
    /// should stop stepping and call [`Shipper::flush`] until it has).
    pub fn is_away(&self) -> bool {
        self.retry_at.is_some()
    }

    /// Whether the queue is full (the caller should stop stepping and call [`Shipper::flush`]).
    pub fn is_full(&self) -> bool {
        self.queued >= self.limit
    }

    /// Queues `batch` (taken, leaving it empty) and tries to ship what is queued.
    pub fn push(&mut self, batch: &mut Batch) {
        if !batch.is_empty() {
            self.queued += batch.len();
            let spec = batch.spec();
            let full = std::mem::replace(batch, Batch::with_capacity(spec, batch.len()));
            let seq = if self.producer.is_some() {
                self.next_seq += 1;
                self.next_seq - 1
            } else {
                0
            };
            self.queue.push_back((seq, full));
        }
        self.flush();
    }

    /// Ships queued batches in order until one fails (then waits out the backoff) or none is left.
    /// Errors the service will never accept (a bad batch) are not retried: they are returned.
    pub fn flush(&mut self) -> Option<ClientError> {
        if self.retry_at.is_some_and(|t| Instant::now() < t) {
            return None;
        }
        while let Some((seq, b)) = self.queue.front() {
            let tag = self.producer.as_ref().map(|(id, epoch)| ProducerTag {
                producer: id.clone(),
                epoch: *epoch,
                seq: *seq,
            });
            match self
                .client
                .insert_tagged(&self.table, b, tag.as_ref(), CALL_TIMEOUT)
            {
                Ok(ack) => {
                    if ack.duplicate {
                        self.stats.duplicates += 1;
                    }
                    self.stats.acked += b.len() as u64;
                    self.queued -= b.len();
                    self.queue.pop_front();
                    self.backoff = MIN_BACKOFF;
                    self.retry_at = None;
                }
                Err(e) => {
                    self.stats.failures += 1;
                    // FailedPrecondition: this producer is fenced by a newer incarnation.
                    let permanent = matches!(
                        e.code(),
                        tonic::Code::InvalidArgument
                            | tonic::Code::NotFound
                            | tonic::Code::FailedPrecondition
                    );
                    if permanent {
                        return Some(e);
                    }
                    tracing::debug!("replay insert failed, retrying in {:?}: {e}", self.backoff);
                    self.retry_at = Some(Instant::now() + self.backoff);
                    self.backoff = (self.backoff * 2).min(MAX_BACKOFF);
                    return None;
                }
            }
        }
        None
    }
}
