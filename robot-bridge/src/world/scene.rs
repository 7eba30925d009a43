//! The scene: the pen's geometry, its railings and table, the movable
//! objects ([`ObjectId`]) and where a reset puts them and the robots, and
//! moving objects and robots by hand (eval starts, tests). Placements draw
//! from the world's seeded generator in a fixed order, so a seed gives the
//! same scene every time.

use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier2d::prelude::{
    ColliderBuilder, ColliderHandle, Group, RigidBodyBuilder, RigidBodyHandle,
};
use shm_schemas::robots::{RobotEntry, Role};

use super::dustpan::{Dustpan, DustpanState};
use super::error::invalid_arg;
use super::physics::{
    GROUP_BAG, GROUP_BROOM, GROUP_CHAIR, GROUP_ROBOT, GROUP_STATIC, Physics, groups,
};
use super::{CHAIR_HALF_M, HandPose, NavStatus, Pose2, Robot, World, WorldError};
use crate::config::{SceneKind, TablePlacement};

/// The pen's size (the task file's facts, cross-checked there against
/// `[reward] pen`).
pub use taskfile::bridge::{PEN_X_M, PEN_Y_M, ROBOT_HALF_M};
/// Half size of the table's footprint (the top and its base), metres.
pub const TABLE_HALF_M: [f64; 2] = [0.7, 0.4];
/// Half size of the paper bag, metres.
pub const BAG_HALF_M: [f64; 2] = [0.15, 0.1];
/// Half size of the broom head (thin along the hand's heading), metres.
pub const BROOM_HEAD_HALF_M: [f64; 2] = [0.04, 0.3];

/// The world's movable objects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ObjectId {
    /// The chair.
    Chair,
    /// The paper bag.
    Bag,
    /// The dustpan.
    Dustpan,
    /// The sweeper's broom.
    Broom,
}

impl ObjectId {
    /// Its name on the wire.
    pub fn name(self) -> &'static str {
        match self {
            Self::Chair => "chair",
            Self::Bag => "bag",
            Self::Dustpan => "dustpan",
            Self::Broom => "broom",
        }
    }

    /// The object called `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::Chair, Self::Bag, Self::Dustpan, Self::Broom]
            .into_iter()
            .find(|o| o.name() == name)
    }
}

impl World {
    /// Rebuilds the world: `scene` with objects placed from `seed`.
    pub fn reset(&mut self, scene: SceneKind, seed: u64) {
        self.scene = scene;
        self.seed = seed;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.time_s = 0.0;
        self.steps = 0;
        self.phys = Physics::new(self.cfg.physics_dt());
        self.robots.clear();
        self.chair = None;
        self.chair_grip = None;
        self.bag = None;
        self.broom = None;
        self.dustpan = None;
        self.events.clear();
        self.build_static();
        let entries = self.entries.clone();
        for (i, entry) in entries.iter().enumerate() {
            let pose = self.start_pose(i, entry.role);
            self.add_robot(entry, pose);
        }
        let jitter = |rng: &mut ChaCha8Rng, r: f64| rng.random_range(-r..=r);
        match scene {
            SceneKind::Chair => {
                let pose = Pose2::new(
                    2.0 + jitter(&mut self.rng, 0.1),
                    1.0 + jitter(&mut self.rng, 0.1),
                    jitter(&mut self.rng, 0.3),
                );
                self.chair = Some(self.add_chair(pose));
            }
            SceneKind::Dustpan => {
                self.dustpan = Some(Dustpan {
                    base: [
                        3.4 + jitter(&mut self.rng, 0.3),
                        2.5 + jitter(&mut self.rng, 0.3),
                    ],
                    heading: std::f64::consts::PI + jitter(&mut self.rng, 0.3),
                    tilt: 0.0,
                    roll: 0.0,
                    state: DustpanState::Lying,
                });
            }
            SceneKind::Sweep => {
                let pose = Pose2::new(
                    2.6 + jitter(&mut self.rng, 0.3),
                    2.5 + jitter(&mut self.rng, 0.4),
                    jitter(&mut self.rng, 1.0),
                );
                self.bag = Some(self.add_bag(pose));
                if let Some(sweeper) = self.robots.iter().position(|r| r.role == Role::Learn) {
                    self.broom = Some(self.add_broom());
                    self.robots[sweeper].holding = Some(ObjectId::Broom);
                    self.robots[sweeper].gripper_open = false;
                    let low = HandPose {
                        z: 0.3,
                        ..HandPose::default()
                    };
                    self.robots[sweeper].hand = low;
                    self.robots[sweeper].hand_target = low;
                    self.place_broom();
                }
            }
        }
    }

