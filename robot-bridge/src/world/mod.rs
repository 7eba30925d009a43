//! The simulated playpen: one shared world with every robot of the task.
//!
//! Top-down rigid-body physics (rapier2d) on the floor plane:
//! - a 6 x 5 m pen whose railings are static walls; the bridge also clips
//!   base motion so a robot's footprint keeps `railing_margin_m` from them;
//! - Spot-sized robots (1.1 x 0.5 m) whose bases follow their commanded
//!   velocities within the configured limits, and whose contacts are real:
//!   a robot pushes a chair or a bag and is stopped by the table;
//! - a chair (dynamic, floor friction as damping) that a grasping hand
//!   drags through a force- and torque-limited spring at its backrest: it
//!   keeps its angle to the hand while nothing resists more than the grip
//!   can hold, turns in the hand when it catches on something, jams against
//!   the table base and then holds back the robot holding it (its base and
//!   hand go no further from the chair than the stretch `CHAIR_HOLD_M` at
//!   which the grip pulls its hardest, while they may still turn, step
//!   aside along that limit or come back), and slips from the gripper only
//!   when something else stretches the spring past `CHAIR_SLIP_M`;
//! - a light, highly damped paper bag that the sweeper's broom head (a
//!   kinematic bar at the hand) pushes, and that a hand can carry and drop;
//! - a dustpan, with a small model of its own (top-down physics cannot
//!   express standing up): a rigid line of length `DUSTPAN_LEN_M` from its
//!   base on the floor to the handle's grip. While held, the base slides so
//!   the grip stays in the hand and the tilt follows the hand's height;
//!   it lies on its side, so the wrist must also roll it a quarter turn
//!   (`DUSTPAN_STAND_WRIST_DEG`, either way, measured from the wrist's
//!   heading along the handle); released with tilt >=
//!   `DUSTPAN_STAND_TILT_DEG` and that roll within `DUSTPAN_STAND_ROLL_DEG`
//!   it stands (handle top at full height), otherwise it falls flat. It has no collider: robots
//!   can drive over it.
//!
//! Everything is deterministic: the same seed and the same calls in the
//! same order give the same states (single-threaded rapier, seeded noise).
//!
//! Where things live (every public item is re-exported here):
//! - `pose`: [`Pose2`], [`wrap_angle`], [`integrate_twist`];
//! - `command`: the per-step command ([`Command`], [`HandPose`],
//!   [`Gripper`]) and the hand's ranges;
//! - `error`: [`WorldError`];
//! - `physics`: the rapier sets, collision groups and the physics step;
//! - `scene`: the pen and its objects ([`ObjectId`]), resets, placements;
//! - `motion`: commands, navigation ([`NavStatus`]), railing clipping
//!   ([`footprint_corners`]), driving the bases and hands;
//! - `grasp`: grasping, releasing, held objects following the hand;
//! - `chair`: the chair's grip spring;
//! - `dustpan`: the dustpan's model (standing, falling);
//! - `truth`: what robots sense of themselves and the objects' ground truth;
//! - `draw`: the boxes the renderer draws ([`DrawBox`], [`colours`]);
//! - this file: [`World`], its robots, time and stepping.
//!
//! `pose` and `command` depend on nothing else here (only nalgebra), so the
//! robots' clients can share them without the simulator.

mod chair;
mod command;
mod draw;
mod dustpan;
mod error;
mod grasp;
mod motion;
mod physics;
mod pose;
mod scene;
mod truth;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rapier2d::prelude::{ColliderHandle, RigidBodyHandle};
use shm_schemas::robots::{RobotEntry, Role};

use crate::config::{BridgeConfig, SceneKind};

pub use chair::{
    CHAIR_DAMPING_N_S_PER_M, CHAIR_GRASP_LOCAL, CHAIR_HALF_M, CHAIR_HOLD_M, CHAIR_MAX_FORCE_N,
    CHAIR_MAX_TORQUE_N_M, CHAIR_SLIP_M, CHAIR_SPRING_N_PER_M, CHAIR_TWIST_DAMPING,
    CHAIR_TWIST_N_M_PER_RAD,
};
pub use command::{Command, Gripper, HAND_X_RANGE, HAND_Y_RANGE, HAND_Z_RANGE, HandPose};
pub use draw::{DrawBox, Tag, colours};
pub use dustpan::{
    DUSTPAN_LEN_M, DUSTPAN_PAN_M, DUSTPAN_STAND_ROLL_DEG, DUSTPAN_STAND_TILT_DEG,
    DUSTPAN_STAND_WRIST_DEG,
};
pub use error::WorldError;
pub use grasp::{GRASP_HINT_RADIUS_M, GraspHint, GraspOutcome};
pub use motion::{CommandOutcome, NavStatus, clearance, footprint_corners, railing_fraction};
pub use pose::{Pose2, integrate_twist, wrap_angle};
pub use scene::{
    BAG_HALF_M, BROOM_HEAD_HALF_M, ObjectId, PEN_X_M, PEN_Y_M, ROBOT_HALF_M, TABLE_HALF_M,
};
pub use truth::{ObjectTruth, RobotObservation};

