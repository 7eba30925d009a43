//! Compiles the benchmark's gRPC baseline proto with protox (no protoc),
//! and bakes libtorch's directory into the rpath of the benchmarks (the
//! reward server's library links libtorch).

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
    println!("cargo:rerun-if-changed=proto/transport_bench.proto");
    let descriptors = protox::compile(["proto/transport_bench.proto"], ["proto"])?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        // Refcounted bytes: a message is built without copying its frames,
        // the most favourable setting for the baseline.
        .bytes(".")
        .compile_fds(descriptors)?;
    Ok(())
}
