//! The sections of a task file (`deploy/tasks/<task>.toml`) that more than
//! one process reads, as plain typed data: no simulator, no libtorch, no
//! gRPC, so an actor can read the playpen's limits and the reward's
//! thresholds without linking the servers that own them.
//!
//! - [`bridge`]: `[bridge]` (scene, clock, limits, cameras, noise knobs),
//!   served by `robot-bridge`, whose control step and speed limits the
//!   actor scales its actions by;
//! - [`reward`]: `[reward]` (task, prompt and threshold, backend, colour
//!   models, pen, zones, goal region, the dustpan's standing height),
//!   served by `reward-server`.
//!
//! Each section is read with `shm_schemas::config`'s loader: unknown keys
//! are errors that name the file and the key.

pub mod bridge;
pub mod reward;
