//! The wire of maxent: the protobuf messages of package `maxent.v1`, the shared-memory
//! transport, and conversions to and from `core` types.

pub mod client;
pub mod convert;
pub mod serving;
pub mod shm;
pub mod weights;
pub mod weights_grpc;

pub mod v1 {
    tonic::include_proto!("maxent.v1");

    /// The encoded `FileDescriptorSet` of every `maxent.v1` file, for server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/maxent_v1.bin"));
}