    fn start_pose(&mut self, index: usize, role: Role) -> Pose2 {
        let j = self.rng.random_range(-0.15..=0.15);
        match (self.scene, role) {
            (SceneKind::Sweep, Role::Reset) => Pose2::new(4.6 + j, 1.0, std::f64::consts::PI),
            (SceneKind::Dustpan, _) => Pose2::new(1.4 + j, 2.5, 0.0),
            _ => Pose2::new(0.9 + j, 1.0 + 1.5 * index as f64, 0.0),
        }
    }

    fn build_static(&mut self) {
        // Thick walls just outside the railings: a light bag pressed
        // against them by the broom cannot be squeezed through.
        let t = 0.5;
        let walls = [
            (PEN_X_M / 2.0, -t / 2.0, PEN_X_M / 2.0 + t, t / 2.0),
            (PEN_X_M / 2.0, PEN_Y_M + t / 2.0, PEN_X_M / 2.0 + t, t / 2.0),
            (-t / 2.0, PEN_Y_M / 2.0, t / 2.0, PEN_Y_M / 2.0 + t),
            (PEN_X_M + t / 2.0, PEN_Y_M / 2.0, t / 2.0, PEN_Y_M / 2.0 + t),
        ];
        for (x, y, hx, hy) in walls {
            let c = ColliderBuilder::cuboid(hx as f32, hy as f32)
                .translation(Vector2::new(x as f32, y as f32))
                .collision_groups(groups(GROUP_STATIC, Group::ALL))
                .build();
            self.phys.colliders.insert(c);
        }
        if let Some(centre) = self.table_centre() {
            let c = ColliderBuilder::cuboid(TABLE_HALF_M[0] as f32, TABLE_HALF_M[1] as f32)
                .translation(Vector2::new(centre[0] as f32, centre[1] as f32))
                .friction(0.6)
                .collision_groups(groups(GROUP_STATIC, Group::ALL))
                .build();
            self.phys.colliders.insert(c);
        }
    }

    /// The table's centre, where the scene has one.
    pub fn table_centre(&self) -> Option<[f64; 2]> {
        if self.scene != SceneKind::Chair {
            return None;
        }
        match self.cfg.table {
            TablePlacement::None => None,
            TablePlacement::Corner => Some([
                PEN_X_M - TABLE_HALF_M[0] - 0.3,
                PEN_Y_M - TABLE_HALF_M[1] - 0.3,
            ]),
            TablePlacement::Middle => Some([PEN_X_M / 2.0, PEN_Y_M / 2.0]),
        }
    }

    fn add_robot(&mut self, entry: &RobotEntry, pose: Pose2) {
        let body = RigidBodyBuilder::dynamic()
            .pose(pose.iso())
            .can_sleep(false)
            .build();
        let handle = self.phys.bodies.insert(body);
        let area = 4.0 * ROBOT_HALF_M[0] * ROBOT_HALF_M[1];
        let collider = ColliderBuilder::cuboid(ROBOT_HALF_M[0] as f32, ROBOT_HALF_M[1] as f32)
            .density((32.0 / area) as f32)
            .friction(0.4)
            .collision_groups(groups(GROUP_ROBOT, Group::ALL ^ GROUP_BROOM))
            .build();
        self.phys
            .colliders
            .insert_with_parent(collider, handle, &mut self.phys.bodies);
        self.robots.push(Robot {
            name: entry.name.clone(),
            role: entry.role,
            body: handle,
            hand: HandPose::default(),
            hand_target: HandPose::default(),
            gripper_open: true,
            holding: None,
            command: None,
            nav: None,
            nav_status: NavStatus::Idle,
            clipped_steps: 0,
            clipped_commands: 0,
            held_steps: 0,
            held_reported: false,
        });
    }

    fn add_chair(&mut self, pose: Pose2) -> RigidBodyHandle {
        let body = RigidBodyBuilder::dynamic()
            .pose(pose.iso())
            .linear_damping(4.0)
            .angular_damping(4.0)
            .can_sleep(false)
            .build();
        let handle = self.phys.bodies.insert(body);
        let area = 4.0 * CHAIR_HALF_M * CHAIR_HALF_M;
        let collider = ColliderBuilder::cuboid(CHAIR_HALF_M as f32, CHAIR_HALF_M as f32)
            .density((7.0 / area) as f32)
            .friction(0.5)
            .collision_groups(groups(GROUP_CHAIR, Group::ALL))
            .build();
        self.phys
            .colliders
            .insert_with_parent(collider, handle, &mut self.phys.bodies);
        handle
    }

    fn add_bag(&mut self, pose: Pose2) -> RigidBodyHandle {
        let body = RigidBodyBuilder::dynamic()
            .pose(pose.iso())
            .linear_damping(6.0)
            .angular_damping(6.0)
            .ccd_enabled(true)
            .can_sleep(false)
            .build();
        let handle = self.phys.bodies.insert(body);
        let area = 4.0 * BAG_HALF_M[0] * BAG_HALF_M[1];
        let collider = ColliderBuilder::cuboid(BAG_HALF_M[0] as f32, BAG_HALF_M[1] as f32)
            .density((0.3 / area) as f32)
            .friction(0.3)
            .collision_groups(groups(GROUP_BAG, Group::ALL))
            .build();
        self.phys
            .colliders
            .insert_with_parent(collider, handle, &mut self.phys.bodies);
        handle
    }

