//! The shared-memory face of the replay service: the same `maxent.v1` messages as gRPC, in
//! `ShmRequest`/`ShmResponse` envelopes, over iceoryx2 request-response (`maxent_proto::shm`).
//!
//! One thread answers every shm client, so a handler must never block on the rate limiter: a
//! call the limiter would hold is answered at once with DEADLINE_EXCEEDED ("would block"), and
//! the client retries with backoff until its own deadline. An insert is acknowledged only once
//! its log record is durable, with group commit: the server takes the requests waiting as one
//! round ([`maxent_proto::shm::RoundHandler`]), stages every insert of the round in its table
//! and the log's queue, waits once for the last of them to be durable (one fsync for all), and
//! only then sends the round's answers. If that wait fails, each of the round's inserts is
//! answered with the error instead.

use crate::error::ReplayError;
use crate::grpc::{info_response, limits_from, sample_response};
use crate::service::Replay;
use maxent_proto::shm::{RoundHandler, ShmOptions, ShmServer};
use maxent_proto::v1::{shm_request, shm_response, *};
use prost::Message;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// The running shm server thread.
pub struct ShmHandle {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl ShmHandle {
    /// Stops the thread and waits for it.
    pub fn stop(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Binds `shm://name` and serves it on a thread of its own.
pub fn spawn(
    replay: Arc<Replay>,
    name: &str,
) -> Result<ShmHandle, Box<dyn std::error::Error + Send + Sync>> {
    let server = ShmServer::bind(name, ShmOptions::default())?;
    tracing::info!(name, "replay shm listening");
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    let thread = std::thread::Builder::new()
        .name("replay-shm".into())
        .spawn(move || {
            let mut rounds = Rounds {
                replay: &replay,
                waits: Vec::new(),
            };
            if let Err(e) = server.serve_rounds(&mut rounds, &s2) {
                tracing::error!("shm server stopped: {e}");
            }
        })?;
    Ok(ShmHandle {
        stop,
        thread: Some(thread),
    })
}

fn error(e: ReplayError) -> shm_response::Result {
    shm_response::Result::Error(ShmError {
        code: e.code() as i32,
        message: e.to_string(),
    })
}

/// The shm server's handler: answers each request of a round, staging inserts, and settles
/// the round with one wait for the log.
struct Rounds<'a> {
    replay: &'a Replay,
    /// Per `handle` call this round, in order: the log seq its answer waits for, if any.
    waits: Vec<Option<u64>>,
}

impl RoundHandler for Rounds<'_> {
    fn handle(&mut self, request: &[u8]) -> Vec<u8> {
        let (response, wait_for) = answer(self.replay, request);
        self.waits.push(wait_for);
        response
    }

    fn settle(&mut self, answers: &mut [Vec<u8>]) {
        let waits = std::mem::take(&mut self.waits);
        let Some(last) = waits.iter().flatten().max() else {
            return;
        };
        let last = *last;
        let staged = waits.iter().enumerate().filter_map(|(i, w)| w.map(|_| i));
        match self.replay.wait_durable(last) {
            Ok(()) => {
                for _ in staged {
                    crate::grpc::crash_after_durable_if_asked();
                }
            }
            Err(e) => {
                let failed = encode(error(e));
                for i in staged {
                    answers[i] = failed.clone();
                }
            }
        }
    }
}

fn encode(result: shm_response::Result) -> Vec<u8> {
    ShmResponse {
        result: Some(result),
    }
    .encode_to_vec()
}

/// The answer to one encoded `ShmRequest`, encoded, and for an insert the log seq that must be
/// durable before it is sent (the insert is staged, not waited for).
fn answer(replay: &Replay, req: &[u8]) -> (Vec<u8>, Option<u64>) {
    let r = match ShmRequest::decode(req) {
        Err(e) => Err(ReplayError::InvalidArgument(format!(
            "request is not a ShmRequest: {e}"
        ))),
        Ok(r) => match r.op {
            None => Err(ReplayError::InvalidArgument(
                "request names no operation".into(),
            )),
            Some(op) => dispatch(replay, op),
        },
    };
    let (result, wait_for) = r.unwrap_or_else(|e| (error(e), None));
    (encode(result), wait_for)
}

/// One operation; an insert is staged, and its answer comes with the log seq to wait for.
fn dispatch(
    replay: &Replay,
    op: shm_request::Op,
) -> Result<(shm_response::Result, Option<u64>), ReplayError> {
    use shm_request::Op;
    use shm_response::Result as R;
    // Never wait for the limiter on the shared thread (see the module doc).
    let now = Some(Duration::ZERO);
    let result = match op {
        Op::Insert(r) => {
            let (response, seq) = crate::grpc::insert_staged(replay, &r, now)?;
            return Ok((R::Insert(response), Some(seq)));
        }
        Op::Sample(r) => R::Sample(sample_response(replay.sample_newest(
            &r.table,
            r.batch_size as usize,
            (r.newest > 0).then_some(r.newest as usize),
            now,
        )?)),
        Op::UpdatePriorities(r) => R::UpdatePriorities(UpdatePrioritiesResponse {
            updated: replay.update_priorities(
                &r.table,
                &r.keys,
                &r.priorities,
                (r.beta > 0.0).then_some(r.beta),
            )? as u32,
        }),
        Op::Info(_) => R::Info(info_response(replay)),
        Op::Checkpoint(_) => {
            let (covered_seq, path) = replay.checkpoint(true)?.unwrap_or_default();
            R::Checkpoint(CheckpointResponse {
                covered_seq,
                path: path.display().to_string(),
            })
        }
        Op::SetLimits(r) => {
            replay.set_limits(&r.table, limits_from(&r)?)?;
            R::SetLimits(SetLimitsResponse {})
        }
    };
    Ok((result, None))
}
