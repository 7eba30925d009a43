//! The reward server: segmentation calls wrapped as a gRPC `RewardService`.
//!
//! Built so far: [`rewards`], the paper's per-step rewards and episode
//! success criteria for every task (the one implementation the server and
//! the actors share), and [`geometry`], mask + depth + intrinsics to a
//! playpen-frame point cloud and a trimmed object state (centroid, yaw,
//! height). Still to come: the segmentation backends (colour, TorchScript,
//! remote) and the gRPC service itself.

pub mod geometry;
pub mod rewards;
