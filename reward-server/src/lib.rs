//! The reward server: segmentation calls wrapped as a gRPC `RewardService`.
//!
//! Built so far: [`rewards`], the paper's per-step rewards and episode
//! success criteria for every task, as the one implementation the server
//! and the actors share. Still to come: the segmentation backends (colour,
//! TorchScript, remote), point clouds and object state, and the gRPC
//! service itself.

pub mod rewards;
