//! The reward server: segmentation calls wrapped as a gRPC `RewardService`.
//!
//! Not built yet: this crate will hold the segmentation backends (colour,
//! TorchScript, remote), point clouds and object state, and the paper's
//! task rewards and success criteria.
