//! Generates the Spot API's Rust code from the pinned `bosdyn-api` wheel
//! that `deploy/setup` installs, into `OUT_DIR` only.
//!
//! The wheel ships no `.proto` files, but each of its `*_pb2.py` modules
//! embeds its file's serialized `FileDescriptorProto` (the bytes literal
//! passed to `AddSerializedFile`). This script reads those literals (no
//! Python runs), resolves the services this project uses with their
//! imports (the `google/protobuf/*` ones from protox's copies), and
//! compiles the set with tonic's prost build. Boston Dynamics' licence
//! forbids redistributing these files: nothing generated here is
//! committed (`tests/untracked.rs` checks).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The wheel's pinned version (`deploy/setup` installs the same one).
const BOSDYN_API_VERSION: &str = include_str!("bosdyn-api-version").trim_ascii();

/// The services the Spot bridge speaks, by file; their imports follow.
const SERVICES: &[&str] = &[
    "bosdyn/api/auth_service.proto",
    "bosdyn/api/directory_service.proto",
    "bosdyn/api/time_sync_service.proto",
    "bosdyn/api/robot_state_service.proto",
    "bosdyn/api/robot_command_service.proto",
    "bosdyn/api/manipulation_api_service.proto",
    "bosdyn/api/image_service.proto",
    "bosdyn/api/lease_service.proto",
    "bosdyn/api/estop_service.proto",
    "bosdyn/api/power_service.proto",
    "bosdyn/api/graph_nav/graph_nav_service.proto",
];

type BuildResult<T> = Result<T, Box<dyn std::error::Error>>;

fn main() -> BuildResult<()> {
    for var in ["BOSDYN_API_DIR", "TORCH_VENV", "AUTOPRACTICE_CACHE", "HOME"] {
        println!("cargo:rerun-if-env-changed={var}");
    }
    let site = site_packages()?;
    let dist_info = site.join(format!("bosdyn_api-{BOSDYN_API_VERSION}.dist-info"));
    println!("cargo:rerun-if-changed={}", dist_info.display());
    let api = site.join("bosdyn/api");
    let mut files = HashMap::new();
    collect(&api, &mut files)?;
    if files.is_empty() {
        return Err(format!("{}: no *_pb2.py modules", api.display()).into());
    }
    let mut resolver = protox::file::ChainFileResolver::new();
    resolver.add(Embedded(files));
    resolver.add(protox::file::GoogleFileResolver::new());
    let mut compiler = protox::Compiler::with_file_resolver(resolver);
    compiler.include_imports(true);
    compiler.open_files(SERVICES)?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        // A service implements what it serves; the rest answer
        // UNIMPLEMENTED (the emulator serves part of GraphNav, say).
        .generate_default_stubs(true)
        .include_file("spot_api.rs")
        .compile_fds(compiler.file_descriptor_set())?;
    Ok(())
}

/// The site-packages folder that holds the pinned wheel: `BOSDYN_API_DIR`
/// when set, else the project's cache venv (`deploy/env`'s `TORCH_VENV`).
fn site_packages() -> BuildResult<PathBuf> {
    let wanted = format!("bosdyn_api-{BOSDYN_API_VERSION}.dist-info");
    if let Some(dir) = std::env::var_os("BOSDYN_API_DIR") {
        let dir = PathBuf::from(dir);
        return if dir.join(&wanted).is_dir() {
            Ok(dir)
        } else {
            Err(format!(
                "BOSDYN_API_DIR={}: no {wanted} there (pip install --target it bosdyn-api=={BOSDYN_API_VERSION})",
                dir.display()
            )
            .into())
        };
    }
    let venv = match (
        std::env::var_os("TORCH_VENV"),
        std::env::var_os("AUTOPRACTICE_CACHE"),
    ) {
        (Some(v), _) => PathBuf::from(v),
        (None, Some(c)) => PathBuf::from(c).join("torch-venv"),
        // deploy/env's default: ${XDG_CACHE_HOME:-$HOME/.cache}/autopractice.
        (None, None) => std::env::var_os("XDG_CACHE_HOME")
            .map(PathBuf::from)
            .unwrap_or_else(|| {
                PathBuf::from(std::env::var_os("HOME").unwrap_or_default()).join(".cache")
            })
            .join("autopractice/torch-venv"),
    };
    let lib = venv.join("lib");
    let found = std::fs::read_dir(&lib)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path().join("site-packages"))
        .find(|site| site.join(&wanted).is_dir());
    found.ok_or_else(|| {
        format!(
            "the Spot API is generated from the bosdyn-api {BOSDYN_API_VERSION} wheel, which is not \
             in {} (run deploy/setup, or set BOSDYN_API_DIR to a site-packages folder holding it)",
            lib.display()
        )
        .into()
    })
}

