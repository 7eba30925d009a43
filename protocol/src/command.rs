//! One control step of the robots' API (`Command`: base motion, hand
//! target, gripper) and its wire form, both ways: the client encodes with
//! [`Command::to_request`], a server decodes with
//! [`Command::from_request`], which names the bad field.

use crate::pb::robot as pb;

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

impl Gripper {
    /// The wire value.
    pub fn to_wire(self) -> pb::Gripper {
        match self {
            Self::Keep => pb::Gripper::Keep,
            Self::Open => pb::Gripper::Open,
            Self::Close => pb::Gripper::Close,
        }
    }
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

/// Why a `CommandRequest` cannot be carried out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandDecodeError {
    /// The gripper field holds no known value.
    #[error("gripper = {0}: must be GRIPPER_KEEP, GRIPPER_OPEN or GRIPPER_CLOSE")]
    Gripper(i32),
    /// No hand target.
    #[error("hand is missing: a command sets the hand target")]
    NoHand,
}

impl Command {
    /// The request that asks robot `robot` for this step.
    pub fn to_request(&self, robot: &str) -> pb::CommandRequest {
        pb::CommandRequest {
            robot: robot.to_owned(),
            base_dx_m: self.base_dx_m,
            base_dy_m: self.base_dy_m,
            base_dyaw_rad: self.base_dyaw_rad,
            hand: Some(self.hand.to_wire()),
            gripper: self.gripper.to_wire() as i32,
        }
    }

    /// The step a request asks for. Limits and finiteness are the
    /// server's to check: they depend on its robots.
    pub fn from_request(req: &pb::CommandRequest) -> Result<Self, CommandDecodeError> {
        let gripper = match pb::Gripper::try_from(req.gripper) {
            Ok(pb::Gripper::Keep) => Gripper::Keep,
            Ok(pb::Gripper::Open) => Gripper::Open,
            Ok(pb::Gripper::Close) => Gripper::Close,
            Err(_) => return Err(CommandDecodeError::Gripper(req.gripper)),
        };
        let hand = req.hand.as_ref().ok_or(CommandDecodeError::NoHand)?;
        Ok(Self {
            base_dx_m: req.base_dx_m,
            base_dy_m: req.base_dy_m,
            base_dyaw_rad: req.base_dyaw_rad,
            hand: HandPose::from_wire(hand),
            gripper,
        })
    }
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

impl HandPose {
    /// The wire form.
    pub fn to_wire(self) -> pb::HandPose {
        pb::HandPose {
            x: self.x,
            y: self.y,
            z: self.z,
            yaw: self.yaw,
        }
    }

    /// A wire hand pose.
    pub fn from_wire(h: &pb::HandPose) -> Self {
        Self {
            x: h.x,
            y: h.y,
            z: h.z,
            yaw: h.yaw,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_survives_the_wire() {
        let cmd = Command {
            base_dx_m: 0.2,
            base_dy_m: -0.1,
            base_dyaw_rad: 0.3,
            hand: HandPose {
                x: 0.9,
                y: 0.1,
                z: 1.1,
                yaw: -0.4,
            },
            gripper: Gripper::Close,
        };
        let req = cmd.to_request("spot-1");
        assert_eq!(req.robot, "spot-1");
        assert_eq!(Command::from_request(&req), Ok(cmd));
    }

    #[test]
    fn bad_requests_name_the_field() {
        let mut req = Command::default().to_request("spot-1");
        req.gripper = 7;
        let err = Command::from_request(&req).expect_err("gripper 7");
        assert!(err.to_string().starts_with("gripper = 7"), "{err}");
        req.gripper = 0;
        req.hand = None;
        let err = Command::from_request(&req).expect_err("no hand");
        assert!(err.to_string().starts_with("hand is missing"), "{err}");
    }
}
