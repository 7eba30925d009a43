//! Compiles `csrc/fused.cpp` (the fused CPU kernels of `learner::fused`)
//! against the libtorch that torch-sys found, and bakes libtorch's
//! directory into the rpath of this crate's binaries and tests, so they
//! run without LD_LIBRARY_PATH.

use std::path::{Path, PathBuf};
use std::process::Command;

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    println!("cargo:rerun-if-changed=csrc/fused.cpp");
    let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") else {
        panic!("torch-sys did not report libtorch's directory (DEP_TCH_LIBTORCH_LIB)");
    };
    println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    // As torch-sys finds the headers: `LIBTORCH_INCLUDE/include` when set
    // (a libtorch whose headers live apart from its libraries), else the
    // `include` folder beside `lib`.
    println!("cargo:rerun-if-env-changed=LIBTORCH_INCLUDE");
    let include = match std::env::var_os("LIBTORCH_INCLUDE") {
        Some(root) if std::env::var_os("LIBTORCH_USE_PYTORCH").is_none() => {
            PathBuf::from(root).join("include")
        }
        _ => Path::new(&lib)
            .parent()
            .map(|root| root.join("include"))
            .unwrap_or_else(|| PathBuf::from("include")),
    };
    cc::Build::new()
        .cpp(true)
        .pic(true)
        .warnings(false)
        .include(&include)
        .include(include.join("torch/csrc/api/include"))
        .flag("-std=c++17")
        .flag("-O3")
        // ATen's parallel_for is inline OpenMP: the kernels run on the
        // libgomp pool that torch-sys links (the wheel's, via the rpath).
        .flag("-fopenmp")
        .flag("-DGLOG_USE_GLOG_EXPORT")
        .flag(format!("-D_GLIBCXX_USE_CXX11_ABI={}", cxx11_abi()))
        .file("csrc/fused.cpp")
        .compile("learner_fused");
}

/// The C++ ABI libtorch was built with, as torch-sys determines it: asked
/// of PyTorch's Python package when building against it, else
/// `LIBTORCH_CXX11_ABI`, else the new ABI.
fn cxx11_abi() -> &'static str {
    println!("cargo:rerun-if-env-changed=LIBTORCH_CXX11_ABI");
    if std::env::var_os("LIBTORCH_USE_PYTORCH").is_some() {
        // The interpreter torch-sys asks: the active virtual environment's.
        let python = if std::env::var_os("VIRTUAL_ENV").is_some() {
            "python"
        } else {
            "python3"
        };
        let asked = Command::new(python)
            .args(["-c", "import torch; print(torch._C._GLIBCXX_USE_CXX11_ABI)"])
            .output();
        if let Ok(out) = asked {
            match String::from_utf8_lossy(&out.stdout).trim() {
                "True" => return "1",
                "False" => return "0",
                _ => {}
            }
        }
    }
    match std::env::var("LIBTORCH_CXX11_ABI").as_deref() {
        Ok("0") => "0",
        _ => "1",
    }
}
