//! Compiles `proto/iob.proto` with protox (a pure-Rust protobuf compiler), so the
//! build needs no system `protoc`.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let manifest_dir = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?);
    let proto_dir = manifest_dir.join("../../proto");
    let proto_file = proto_dir.join("iob.proto");
    println!("cargo:rerun-if-changed={}", proto_file.display());

    let descriptors = protox::compile([&proto_file], [&proto_dir])
        .map_err(|err| format!("compiling {}: {err:?}", proto_file.display()))?;
    tonic_prost_build::configure()
        .build_server(true)
        .build_client(true)
        // Weights are broadcast to every actor: `Bytes` makes each copy a refcount bump.
        .bytes(".iob.v1.Weights.snapshot")
        .compile_fds(descriptors)?;
    Ok(())
}
