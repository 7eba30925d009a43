//! With the `torchscript` feature (the TorchScript backend links libtorch):
//! bakes libtorch's directory into the rpath of this crate's binaries and
//! tests, so they run without LD_LIBRARY_PATH, and hands it on to the
//! crates linking this one as `DEP_REWARD_SERVER_LIBTORCH_LIB` (the `links`
//! key), whose binaries link libtorch through this crate.

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if std::env::var_os("CARGO_FEATURE_TORCHSCRIPT").is_none() {
        return;
    }
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
        println!("cargo:libtorch_lib={dir}");
    }
}
