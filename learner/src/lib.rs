//! The learner: RLPD on libtorch.
//!
//! - [`nets`]: the critic ensemble as one batched computation, the
//!   tanh-Gaussian actor, conv and vector encoders, DrQ's random shift.
//! - [`policy`]: the actor network alone, its safetensors weights.
//! - [`rlpd`]: the update (`utd` critic steps, then actor and temperature).
//! - [`config`]: the `[learner]` section of a task file.
//! - [`session`]: a run: ingest, enforced update-to-data ratio, metrics.
//! - [`device`]: `--gpu N` / `--cpu`.
//! - [`fused`]: fused CPU kernels (layer norm + affine + ReLU, Adam, Polyak).
//! - [`replay`] with [`frames`]: replay storing each frame once, RLPD's
//!   symmetric sampling, the buffers' checkpoint codec.
//! - [`checkpoint`] with [`tensors`]: atomic, checksummed checkpoints.
//! - [`metrics`]: the `metrics.csv` writer (the reader, the file names and
//!   `learning_curve.png` are in the `runfiles` crate).
//!
//! Start reading at [`session::Session`].

pub mod atomic;
pub mod checkpoint;
pub mod config;
pub mod device;
pub mod frames;
pub mod fused;
pub mod journal;
pub mod metrics;
pub mod nets;
pub mod optim;
pub mod policy;
pub mod replay;
pub mod rlpd;
pub mod session;
pub mod tensors;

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
