//! Ground truth and self-observation: what each robot's own sensors report
//! of it ([`RobotObservation`]), and every object's true state
//! ([`ObjectTruth`]) for tests and evaluation, never for reward.

use super::dustpan::DustpanState;
use super::{HandPose, NavStatus, ObjectId, Pose2, World, WorldError};

/// An object's ground-truth state (tests and evaluation only).
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectTruth {
    /// Which object.
    pub id: ObjectId,
    /// Its pose (dustpan: the base, yaw = the handle's heading).
    pub pose: Pose2,
    /// Height of its named part (dustpan: the handle top; others: top).
    pub part_height_m: f64,
    /// Dustpan: standing.
    pub upright: bool,
    /// The robot holding it.
    pub held_by: Option<String>,
}

/// A robot's state as its own sensors report it.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotObservation {
    /// Name.
    pub name: String,
    /// Body pose in the playpen.
    pub body: Pose2,
    /// Hand relative to the body.
    pub hand: HandPose,
    /// Gripper open.
    pub gripper_open: bool,
    /// What the hand holds.
    pub holding: Option<ObjectId>,
    /// The navigation's state.
    pub nav: NavStatus,
    /// Physics steps whose base motion was clipped at a railing.
    pub clipped_steps: u64,
    /// Commands whose motion was clipped at a railing.
    pub clipped_commands: u64,
    /// Physics steps whose base or hand motion a chair in hand held back.
    pub held_steps: u64,
    /// Simulated time, seconds.
    pub time_s: f64,
}

impl World {
    /// What robot `index` senses of itself.
    pub fn observe(&self, index: usize) -> RobotObservation {
        let r = &self.robots[index];
        RobotObservation {
            name: r.name.clone(),
            body: self.robot_pose(index),
            hand: r.hand,
            gripper_open: r.gripper_open,
            holding: r.holding,
            nav: r.nav_status,
            clipped_steps: r.clipped_steps,
            clipped_commands: r.clipped_commands,
            held_steps: r.held_steps,
            time_s: self.time_s,
        }
    }

    /// Every object's true state: for tests and evaluation only; actors and
    /// the reward server never use it for reward.
    pub fn ground_truth(&self) -> Vec<ObjectTruth> {
        let held_by = |id: ObjectId| {
            self.robots
                .iter()
                .find(|r| r.holding == Some(id))
                .map(|r| r.name.clone())
        };
        let mut out = Vec::new();
        if let Some(h) = self.chair {
            out.push(ObjectTruth {
                id: ObjectId::Chair,
                pose: self.phys.pose(h),
                part_height_m: 0.9,
                upright: true,
                held_by: held_by(ObjectId::Chair),
            });
        }
        if let Some(h) = self.bag {
            let mut pose = self.phys.pose(h);
            let carried = self
                .robots
                .iter()
                .position(|r| r.holding == Some(ObjectId::Bag));
            let mut height = 0.25;
            if let Some(i) = carried {
                let hand = self.hand_world(i);
                pose = Pose2::new(hand[0], hand[1], self.hand_yaw_world(i));
                height = hand[2];
            }
            out.push(ObjectTruth {
                id: ObjectId::Bag,
                pose,
                part_height_m: height,
                upright: true,
                held_by: held_by(ObjectId::Bag),
            });
        }
        if let Some(d) = &self.dustpan {
            out.push(ObjectTruth {
                id: ObjectId::Dustpan,
                pose: Pose2::new(d.base[0], d.base[1], d.heading),
                part_height_m: d.grip()[2],
                upright: matches!(d.state, DustpanState::Standing),
                held_by: held_by(ObjectId::Dustpan),
            });
        }
        if let Some((h, _)) = self.broom {
            out.push(ObjectTruth {
                id: ObjectId::Broom,
                pose: self.phys.pose(h),
                part_height_m: 0.0,
                upright: false,
                held_by: held_by(ObjectId::Broom),
            });
        }
        out
    }

    /// Ground truth of one object by name.
    pub fn object_truth(&self, name: &str) -> Result<ObjectTruth, WorldError> {
        let id = self.object_named(name)?;
        self.ground_truth()
            .into_iter()
            .find(|o| o.id == id)
            .ok_or_else(|| WorldError::UnknownObject {
                name: name.to_owned(),
                known: String::new(),
            })
    }
}
