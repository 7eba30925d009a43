//! Bakes libtorch's directory into the rpath of the benchmarks when the
//! reward server they link was built with its `torchscript` feature (it
//! then links libtorch; a workspace build enables it through feature
//! unification). The reward server hands the directory on through its
//! `links` key.

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_REWARD_SERVER_LIBTORCH_LIB");
    if let Ok(dir) = std::env::var("DEP_REWARD_SERVER_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
