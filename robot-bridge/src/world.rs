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
//!   the table base, and slips from the gripper when the spring is
//!   stretched past `CHAIR_SLIP_M`;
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

use nalgebra::{Point2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier2d::prelude::{
    CCDSolver, ColliderBuilder, ColliderHandle, ColliderSet, DefaultBroadPhase, Group,
    ImpulseJointSet, IntegrationParameters, InteractionGroups, InteractionTestMode, IslandManager,
    MultibodyJointSet, NarrowPhase, PhysicsPipeline, RigidBodyBuilder, RigidBodyHandle,
    RigidBodySet,
};
use shm_schemas::robots::{RobotEntry, Role};

use crate::config::{BridgeConfig, SceneKind, TablePlacement};

/// Pen size along x, metres.
pub const PEN_X_M: f64 = 6.0;
/// Pen size along y, metres.
pub const PEN_Y_M: f64 = 5.0;
/// Half length and half width of a robot's footprint, metres.
pub const ROBOT_HALF_M: [f64; 2] = [0.55, 0.25];
/// Hand x (forward of the body centre) range, metres.
pub const HAND_X_RANGE: [f64; 2] = [0.2, 1.3];
/// Hand y (left of the body centre) range, metres.
pub const HAND_Y_RANGE: [f64; 2] = [-0.6, 0.6];
/// Hand height range, metres.
pub const HAND_Z_RANGE: [f64; 2] = [0.0, 1.4];
/// Half size of the chair's footprint, metres.
pub const CHAIR_HALF_M: f64 = 0.25;
/// The chair's backrest (its grasp) in the chair's frame, metres.
pub const CHAIR_GRASP_LOCAL: [f64; 2] = [-0.22, 0.0];
/// Stiffness of the hand-chair spring, N/m.
pub const CHAIR_SPRING_N_PER_M: f64 = 800.0;
/// Damping of the hand-chair spring, N s/m.
pub const CHAIR_DAMPING_N_S_PER_M: f64 = 80.0;
/// Largest force the grip transmits, N.
pub const CHAIR_MAX_FORCE_N: f64 = 160.0;
/// Stiffness of the grip against twisting the chair, N m/rad.
pub const CHAIR_TWIST_N_M_PER_RAD: f64 = 150.0;
/// Damping of the grip against twisting, N m s/rad.
pub const CHAIR_TWIST_DAMPING: f64 = 15.0;
/// Largest torque the grip transmits, N m: beyond it the chair turns in
/// the hand (as when it catches on the table).
pub const CHAIR_MAX_TORQUE_N_M: f64 = 25.0;
/// Spring stretch at which the chair slips from the gripper, metres.
pub const CHAIR_SLIP_M: f64 = 0.3;
/// Half size of the table's footprint (the top and its base), metres.
pub const TABLE_HALF_M: [f64; 2] = [0.7, 0.4];
/// Half size of the paper bag, metres.
pub const BAG_HALF_M: [f64; 2] = [0.15, 0.1];
/// Half size of the broom head (thin along the hand's heading), metres.
pub const BROOM_HEAD_HALF_M: [f64; 2] = [0.04, 0.3];
/// Base-to-grip length of the dustpan (pan 0.25 m + handle 0.8 m).
pub const DUSTPAN_LEN_M: f64 = 1.05;
/// Length of the pan part of the dustpan.
pub const DUSTPAN_PAN_M: f64 = 0.25;
/// Least tilt from the floor at which a released dustpan stands, degrees.
pub const DUSTPAN_STAND_TILT_DEG: f64 = 75.0;
/// The lying dustpan rests on its side: to stand on its pan it must be
/// rolled a quarter turn (either way) about the handle, degrees.
pub const DUSTPAN_STAND_WRIST_DEG: f64 = 90.0;
/// Largest error from that quarter turn at which a released dustpan
/// stands, degrees.
pub const DUSTPAN_STAND_ROLL_DEG: f64 = 20.0;
/// How far from the hint a graspable part may be, metres.
pub const GRASP_HINT_RADIUS_M: f64 = 0.35;

pub use protocol::{Command, Gripper, HandPose, Pose2, wrap_angle};

/// Where to grasp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GraspHint {
    /// A playpen point (x, y, z), metres.
    Point([f64; 3]),
    /// A pixel of one of the robot's or the fixed cameras, resolved by the
    /// server through the renderer into the point it sees.
    Resolved {
        /// The point the pixel sees.
        point: [f64; 3],
        /// The object the pixel sees (none: floor, sky).
        object: Option<ObjectId>,
    },
}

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

/// A refused request; each names what was wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldError {
    /// No robot of that name.
    #[error("unknown robot {name:?}; this world has: {known}")]
    UnknownRobot {
        /// The requested name.
        name: String,
        /// Known names.
        known: String,
    },
    /// No object of that name in this scene.
    #[error("unknown object {name:?}; this scene has: {known}")]
    UnknownObject {
        /// The requested name.
        name: String,
        /// Known names.
        known: String,
    },
    /// A field's value is unusable.
    #[error("{field} = {value}: {reason}")]
    InvalidArgument {
        /// The field.
        field: String,
        /// Its value.
        value: String,
        /// What is allowed.
        reason: String,
    },
}

fn invalid_arg(field: &str, value: impl ToString, reason: impl ToString) -> WorldError {
    WorldError::InvalidArgument {
        field: field.to_owned(),
        value: value.to_string(),
        reason: reason.to_string(),
    }
}

/// What a grasp did.
#[derive(Debug, Clone, PartialEq)]
pub enum GraspOutcome {
    /// The hand holds the object.
    Grasped(ObjectId),
    /// Nothing was grasped, and why.
    Failed(String),
}

