//! The per-step command a robot takes: base motion, the hand's target
//! relative to the body, the gripper, and the ranges the hand reaches.
//! Depends on nothing else of the world (only std), so it can be shared
//! with the robots' clients.

/// Hand x (forward of the body centre) range, metres.
pub const HAND_X_RANGE: [f64; 2] = [0.2, 1.3];
/// Hand y (left of the body centre) range, metres.
pub const HAND_Y_RANGE: [f64; 2] = [-0.6, 0.6];
/// Hand height range, metres.
pub const HAND_Z_RANGE: [f64; 2] = [0.0, 1.4];

/// What the gripper should do this step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Gripper {
    /// Leave it as it is.
    #[default]
    Keep,
    /// Open it (releasing whatever it holds).
    Open,
    /// Close it (on nothing: grasping is `grasp`).
    Close,
}

/// One control step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    /// Forward base motion over the step, body frame, metres.
    pub base_dx_m: f64,
    /// Leftward base motion over the step, body frame, metres.
    pub base_dy_m: f64,
    /// Base rotation over the step, radians.
    pub base_dyaw_rad: f64,
    /// Hand target relative to the body.
    pub hand: HandPose,
    /// The gripper.
    pub gripper: Gripper,
}

/// The hand relative to the body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandPose {
    /// Forward of the body centre, metres.
    pub x: f64,
    /// Left of the body centre, metres.
    pub y: f64,
    /// Above the floor, metres.
    pub z: f64,
    /// Relative to the body's heading, radians.
    pub yaw: f64,
}

impl Default for HandPose {
    fn default() -> Self {
        Self {
            x: 0.7,
            y: 0.0,
            z: 0.6,
            yaw: 0.0,
        }
    }
}
