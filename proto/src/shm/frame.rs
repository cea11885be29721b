//! The frames of an shm call as they lie in shared memory: the user headers of request and
//! response samples (part of the wire format) and the codes they carry. A call is one or more
//! `PUT` frames carrying the request (the server answers all but the last with `CONTINUE`),
//! then the response in one or more frames, the later ones fetched with `FETCH`.

use iceoryx2::prelude::*;

/// What a request frame asks for.
pub(super) mod kind {
    /// Bytes `offset..offset+len` of a request of `total_len` bytes.
    pub const PUT: u32 = 0;
    /// The response bytes starting at `offset`, for a response longer than one frame.
    pub const FETCH: u32 = 1;
}

/// What a response frame says.
pub(super) mod status {
    /// Bytes `offset..offset+len` of a response of `total_len` bytes.
    pub const OK: u32 = 0;
    /// The request frame was stored; send the next one.
    pub const CONTINUE: u32 = 1;
    /// The request is too long: `total_len` is its length, `offset` the server's limit.
    pub const REQUEST_TOO_LARGE: u32 = 2;
    /// The response is too long: `total_len` is its length, `offset` the server's limit.
    pub const RESPONSE_TOO_LARGE: u32 = 3;
    /// The frame does not continue the call the server has on record.
    pub const BAD_FRAME: u32 = 4;
    /// The server has no record of the call (restarted, or the call expired).
    pub const UNKNOWN_CALL: u32 = 5;
    /// The server could not allocate the buffer for the request.
    pub const OUT_OF_MEMORY: u32 = 6;
}

/// User header of a request frame (part of the wire format; `repr(C)`, shared memory).
#[derive(Debug, Default, Clone, Copy, ZeroCopySend)]
#[type_name("maxent.shm.FrameRequest.v1")]
#[repr(C)]
pub(super) struct FrameRequest {
    /// High half of the client's wake-up listener id, so the server wakes only this client.
    pub(super) listener_hi: u64,
    /// Low half of the listener id.
    pub(super) listener_lo: u64,
    /// Numbers the calls of one client; all frames of a call carry the same id.
    pub(super) call_id: u64,
    /// Length of the whole request.
    pub(super) total_len: u64,
    /// Offset of this frame's bytes in the request (`PUT`) or of the wanted response bytes
    /// (`FETCH`).
    pub(super) offset: u64,
    /// `PUT` (0) or `FETCH` (1).
    pub(super) kind: u32,
    /// Always 0.
    pub(super) reserved: u32,
}

/// User header of a response frame (part of the wire format; `repr(C)`, shared memory).
#[derive(Debug, Default, Clone, Copy, ZeroCopySend)]
#[type_name("maxent.shm.FrameResponse.v1")]
#[repr(C)]
pub(super) struct FrameResponse {
    /// The call this frame answers.
    pub(super) call_id: u64,
    /// Length of the whole response (or, for errors, the offending length).
    pub(super) total_len: u64,
    /// Offset of this frame's bytes in the response (or, for errors, the limit).
    pub(super) offset: u64,
    /// `OK`, `CONTINUE` or an error code (see the `status` constants in the source).
    pub(super) status: u32,
    /// Always 0.
    pub(super) reserved: u32,
}

/// `v` as a `usize`, or `None` where it does not fit.
pub(super) fn to_usize(v: u64) -> Option<usize> {
    usize::try_from(v).ok()
}
