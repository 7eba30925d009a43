//! Compiles every protocol of the workspace with protox (no protoc).

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let files = [
        "proto/common.proto",
        "proto/robot.proto",
        "proto/reward.proto",
        "proto/transport_bench.proto",
    ];
    for f in files {
        println!("cargo:rerun-if-changed={f}");
    }
    let descriptors = protox::compile(files, ["proto"])?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        // Undecodable bytes are the caller's error (see src/codec.rs).
        .codec_path("crate::codec::Checked")
        // The benchmark's baseline builds its messages from refcounted
        // bytes without copying the frames: the most favourable setting
        // for gRPC.
        .bytes(".autopractice.bench")
        .compile_fds(descriptors)?;
    Ok(())
}