/// The state of a navigation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NavStatus {
    /// No navigation was asked for.
    #[default]
    Idle,
    /// Under way.
    Running,
    /// At the final waypoint.
    Arrived,
    /// No progress for `NAV_STALL_S`.
    Blocked,
    /// The timeout passed first.
    TimedOut,
    /// Stopped by `stop` or a command.
    Cancelled,
}

const NAV_STALL_S: f64 = 3.0;

#[derive(Debug, Clone)]
struct Navigation {
    waypoints: Vec<Pose2>,
    next: usize,
    deadline_s: f64,
    best_dist: f64,
    best_at_s: f64,
}

#[derive(Debug, Clone, Copy)]
struct ActiveCommand {
    vel: [f64; 3],
    until_s: f64,
}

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
}

#[derive(Debug, Clone, Copy)]
enum DustpanState {
    Lying,
    Standing,
    Held,
}

#[derive(Debug, Clone, Copy)]
struct Dustpan {
    base: [f64; 2],
    /// Direction of the handle from the base, radians.
    heading: f64,
    tilt: f64,
    /// Wrist yaw minus the handle's back-pointing heading, while held.
    roll: f64,
    state: DustpanState,
}

impl Dustpan {
    fn grip(&self) -> [f64; 3] {
        let (s, c) = self.heading.sin_cos();
        let r = DUSTPAN_LEN_M * self.tilt.cos();
        [
            self.base[0] + c * r,
            self.base[1] + s * r,
            DUSTPAN_LEN_M * self.tilt.sin() + 0.02,
        ]
    }
}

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
    /// Simulated time, seconds.
    pub time_s: f64,
}

/// What a command did.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandOutcome {
    /// Fraction of the commanded base motion the railings allow (1: all).
    pub allowed_fraction: f64,
    /// Events of the step (a grasp slipping, a release).
    pub events: Vec<String>,
}

/// One drawable box of the scene, for the renderer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrawBox {
    /// What it belongs to.
    pub tag: Tag,
    /// Centre (x, y, z), metres.
    pub centre: [f64; 3],
    /// Half extents along its own axes, metres.
    pub half: [f64; 3],
    /// Yaw about z, radians.
    pub yaw: f64,
    /// Pitch about its own y axis (positive tips +x up), radians.
    pub pitch: f64,
    /// Albedo, linear RGB in 0..=1.
    pub colour: [f64; 3],
}

/// What a drawn box belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tag {
    /// The railings.
    Railing,
    /// The table.
    Table,
    /// A task object.
    Object(ObjectId),
    /// A robot, by index.
    Robot(usize),
    /// A look-alike object outside the pen.
    Clutter,
}

/// Colours (linear RGB) of the scene; the reward server's colour models
/// in the task files are written against these.
pub mod colours {
    /// Spot yellow (hue ~49 degrees).
    pub const ROBOT: [f64; 3] = [0.95, 0.80, 0.10];
    /// Spot's legs.
    pub const ROBOT_LEGS: [f64; 3] = [0.12, 0.12, 0.12];
    /// The chair (blue, hue ~220 degrees).
    pub const CHAIR: [f64; 3] = [0.15, 0.32, 0.85];
    /// The paper bag (brown, hue ~30 degrees).
    pub const BAG: [f64; 3] = [0.62, 0.41, 0.18];
    /// The dustpan and its red broom handle (hue ~0 degrees).
    pub const DUSTPAN: [f64; 3] = [0.85, 0.08, 0.10];
    /// The sweeper's broom (green, hue ~140 degrees).
    pub const BROOM: [f64; 3] = [0.12, 0.45, 0.22];
    /// The table (near white, low saturation).
    pub const TABLE: [f64; 3] = [0.80, 0.80, 0.77];
    /// The railings.
    pub const RAILING: [f64; 3] = [0.30, 0.30, 0.32];
    /// The pen's floor.
    pub const FLOOR: [f64; 3] = [0.55, 0.57, 0.53];
    /// The floor outside the pen.
    pub const OUTSIDE: [f64; 3] = [0.42, 0.42, 0.42];
    /// What a ray that hits nothing sees.
    pub const SKY: [f64; 3] = [0.70, 0.78, 0.88];
}

struct Physics {
    pipeline: PhysicsPipeline,
    params: IntegrationParameters,
    islands: IslandManager,
    broad: DefaultBroadPhase,
    narrow: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    joints: ImpulseJointSet,
    multibody: MultibodyJointSet,
    ccd: CCDSolver,
}

impl std::fmt::Debug for Physics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Physics")
            .field("bodies", &self.bodies.len())
            .field("colliders", &self.colliders.len())
            .finish()
    }
}

impl Physics {
    fn new(dt: f64) -> Self {
        let params = IntegrationParameters {
            dt: dt as f32,
            ..IntegrationParameters::default()
        };
        Self {
            pipeline: PhysicsPipeline::new(),
            params,
            islands: IslandManager::new(),
            broad: DefaultBroadPhase::new(),
            narrow: NarrowPhase::new(),
            bodies: RigidBodySet::new(),
            colliders: ColliderSet::new(),
            joints: ImpulseJointSet::new(),
            multibody: MultibodyJointSet::new(),
            ccd: CCDSolver::new(),
        }
    }

    fn step(&mut self) {
        self.pipeline.step(
            &nalgebra::Vector2::zeros(),
            &self.params,
            &mut self.islands,
            &mut self.broad,
            &mut self.narrow,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.joints,
            &mut self.multibody,
            &mut self.ccd,
            &(),
            &(),
        );
    }

    fn pose(&self, h: RigidBodyHandle) -> Pose2 {
        Pose2::from_iso(self.bodies[h].position())
    }
}

const GROUP_ROBOT: Group = Group::GROUP_1;
const GROUP_CHAIR: Group = Group::GROUP_2;
const GROUP_BROOM: Group = Group::GROUP_3;
const GROUP_BAG: Group = Group::GROUP_4;
const GROUP_STATIC: Group = Group::GROUP_5;

