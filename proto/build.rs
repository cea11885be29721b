//! Compiles `proto/*.proto` with the protoc that `protoc-bin-vendored` ships, unless `PROTOC` is set,
//! and writes the file descriptor set that server reflection serves (`OUT_DIR/maxent_v1.bin`).
fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-env-changed=PROTOC");
    println!("cargo:rerun-if-changed=proto");
    if std::env::var_os("PROTOC").is_none() {
        let protoc = protoc_bin_vendored::protoc_bin_path()?;
        // SAFETY: build scripts are single-threaded at this point.
        std::env::set_var("PROTOC", protoc);
    }
    let out_dir = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    tonic_prost_build::configure()
        .file_descriptor_set_path(out_dir.join("maxent_v1.bin"))
        // Weights go to every subscriber: `Bytes` shares one buffer instead of copying it.
        .bytes(".maxent.v1.PolicyWeights.safetensors")
        .compile_protos(
            &[
                "proto/maxent/v1/common.proto",
                "proto/maxent/v1/replay.proto",
                "proto/maxent/v1/policy.proto",
                "proto/maxent/v1/learner.proto",
                "proto/maxent/v1/env.proto",
            ],
            &["proto"],
        )?;
    Ok(())
}
