//! A task file (`deploy/tasks/<task>.toml`), read once: [`TaskFile::load`]
//! parses it, refuses unknown sections, checks the sections it owns,
//! cross-checks the facts stated twice, and hands each component its
//! section. No simulator, no libtorch, no gRPC: an actor reads the
//! playpen's limits and the reward's thresholds without linking the
//! servers that own them.
//!
//! - [`file`]: [`TaskFile`] and its cross-checks; start here;
//! - [`family`]: [`TaskFamily`], the one map from a task's name to its
//!   reward and scene;
//! - [`bridge`]: `[bridge]` (scene, clock, limits, cameras, noise knobs),
//!   served by `robot-bridge`, whose control step and speed limits the
//!   actor scales its actions by;
//! - [`reward`]: `[reward]` (task, prompt and threshold, backend, colour
//!   models, pen, zones, goal region, the dustpan's standing height),
//!   served by `reward-server`.
//!
//! `[task]`, `[[robots]]`, `[transport]` and `[observation]` are
//! `shm_schemas`' types (the transport needs them); `[learner]` and
//! `[actor]` belong to their crates and come out of
//! [`TaskFile::component`]. Unknown keys are errors that name the file and
//! the key.

pub mod bridge;
pub mod family;
pub mod file;
pub mod reward;

pub use family::TaskFamily;
pub use file::{TaskFile, TaskFileError};
