//! Compiles the reward protocol with protox (no protoc) and bakes
//! libtorch's directory into the rpath of this crate's binaries and tests
//! (the TorchScript backend links libtorch), so they run without
//! LD_LIBRARY_PATH.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto/reward.proto");
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
    let descriptors = protox::compile(["proto/reward.proto"], ["proto"])?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .compile_fds(descriptors)?;
    Ok(())
}
