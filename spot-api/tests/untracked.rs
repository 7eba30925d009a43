//! Boston Dynamics' SDK licence forbids redistributing its files: no
//! tracked file of the repository is a Spot `.proto`, a `*_pb2.py`, a
//! descriptor set or code generated from them (the build makes those in
//! `OUT_DIR` from the pinned wheel). Checked over `git ls-files`.

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

/// Why a tracked file would be the SDK's, or `None`.
fn sdk_file(path: &str, bytes: &[u8]) -> Option<&'static str> {
    let name = path.rsplit('/').next().unwrap_or(path);
    let text = String::from_utf8_lossy(bytes);
    if name.ends_with("_pb2.py") || name.ends_with("_pb2_grpc.py") {
        return Some("a generated Python module of the SDK's");
    }
    // A descriptor literal opens with its name's tag, `\n` (spelt in
    // halves here too).
    let literal = ["AddSerializedFile(b'", "\\n"].concat();
    if text.contains(&literal) && text.contains("bosdyn") {
        return Some("an SDK module's embedded descriptor");
    }
    if name.ends_with(".proto") && text.contains("package bosdyn") {
        return Some("a Spot .proto");
    }
    if [".desc", ".fds", ".binpb", ".protoset", ".pb"]
        .iter()
        .any(|ext| name.ends_with(ext))
    {
        return Some("a descriptor set");
    }
    if name.starts_with("bosdyn.") && name.ends_with(".rs") {
        return Some("prost code generated from the SDK's descriptors");
    }
    // Spelt in two halves, so that this file does not match itself.
    let prost_marker = ["@gen", "erated by prost-build"].concat();
    if text.contains(&prost_marker) && text.contains("bosdyn") {
        return Some("generated code that names the SDK");
    }
    // A serialized FileDescriptorProto names its file right after its
    // first tag: "\n" + length + "bosdyn/api/...".
    if bytes
        .windows(12)
        .any(|w| w[0] == b'\n' && &w[2..] == b"bosdyn/api")
    {
        return Some("a serialized Spot descriptor");
    }
    None
}

#[test]
fn no_tracked_file_is_boston_dynamics_own() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let out = std::process::Command::new("git")
        .arg("-C")
        .arg(root)
        .args(["ls-files", "-z"])
        .output()
        .expect("git runs");
    assert!(out.status.success(), "git ls-files failed");
    let files: Vec<String> = out
        .stdout
        .split(|b| *b == 0)
        .filter(|p| !p.is_empty())
        .map(|p| String::from_utf8_lossy(p).into_owned())
        .collect();
    assert!(files.len() > 50, "only {} tracked files?", files.len());
    let found: Vec<String> = files
        .iter()
        .filter_map(|f| {
            let bytes = std::fs::read(root.join(f)).ok()?;
            sdk_file(f, &bytes).map(|why| format!("{f}: {why}"))
        })
        .collect();
    assert!(
        found.is_empty(),
        "tracked files of the Spot SDK:\n{}",
        found.join("\n")
    );
}

#[test]
fn the_check_knows_the_sdks_files_when_it_sees_them() {
    assert!(sdk_file("x/auth_pb2.py", b"").is_some());
    assert!(
        sdk_file(
            "p/robot.proto",
            b"syntax = \"proto3\";\npackage bosdyn.api;"
        )
        .is_some()
    );
    assert!(sdk_file("p/robot.proto", b"package autopractice.robot;").is_none());
    assert!(sdk_file("spot.desc", b"").is_some());
    let module = "DESCRIPTOR = _descriptor_pool.Default().AddSerializedFile(b'\\n\\x1d\\x62osdyn/api/auth')\n_builder.BuildTopDescriptorsAndMessages(DESCRIPTOR, 'bosdyn.api.auth_pb2', _globals)";
    assert!(sdk_file("renamed.txt", module.as_bytes()).is_some());
    assert!(sdk_file("out/bosdyn.api.rs", b"").is_some());
    assert!(sdk_file("x.bin", b"\n\x1dbosdyn/api/auth_service.proto").is_some());
    assert!(sdk_file("src/client.rs", b"use crate::bosdyn::api;").is_none());
    let generated = [
        "// This file is @gen",
        "erated by prost-build.\npub mod bosdyn {}",
    ]
    .concat();
    assert!(sdk_file("src/spot.rs", generated.as_bytes()).is_some());
}
