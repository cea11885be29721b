//! The wire of maxent: the protobuf messages of package `maxent.v1` and their conversions.
pub mod v1 {
    tonic::include_proto!("maxent.v1");
}
