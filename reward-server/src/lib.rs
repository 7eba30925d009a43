//! The reward server: segmentation calls wrapped as a gRPC `RewardService`.
//!
//! Built so far: [`rewards`], the paper's per-step rewards and episode
//! success criteria for every task (the one implementation the server and
//! the actors share), and [`geometry`], mask + depth + intrinsics to a
//! playpen-frame point cloud and a trimmed object state (centroid, yaw,
//! height), and [`colour`], the classical colour segmenter (HSV threshold,
//! connected regions, boxes, scores, masks). [`config`] holds the `[reward]` section (prompt, threshold, colour
//! models, pen, exclusion zones, goal region). Still to come: the TorchScript and remote backends, exclusion
//! zones, and the gRPC service itself.

pub mod colour;
pub mod config;
pub mod geometry;
pub mod rewards;
