//! Request-response over iceoryx2 shared memory, for processes on one host (`shm://NAME`).
//!
//! Opaque byte messages go from a [`ShmClient`] to the one [`ShmServer`] bound to a name, and
//! every request gets exactly one answer: the response is the acknowledgement, so nothing is
//! lost silently (iceoryx2's publish-subscribe defaults drop data; see STACK-NOTES.md). The
//! caller puts prost-encoded protobuf messages in the bytes.
//!
//! # Names
//!
//! An endpoint `NAME` (ASCII letters, digits and `-_./`, at most 200 bytes) owns three iceoryx2
//! services, listed by [`ServiceNames::new`]:
//!
//! | service | pattern | what it carries |
//! |---|---|---|
//! | `maxent/NAME/rpc` | request-response, `[u8]` with `FrameRequest`/`FrameResponse` user headers | the frames |
//! | `maxent/NAME/to-server` | event | clients wake the server after sending a frame |
//! | `maxent/NAME/to-client` | event | the server wakes exactly the client it answered |
//!
//! # Waiting
//!
//! Both sides block on iceoryx2 [`Listener`]s (unix datagram sockets underneath). Only right
//! after traffic do they poll for [`ShmOptions::spin`] (default 50 µs, yielding the CPU between
//! polls) before blocking, which on back-to-back calls avoids waking a sleeping core. An idle
//! server wakes once per [`ShmOptions::tick`] (default 100 ms) to look at its stop flag and
//! uses about 0.1% of a core (measured).
//!
//! # Large messages
//!
//! iceoryx2 sizes every sample pool for the worst case: each client's request pool holds 3
//! samples, the server's response pool `6 × max_clients` (192 by default), all of the largest
//! size sent so far. Pools start at 4 KiB per sample and grow in powers of two
//! (`AllocationStrategy::PowerOfTwo`) when a larger sample is sent; the pages become resident as
//! samples are used. Letting samples grow to 16 MiB would make the server's pool 6 GiB, far over
//! the 64 MB /dev/shm of a default Docker container. Samples are therefore capped at
//! [`ShmOptions::frame_size`] (default 255 KiB, so a pool bucket is 256 KiB: at most 48 MiB for
//! the server, 768 KiB per client). Longer messages go as several frames of one call: the
//! request in consecutive frames that the server acknowledges with `CONTINUE`, then the response
//! in frames the client fetches one by one. Up to [`ShmOptions::max_payload`] (default 64 MiB)
//! is supported either way; beyond it the caller gets [`ShmError::RequestTooLarge`] or
//! [`ShmError::ResponseTooLarge`]. A server keeps a multi-frame call's bytes in ordinary memory
//! until the call completes (at most `max_clients × max_payload` in the worst case).
//!
//! # Failures
//!
//! A call never hangs: it returns within its timeout ([`ShmError::Timeout`]) or earlier with
//! [`ShmError::Unavailable`] when no server is bound or the server died. While a call waits, the
//! client runs iceoryx2's dead-node cleanup once per tick, which removes a SIGKILLed server and
//! makes the call fail within about one tick (100 ms) of the kill; a call that starts while the
//! server is dead fails at once. A server restarted under the same name is used by existing
//! clients on their next call without any reconnect step. A call that times out has an unknown
//! outcome (like gRPC's `DEADLINE_EXCEEDED`); a request whose client gave up before the server
//! read it is not handed to the handler.
//!
//! # Quality of service
//!
//! The functions `rpc_service` and `event_service` (in `services.rs`) are the single place
//! where the QoS is set (their comments give the reasons), and both sides call them. `max_clients` in
//! [`ShmOptions`] must be the same in every process using the name: iceoryx2 rejects a process
//! that asks for more than the creator configured ([`ShmError::Incompatible`]). The other
//! options only affect the local process.
//!
//! # iceoryx2 configuration and logging
//!
//! Nodes are built with an explicit [`Config`]: iceoryx2's defaults, or the TOML file named by
//! `MAXENT_IOX2_CONFIG` if that variable is set. iceoryx2's own lookup of config files (and its
//! "No config file was loaded" warning) is thereby skipped. On first use this module also sets
//! iceoryx2's log level from `IOX2_LOG_LEVEL`, or to `Warn` when that is unset, so the console
//! only shows iceoryx2 messages that matter (iceoryx2 logs to stderr by itself, not through
//! `tracing`). Nodes do not install signal handlers
//! (`SignalHandlingMode::Disabled`): SIGINT/SIGTERM stay with the application.
//!
//! # Files
//!
//! | file | what it holds |
//! |---|---|
//! | `error.rs` | [`ShmError`], and how iceoryx2's errors map onto it |
//! | `options.rs` | [`ShmOptions`], the settings of an endpoint |
//! | `names.rs` | [`ServiceNames`]: which iceoryx2 services an endpoint name owns |
//! | `services.rs` | the iceoryx2 setup both sides share: config, nodes, services and their QoS |
//! | `frame.rs` | the frame headers and codes that travel in shared memory |
//! | `server.rs` | [`ShmServer`] |
//! | `client.rs` | [`ShmClient`] |
//!
//! [`Listener`]: iceoryx2::port::listener::Listener
//! [`Config`]: iceoryx2::config::Config

mod client;
mod error;
mod frame;
mod names;
mod options;
mod server;
mod services;

pub use client::ShmClient;
pub use error::ShmError;
pub use names::{ServiceNames, MAX_NAME_LEN, SERVICE_PREFIX};
pub use options::ShmOptions;
pub use server::{RoundHandler, ShmServer};

pub(crate) use error::event_open_error;
pub(crate) use services::{new_node, service_name};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn handles_are_small() {
        // They end up in enums and structs of callers (clippy::large_enum_variant).
        assert!(std::mem::size_of::<ShmClient>() <= 256);
        assert!(std::mem::size_of::<ShmServer>() <= 256);
        fn send_sync<T: Send + Sync>() {}
        send_sync::<ShmClient>();
        send_sync::<ShmServer>();
    }
}