    fn add_broom(&mut self) -> (RigidBodyHandle, ColliderHandle) {
        let body = RigidBodyBuilder::kinematic_position_based().build();
        let handle = self.phys.bodies.insert(body);
        let collider =
            ColliderBuilder::cuboid(BROOM_HEAD_HALF_M[0] as f32, BROOM_HEAD_HALF_M[1] as f32)
                // Bristles push; they do not drag the bag sideways.
                .friction(0.0)
                .friction_combine_rule(rapier2d::prelude::CoefficientCombineRule::Min)
                .collision_groups(groups(GROUP_BROOM, GROUP_BAG | GROUP_CHAIR))
                .build();
        let collider =
            self.phys
                .colliders
                .insert_with_parent(collider, handle, &mut self.phys.bodies);
        (handle, collider)
    }

    pub(super) fn objects(&self) -> Vec<ObjectId> {
        let mut out = Vec::new();
        if self.chair.is_some() {
            out.push(ObjectId::Chair);
        }
        if self.bag.is_some() {
            out.push(ObjectId::Bag);
        }
        if self.dustpan.is_some() {
            out.push(ObjectId::Dustpan);
        }
        if self.broom.is_some() {
            out.push(ObjectId::Broom);
        }
        out
    }

    pub(super) fn object_named(&self, name: &str) -> Result<ObjectId, WorldError> {
        ObjectId::from_name(name)
            .filter(|id| self.objects().contains(id))
            .ok_or_else(|| WorldError::UnknownObject {
                name: name.to_owned(),
                known: self
                    .objects()
                    .iter()
                    .map(|o| o.name())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// Moves an object (eval starts, tests). Objects held are let go.
    pub fn set_object_pose(&mut self, name: &str, pose: Pose2) -> Result<(), WorldError> {
        let id = self.object_named(name)?;
        if !pose.is_finite() {
            return Err(invalid_arg("pose", format!("{pose:?}"), "must be finite"));
        }
        if !(0.0..=PEN_X_M).contains(&pose.x) || !(0.0..=PEN_Y_M).contains(&pose.y) {
            return Err(invalid_arg(
                "pose",
                format!("({:.3}, {:.3})", pose.x, pose.y),
                "must lie inside the 6 x 5 m pen",
            ));
        }
        for i in 0..self.robots.len() {
            if self.robots[i].holding == Some(id) && id != ObjectId::Broom {
                self.release(i);
            }
        }
        match id {
            ObjectId::Chair | ObjectId::Bag => {
                let handle = if id == ObjectId::Chair {
                    self.chair
                } else {
                    self.bag
                };
                if let Some(h) = handle {
                    let body = &mut self.phys.bodies[h];
                    body.set_position(pose.iso(), true);
                    body.set_linvel(Vector2::zeros(), true);
                    body.set_angvel(0.0, true);
                }
            }
            ObjectId::Dustpan => {
                if let Some(d) = &mut self.dustpan {
                    d.base = [pose.x, pose.y];
                    d.heading = pose.yaw;
                    d.tilt = 0.0;
                    d.state = DustpanState::Lying;
                }
            }
            ObjectId::Broom => {
                return Err(invalid_arg(
                    "object",
                    "broom",
                    "the broom moves with the sweeper's hand",
                ));
            }
        }
        Ok(())
    }

    /// Moves a robot (eval starts, tests).
    pub fn set_robot_pose(&mut self, index: usize, pose: Pose2) -> Result<(), WorldError> {
        if !pose.is_finite() {
            return Err(invalid_arg("pose", format!("{pose:?}"), "must be finite"));
        }
        if !self.footprint_clear(pose) {
            return Err(invalid_arg(
                "pose",
                format!("({:.3}, {:.3}, {:.3})", pose.x, pose.y, pose.yaw),
                "puts the robot's footprint into the railings",
            ));
        }
        self.stop(index);
        let body = &mut self.phys.bodies[self.robots[index].body];
        body.set_position(pose.iso(), true);
        body.set_linvel(Vector2::zeros(), true);
        body.set_angvel(0.0, true);
        self.place_broom();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn object_names_round_trip() {
        for id in [
            ObjectId::Chair,
            ObjectId::Bag,
            ObjectId::Dustpan,
            ObjectId::Broom,
        ] {
            assert_eq!(ObjectId::from_name(id.name()), Some(id));
        }
        assert_eq!(ObjectId::from_name("table"), None);
        assert_eq!(ObjectId::from_name("Chair"), None);
    }
}