fn groups(member: Group, filter: Group) -> InteractionGroups {
    InteractionGroups::new(member, filter, InteractionTestMode::And)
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

    fn objects(&self) -> Vec<ObjectId> {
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

    fn object_named(&self, name: &str) -> Result<ObjectId, WorldError> {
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

    /// A robot's body pose.
    pub fn robot_pose(&self, index: usize) -> Pose2 {
        self.phys.pose(self.robots[index].body)
    }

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
            time_s: self.time_s,
        }
    }

    /// Checks a command; every field is named when out of range.
    pub fn validate_command(&self, c: &Command) -> Result<(), WorldError> {
        let lin = self.cfg.max_speed_mps * self.cfg.control_dt_s * (1.0 + 1e-6);
        let ang = self.cfg.max_yaw_rate_rps * self.cfg.control_dt_s * (1.0 + 1e-6);
        let checks: [(&str, f64, f64, f64); 7] = [
            ("base_dx_m", c.base_dx_m, -lin, lin),
            ("base_dy_m", c.base_dy_m, -lin, lin),
            ("base_dyaw_rad", c.base_dyaw_rad, -ang, ang),
            ("hand_x_m", c.hand.x, HAND_X_RANGE[0], HAND_X_RANGE[1]),
            ("hand_y_m", c.hand.y, HAND_Y_RANGE[0], HAND_Y_RANGE[1]),
            ("hand_z_m", c.hand.z, HAND_Z_RANGE[0], HAND_Z_RANGE[1]),
            (
                "hand_yaw_rad",
                c.hand.yaw,
                -std::f64::consts::PI,
                std::f64::consts::PI,
            ),
        ];
        for (field, value, lo, hi) in checks {
            if !value.is_finite() {
                return Err(invalid_arg(field, value, "must be a finite number"));
            }
            if value < lo || value > hi {
                return Err(invalid_arg(
                    field,
                    value,
                    format!("must be within {lo:.4}..={hi:.4} for one control step"),
                ));
            }
        }
        Ok(())
    }

    /// Starts one control step of robot `index`; it runs for
    /// `control_dt_s` of simulated time as the world steps. Cancels a
    /// navigation under way.
    pub fn command(&mut self, index: usize, c: &Command) -> Result<CommandOutcome, WorldError> {
        self.validate_command(c)?;
        let dt = self.cfg.control_dt_s;
        let vel = [c.base_dx_m / dt, c.base_dy_m / dt, c.base_dyaw_rad / dt];
        let start = self.robot_pose(index);
        let allowed = self.allowed_fraction(start, vel, dt);
        let r = &mut self.robots[index];
        if r.nav.take().is_some() {
            r.nav_status = NavStatus::Cancelled;
        }
        if allowed < 1.0 {
            r.clipped_commands += 1;
        }
        r.command = Some(ActiveCommand {
            vel,
            until_s: self.time_s + dt - 1e-9,
        });
        r.hand_target = c.hand;
        let mut events = Vec::new();
        match c.gripper {
            Gripper::Keep => {}
            Gripper::Close => self.robots[index].gripper_open = false,
            Gripper::Open => {
                if let Some(event) = self.release(index) {
                    events.push(event);
                }
                self.robots[index].gripper_open = true;
            }
        }
        Ok(CommandOutcome {
            allowed_fraction: allowed,
            events,
        })
    }

    /// The largest fraction of a constant body twist held for `dt` that
    /// keeps the footprint `railing_margin_m` inside the pen (1: all).
    fn allowed_fraction(&self, start: Pose2, vel: [f64; 3], dt: f64) -> f64 {
        let at = |s: f64| integrate_twist(start, vel, dt * s);
        let ok =
            |s: f64| self.footprint_clear(at(s)) || self.clearance(at(s)) >= self.clearance(start);
        const SAMPLES: usize = 20;
        for k in 1..=SAMPLES {
            let s = k as f64 / SAMPLES as f64;
            if !ok(s) {
                let (mut lo, mut hi) = ((k - 1) as f64 / SAMPLES as f64, s);
                for _ in 0..12 {
                    let mid = 0.5 * (lo + hi);
                    if ok(mid) {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                return lo;
            }
        }
        1.0
    }

    /// Smallest distance from the footprint's corners to the railings.
    fn clearance(&self, pose: Pose2) -> f64 {
        footprint_corners(pose)
            .iter()
            .map(|[x, y]| x.min(PEN_X_M - x).min(*y).min(PEN_Y_M - y))
            .fold(f64::INFINITY, f64::min)
    }

    fn footprint_clear(&self, pose: Pose2) -> bool {
        self.clearance(pose) >= self.cfg.railing_margin_m
    }

    /// Starts a navigation through `waypoints` (the last one is the goal),
    /// executed by the bridge's own controller; `timeout_s` of simulated
    /// time at most.
    pub fn navigate(
        &mut self,
        index: usize,
        waypoints: &[Pose2],
        timeout_s: f64,
    ) -> Result<(), WorldError> {
        if waypoints.is_empty() {
            return Err(invalid_arg("waypoints", "[]", "at least one waypoint"));
        }
        if !(timeout_s.is_finite() && timeout_s > 0.0 && timeout_s <= 3600.0) {
            return Err(invalid_arg(
                "timeout_s",
                timeout_s,
                "must be within (0, 3600]",
            ));
        }
        for (i, w) in waypoints.iter().enumerate() {
            if !w.is_finite() {
                return Err(invalid_arg(
                    &format!("waypoints[{i}]"),
                    format!("({}, {}, {})", w.x, w.y, w.yaw),
                    "must be finite",
                ));
            }
            if !self.footprint_clear(*w) {
                return Err(invalid_arg(
                    &format!("waypoints[{i}]"),
                    format!("({:.3}, {:.3}, {:.3})", w.x, w.y, w.yaw),
                    "puts the robot's footprint into the railings",
                ));
            }
        }
        let now = self.time_s;
        let r = &mut self.robots[index];
        r.command = None;
        r.nav = Some(Navigation {
            waypoints: waypoints.to_vec(),
            next: 0,
            deadline_s: now + timeout_s,
            best_dist: f64::INFINITY,
            best_at_s: now,
        });
        r.nav_status = NavStatus::Running;
        Ok(())
    }

    /// Stops robot `index`: no motion, no navigation.
    pub fn stop(&mut self, index: usize) {
        let r = &mut self.robots[index];
        r.command = None;
        if r.nav.take().is_some() {
            r.nav_status = NavStatus::Cancelled;
        }
        r.hand_target = r.hand;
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

    /// The playpen position (x, y, z) of robot `index`'s hand.
    pub fn hand_world(&self, index: usize) -> [f64; 3] {
        let r = &self.robots[index];
        let p = self.robot_pose(index).apply(r.hand.x, r.hand.y);
        [p[0], p[1], r.hand.z]
    }

    fn hand_yaw_world(&self, index: usize) -> f64 {
        wrap_angle(self.robot_pose(index).yaw + self.robots[index].hand.yaw)
    }

    /// The graspable point of an object (x, y, z).
    fn grasp_point(&self, id: ObjectId) -> Option<[f64; 3]> {
        match id {
            ObjectId::Chair => self.chair.map(|h| {
                let p = self
                    .phys
                    .pose(h)
                    .apply(CHAIR_GRASP_LOCAL[0], CHAIR_GRASP_LOCAL[1]);
                [p[0], p[1], 0.85]
            }),
            ObjectId::Bag => self.bag.map(|h| {
                let p = self.phys.pose(h);
                [p.x, p.y, 0.25]
            }),
            ObjectId::Dustpan => self.dustpan.map(|d| d.grip()),
            ObjectId::Broom => self.broom.map(|(h, _)| {
                let p = self.phys.pose(h);
                [p.x, p.y, 0.3]
            }),
        }
    }

    /// Grasps near `hint` with robot `index`'s hand: the nearest graspable
    /// part within `GRASP_HINT_RADIUS_M` of the hint, if the arm reaches it.
    pub fn grasp(&mut self, index: usize, hint: GraspHint) -> Result<GraspOutcome, WorldError> {
        let (point, seen) = match hint {
            GraspHint::Point(p) => (p, None),
            GraspHint::Resolved { point, object } => (point, object),
        };
        for (axis, v) in ["x", "y", "z"].iter().zip(point) {
            if !v.is_finite() {
                return Err(invalid_arg(&format!("point.{axis}"), v, "must be finite"));
            }
        }
        if let Some(held) = self.robots[index].holding {
            return Ok(GraspOutcome::Failed(format!(
                "the hand already holds the {}; release it first",
                held.name()
            )));
        }
        let mut best: Option<(ObjectId, [f64; 3], f64)> = None;
        let held_by_other = |id: ObjectId| {
            self.robots
                .iter()
                .enumerate()
                .any(|(i, r)| i != index && r.holding == Some(id))
        };
        // The nearest part nobody else holds; a part another robot holds
        // is reported only when nothing else is there.
        let mut held_near = None;
        for id in self.objects() {
            if seen.is_some() && seen != Some(id) {
                continue;
            }
            let Some(g) = self.grasp_point(id) else {
                continue;
            };
            let d = ((g[0] - point[0]).powi(2) + (g[1] - point[1]).powi(2)).sqrt();
            let near = d <= GRASP_HINT_RADIUS_M || seen == Some(id);
            if held_by_other(id) {
                if near {
                    held_near = held_near.or(Some(id));
                }
                continue;
            }
            if near && best.is_none_or(|(_, _, bd)| d < bd) {
                best = Some((id, g, d));
            }
        }
        if best.is_none()
            && let Some(id) = held_near
            && let Some(other) = self.robots.iter().find(|r| r.holding == Some(id))
        {
            return Ok(GraspOutcome::Failed(format!(
                "the {} is held by {}",
                id.name(),
                other.name
            )));
        }
        let Some((id, g, _)) = best else {
            return Ok(GraspOutcome::Failed(format!(
                "no graspable part within {GRASP_HINT_RADIUS_M} m of ({:.2}, {:.2}, {:.2})",
                point[0], point[1], point[2]
            )));
        };
        let body = self.robot_pose(index);
        let local = body.inverse_apply(g[0], g[1]);
        let in_reach = (HAND_X_RANGE[0]..=HAND_X_RANGE[1]).contains(&local[0])
            && (HAND_Y_RANGE[0]..=HAND_Y_RANGE[1]).contains(&local[1])
            && (HAND_Z_RANGE[0]..=HAND_Z_RANGE[1]).contains(&g[2]);
        if !in_reach {
            return Ok(GraspOutcome::Failed(format!(
                "the {}'s graspable part is out of reach: ({:.2}, {:.2}) m in the body frame, the \
                 hand reaches x {:?}, y {:?}",
                id.name(),
                local[0],
                local[1],
                HAND_X_RANGE,
                HAND_Y_RANGE
            )));
        }
        let p = self.cfg.noise.grasp_failure_prob;
        if p > 0.0 && self.rng.random_bool(p) {
            return Ok(GraspOutcome::Failed(format!(
                "the gripper closed but slipped off the {}",
                id.name()
            )));
        }
        let hand = HandPose {
            x: local[0],
            y: local[1],
            z: g[2],
            yaw: self.robots[index].hand.yaw,
        };
        let r = &mut self.robots[index];
        r.hand = hand;
        r.hand_target = hand;
        r.gripper_open = false;
        r.holding = Some(id);
        match id {
            ObjectId::Chair => {
                if let Some(h) = self.chair {
                    let chair = self.phys.pose(h);
                    let twist = wrap_angle(chair.yaw - self.hand_yaw_world(index));
                    self.chair_grip = Some((index, chair.inverse_apply(g[0], g[1]), twist));
                }
            }
            ObjectId::Bag => {
                if let Some(h) = self.bag {
                    self.phys.bodies[h].set_enabled(false);
                }
            }
            ObjectId::Dustpan => {
                if let Some(d) = &mut self.dustpan {
                    d.state = DustpanState::Held;
                }
            }
            ObjectId::Broom => self.place_broom(),
        }
        Ok(GraspOutcome::Grasped(id))
    }

    /// Opens robot `index`'s hand; says what happened to what it held.
    pub fn release(&mut self, index: usize) -> Option<String> {
        let id = self.robots[index].holding.take()?;
        self.robots[index].gripper_open = true;
        let hand = self.hand_world(index);
        let event = match id {
            ObjectId::Chair => {
                self.chair_grip = None;
                "released the chair".to_owned()
            }
            ObjectId::Bag => {
                if let Some(h) = self.bag {
                    let x = hand[0].clamp(BAG_HALF_M[0] + 0.02, PEN_X_M - BAG_HALF_M[0] - 0.02);
                    let y = hand[1].clamp(BAG_HALF_M[0] + 0.02, PEN_Y_M - BAG_HALF_M[0] - 0.02);
                    let yaw = self.hand_yaw_world(index);
                    let body = &mut self.phys.bodies[h];
                    body.set_enabled(true);
                    body.set_position(Pose2::new(x, y, yaw).iso(), true);
                    body.set_linvel(Vector2::zeros(), true);
                    body.set_angvel(0.0, true);
                }
                format!("dropped the bag at ({:.2}, {:.2})", hand[0], hand[1])
            }
            ObjectId::Dustpan => {
                let Some(d) = &mut self.dustpan else {
                    return None;
                };
                let roll_error = (d.roll.abs().to_degrees() - DUSTPAN_STAND_WRIST_DEG).abs();
                let stands = d.tilt.to_degrees() >= DUSTPAN_STAND_TILT_DEG
                    && roll_error <= DUSTPAN_STAND_ROLL_DEG;
                let (tilt, roll) = (d.tilt.to_degrees(), d.roll.to_degrees());
                if stands {
                    d.state = DustpanState::Standing;
                    d.tilt = std::f64::consts::FRAC_PI_2;
                    format!(
                        "the dustpan stands (released at tilt {tilt:.0} deg, roll {roll:.0} deg)"
                    )
                } else {
                    d.state = DustpanState::Lying;
                    d.tilt = 0.0;
                    format!("the dustpan fell (released at tilt {tilt:.0} deg, roll {roll:.0} deg)")
                }
            }
            ObjectId::Broom => "dropped the broom".to_owned(),
        };
        Some(event)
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

    fn drive_robot(&mut self, i: usize, dt: f64) {
        let pose = self.robot_pose(i);
        let now = self.time_s;
        let (vmax, wmax) = (self.cfg.max_speed_mps, self.cfg.max_yaw_rate_rps);
        let mut vel = [0.0; 3];
        let r = &mut self.robots[i];
        if let Some(nav) = &mut r.nav {
            match nav_velocity(pose, nav, now, vmax, wmax) {
                Ok(v) => vel = v,
                Err(status) => {
                    r.nav = None;
                    r.nav_status = status;
                }
            }
        } else if let Some(c) = r.command {
            if now < c.until_s {
                vel = c.vel;
            } else {
                r.command = None;
            }
        }
        vel[0] = vel[0].clamp(-vmax, vmax);
        vel[1] = vel[1].clamp(-vmax, vmax);
        vel[2] = vel[2].clamp(-wmax, wmax);
        let allowed = if vel == [0.0; 3] {
            1.0
        } else {
            self.allowed_fraction(pose, vel, dt)
        };
        if allowed < 1.0 {
            self.robots[i].clipped_steps += 1;
        }
        let (s, c) = pose.yaw.sin_cos();
        let (vx, vy) = (vel[0] * allowed, vel[1] * allowed);
        let world_v = Vector2::new((c * vx - s * vy) as f32, (s * vx + c * vy) as f32);
        let body = &mut self.phys.bodies[self.robots[i].body];
        body.set_linvel(world_v, true);
        body.set_angvel((vel[2] * allowed) as f32, true);
        // The hand moves towards its target at the hand's speed limit.
        let r = &mut self.robots[i];
        let step = self.cfg.max_hand_speed_mps * dt;
        let d = [
            r.hand_target.x - r.hand.x,
            r.hand_target.y - r.hand.y,
            r.hand_target.z - r.hand.z,
        ];
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let k = if n > step { step / n } else { 1.0 };
        r.hand.x += d[0] * k;
        r.hand.y += d[1] * k;
        r.hand.z += d[2] * k;
        let dyaw = wrap_angle(r.hand_target.yaw - r.hand.yaw);
        r.hand.yaw = wrap_angle(r.hand.yaw + dyaw.clamp(-3.0 * dt, 3.0 * dt));
    }

    fn apply_chair_grip(&mut self) {
        let Some(h) = self.chair else { return };
        // User forces persist in rapier until reset: clear last step's grip
        // force first, so a released chair is not pushed on for ever.
        self.phys.bodies[h].reset_forces(true);
        let Some((robot, local, twist)) = self.chair_grip else {
            return;
        };
        let hand = self.hand_world(robot);
        let wrist = self.hand_yaw_world(robot);
        let (hand_vel, hand_angvel) = {
            let body = &self.phys.bodies[self.robots[robot].body];
            (
                body.velocity_at_point(&Point2::new(hand[0] as f32, hand[1] as f32)),
                body.angvel() as f64,
            )
        };
        let chair = &mut self.phys.bodies[h];
        let g = Pose2::from_iso(chair.position()).apply(local[0], local[1]);
        let gp = Point2::new(g[0] as f32, g[1] as f32);
        let delta = [hand[0] - g[0], hand[1] - g[1]];
        let stretch = (delta[0] * delta[0] + delta[1] * delta[1]).sqrt();
        if stretch > CHAIR_SLIP_M {
            self.chair_grip = None;
            let r = &mut self.robots[robot];
            r.holding = None;
            r.gripper_open = true;
            let event = format!(
                "{}: the chair slipped from the gripper (pulled {:.2} m from the grasp)",
                r.name, stretch
            );
            // Bounded: events nobody collects are dropped oldest first.
            if self.events.len() >= 64 {
                self.events.remove(0);
            }
            self.events.push(event);
            return;
        }
        let rel = hand_vel - chair.velocity_at_point(&gp);
        let mut f = [
            CHAIR_SPRING_N_PER_M * delta[0] + CHAIR_DAMPING_N_S_PER_M * rel.x as f64,
            CHAIR_SPRING_N_PER_M * delta[1] + CHAIR_DAMPING_N_S_PER_M * rel.y as f64,
        ];
        let n = (f[0] * f[0] + f[1] * f[1]).sqrt();
        if n > CHAIR_MAX_FORCE_N {
            f = [f[0] * CHAIR_MAX_FORCE_N / n, f[1] * CHAIR_MAX_FORCE_N / n];
        }
        chair.add_force_at_point(Vector2::new(f[0] as f32, f[1] as f32), gp, true);
        let yaw = chair.rotation().angle() as f64;
        let torque = CHAIR_TWIST_N_M_PER_RAD * wrap_angle(wrist + twist - yaw)
            + CHAIR_TWIST_DAMPING * (hand_angvel - chair.angvel() as f64);
        let torque = torque.clamp(-CHAIR_MAX_TORQUE_N_M, CHAIR_MAX_TORQUE_N_M);
        chair.add_torque(torque as f32, true);
    }

    /// The broom head sits on the floor under the sweeper's hand, across
    /// the hand's heading.
    fn place_broom(&mut self) {
        let Some((h, _)) = self.broom else { return };
        let Some(holder) = self
            .robots
            .iter()
            .position(|r| r.holding == Some(ObjectId::Broom))
        else {
            return;
        };
        let hand = self.hand_world(holder);
        // The broom's head slides along a railing rather than through it.
        let inset = BROOM_HEAD_HALF_M[1] + 0.05;
        let pose = Pose2::new(
            hand[0].clamp(inset, PEN_X_M - inset),
            hand[1].clamp(inset, PEN_Y_M - inset),
            self.hand_yaw_world(holder),
        );
        let body = &mut self.phys.bodies[h];
        if self.steps == 0 {
            body.set_position(pose.iso(), true);
        }
        body.set_next_kinematic_position(pose.iso());
    }

    fn follow_hand_objects(&mut self) {
        for i in 0..self.robots.len() {
            if self.robots[i].holding != Some(ObjectId::Dustpan) {
                continue;
            }
            let hand = self.hand_world(i);
            let wrist = self.hand_yaw_world(i);
            let Some(d) = &mut self.dustpan else { continue };
            let h = hand[2].clamp(0.02, DUSTPAN_LEN_M);
            let reach = (DUSTPAN_LEN_M * DUSTPAN_LEN_M - h * h).max(0.0).sqrt();
            let v = [hand[0] - d.base[0], hand[1] - d.base[1]];
            if (v[0] * v[0] + v[1] * v[1]).sqrt() > 1e-6 {
                d.heading = v[1].atan2(v[0]);
            }
            let (s, c) = d.heading.sin_cos();
            d.base = [hand[0] - c * reach, hand[1] - s * reach];
            d.tilt = (h / DUSTPAN_LEN_M).asin();
            d.roll = wrap_angle(wrist - (d.heading + std::f64::consts::PI));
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

    /// Every box to draw, with objects placed at `overrides` where given
    /// (goal images are drawn without moving anything).
    pub fn draw_boxes(&self, overrides: &[(ObjectId, Pose2)]) -> Vec<DrawBox> {
        let mut out = Vec::new();
        let over = |id: ObjectId| overrides.iter().find(|(o, _)| *o == id).map(|(_, p)| *p);
        // Railings: a top rail, a kick board and posts every metre.
        let rail = |out: &mut Vec<DrawBox>, centre: [f64; 2], len: f64, along_x: bool| {
            let (hx, hy) = if along_x {
                (len / 2.0, 0.03)
            } else {
                (0.03, len / 2.0)
            };
            for (z, hz) in [(0.85, 0.04), (0.15, 0.1)] {
                out.push(DrawBox {
                    tag: Tag::Railing,
                    centre: [centre[0], centre[1], z],
                    half: [hx, hy, hz],
                    yaw: 0.0,
                    pitch: 0.0,
                    colour: colours::RAILING,
                });
            }
        };
        rail(&mut out, [PEN_X_M / 2.0, -0.03], PEN_X_M, true);
        rail(&mut out, [PEN_X_M / 2.0, PEN_Y_M + 0.03], PEN_X_M, true);
        rail(&mut out, [-0.03, PEN_Y_M / 2.0], PEN_Y_M, false);
        rail(&mut out, [PEN_X_M + 0.03, PEN_Y_M / 2.0], PEN_Y_M, false);
        for k in 0..=6 {
            for (x, y) in [(k as f64, -0.03), (k as f64, PEN_Y_M + 0.03)] {
                out.push(post(x, y));
            }
        }
        for k in 1..5 {
            for (x, y) in [(-0.03, k as f64), (PEN_X_M + 0.03, k as f64)] {
                out.push(post(x, y));
            }
        }
        if let Some(c) = self.table_centre() {
            out.push(DrawBox {
                tag: Tag::Table,
                centre: [c[0], c[1], 0.74],
                half: [TABLE_HALF_M[0], TABLE_HALF_M[1], 0.025],
                yaw: 0.0,
                pitch: 0.0,
                colour: colours::TABLE,
            });
            for (sx, sy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
                out.push(DrawBox {
                    tag: Tag::Table,
                    centre: [
                        c[0] + sx * (TABLE_HALF_M[0] - 0.05),
                        c[1] + sy * (TABLE_HALF_M[1] - 0.05),
                        0.36,
                    ],
                    half: [0.025, 0.025, 0.36],
                    yaw: 0.0,
                    pitch: 0.0,
                    colour: colours::TABLE,
                });
            }
        }
        if let Some(h) = self.chair {
            let pose = over(ObjectId::Chair).unwrap_or_else(|| self.phys.pose(h));
            chair_boxes(&mut out, pose);
        }
        if let Some(h) = self.bag {
            let truth = self.ground_truth();
            let bag = truth.iter().find(|o| o.id == ObjectId::Bag);
            let (pose, z) = match (over(ObjectId::Bag), bag) {
                (Some(p), _) => (p, 0.125),
                (None, Some(b)) if b.held_by.is_some() => {
                    (b.pose, (b.part_height_m - 0.15).max(0.125))
                }
                _ => (self.phys.pose(h), 0.125),
            };
            out.push(DrawBox {
                tag: Tag::Object(ObjectId::Bag),
                centre: [pose.x, pose.y, z],
                half: [BAG_HALF_M[0], BAG_HALF_M[1], 0.125],
                yaw: pose.yaw,
                pitch: 0.0,
                colour: colours::BAG,
            });
        }
        if let Some(d) = &self.dustpan {
            let d = match over(ObjectId::Dustpan) {
                Some(p) => Dustpan {
                    base: [p.x, p.y],
                    heading: p.yaw,
                    tilt: std::f64::consts::FRAC_PI_2,
                    roll: 0.0,
                    state: DustpanState::Standing,
                },
                None => *d,
            };
            dustpan_boxes(&mut out, &d);
        }
        if let Some((h, _)) = self.broom {
            let head = self.phys.pose(h);
            out.push(DrawBox {
                tag: Tag::Object(ObjectId::Broom),
                centre: [head.x, head.y, 0.05],
                half: [BROOM_HEAD_HALF_M[0], BROOM_HEAD_HALF_M[1], 0.05],
                yaw: head.yaw,
                pitch: 0.0,
                colour: colours::BROOM,
            });
            if let Some(i) = self
                .robots
                .iter()
                .position(|r| r.holding == Some(ObjectId::Broom))
            {
                let hand = self.hand_world(i);
                let top = [hand[0], hand[1], hand[2].max(0.3)];
                out.push(DrawBox {
                    tag: Tag::Object(ObjectId::Broom),
                    centre: [top[0], top[1], (top[2] + 0.1) / 2.0],
                    half: [0.015, 0.015, (top[2] - 0.1) / 2.0],
                    yaw: 0.0,
                    pitch: 0.0,
                    colour: colours::BROOM,
                });
            }
        }
        if self.cfg.noise.robots_occlude {
            for i in 0..self.robots.len() {
                self.robot_boxes(&mut out, i);
            }
        }
        if self.cfg.noise.clutter {
            clutter_boxes(&mut out);
        }
        out
    }

    fn robot_boxes(&self, out: &mut Vec<DrawBox>, i: usize) {
        let pose = self.robot_pose(i);
        let tag = Tag::Robot(i);
        let at = |bx: f64, by: f64| pose.apply(bx, by);
        let c = at(0.0, 0.0);
        out.push(DrawBox {
            tag,
            centre: [c[0], c[1], 0.5],
            half: [ROBOT_HALF_M[0], ROBOT_HALF_M[1] - 0.05, 0.12],
            yaw: pose.yaw,
            pitch: 0.0,
            colour: colours::ROBOT,
        });
        for (lx, ly) in [(0.4, 0.17), (0.4, -0.17), (-0.4, 0.17), (-0.4, -0.17)] {
            let p = at(lx, ly);
            out.push(DrawBox {
                tag,
                centre: [p[0], p[1], 0.19],
                half: [0.04, 0.04, 0.19],
                yaw: pose.yaw,
                pitch: 0.0,
                colour: colours::ROBOT_LEGS,
            });
        }
        // The arm: a bar from the shoulder to the hand, and the gripper.
        let r = &self.robots[i];
        let shoulder = [0.3, 0.0, 0.65];
        let hand = [r.hand.x, r.hand.y, r.hand.z];
        let d = [
            hand[0] - shoulder[0],
            hand[1] - shoulder[1],
            hand[2] - shoulder[2],
        ];
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-3);
        let mid = at((shoulder[0] + hand[0]) / 2.0, (shoulder[1] + hand[1]) / 2.0);
        let yaw_local = d[1].atan2(d[0]);
        let pitch = (d[2] / len).asin();
        out.push(DrawBox {
            tag,
            centre: [mid[0], mid[1], (shoulder[2] + hand[2]) / 2.0],
            half: [len / 2.0, 0.035, 0.035],
            yaw: pose.yaw + yaw_local,
            pitch,
            colour: colours::ROBOT_LEGS,
        });
        let h = at(hand[0], hand[1]);
        out.push(DrawBox {
            tag,
            centre: [h[0], h[1], hand[2]],
            half: [0.06, 0.04, 0.04],
            yaw: pose.yaw + r.hand.yaw,
            pitch: 0.0,
            colour: colours::ROBOT_LEGS,
        });
    }
}

fn post(x: f64, y: f64) -> DrawBox {
    DrawBox {
        tag: Tag::Railing,
        centre: [x, y, 0.45],
        half: [0.03, 0.03, 0.45],
        yaw: 0.0,
        pitch: 0.0,
        colour: colours::RAILING,
    }
}

fn chair_boxes(out: &mut Vec<DrawBox>, pose: Pose2) {
    let tag = Tag::Object(ObjectId::Chair);
    let at = |bx: f64, by: f64| pose.apply(bx, by);
    let seat = at(0.0, 0.0);
    out.push(DrawBox {
        tag,
        centre: [seat[0], seat[1], 0.45],
        half: [CHAIR_HALF_M - 0.02, CHAIR_HALF_M - 0.02, 0.03],
        yaw: pose.yaw,
        pitch: 0.0,
        colour: colours::CHAIR,
    });
    let back = at(CHAIR_GRASP_LOCAL[0], 0.0);
    out.push(DrawBox {
        tag,
        centre: [back[0], back[1], 0.68],
        half: [0.025, CHAIR_HALF_M - 0.02, 0.22],
        yaw: pose.yaw,
        pitch: 0.0,
        colour: colours::CHAIR,
    });
    for (lx, ly) in [(0.2, 0.2), (0.2, -0.2), (-0.2, 0.2), (-0.2, -0.2)] {
        let p = at(lx, ly);
        out.push(DrawBox {
            tag,
            centre: [p[0], p[1], 0.21],
            half: [0.02, 0.02, 0.21],
            yaw: pose.yaw,
            pitch: 0.0,
            colour: colours::CHAIR,
        });
    }
}

fn dustpan_boxes(out: &mut Vec<DrawBox>, d: &Dustpan) {
    let tag = Tag::Object(ObjectId::Dustpan);
    let (s, c) = d.heading.sin_cos();
    let (st, ct) = d.tilt.sin_cos();
    let along = |l: f64| {
        [
            d.base[0] + c * ct * l,
            d.base[1] + s * ct * l,
            st * l + 0.015,
        ]
    };
    let pan = along(DUSTPAN_PAN_M / 2.0);
    out.push(DrawBox {
        tag,
        centre: pan,
        half: [DUSTPAN_PAN_M / 2.0, 0.15, 0.015],
        yaw: d.heading,
        pitch: d.tilt,
        colour: colours::DUSTPAN,
    });
    let handle_len = DUSTPAN_LEN_M - DUSTPAN_PAN_M;
    let handle = along(DUSTPAN_PAN_M + handle_len / 2.0);
    out.push(DrawBox {
        tag,
        centre: handle,
        half: [handle_len / 2.0, 0.02, 0.02],
        yaw: d.heading,
        pitch: d.tilt,
        colour: colours::DUSTPAN,
    });
}

fn clutter_boxes(out: &mut Vec<DrawBox>) {
    for (centre, half, colour) in [
        ([3.0, 6.2, 0.3], [0.3, 0.3, 0.3], colours::CHAIR),
        ([-1.0, 3.5, 0.15], [0.2, 0.15, 0.15], colours::BAG),
        ([7.0, 2.0, 0.05], [0.5, 0.03, 0.03], colours::DUSTPAN),
        ([1.5, 6.0, 0.15], [0.15, 0.1, 0.15], colours::BAG),
    ] {
        out.push(DrawBox {
            tag: Tag::Clutter,
            centre,
            half,
            yaw: 0.3,
            pitch: 0.0,
            colour,
        });
    }
}

/// The footprint's corners at `pose`.
pub fn footprint_corners(pose: Pose2) -> [[f64; 2]; 4] {
    let [hx, hy] = ROBOT_HALF_M;
    [
        pose.apply(hx, hy),
        pose.apply(hx, -hy),
        pose.apply(-hx, hy),
        pose.apply(-hx, -hy),
    ]
}

/// The pose after holding body twist `vel` (vx, vy, omega) for `t` seconds.
pub fn integrate_twist(start: Pose2, vel: [f64; 3], t: f64) -> Pose2 {
    const N: usize = 8;
    let h = t / N as f64;
    let mut p = start;
    for _ in 0..N {
        let mid_yaw = p.yaw + 0.5 * vel[2] * h;
        let (s, c) = mid_yaw.sin_cos();
        p.x += (c * vel[0] - s * vel[1]) * h;
        p.y += (s * vel[0] + c * vel[1]) * h;
        p.yaw += vel[2] * h;
    }
    p.yaw = wrap_angle(p.yaw);
    p
}

/// The navigation controller: body-frame velocity towards the current
/// waypoint, or the navigation's end state.
fn nav_velocity(
    pose: Pose2,
    nav: &mut Navigation,
    now: f64,
    vmax: f64,
    wmax: f64,
) -> Result<[f64; 3], NavStatus> {
    if now > nav.deadline_s {
        return Err(NavStatus::TimedOut);
    }
    loop {
        let w = nav.waypoints[nav.next];
        let last = nav.next + 1 == nav.waypoints.len();
        let local = pose.inverse_apply(w.x, w.y);
        let dist = (local[0] * local[0] + local[1] * local[1]).sqrt();
        let dyaw = wrap_angle(w.yaw - pose.yaw);
        let (pos_tol, yaw_tol) = if last { (0.03, 0.05) } else { (0.12, 0.3) };
        if dist < pos_tol && dyaw.abs() < yaw_tol {
            if last {
                return Err(NavStatus::Arrived);
            }
            nav.next += 1;
            nav.best_dist = f64::INFINITY;
            nav.best_at_s = now;
            continue;
        }
        let progress = dist + 0.3 * dyaw.abs();
        if progress < nav.best_dist - 0.01 {
            nav.best_dist = progress;
            nav.best_at_s = now;
        } else if now - nav.best_at_s > NAV_STALL_S {
            return Err(NavStatus::Blocked);
        }
        let gain = 1.5;
        let mut vx = gain * local[0];
        let mut vy = gain * local[1];
        let n = (vx * vx + vy * vy).sqrt();
        if n > vmax {
            vx *= vmax / n;
            vy *= vmax / n;
        }
        let w = (2.0 * dyaw).clamp(-wmax, wmax);
        return Ok([vx, vy, w]);
    }
}