use dustpan::Dustpan;
use motion::{ActiveCommand, Navigation};
use physics::Physics;

#[derive(Debug)]
struct Robot {
    name: String,
    role: Role,
    body: RigidBodyHandle,
    hand: HandPose,
    hand_target: HandPose,
    gripper_open: bool,
    holding: Option<ObjectId>,
    command: Option<ActiveCommand>,
    nav: Option<Navigation>,
    nav_status: NavStatus,
    clipped_steps: u64,
    clipped_commands: u64,
    /// Physics steps whose base or hand motion a chair in hand held back.
    held_steps: u64,
    /// Whether this command's hold-back was reported as an event.
    held_reported: bool,
}

/// The playpen world.
#[derive(Debug)]
pub struct World {
    cfg: BridgeConfig,
    entries: Vec<RobotEntry>,
    scene: SceneKind,
    seed: u64,
    rng: ChaCha8Rng,
    time_s: f64,
    steps: u64,
    phys: Physics,
    robots: Vec<Robot>,
    chair: Option<RigidBodyHandle>,
    /// Holder, grasp point in the chair's frame, chair yaw minus wrist yaw.
    chair_grip: Option<(usize, [f64; 2], f64)>,
    bag: Option<RigidBodyHandle>,
    broom: Option<(RigidBodyHandle, ColliderHandle)>,
    dustpan: Option<Dustpan>,
    events: Vec<String>,
}

impl World {
    /// A world with the configured scene, seed and robots.
    pub fn new(cfg: BridgeConfig, robots: &[RobotEntry]) -> Self {
        let scene = cfg.scene;
        let seed = cfg.seed;
        let mut world = Self {
            phys: Physics::new(cfg.physics_dt()),
            cfg,
            entries: robots.to_vec(),
            scene,
            seed,
            rng: ChaCha8Rng::seed_from_u64(seed),
            time_s: 0.0,
            steps: 0,
            robots: Vec::new(),
            chair: None,
            chair_grip: None,
            bag: None,
            broom: None,
            dustpan: None,
            events: Vec::new(),
        };
        world.reset(scene, seed);
        world
    }

    /// The scene.
    pub fn scene(&self) -> SceneKind {
        self.scene
    }

    /// The configuration.
    pub fn config(&self) -> &BridgeConfig {
        &self.cfg
    }

    /// Simulated seconds since the last reset.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Physics steps since the last reset.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The seed of the last reset.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Robot names in config order.
    pub fn robot_names(&self) -> Vec<String> {
        self.robots.iter().map(|r| r.name.clone()).collect()
    }

    /// The index of robot `name`.
    pub fn robot_index(&self, name: &str) -> Result<usize, WorldError> {
        self.robots
            .iter()
            .position(|r| r.name == name)
            .ok_or_else(|| WorldError::UnknownRobot {
                name: name.to_owned(),
                known: self.robot_names().join(", "),
            })
    }

    /// A robot's body pose.
    pub fn robot_pose(&self, index: usize) -> Pose2 {
        self.phys.pose(self.robots[index].body)
    }

    /// The playpen position (x, y, z) of robot `index`'s hand.
    pub fn hand_world(&self, index: usize) -> [f64; 3] {
        let r = &self.robots[index];
        let p = self.robot_pose(index).apply(r.hand.x, r.hand.y);
        [p[0], p[1], r.hand.z]
    }

    fn hand_yaw_world(&self, index: usize) -> f64 {
        wrap_angle(self.robot_pose(index).yaw + self.robots[index].hand.yaw)
    }

    /// Robot `index`'s events since the last call (grasps slipping,
    /// objects released).
    pub fn take_events(&mut self, index: usize) -> Vec<String> {
        let prefix = format!("{}: ", self.robots[index].name);
        let (mine, others) = std::mem::take(&mut self.events)
            .into_iter()
            .partition(|e| e.starts_with(&prefix));
        self.events = others;
        mine
    }

    /// Records an event for whoever collects it; bounded, events nobody
    /// collects are dropped oldest first.
    fn push_event(&mut self, event: String) {
        if self.events.len() >= 64 {
            self.events.remove(0);
        }
        self.events.push(event);
    }

    /// Advances the world by one physics step.
    pub fn step(&mut self) {
        let dt = self.cfg.physics_dt();
        for i in 0..self.robots.len() {
            self.drive_robot(i, dt);
        }
        self.apply_chair_grip();
        self.place_broom();
        self.phys.step();
        self.time_s += dt;
        self.steps += 1;
        self.follow_hand_objects();
    }

    /// Advances until `t_s` of simulated time has passed.
    pub fn run_for(&mut self, t_s: f64) {
        let end = self.time_s + t_s - 1e-9;
        while self.time_s < end {
            self.step();
        }
    }
}
