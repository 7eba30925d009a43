//! The ranges the playpen's hand reaches. The per-step command itself
//! (base motion, the hand's target relative to the body, the gripper) is
//! the robots' API and lives in the `protocol` crate.

pub use protocol::{Command, Gripper, HandPose};

/// Hand x (forward of the body centre) range, metres.
pub const HAND_X_RANGE: [f64; 2] = [0.2, 1.3];
/// Hand y (left of the body centre) range, metres.
pub const HAND_Y_RANGE: [f64; 2] = [-0.6, 0.6];
/// Hand height range, metres.
pub const HAND_Z_RANGE: [f64; 2] = [0.0, 1.4];
