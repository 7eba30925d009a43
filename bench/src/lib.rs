//! Benchmarks of the workspace: each prints a table with a baseline measured
//! in the same run and writes JSON under `target/bench/`.
//!
//! - `bench-transport`: iceoryx2 shared memory against tonic gRPC over
//!   loopback, for transitions of 16 KiB to 4 MiB from two publishers.

pub mod stats;

/// The generated gRPC baseline service.
pub mod proto {
    #![allow(missing_docs, missing_debug_implementations, clippy::all)]
    tonic::include_proto!("autopractice.bench");
}
