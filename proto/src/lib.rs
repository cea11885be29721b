//! The wire of maxent: the protobuf messages of package `maxent.v1`, the shared-memory
//! transport, and conversions to and from `core` types.

pub mod client;
pub mod convert;
pub mod shm;
pub mod weights;
pub mod weights_grpc;

pub mod v1 {
    tonic::include_proto!("maxent.v1");
}
