//! Benchmarks of the workspace: each prints a table with a baseline measured
//! in the same run and writes JSON under `target/bench/`.
//!
//! - `bench-transport`: iceoryx2 shared memory against tonic gRPC over
//!   loopback, for transitions of 16 KiB to 4 MiB from two publishers
//!   (the baseline's service is `protocol::pb::bench`).

pub mod stats;
