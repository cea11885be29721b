//! The shared-memory face of the replay service: the same `maxent.v1` messages as gRPC, in
//! `ShmRequest`/`ShmResponse` envelopes, over iceoryx2 request-response (`maxent_proto::shm`).
//!
//! One thread answers every shm client, so a handler must never block on the rate limiter: a
//! call the limiter would hold is answered at once with DEADLINE_EXCEEDED ("would block"), and
//! the client retries with backoff until its own deadline. An insert does wait for its log
//! record to be durable before it is acknowledged.

use crate::error::ReplayError;
use crate::grpc::{info_response, limits_from, sample_response};
use crate::service::Replay;
use maxent_proto::shm::{ShmOptions, ShmServer};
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
            if let Err(e) = server.serve(|req| handle(&replay, req), &s2) {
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

/// Answers one encoded `ShmRequest` with an encoded `ShmResponse`.
pub fn handle(replay: &Replay, req: &[u8]) -> Vec<u8> {
    let result = match ShmRequest::decode(req) {
        Err(e) => error(ReplayError::InvalidArgument(format!(
            "request is not a ShmRequest: {e}"
        ))),
        Ok(r) => match r.op {
            None => error(ReplayError::InvalidArgument(
                "request names no operation".into(),
            )),
            Some(op) => dispatch(replay, op).unwrap_or_else(error),
        },
    };
    ShmResponse {
        result: Some(result),
    }
    .encode_to_vec()
}

fn dispatch(replay: &Replay, op: shm_request::Op) -> Result<shm_response::Result, ReplayError> {
    use shm_request::Op;
    use shm_response::Result as R;
    // Never wait for the limiter on the shared thread (see the module doc).
    let now = Some(Duration::ZERO);
    Ok(match op {
        Op::Insert(r) => R::Insert(crate::grpc::insert(replay, &r, now)?),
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
    })
}
