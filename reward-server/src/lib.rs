//! The reward server: segmentation calls wrapped as a gRPC `RewardService`.
//!
//! - [`rewards`]: the paper's per-step rewards and episode success criteria
//!   for every task, the one implementation the server and actors share;
//! - [`geometry`]: mask + depth + intrinsics to a playpen-frame point cloud
//!   and a trimmed object state (centroid, yaw, height);
//! - [`colour`]: the classical colour segmenter (HSV threshold, connected
//!   regions, boxes, scores, masks);
//! - [`config`]: the `[reward]` section (prompt, threshold, colour models,
//!   pen, exclusion zones, goal region);
//! - [`estimate`]: all of the above on RGB-D frames, reporting every refused
//!   region and why.
//!
//! - [`backend`]: the colour, TorchScript and remote backends behind one
//!   trait, each under a deadline (TorchScript, and with it tch and
//!   libtorch, only with the `torchscript` feature, on by default);
//! - [`service`]: the gRPC `RewardService` (Evaluate, Segment,
//!   GoalFromImage) and the bearer-token check; the protocol itself and
//!   its client live in the `protocol` crate.

pub mod backend;
pub mod colour;
/// The `[reward]` section; its home is the `taskfile` crate, which the
/// actor reads without linking libtorch.
pub mod config {
    pub use taskfile::reward::*;
}
pub mod estimate;
pub mod geometry;
pub mod rewards;
pub mod service;
