//! The learner: RLPD on libtorch.
//!
//! - [`nets`]: the critic ensemble as one batched computation, the
//!   tanh-Gaussian actor, conv and vector encoders, DrQ's random shift.
//! - [`rlpd`]: the update (`utd` critic steps, then actor and temperature).
//! - [`config`]: the `[learner]` section of a task file.
//! - [`device`]: `--gpu N` / `--cpu`.
//! - [`replay`], [`frames`]: replay with each frame stored once.
//! - [`ingest`]: transitions from every actor and the metrics file.
//!
//! Start reading at [`rlpd::Rlpd`]. Checkpoints and weight publishing are still to come; the learner binary
//! today only ingests.

pub mod config;
pub mod device;
pub mod frames;
pub mod ingest;
pub mod nets;
pub mod replay;
pub mod rlpd;

/// Keeps glibc from returning large tensor buffers to the OS after every
/// op: without this each update maps and faults in fresh pages for every
/// activation, which costs more than the arithmetic at these sizes.
pub fn tune_allocator() {
    // SAFETY: mallopt only adjusts allocator thresholds; called before threads start.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
    }
}