/// Every `*_pb2.py` under `dir`: its file name and descriptor.
fn collect(
    dir: &Path,
    files: &mut HashMap<String, prost_types::FileDescriptorProto>,
) -> BuildResult<()> {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .map_err(|e| format!("{}: {e}", dir.display()))?
        .flatten()
        .map(|e| e.path())
        .collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            collect(&path, files)?;
            continue;
        }
        let is_pb2 = path
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.ends_with("_pb2.py"));
        if !is_pb2 {
            continue;
        }
        let text = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let bytes = embedded_descriptor(&text)
            .ok_or_else(|| format!("{}: no AddSerializedFile(b'...') literal", path.display()))?;
        let file =
            <prost_types::FileDescriptorProto as prost::Message>::decode(bytes.as_slice())
                .map_err(|e| format!("{}: its descriptor does not decode: {e}", path.display()))?;
        files.insert(file.name().to_owned(), file);
    }
    Ok(())
}

/// The bytes of the literal `AddSerializedFile(b'...')` holds.
fn embedded_descriptor(text: &[u8]) -> Option<Vec<u8>> {
    const OPEN: &[u8] = b"AddSerializedFile(b";
    let at = text.windows(OPEN.len()).position(|w| w == OPEN)? + OPEN.len();
    let quote = *text.get(at)?;
    if quote != b'\'' && quote != b'"' {
        return None;
    }
    python_bytes(&text[at + 1..], quote)
}

/// A Python bytes literal's value, from just after its opening `quote` to
/// the closing one; `None` when it does not close.
fn python_bytes(s: &[u8], quote: u8) -> Option<Vec<u8>> {
    let mut out = Vec::with_capacity(s.len() / 2);
    let mut i = 0;
    while i < s.len() {
        let c = s[i];
        if c == quote {
            return Some(out);
        }
        if c != b'\\' {
            out.push(c);
            i += 1;
            continue;
        }
        let e = *s.get(i + 1)?;
        i += 2;
        match e {
            b'\n' => {}
            b'\\' | b'\'' | b'"' => out.push(e),
            b'n' => out.push(b'\n'),
            b'r' => out.push(b'\r'),
            b't' => out.push(b'\t'),
            b'a' => out.push(7),
            b'b' => out.push(8),
            b'f' => out.push(12),
            b'v' => out.push(11),
            b'x' => {
                let hex = std::str::from_utf8(s.get(i..i + 2)?).ok()?;
                out.push(u8::from_str_radix(hex, 16).ok()?);
                i += 2;
            }
            b'0'..=b'7' => {
                let mut v = u32::from(e - b'0');
                for _ in 0..2 {
                    match s.get(i) {
                        Some(d @ b'0'..=b'7') => {
                            v = v * 8 + u32::from(d - b'0');
                            i += 1;
                        }
                        _ => break,
                    }
                }
                out.push(u8::try_from(v & 0xff).ok()?);
            }
            other => {
                out.push(b'\\');
                out.push(other);
            }
        }
    }
    None
}

/// The wheel's descriptors, as protox's resolver of file names.
struct Embedded(HashMap<String, prost_types::FileDescriptorProto>);

impl protox::file::FileResolver for Embedded {
    fn open_file(&self, name: &str) -> Result<protox::file::File, protox::Error> {
        self.0
            .get(name)
            .cloned()
            .map(protox::file::File::from_file_descriptor_proto)
            .ok_or_else(|| protox::Error::file_not_found(name))
    }
}
