//! The wire of maxent, and the infrastructure every process shares.
//!
//! | module | what it holds |
//! |---|---|
//! | [`v1`] | the generated protobuf messages and gRPC services of package `maxent.v1` |
//! | [`convert`] | `core` batches to and from the wire's structure-of-arrays bytes, checked |
//! | [`client`] | [`client::ReplayClient`]: one blocking replay client for `shm://` and `http(s)://` |
//! | [`shm`] | the iceoryx2 request-response transport (QoS, server and client sides) |
//! | [`weights`] | versioned weight broadcast over iceoryx2, and [`weights::WeightSource`] by URL |
//! | [`weights_grpc`] | the gRPC weight stream subscriber, `LearnerClient`, `PolicyClient`, spaces on the wire |
//! | [`env_client`] | `EnvService` sessions: K copies of an env on a host (`grpc://HOST:PORT/ENV_ID`), stepped together |
//! | [`envs`] | environments by name as one `VecEnv`: built in, `gym:ID` (a Python host it supervises), `grpc://` |
//! | [`serving`] | what every tonic server adds: health, reflection, bearer tokens, TLS |
//! | [`metrics`] | the one Prometheus metrics layer (prometheus-client) and its HTTP endpoint |
//! | [`stop`] | [`stop::Stop`]: SIGINT/SIGTERM or a test asking a process's loop to stop |

pub mod client;
pub mod convert;
pub mod env_client;
pub mod envs;
pub mod metrics;
pub mod serving;
pub mod shm;
pub mod stop;
pub mod weights;
pub mod weights_grpc;
pub mod wire;

pub mod v1 {
    tonic::include_proto!("maxent.v1");

    /// The encoded `FileDescriptorSet` of every `maxent.v1` file, for server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/maxent_v1.bin"));
}
