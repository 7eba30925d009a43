//! The episode loop of the paper's Algorithm 1, against the robot bridge
//! and the reward server:
//!
//! 1. estimate the object from the cameras (reward server, never ground
//!    truth), plan to a pre-grasp pose (RRT* over the collision map),
//!    navigate, grasp with retries (auto-nav / auto-grasp);
//! 2. run H steps of prior + policy control, each base command checked by
//!    the safety layer, each step's reward from the reward server, each
//!    transition published with its provenance;
//! 3. stop early on success, release, and after K episodes switch the goal
//!    (goal-cycles); in sweeping, ask the resetting robot to put the bag
//!    back once it is in the target.
//!
//! Rewards are never made up: a step whose reward cannot be had after the
//! configured retries ends the episode, the transition before it is sent
//! marked truncated, and that step is not sent at all.

use std::time::Duration;

use learner::frames::{FrameGeometry, FrameStacker};
use learner::nets::encoder::ObsBatch;
use nalgebra::{Isometry2, Vector2};
use parry2d::shape::Cuboid;
use protocol::pb::reward as rpb;
use protocol::pb::robot as bpb;
use protocol::robot::{Playpen, Robot};
use protocol::{Command, Gripper, HandPose, Pose2};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use shm_schemas::{
    Controller, CycleChannel, CycleKind, CycleMessage, FrameSource, TransitionFlags,
    TransitionHeader, TransitionPublisher, TransitionSendError, Transport,
};

use crate::chair_prior::{BaseLimits, ChairPrior};
use crate::config::{ActorConfig, EpisodeControl};
use crate::control::{GoalCycle, compose};
use crate::planning::{CollisionMap, Obstacle, RrtSettings, rrt_star};
use crate::safety::{BaseCommand, SafetyLayer};
use crate::synthetic::ActingPolicy;

/// Which task the robot practises.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskKind {
    /// Chair moving (either table placement).
    Chair,
    /// Dustpan stand-up.
    Dustpan,
    /// Sweeping.
    Sweep,
}

impl TaskKind {
    /// The task of a `[task] name` (`chair-*`, `dustpan-*`, `sweep*`).
    pub fn from_task_name(name: &str) -> Option<Self> {
        if name.starts_with("chair") {
            Some(Self::Chair)
        } else if name.starts_with("dustpan") {
            Some(Self::Dustpan)
        } else if name.starts_with("sweep") {
            Some(Self::Sweep)
        } else {
            None
        }
    }

    /// Its name for the reward server.
    pub fn reward_name(self) -> &'static str {
        match self {
            Self::Chair => "chair",
            Self::Dustpan => "dustpan",
            Self::Sweep => "sweep",
        }
    }

    /// The object the robot handles.
    pub fn object(self) -> &'static str {
        match self {
            Self::Chair => "chair",
            Self::Dustpan => "dustpan",
            Self::Sweep => "bag",
        }
    }
}

/// Length of the state observation vector (see [`observation`]).
pub const STATE_DIM: usize = 18;

/// Why the loop stopped before its end.
#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    /// SIGINT/SIGTERM arrived.
    #[error("stopped by a signal")]
    Stopped,
    /// The robot bridge failed a call.
    #[error("robot bridge at {addr}: {message}")]
    Bridge {
        /// Its address.
        addr: String,
        /// What failed.
        message: String,
    },
    /// The reward server refused a request as malformed (a bug, not an
    /// outage).
    #[error("reward server at {addr} refused the request: {message}")]
    RewardRefused {
        /// Its address.
        addr: String,
        /// Its message.
        message: String,
    },
    /// The learner transport failed.
    #[error(transparent)]
    Transport(#[from] TransitionSendError),
}

/// What the reward server made of one moment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Seen {
    /// The object's state, when a detection was accepted.
    pub state: Option<rpb::ObjectState>,
    /// The step's reward (only with a state).
    pub reward: Option<f64>,
    /// The step meets the task's success condition.
    pub success: bool,
}

/// The connections of one actor: its robot, the fixed camera, the reward
/// server, each named by address in every error.
#[derive(Debug)]
pub struct Links {
    rt: tokio::runtime::Runtime,
    /// This actor's robot.
    pub robot: Robot,
    pen: Playpen,
    reward: protocol::reward::RewardClient,
    /// The bridge's address.
    pub bridge_addr: String,
    /// The reward server's address.
    pub reward_addr: String,
    attempts: u32,
    backoff: Duration,
}

fn bridge_err(addr: &str, e: impl std::fmt::Display) -> LoopError {
    // Shutting down: a call cut short by the stop is not a failure.
    if shm_schemas::signal::termination_requested() {
        return LoopError::Stopped;
    }
    LoopError::Bridge {
        addr: addr.to_owned(),
        message: e.to_string(),
    }
}

/// Appends an image's RGB bytes, which must have the layout's size.
fn push_rgb(
    set: &mut Vec<u8>,
    image: &bpb::RgbdImage,
    source: &learner::frames::SourceSlice,
    addr: &str,
) -> Result<(), LoopError> {
    let bytes = source.width * source.height * source.channels;
    if image.rgb.len() != bytes {
        return Err(bridge_err(
            addr,
            format!(
                "{} image of {}x{} ({} bytes), the layout needs {}x{} RGB",
                image.camera,
                image.width,
                image.height,
                image.rgb.len(),
                source.width,
                source.height
            ),
        ));
    }
    set.extend_from_slice(&image.rgb);
    Ok(())
}

impl Links {
    /// Connects to the bridge and the reward server, retrying every second
    /// (saying so) until both answer or a signal arrives.
    pub fn connect(
        transport: &Transport,
        cfg: &ActorConfig,
        robot_name: &str,
    ) -> Result<Self, LoopError> {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| bridge_err(&cfg.bridge, e))?;
        let mut said = false;
        loop {
            let robot = rt.block_on(Robot::connect(&cfg.bridge, robot_name));
            let pen = rt.block_on(Playpen::connect(&cfg.bridge));
            // The reward server is reached lazily: an outage is handled
            // per call (pause, retry, truncate), never by guessing.
            let _runtime = rt.enter();
            let reward = protocol::channel::endpoint(&cfg.reward, "http")
                .map(|e| e.connect_timeout(Duration::from_secs(2)).connect_lazy())
                .map_err(|e| format!("reward = {:?}: {}", cfg.reward, e.source));
            match (robot, pen, reward) {
                (Ok(robot), Ok(pen), Ok(channel)) => {
                    return Ok(Self {
                        rt,
                        robot,
                        pen,
                        reward: protocol::reward::client(channel),
                        bridge_addr: cfg.bridge.clone(),
                        reward_addr: cfg.reward.clone(),
                        attempts: cfg.reward_attempts,
                        backoff: Duration::from_millis(cfg.reward_backoff_ms),
                    });
                }
                (Err(protocol::robot::BridgeError::Status(s)), _, _)
                    if s.code() == tonic::Code::NotFound =>
                {
                    return Err(bridge_err(&cfg.bridge, s.message()));
                }
                (_, _, Err(e)) => {
                    return Err(LoopError::RewardRefused {
                        addr: cfg.reward.clone(),
                        message: e,
                    });
                }
                (robot, _, reward) => {
                    if !said {
                        if let Err(e) = robot {
                            tracing::warn!("robot bridge at {} not reachable yet: {e}", cfg.bridge);
                        }
                        if let Err(e) = reward {
                            tracing::warn!(
                                "reward server at {} not reachable yet: {e}",
                                cfg.reward
                            );
                        }
                        said = true;
                    }
                    if !transport.wait(Duration::from_secs(1)) {
                        return Err(LoopError::Stopped);
                    }
                }
            }
        }
    }

    /// Runs a future on this actor's runtime.
    pub fn block<F: std::future::Future>(&self, f: F) -> F::Output {
        self.rt.block_on(f)
    }

    /// Runs a bridge or reward call, giving up on it when SIGINT/SIGTERM
    /// arrives (a navigation may take a while).
    fn call<T, E: std::fmt::Display>(
        rt: &tokio::runtime::Runtime,
        addr: &str,
        f: impl std::future::Future<Output = Result<T, E>>,
    ) -> Result<T, LoopError> {
        rt.block_on(async {
            tokio::pin!(f);
            loop {
                tokio::select! {
                    r = &mut f => return r.map_err(|e| bridge_err(addr, e)),
                    _ = tokio::time::sleep(Duration::from_millis(50)) => {
                        if shm_schemas::signal::termination_requested() {
                            return Err(LoopError::Stopped);
                        }
                    }
                }
            }
        })
    }

    /// The robot's state.
    pub fn observe(&mut self) -> Result<bpb::Observation, LoopError> {
        Self::call(&self.rt, &self.bridge_addr, self.robot.observe(false))
    }

    /// Another robot's body pose (to plan around it).
    pub fn other_pose(&mut self, name: &str) -> Result<Pose2, LoopError> {
        let mut other = self.robot.peer(name);
        let obs = Self::call(&self.rt, &self.bridge_addr, other.observe(false))?;
        Ok(body_of(&obs))
    }

    /// Plans with RRT* over `map` from where the robot is to `goal` and
    /// walks the path; `false` when no path was found or the walk did not
    /// arrive. A start inside the margin (which the planner refuses) walks
    /// straight to a free goal.
    pub fn walk_to(
        &mut self,
        map: &CollisionMap,
        goal: Pose2,
        settings: &RrtSettings,
        rng: &mut StdRng,
    ) -> Result<bool, LoopError> {
        let start = Pose2::iso(body_of(&self.observe()?));
        let waypoints: Vec<Pose2> = match rrt_star(map, start, Pose2::iso(goal), settings, rng) {
            Some(path) => path.iter().skip(1).map(Pose2::from_iso).collect(),
            None if map.is_free(&Pose2::iso(goal)) && !map.is_free(&start) => vec![goal],
            None => return Ok(false),
        };
        if waypoints.is_empty() {
            return Ok(true);
        }
        Ok(self.navigate(&waypoints, 60.0)? == bpb::NavStatus::NavArrived as i32)
    }

    /// One control step.
    pub fn command(&mut self, c: &Command) -> Result<bpb::CommandReply, LoopError> {
        Self::call(&self.rt, &self.bridge_addr, self.robot.command(c))
    }

    /// Walks through `waypoints`; returns the navigation's end state. A
    /// route the bridge refuses (into the railings) counts as blocked.
    pub fn navigate(&mut self, waypoints: &[Pose2], timeout_s: f64) -> Result<i32, LoopError> {
        let refused = |r: Result<bpb::NavigateReply, protocol::robot::BridgeError>| match r {
            Err(protocol::robot::BridgeError::Status(s))
                if s.code() == tonic::Code::InvalidArgument =>
            {
                tracing::warn!("the bridge refused the route: {}", s.message());
                Ok(bpb::NavigateReply {
                    status: bpb::NavStatus::NavBlocked as i32,
                    ..Default::default()
                })
            }
            other => other,
        };
        let nav = async { refused(self.robot.navigate_to(waypoints, timeout_s).await) };
        Ok(Self::call(&self.rt, &self.bridge_addr, nav)?.status)
    }

    /// Grasps near a playpen point.
    pub fn grasp(&mut self, p: [f64; 3]) -> Result<bpb::GraspReply, LoopError> {
        Self::call(&self.rt, &self.bridge_addr, self.robot.grasp_point(p))
    }

    /// Opens the hand.
    pub fn release(&mut self) -> Result<bpb::ReleaseReply, LoopError> {
        Self::call(&self.rt, &self.bridge_addr, self.robot.release())
    }

    /// The world service (simulation only: eval starts, goal images).
    pub fn pen(&mut self) -> &mut Playpen {
        &mut self.pen
    }

    /// The third-person frame, and with `ego` the robot's front cameras.
    fn frames(&mut self, ego: bool) -> Result<Vec<rpb::RgbdImage>, LoopError> {
        let addr = self.bridge_addr.clone();
        let third = self
            .rt
            .block_on(self.pen.third_person(0))
            .map_err(|e| bridge_err(&addr, e))?;
        let mut frames = vec![third];
        if ego {
            let obs = self
                .rt
                .block_on(self.robot.observe(true))
                .map_err(|e| bridge_err(&addr, e))?;
            frames.extend(obs.images);
        }
        Ok(frames)
    }

    /// Puts the whole playpen back to its initial state with `seed`
    /// (`WorldService.Reset`; simulation only).
    pub fn reset_scene(&mut self, seed: u64) -> Result<(), LoopError> {
        let addr = self.bridge_addr.clone();
        let reset = bpb::ResetRequest {
            scene: String::new(),
            seed,
        };
        self.rt
            .block_on(self.pen.world().reset(reset))
            .map(|_| ())
            .map_err(|e| bridge_err(&addr, e))
    }

    /// Moves `object` to `pose` (`WorldService.SetObjectPose`; simulation only).
    pub fn place(&mut self, object: &str, pose: Pose2) -> Result<(), LoopError> {
        let addr = self.bridge_addr.clone();
        let req = bpb::ObjectPose {
            object: object.into(),
            pose: Some(bpb::Pose2 {
                x: pose.x,
                y: pose.y,
                yaw: pose.yaw,
            }),
        };
        self.rt
            .block_on(self.pen.world().set_object_pose(req))
            .map(|_| ())
            .map_err(|e| bridge_err(&addr, e))
    }

    /// One frame set of the pixel profile: every per-step source of
    /// `geometry`, rendered by the bridge at the layout's size, RGB, in
    /// payload order.
    pub fn frame_set(&mut self, geometry: &FrameGeometry) -> Result<Vec<u8>, LoopError> {
        let addr = self.bridge_addr.clone();
        let mut set = Vec::with_capacity(geometry.step_bytes);
        let mut ego: Option<Vec<bpb::RgbdImage>> = None;
        for s in &geometry.step {
            let image = match s.source {
                FrameSource::EgoFrontLeft | FrameSource::EgoFrontRight => {
                    if ego.is_none() {
                        let obs = self
                            .rt
                            .block_on(self.robot.observe_at(s.width as u32))
                            .map_err(|e| bridge_err(&addr, e))?;
                        ego = Some(obs.images);
                    }
                    let name = if s.source == FrameSource::EgoFrontLeft {
                        "front_left"
                    } else {
                        "front_right"
                    };
                    ego.as_ref()
                        .and_then(|imgs| imgs.iter().find(|i| i.camera.ends_with(name)))
                        .cloned()
                        .ok_or_else(|| bridge_err(&addr, format!("no {name} camera image")))?
                }
                _ => self
                    .rt
                    .block_on(self.pen.third_person(s.width as u32))
                    .map_err(|e| bridge_err(&addr, e))?,
            };
            push_rgb(&mut set, &image, s, &addr)?;
        }
        Ok(set)
    }

    /// The goal frames of the pixel profile: `object` rendered at `pose`
    /// by the third-person camera, per goal source of `geometry`.
    pub fn goal_frames(
        &mut self,
        geometry: &FrameGeometry,
        object: &str,
        pose: Pose2,
    ) -> Result<Vec<u8>, LoopError> {
        let addr = self.bridge_addr.clone();
        let mut set = Vec::with_capacity(geometry.goal_bytes);
        for s in &geometry.goal {
            let image = self
                .rt
                .block_on(self.pen.goal_image(object, pose, s.width as u32))
                .map_err(|e| bridge_err(&addr, e))?;
            push_rgb(&mut set, &image, s, &addr)?;
        }
        Ok(set)
    }

    /// Asks the reward server about the current frames: the fixed
    /// third-person camera (whose whole view of the pen gives the best
    /// estimate), and the robot's front cameras too when it sees nothing
    /// (the robot may stand in its way). An outage is retried with
    /// doubling back-off; `Ok(None)` when it stays away.
    pub fn evaluate(
        &mut self,
        transport: &Transport,
        task: TaskKind,
        goal: Option<rpb::ObjectState>,
        previous: Option<rpb::ObjectState>,
        last_step: bool,
    ) -> Result<Option<Seen>, LoopError> {
        let seen = self.evaluate_with(transport, task, goal, previous, last_step, false)?;
        match seen {
            Some(s) if s.state.is_none() => {
                self.evaluate_with(transport, task, goal, previous, last_step, true)
            }
            other => Ok(other),
        }
    }

    fn evaluate_with(
        &mut self,
        transport: &Transport,
        task: TaskKind,
        goal: Option<rpb::ObjectState>,
        previous: Option<rpb::ObjectState>,
        last_step: bool,
        ego: bool,
    ) -> Result<Option<Seen>, LoopError> {
        let mut backoff = self.backoff;
        for attempt in 1..=self.attempts {
            let frames = self.frames(ego)?;
            let request = rpb::EvaluateRequest {
                task: task.reward_name().to_owned(),
                frames,
                previous,
                goal,
                last_step,
            };
            match self.rt.block_on(self.reward.evaluate(request)) {
                Ok(reply) => {
                    let r = reply.into_inner();
                    return Ok(Some(Seen {
                        state: r.state,
                        reward: r.reward,
                        success: r.success,
                    }));
                }
                Err(s) if s.code() == tonic::Code::InvalidArgument => {
                    return Err(LoopError::RewardRefused {
                        addr: self.reward_addr.clone(),
                        message: s.message().to_owned(),
                    });
                }
                Err(s) => {
                    tracing::warn!(
                        attempt,
                        "reward server at {} unavailable ({:?}: {}); pausing {} ms",
                        self.reward_addr,
                        s.code(),
                        s.message(),
                        backoff.as_millis()
                    );
                    if !transport.wait(backoff) {
                        return Err(LoopError::Stopped);
                    }
                    backoff *= 2;
                }
            }
        }
        Ok(None)
    }

    /// The goal state from a goal image of `object` at `pose` (the paper
    /// extracts the goal from the goal image; here the simulated playpen
    /// renders it).
    pub fn goal_from_image(
        &mut self,
        task: TaskKind,
        pose: Pose2,
    ) -> Result<rpb::ObjectState, LoopError> {
        let addr = self.bridge_addr.clone();
        let image = self
            .rt
            .block_on(self.pen.goal_image(task.object(), pose, 0))
            .map_err(|e| bridge_err(&addr, e))?;
        let reply = self
            .rt
            .block_on(self.reward.goal_from_image(rpb::GoalRequest {
                task: task.reward_name().to_owned(),
                frames: vec![image],
            }))
            .map_err(|s| LoopError::RewardRefused {
                addr: self.reward_addr.clone(),
                message: format!("goal image: {}", s.message()),
            })?;
        reply
            .into_inner()
            .goal
            .ok_or_else(|| LoopError::RewardRefused {
                addr: self.reward_addr.clone(),
                message: "goal image: no goal in the reply".into(),
            })
    }
}

/// The body pose of an observation.
pub fn body_of(obs: &bpb::Observation) -> Pose2 {
    let b = obs.body.unwrap_or_default();
    Pose2::new(b.x, b.y, b.yaw)
}

/// The hand of an observation.
pub fn hand_of(obs: &bpb::Observation) -> HandPose {
    let h = obs.hand.unwrap_or_default();
    HandPose {
        x: h.x,
        y: h.y,
        z: h.z,
        yaw: h.yaw,
    }
}

/// A free pose `dist` from `centre` facing it, as close to facing
/// `preferred_yaw` as the map allows: the approach direction is turned in
/// 15 degree steps up to `max_turn_deg` either way.
pub fn free_pose_facing(
    map: &CollisionMap,
    centre: (f64, f64),
    preferred_yaw: f64,
    dist: f64,
    max_turn_deg: f64,
) -> Option<Pose2> {
    let steps = (max_turn_deg / 15.0).floor() as i32;
    (0..=steps)
        .flat_map(|k| if k == 0 { vec![0] } else { vec![k, -k] })
        .map(|k| preferred_yaw + f64::from(k) * 15f64.to_radians())
        .flat_map(|yaw| {
            // Farther out too, within the arm's reach.
            [dist, dist + 0.15, dist + 0.3]
                .map(|d| Pose2::new(centre.0 - d * yaw.cos(), centre.1 - d * yaw.sin(), yaw))
        })
        .find(|p| inside_pen(map, *p) && map.is_free(&Pose2::iso(*p)))
}

/// The pen's railings and the table top (`[actor] table`) with the robot's
/// footprint and the safety margin: the map the chair prior, navigation
/// and the safety layer share.
pub fn collision_map(cfg: &ActorConfig) -> CollisionMap {
    let map = CollisionMap::pen(
        Vector2::new(6.0, 5.0),
        Vector2::new(0.55, 0.25),
        cfg.safety_margin_m as f32,
    );
    match cfg.table {
        Some([x, y, hx, hy]) => map.with_obstacle(Obstacle {
            obstacle_in_world: Isometry2::translation(x as f32, y as f32),
            shape: Cuboid::new(Vector2::new(hx as f32, hy as f32)),
        }),
        None => map,
    }
}

/// Where the robot stands to grasp a chair at `chair` by its backrest: a
/// free pose within 30 degrees of straight behind it, or None when the
/// table or a railing is in the way (the chair itself is an obstacle).
pub fn chair_grasp_pose(map: &CollisionMap, chair: Pose2) -> Option<Pose2> {
    let back = chair.apply(-0.22, 0.0);
    let map = map.clone().with_obstacle(Obstacle {
        obstacle_in_world: Isometry2::translation(chair.x as f32, chair.y as f32),
        shape: Cuboid::new(Vector2::new(0.3, 0.3)),
    });
    free_pose_facing(&map, (back[0], back[1]), chair.yaw, HAND_NEUTRAL_X, 30.0)
}

/// Whether the footprint at `pose` lies inside the pen with the map's
/// margin (the map's railings only bound it from outside).
pub fn inside_pen(map: &CollisionMap, pose: Pose2) -> bool {
    let m = f64::from(map.margin_m);
    let (w, h) = (f64::from(map.size_m.x), f64::from(map.size_m.y));
    [(0.55, 0.25), (0.55, -0.25), (-0.55, 0.25), (-0.55, -0.25)]
        .iter()
        .map(|(bx, by)| pose.apply(*bx, *by))
        .all(|[x, y]| (m..=w - m).contains(&x) && (m..=h - m).contains(&y))
}

/// The state observation (18 numbers, about unit scale): the object in the
/// body frame (x, y, cos, sin of its relative yaw), the goal relative to
/// the object in the body frame (dx, dy, cos, sin of the yaw error), the
/// body in the pen (x / 6, y / 5, cos, sin), the hand (x, y, z, yaw), the
/// object's part height, and the episode's progress.
pub fn observation(
    body: Pose2,
    hand: HandPose,
    object: &rpb::ObjectState,
    goal: &rpb::ObjectState,
    step: u32,
    horizon: u32,
) -> Vec<f32> {
    let rel = body.inverse_apply(object.x, object.y);
    let (sb, cb) = body.yaw.sin_cos();
    let (gx, gy) = (goal.x - object.x, goal.y - object.y);
    let g = [cb * gx + sb * gy, -sb * gx + cb * gy];
    let rel_yaw = object.yaw - body.yaw;
    let err_yaw = goal.yaw - object.yaw;
    [
        rel[0],
        rel[1],
        rel_yaw.cos(),
        rel_yaw.sin(),
        g[0],
        g[1],
        err_yaw.cos(),
        err_yaw.sin(),
        body.x / 6.0,
        body.y / 5.0,
        cb,
        sb,
        hand.x,
        hand.y,
        hand.z,
        hand.yaw,
        object.part_height_m,
        step as f32 as f64 / horizon.max(1) as f64,
    ]
    .map(|v| v as f32)
    .to_vec()
}

/// Per-step scale of the base and hand actions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActionScale {
    /// Base displacement per unit action, metres.
    pub step_m: f64,
    /// Base turn per unit action, radians.
    pub turn_rad: f64,
}

/// What an action asks of the robot, before the safety layer.
pub fn command_of(
    task: TaskKind,
    action: &[f32],
    hand: HandPose,
    grip_z: f64,
    scale: ActionScale,
) -> Command {
    let a = |i: usize| f64::from(action.get(i).copied().unwrap_or(0.0)).clamp(-1.0, 1.0);
    match task {
        TaskKind::Chair | TaskKind::Sweep => Command {
            base_dx_m: a(0) * scale.step_m,
            base_dy_m: a(1) * scale.step_m,
            base_dyaw_rad: a(2) * scale.turn_rad,
            // The hand stays ahead of the body's nose (0.55 m), so a tool
            // in it never reaches under the robot.
            hand: HandPose {
                x: HAND_NEUTRAL_X + 0.2 * a(3),
                y: 0.3 * a(4),
                z: grip_z,
                yaw: 0.0,
            },
            gripper: Gripper::Keep,
        },
        // Dustpan: (z, yaw, gripper) of the hand; base still.
        TaskKind::Dustpan => Command {
            hand: HandPose {
                z: (hand.z + DUSTPAN_LIFT_M * a(0)).clamp(0.0, 1.4),
                yaw: (hand.yaw + 0.4 * a(1)).clamp(-std::f64::consts::PI, std::f64::consts::PI),
                ..hand
            },
            gripper: if a(2) > DUSTPAN_RELEASE_ABOVE {
                Gripper::Open
            } else {
                Gripper::Keep
            },
            ..Command::default()
        },
    }
}

/// Where a zero hand action puts the hand, metres ahead of the body centre.
pub const HAND_NEUTRAL_X: f64 = 0.95;

/// Hand height change per unit of the dustpan's z action, metres. The
/// paper's Algorithm 2 moves the hand by z = +-0.2 (+ noise) a step and its
/// episodes stood the dustpan 18% of the time; in the playpen's model the
/// handle must be lifted about 1 m (75 degrees of tilt) before the release,
/// which +-0.2 steps at 0.5 m per unit can never reach in 8 steps (0 of 200
/// episodes in `tests/dustpan_prior.rs`). At 1.5 m per unit a prior step
/// moves the hand 0.15 to 0.45 m (a full action is capped by the bridge's
/// hand speed, 0.75 m a step) and the prior stands the dustpan in 13 of 200
/// episodes (larger scales do no better: the last step down then drops the
/// handle too far).
pub const DUSTPAN_LIFT_M: f64 = 1.5;

/// A dustpan action's gripper value above this opens the hand (and ends
/// the episode).
pub const DUSTPAN_RELEASE_ABOVE: f64 = 0.9;

/// The sweeping prior: keep the broom head within `radius` of the last
/// detected bag position; inside it the prior does nothing.
pub fn sweep_prior(
    body: Pose2,
    hand: HandPose,
    bag: (f64, f64),
    radius: f64,
    scale: ActionScale,
) -> [f32; 5] {
    let head = body.apply(hand.x, hand.y);
    let (dx, dy) = (bag.0 - head[0], bag.1 - head[1]);
    let d = (dx * dx + dy * dy).sqrt();
    if d <= radius {
        return [0.0; 5];
    }
    let local = {
        let (s, c) = body.yaw.sin_cos();
        [c * dx + s * dy, -s * dx + c * dy]
    };
    let k = (d - radius) / d;
    [
        (local[0] * k / scale.step_m).clamp(-1.0, 1.0) as f32,
        (local[1] * k / scale.step_m).clamp(-1.0, 1.0) as f32,
        0.0,
        0.0,
        0.0,
    ]
}

/// The dustpan prior of the paper's Algorithm 2: one wrist direction per
/// episode, the hand up or down at random each step, uniform noise
/// (0.1, 0.1, 1) on (z, yaw, gripper), and a last step down.
#[derive(Debug, Clone)]
pub struct DustpanPrior {
    omega: f32,
}

impl DustpanPrior {
    /// A new episode's prior.
    pub fn new(rng: &mut StdRng) -> Self {
        Self {
            omega: if rng.random_bool(0.5) { 0.5 } else { -0.5 },
        }
    }

    /// The action of `step` of `horizon`.
    pub fn action(&self, step: u32, horizon: u32, rng: &mut StdRng) -> [f32; 3] {
        let z = if step + 1 == horizon {
            -0.2
        } else if rng.random_bool(0.5) {
            0.2
        } else {
            -0.2
        };
        [
            (z + rng.random_range(-0.1..=0.1f32)).clamp(-1.0, 1.0),
            (self.omega + rng.random_range(-0.1..=0.1f32)).clamp(-1.0, 1.0),
            rng.random_range(-1.0..=1.0f32),
        ]
    }
}

/// Counters of one actor, written as JSON at exit.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Summary {
    /// Robot name.
    pub robot: String,
    /// `learn` or `reset`.
    pub role: String,
    /// `ours`, `only-rl`, `only-prior`.
    pub mode: String,
    /// Episodes run to their end (or early stop).
    pub episodes: u64,
    /// Episodes that succeeded.
    pub successes: u64,
    /// Episodes ended early because no reward could be had.
    pub truncated_no_reward: u64,
    /// Episodes skipped: the object could not be found or grasped.
    pub skipped: u64,
    /// Transitions delivered to the learner.
    pub sent: u64,
    /// Transitions the transport could not deliver.
    pub dropped: u64,
    /// Steps whose base command the safety layer clipped.
    pub safety_clips: u64,
    /// Grasp attempts that failed.
    pub grasp_failures: u64,
    /// Goal switches of the goal cycle.
    pub goal_switches: u64,
    /// Reset cycles requested (learn) or done (reset).
    pub resets: u64,
    /// Reset requests that failed or timed out.
    pub reset_failures: u64,
    /// Newest policy version applied.
    pub weights_version: u64,
    /// Weight updates applied.
    pub weights_applied: u64,
    /// Weight updates refused.
    pub weights_refused: u64,
    /// Eval: success rate of the episodes.
    pub eval_success_rate: Option<f64>,
    /// Times the object could not be found or grasped in `[actor]
    /// stuck_after` episodes in a row and the playpen put the scene back
    /// (on real robots: a person).
    pub interventions: u64,
}

/// Everything the learning robot's loop needs.
#[derive(Debug)]
pub struct LearnLoop<'a> {
    /// The `[actor]` section.
    pub cfg: ActorConfig,
    /// The task.
    pub task: TaskKind,
    /// Steps per episode.
    pub horizon: u32,
    /// Action length.
    pub action_dim: usize,
    /// Goals of the goal cycle (`[task] goals`).
    pub goal_poses: Vec<[f64; 3]>,
    /// The learner transport.
    pub transport: &'a Transport,
    /// Where transitions go (none in eval).
    pub publisher: Option<TransitionPublisher>,
    /// The reset handshake (sweeping with a resetting robot).
    pub cycle: Option<CycleChannel>,
    /// The policy.
    pub policy: Option<ActingPolicy>,
    /// Connections.
    pub links: Links,
    /// Base action scale.
    pub scale: ActionScale,
    /// Evaluate instead of training: deterministic policy, nothing sent.
    pub eval: bool,
    /// Stop after this many episodes.
    pub episodes: Option<u64>,
    /// The actor id (cycle messages).
    pub actor_id: u32,
    /// The dustpan's standing height (reward section), for the reset.
    pub handle_threshold_m: f64,
    /// The other robots, to plan around.
    pub others: Vec<String>,
    /// The object's last estimated state.
    pub last_object: Option<rpb::ObjectState>,
    /// The pixel profile's frames (None: the state profile).
    pub pixels: Option<PixelObservation>,
}

/// The pixel profile on the acting side: which frames each transition
/// carries and the policy's frame stacks.
#[derive(Debug, Clone)]
pub struct PixelObservation {
    /// Sources and sizes, as the learner was configured.
    pub layout: shm_schemas::FrameLayout,
    /// Frames per per-step source in the policy's input.
    pub frame_stack: usize,
}

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum End {
    Done { success: bool },
    NoReward,
    Skipped,
}

impl LearnLoop<'_> {
    fn prior_map(&self) -> CollisionMap {
        collision_map(&self.cfg)
    }

    fn with_object(map: CollisionMap, at: (f64, f64), half: f32) -> CollisionMap {
        map.with_obstacle(Obstacle {
            obstacle_in_world: Isometry2::translation(at.0 as f32, at.1 as f32),
            shape: Cuboid::new(Vector2::new(half, half)),
        })
    }

    /// Plans with RRT* and walks there; `false` when no path was found or
    /// the walk did not arrive.
    fn go_to(
        &mut self,
        map: &CollisionMap,
        goal: Pose2,
        rng: &mut StdRng,
    ) -> Result<bool, LoopError> {
        let settings = RrtSettings {
            iterations: 2500,
            ..RrtSettings::default()
        };
        self.links.walk_to(map, goal, &settings, rng)
    }

    /// Where the robot stands to grasp or push the object, and the grasp
    /// point.
    fn approach(
        &self,
        object: &rpb::ObjectState,
        goal: &rpb::ObjectState,
        body: Pose2,
    ) -> Vec<(Pose2, [f64; 3])> {
        match self.task {
            TaskKind::Chair => vec![{
                // Facing the chair's forward direction, hand at the backrest.
                let o = Pose2::new(object.x, object.y, object.yaw);
                let back = o.apply(-0.22, 0.0);
                let stand = o.apply(-0.22 - HAND_NEUTRAL_X, 0.0);
                (
                    Pose2::new(stand[0], stand[1], object.yaw),
                    [back[0], back[1], 0.85],
                )
            }],
            TaskKind::Sweep => vec![{
                // Behind the bag, looking at the target.
                let (dx, dy) = (goal.x - object.x, goal.y - object.y);
                let yaw = dy.atan2(dx);
                let back = 0.95 + 0.3;
                (
                    Pose2::new(
                        object.x - back * yaw.cos(),
                        object.y - back * yaw.sin(),
                        yaw,
                    ),
                    [object.x, object.y, 0.1],
                )
            }],
            TaskKind::Dustpan => {
                // Beyond the handle's free end, looking back along it; the
                // end nearer the robot is tried first.
                let (s, c) = object.yaw.sin_cos();
                let ends = [
                    (object.x + 0.7 * c, object.y + 0.7 * s, object.yaw),
                    (
                        object.x - 0.7 * c,
                        object.y - 0.7 * s,
                        object.yaw + std::f64::consts::PI,
                    ),
                ];
                let d = |e: &(f64, f64, f64)| (e.0 - body.x).powi(2) + (e.1 - body.y).powi(2);
                let mut ends = ends.to_vec();
                ends.sort_by(|a, b| d(a).total_cmp(&d(b)));
                ends.into_iter()
                    .map(|end| {
                        let (s, c) = end.2.sin_cos();
                        (
                            Pose2::new(
                                end.0 + 0.9 * c,
                                end.1 + 0.9 * s,
                                end.2 + std::f64::consts::PI,
                            ),
                            [end.0, end.1, 0.05],
                        )
                    })
                    .collect()
            }
        }
    }

    /// Auto-nav and auto-grasp: `Ok(Some(state))` once in position (and
    /// holding the object where the task needs it).
    fn prepare(
        &mut self,
        goal: &rpb::ObjectState,
        rng: &mut StdRng,
        summary: &mut Summary,
    ) -> Result<Option<rpb::ObjectState>, LoopError> {
        for attempt in 1..=self.cfg.grasp_attempts {
            let Some(seen) =
                self.links
                    .evaluate(self.transport, self.task, Some(*goal), None, false)?
            else {
                return Ok(None);
            };
            let Some(object) = seen.state else {
                tracing::warn!(
                    attempt,
                    "the {} is not in view; turning to look",
                    self.task.object()
                );
                let obs = self.links.observe()?;
                self.links.command(&Command {
                    base_dyaw_rad: 0.5,
                    hand: hand_of(&obs),
                    ..Command::default()
                })?;
                continue;
            };
            let obs = self.links.observe()?;
            tracing::debug!(
                attempt,
                x = object.x,
                y = object.y,
                yaw = object.yaw,
                height = object.part_height_m,
                "estimated the {}",
                self.task.object()
            );
            if self.task == TaskKind::Dustpan && object.part_height_m >= self.handle_threshold_m {
                self.lay_down_dustpan(&object)?;
                continue;
            }
            let mut candidates = self.approach(&object, goal, body_of(&obs));
            // After a failed grasp, try the other end first (the dustpan's
            // free end is not known from its axis alone).
            if attempt % 2 == 0 {
                candidates.reverse();
            }
            let mut map = Self::with_object(self.prior_map(), (object.x, object.y), 0.3);
            for other in self.other_robots()? {
                map = map.with_obstacle(Obstacle {
                    obstacle_in_world: Pose2::iso(other),
                    shape: Cuboid::new(Vector2::new(0.7, 0.4)),
                });
            }
            // Near a railing the ideal pose may be blocked: turn the
            // approach (the chair's backrest can be reached from up to 30
            // degrees aside; the bag can be pushed from any side).
            let max_turn = match self.task {
                TaskKind::Chair => 30.0,
                TaskKind::Sweep => 180.0,
                TaskKind::Dustpan => 45.0,
            };
            let free = candidates.iter().find_map(|(stand, grip)| {
                let target = match self.task {
                    TaskKind::Chair | TaskKind::Dustpan => (grip[0], grip[1]),
                    TaskKind::Sweep => (object.x, object.y),
                };
                let dist = ((stand.x - target.0).powi(2) + (stand.y - target.1).powi(2)).sqrt();
                free_pose_facing(&map, target, stand.yaw, dist, max_turn).map(|p| (p, *grip))
            });
            let Some((stand, grip)) = free else {
                tracing::warn!(
                    attempt,
                    "no free pose to approach the {} from",
                    self.task.object()
                );
                summary.grasp_failures += 1;
                continue;
            };
            if !self.go_to(&map, stand, rng)? {
                tracing::warn!(attempt, "could not reach the pre-grasp pose {stand:?}");
                summary.grasp_failures += 1;
                continue;
            }
            match self.task {
                TaskKind::Sweep => return Ok(Some(object)),
                TaskKind::Chair | TaskKind::Dustpan => {
                    let reply = self.links.grasp(grip)?;
                    if reply.success {
                        if self.task == TaskKind::Dustpan {
                            // Lift the handle to a working height.
                            self.hand_to(0.6)?;
                        }
                        return Ok(Some(object));
                    }
                    summary.grasp_failures += 1;
                    tracing::warn!(attempt, "grasp failed: {}", reply.reason);
                    let backoff = Duration::from_millis(200 * u64::from(attempt));
                    if !self.transport.wait(backoff) {
                        return Err(LoopError::Stopped);
                    }
                }
            }
        }
        Ok(None)
    }

    fn lay_down_dustpan(&mut self, object: &rpb::ObjectState) -> Result<(), LoopError> {
        tracing::info!("the dustpan stands: laying it down for the next episode");
        let obs = self.links.observe()?;
        let body = body_of(&obs);
        let yaw = (object.y - body.y).atan2(object.x - body.x);
        let stand = Pose2::new(object.x - 0.9 * yaw.cos(), object.y - 0.9 * yaw.sin(), yaw);
        let map = self.prior_map();
        let mut rng = StdRng::seed_from_u64(self.cfg.seed ^ 0xd057);
        if self.go_to(&map, stand, &mut rng)?
            && self.links.grasp([object.x, object.y, 1.0])?.success
        {
            self.hand_to(0.1)?;
        }
        self.links.release()?;
        Ok(())
    }

    /// One control step moving only the hand, to height `z`.
    fn hand_to(&mut self, z: f64) -> Result<(), LoopError> {
        let obs = self.links.observe()?;
        self.links.command(&Command {
            hand: HandPose { z, ..hand_of(&obs) },
            ..Command::default()
        })?;
        Ok(())
    }

    fn other_robots(&mut self) -> Result<Vec<Pose2>, LoopError> {
        let mut out = Vec::new();
        for n in self.others.clone() {
            out.push(self.links.other_pose(&n)?);
        }
        Ok(out)
    }

    fn goals(&mut self) -> Result<Vec<rpb::ObjectState>, LoopError> {
        match self.task {
            TaskKind::Chair => self
                .goal_poses
                .clone()
                .into_iter()
                .map(|[x, y, yaw]| self.links.goal_from_image(self.task, Pose2::new(x, y, yaw)))
                .collect(),
            TaskKind::Sweep => Ok(self
                .goal_poses
                .iter()
                .map(|g| rpb::ObjectState {
                    x: g[0],
                    y: g[1],
                    yaw: g[2],
                    part_height_m: 0.0,
                })
                .collect()),
            TaskKind::Dustpan => Ok(vec![rpb::ObjectState {
                x: 0.0,
                y: 0.0,
                yaw: 0.0,
                part_height_m: 1.0,
            }]),
        }
    }

    fn send(
        &mut self,
        (header, payload): &(TransitionHeader, Vec<u8>),
        summary: &mut Summary,
    ) -> Result<(), LoopError> {
        let Some(publisher) = self.publisher.as_mut() else {
            return Ok(());
        };
        loop {
            match publisher.send(header, &[payload.as_slice()]) {
                Ok(_) => {
                    summary.sent += 1;
                    return Ok(());
                }
                Err(TransitionSendError::Interrupted { .. }) => return Err(LoopError::Stopped),
                Err(TransitionSendError::Invalid(e)) => {
                    return Err(LoopError::Transport(TransitionSendError::Invalid(e)));
                }
                Err(e) => {
                    tracing::warn!("{e}; retrying");
                    if !self.transport.wait(Duration::from_millis(100)) {
                        return Err(LoopError::Stopped);
                    }
                }
            }
        }
    }

    /// Runs episodes until the budget or a signal.
    pub fn run(&mut self, summary: &mut Summary) -> Result<(), LoopError> {
        let mut rng = StdRng::seed_from_u64(self.cfg.seed.wrapping_add(u64::from(self.actor_id)));
        let goals = self.goals()?;
        if goals.is_empty() {
            return Err(bridge_err(
                &self.links.bridge_addr,
                "the task has no [task] goals",
            ));
        }
        for (i, g) in goals.iter().enumerate() {
            tracing::info!(
                goal = i,
                x = g.x,
                y = g.y,
                yaw = g.yaw,
                "goal state (from the goal image)"
            );
        }
        let mut cycle = GoalCycle::new(goals.len(), self.cfg.episodes_per_goal);
        // Weights loaded from a file do not change; say which they are.
        if let Some(p) = &self.policy
            && p.weights.is_none()
        {
            summary.weights_version = p.version.unwrap_or(0);
        }
        let mut episode = 0u64;
        let mut successes = 0u64;
        let mut attempts = 0u64;
        let mut skipped_in_a_row = 0u32;
        while self.episodes.is_none_or(|n| attempts < n) {
            if self.cfg.needs_intervention(self.eval, skipped_in_a_row) {
                skipped_in_a_row = 0;
                self.intervene(&mut rng, summary);
            }
            if !self.transport.wait(Duration::ZERO) {
                break;
            }
            if let Some(p) = self.policy.as_mut() {
                let mut s = crate::synthetic::ActorSummary::default();
                p.refresh(&mut s);
                summary.weights_version = summary.weights_version.max(s.weights_version);
                summary.weights_applied += s.weights_applied;
                summary.weights_refused += s.weights_refused;
            }
            let goal = goals[cycle.current()];
            if self.eval {
                self.eval_start(cycle.current(), &mut rng)?;
            }
            let end = match self.episode(episode, &goal, &mut rng, summary) {
                Ok(end) => end,
                Err(LoopError::Stopped) => break,
                Err(e) => return Err(e),
            };
            attempts += 1;
            if end != End::Skipped {
                skipped_in_a_row = 0;
            }
            match end {
                End::Done { success } => {
                    episode += 1;
                    summary.episodes = episode;
                    if success {
                        successes += 1;
                        summary.successes = successes;
                    }
                    if self.task == TaskKind::Sweep && success {
                        self.request_reset(summary)?;
                    }
                }
                End::NoReward => summary.truncated_no_reward += 1,
                End::Skipped => {
                    summary.skipped += 1;
                    skipped_in_a_row += 1;
                    // Give the world (and whoever looks at the log) a moment.
                    if !self.transport.wait(Duration::from_secs(1)) {
                        break;
                    }
                }
            }
            let switched = cycle.trajectory_done().is_some();
            if switched || end == End::Skipped {
                summary.goal_switches += 1;
                // Sweeping has one target: its goal cycle is the other
                // robot putting the bag somewhere new (unless that was
                // just done after a success).
                let reset_done =
                    self.task == TaskKind::Sweep && matches!(end, End::Done { success: true });
                if self.task == TaskKind::Sweep && !reset_done {
                    self.request_reset(summary)?;
                }
            }
            if end == End::Skipped && self.task != TaskKind::Sweep {
                let _ = self.let_go();
            }
        }
        if self.eval {
            // Over every started episode: a failed grasp is a failure.
            let rate = successes as f64 / attempts.max(1) as f64;
            summary.eval_success_rate = Some(rate);
        }
        if let Some(p) = &self.publisher {
            let stats = p.stats();
            summary.dropped = stats.dropped;
        }
        Ok(())
    }

    /// The object has not been found or grasped in `stuck_after` episodes
    /// (it lies where no grasp reaches it, or where no camera sees it): the
    /// playpen puts the scene back, as a person would for a real robot;
    /// counted in the summary. Without a world service (real robots) it is
    /// logged and practice goes on.
    fn intervene(&mut self, rng: &mut StdRng, summary: &mut Summary) {
        match self.links.reset_scene(rng.random()) {
            Ok(()) => {
                summary.interventions += 1;
                tracing::warn!(
                    after = self.cfg.stuck_after,
                    interventions = summary.interventions,
                    "the {} could not be found or grasped in {} episodes in a row: the playpen \
                     puts the scene back (counted as an intervention)",
                    self.task.object(),
                    self.cfg.stuck_after
                );
            }
            Err(e) => tracing::warn!(
                "the {} could not be found or grasped in {} episodes in a row and the playpen \
                 cannot put the scene back ({e}); it needs a person",
                self.task.object(),
                self.cfg.stuck_after
            ),
        }
    }

    /// Eval: every episode starts from the scene's initial state (the
    /// robot at its start, nothing held; a fresh seed each episode), with
    /// the chair moved near the goal opposite the current one, or the bag
    /// dropped at a random point of the reset region (where the resetting
    /// robot drops it in training); the dustpan lies where the scene puts it.
    /// Starting the robot where the previous episode left it made every
    /// chair evaluation after the first depend on how well the chair is
    /// seen past the robot standing next to it, not on the policy.
    fn eval_start(&mut self, current: usize, rng: &mut StdRng) -> Result<(), LoopError> {
        let jitter = |rng: &mut StdRng, r: f64| rng.random_range(-r..=r);
        self.links.reset_scene(rng.random())?;
        let (object, pose) = match self.task {
            TaskKind::Chair if self.goal_poses.len() >= 2 => {
                let other = self.goal_poses[(current + 1) % self.goal_poses.len()];
                let pose = Pose2::new(
                    other[0] + jitter(rng, 0.15),
                    other[1] + jitter(rng, 0.15),
                    other[2] + jitter(rng, 0.3),
                );
                ("chair", pose)
            }
            TaskKind::Sweep => {
                let [x0, y0, x1, y1] = self.cfg.reset_region;
                let pose = Pose2::new(
                    rng.random_range(x0.min(x1)..=x0.max(x1)),
                    rng.random_range(y0.min(y1)..=y0.max(y1)),
                    jitter(rng, std::f64::consts::PI),
                );
                ("bag", pose)
            }
            _ => return Ok(()),
        };
        self.links.place(object, pose)
    }

    fn request_reset(&mut self, summary: &mut Summary) -> Result<(), LoopError> {
        if self.cycle.is_none() {
            return Ok(());
        }
        // Out of the way: back off with the broom raised clear.
        for _ in 0..2 {
            self.links.command(&Command {
                base_dx_m: -self.scale.step_m,
                hand: HandPose {
                    x: HandPose::default().x,
                    z: 0.3,
                    ..HandPose::default()
                },
                ..Command::default()
            })?;
        }
        let Some(channel) = self.cycle.as_mut() else {
            return Ok(());
        };
        // Each request has its own cycle number; the reply repeats it.
        let episode = summary.resets;
        summary.resets += 1;
        let mut message = CycleMessage::new(CycleKind::NeedsReset, self.actor_id, episode, 0);
        message.sent_ns = shm_schemas::clock::monotonic_ns();
        if let Some(o) = self.last_object {
            message.object_x_m = o.x as f32;
            message.object_y_m = o.y as f32;
        }
        if let Err(e) = channel.send(message) {
            tracing::warn!("reset request: {e}");
            summary.reset_failures += 1;
            return Ok(());
        }
        tracing::info!(
            cycle = episode,
            "bag in the target: waiting for the resetting robot"
        );
        let deadline = std::time::Instant::now() + Duration::from_secs(240);
        while std::time::Instant::now() < deadline {
            match channel.try_recv() {
                Ok(Some(m)) if m.cycle == episode && m.kind() == Some(CycleKind::ResetDone) => {
                    tracing::info!(cycle = episode, "reset done");
                    return Ok(());
                }
                Ok(Some(m)) if m.cycle == episode && m.kind() == Some(CycleKind::ResetFailed) => {
                    summary.reset_failures += 1;
                    tracing::warn!(
                        cycle = episode,
                        "the resetting robot could not reset the bag"
                    );
                    return Ok(());
                }
                Ok(_) => {}
                Err(e) => tracing::warn!("{e}"),
            }
            if !self.transport.wait(Duration::from_millis(20)) {
                return Err(LoopError::Stopped);
            }
        }
        summary.reset_failures += 1;
        tracing::warn!(cycle = episode, "no reset within 240 s; going on");
        Ok(())
    }

    fn policy_action(
        &self,
        obs: &[f32],
        frames: Option<&FrameStacker>,
        rng: &mut StdRng,
    ) -> (Vec<f32>, Option<u64>) {
        match &self.policy {
            Some(p) if p.version.is_some() => {
                let batch = ObsBatch {
                    vectors: tch::Tensor::from_slice(obs).view([1, obs.len() as i64]),
                    images: frames.map(FrameStacker::images).unwrap_or_default(),
                };
                let a = Vec::<f32>::try_from(p.policy.act(&batch, self.eval).view([-1]))
                    .unwrap_or_else(|_| vec![0.0; self.action_dim]);
                (a, p.version)
            }
            _ => (
                (0..self.action_dim)
                    .map(|_| rng.random_range(-1.0..=1.0f32))
                    .collect(),
                None,
            ),
        }
    }

    fn episode(
        &mut self,
        episode: u64,
        goal: &rpb::ObjectState,
        rng: &mut StdRng,
        summary: &mut Summary,
    ) -> Result<End, LoopError> {
        let Some(mut object) = self.prepare(goal, rng, summary)? else {
            tracing::warn!(
                "episode {episode}: could not find or grasp the {} after {} attempts; next goal",
                self.task.object(),
                self.cfg.grasp_attempts
            );
            return Ok(End::Skipped);
        };
        let obs0 = self.links.observe()?;
        let grip_z = hand_of(&obs0).z;
        // Which controller acts this episode. A fresh actor without weights
        // runs the prior alone in `ours` (the policy would be random);
        // `only-rl` acts randomly until weights come.
        let no_weights = self.policy.as_ref().is_none_or(|p| p.version.is_none());
        let EpisodeControl {
            policy: mode,
            prior_data,
        } = self.cfg.episode_control(episode, self.eval, no_weights);
        // The chair prior: RRT* over the table-top map to the body pose
        // that would put the chair at the goal.
        let mut chair_prior = None;
        if self.task == TaskKind::Chair {
            let g = Pose2::new(goal.x, goal.y, goal.yaw);
            let target = g.apply(-(HAND_NEUTRAL_X + 0.22), 0.0);
            let map = self.prior_map();
            let start = Pose2::iso(body_of(&obs0));
            let settings = RrtSettings::default();
            let path = rrt_star(
                &map,
                start,
                Pose2::iso(Pose2::new(target[0], target[1], goal.yaw)),
                &settings,
                rng,
            )
            .unwrap_or_else(|| vec![start]);
            chair_prior = Some(ChairPrior::new(
                path,
                BaseLimits {
                    max_step_m: self.scale.step_m as f32,
                    max_turn_rad: self.scale.turn_rad as f32,
                },
                0.1,
                0.15,
            ));
        }
        let dustpan_prior = DustpanPrior::new(rng);
        let mut safety = SafetyLayer::new(self.prior_map());
        let mut obs_now = observation(
            body_of(&obs0),
            hand_of(&obs0),
            &object,
            goal,
            0,
            self.horizon,
        );
        // The pixel profile: the episode's first frame set and goal frames.
        let mut stacker = None;
        let mut first_frames = Vec::new();
        let geometry = self.pixels.as_ref().map(|p| FrameGeometry::new(&p.layout));
        if let (Some(px), Some(geometry)) = (&self.pixels, &geometry) {
            let initial = self.links.frame_set(geometry)?;
            let goal_frames = self.links.goal_frames(
                geometry,
                self.task.object(),
                Pose2::new(goal.x, goal.y, goal.yaw),
            )?;
            let mut s = FrameStacker::new(&px.layout, px.frame_stack);
            s.start(&initial, &goal_frames)
                .map_err(|e| bridge_err(&self.links.bridge_addr, e))?;
            first_frames = initial;
            first_frames.extend_from_slice(&goal_frames);
            stacker = Some(s);
        }
        let mut pending: Option<(TransitionHeader, Vec<u8>)> = None;
        let mut rewards = Vec::new();
        let mut success = false;
        for step in 0..self.horizon {
            let robot = self.links.observe()?;
            let body = body_of(&robot);
            let hand = hand_of(&robot);
            let prior_action: Vec<f32> = match self.task {
                TaskKind::Chair => chair_prior
                    .as_mut()
                    .map(|p| p.action(&Pose2::iso(body)).to_vec())
                    .unwrap_or(vec![0.0; 5]),
                TaskKind::Sweep => sweep_prior(
                    body,
                    hand,
                    (object.x, object.y),
                    self.cfg.sweep_radius_m,
                    self.scale,
                )
                .to_vec(),
                TaskKind::Dustpan => dustpan_prior.action(step, self.horizon, rng).to_vec(),
            };
            let (policy_action, version) = self.policy_action(&obs_now, stacker.as_ref(), rng);
            let (action, controller) = match mode {
                None => (prior_action.clone(), Controller::Prior),
                Some(m) => compose(m, step, &prior_action, &policy_action),
            };
            let mut command = command_of(self.task, &action, hand, grip_z, self.scale);
            let checked = safety.check(
                &Pose2::iso(body),
                BaseCommand {
                    delta_m: Vector2::new(command.base_dx_m as f32, command.base_dy_m as f32),
                    delta_yaw_rad: command.base_dyaw_rad as f32,
                },
            );
            if checked.clipped() {
                summary.safety_clips += 1;
            }
            // Back from the layer's f32, within the per-step limits.
            let (lin, ang) = (self.scale.step_m, self.scale.turn_rad);
            command.base_dx_m = f64::from(checked.command.delta_m.x).clamp(-lin, lin);
            command.base_dy_m = f64::from(checked.command.delta_m.y).clamp(-lin, lin);
            command.base_dyaw_rad = f64::from(checked.command.delta_yaw_rad).clamp(-ang, ang);
            let released = command.gripper == Gripper::Open;
            let last = released || step + 1 == self.horizon;
            if self.task == TaskKind::Dustpan && last {
                command.gripper = Gripper::Open;
            }
            self.links.command(&command)?;
            if self.task == TaskKind::Dustpan && last {
                // Let it stand or fall before looking.
                let hand = hand_of(&self.links.observe()?);
                self.links.command(&Command {
                    hand,
                    ..Command::default()
                })?;
            }
            let seen = self.links.evaluate(
                self.transport,
                self.task,
                Some(*goal),
                Some(object),
                last && self.task == TaskKind::Dustpan,
            )?;
            let Some(seen) = seen else {
                return self.truncate(pending, summary);
            };
            let (Some(state), Some(reward)) = (seen.state, seen.reward) else {
                tracing::warn!(
                    "episode {episode} step {step}: the {} is not detected; no reward to give",
                    self.task.object()
                );
                return self.truncate(pending, summary);
            };
            tracing::debug!(
                step,
                x = state.x,
                y = state.y,
                yaw = state.yaw,
                reward,
                success = seen.success,
                "step scored"
            );
            object = state;
            self.last_object = Some(state);
            rewards.push(reward);
            let after = self.links.observe()?;
            let next = observation(
                body_of(&after),
                hand_of(&after),
                &object,
                goal,
                step + 1,
                self.horizon,
            );
            let stop_early = match self.task {
                TaskKind::Chair => self.cfg.early_stop && seen.success,
                TaskKind::Sweep => seen.success,
                TaskKind::Dustpan => last,
            };
            success |= seen.success;
            let mut flags = TransitionFlags::empty();
            if step == 0 {
                flags = flags | TransitionFlags::FIRST;
            }
            // The new observation's frames (after the first ones and the
            // goal in an episode's first transition).
            let mut payload = Vec::new();
            if let (Some(s), Some(geometry)) = (stacker.as_mut(), &geometry) {
                let next_frames = self.links.frame_set(geometry)?;
                s.push(&next_frames)
                    .map_err(|e| bridge_err(&self.links.bridge_addr, e))?;
                if step == 0 {
                    payload = std::mem::take(&mut first_frames);
                    // Replay starts an episode's frames on this flag, even
                    // when the layout has goal sources only.
                    flags = flags | TransitionFlags::INITIAL_FRAMES;
                    if !geometry.goal.is_empty() {
                        flags = flags | TransitionFlags::GOAL_FRAMES;
                    }
                }
                payload.extend_from_slice(&next_frames);
            }
            if prior_data {
                flags = flags | TransitionFlags::PRIOR_DATA;
            }
            let end_now = stop_early || step + 1 == self.horizon;
            if end_now {
                let terminal =
                    matches!(self.task, TaskKind::Sweep | TaskKind::Dustpan) && stop_early;
                flags = flags
                    | if terminal {
                        TransitionFlags::TERMINAL
                    } else {
                        TransitionFlags::TRUNCATED
                    };
                if success {
                    flags = flags | TransitionFlags::SUCCESS;
                }
            }
            let mut header = TransitionHeader {
                episode,
                step,
                policy_version: version.unwrap_or(0),
                controller: controller as u8,
                flags,
                reward: reward as f32,
                ..TransitionHeader::default()
            };
            let prior_padded: Vec<f32> = (0..self.action_dim)
                .map(|i| prior_action.get(i).copied().unwrap_or(0.0))
                .collect();
            let action_padded: Vec<f32> = (0..self.action_dim)
                .map(|i| action.get(i).copied().unwrap_or(0.0))
                .collect();
            header
                .set_vectors(&obs_now, &next, &action_padded, &prior_padded)
                .map_err(|e| LoopError::Transport(TransitionSendError::Invalid(e)))?;
            if let Some(p) = pending.take() {
                self.send(&p, summary)?;
            }
            pending = Some((header, payload));
            obs_now = next;
            if end_now {
                break;
            }
        }
        if let Some(p) = pending.take() {
            self.send(&p, summary)?;
        }
        if self.task == TaskKind::Chair {
            self.let_go()?;
        }
        let ok = match self.task {
            TaskKind::Chair => rewards.iter().any(|r| *r > 1.0),
            _ => success,
        };
        tracing::info!(
            episode,
            steps = rewards.len(),
            return_ = rewards.iter().sum::<f64>(),
            success = ok,
            "episode done"
        );
        Ok(End::Done { success: ok })
    }

    /// Opens the hand, lifts the arm clear and steps back, so the next
    /// estimate sees the whole object.
    fn let_go(&mut self) -> Result<(), LoopError> {
        self.links.release()?;
        self.links.command(&Command {
            base_dx_m: -0.5 * self.scale.step_m,
            hand: HandPose::default(),
            ..Command::default()
        })?;
        Ok(())
    }

    /// The episode cannot be completed: the transition before the failed
    /// step goes out marked truncated; the failed step is not sent.
    fn truncate(
        &mut self,
        pending: Option<(TransitionHeader, Vec<u8>)>,
        summary: &mut Summary,
    ) -> Result<End, LoopError> {
        if let Some(mut p) = pending {
            p.0.flags = p.0.flags | TransitionFlags::TRUNCATED;
            self.send(&p, summary)?;
        }
        if self.task != TaskKind::Sweep {
            let _ = self.let_go();
        }
        Ok(End::NoReward)
    }
}

/// The resetting robot of the sweeping task: waits for "bag needs reset",
/// finds the bag with the reward server, grasps it, carries it to the reset
/// region, drops it, walks home and says "reset done". It plans around the
/// other robots' reported poses.
#[derive(Debug)]
pub struct ResetLoop<'a> {
    /// The `[actor]` section.
    pub cfg: ActorConfig,
    /// The transport (signals, cycle channel).
    pub transport: &'a Transport,
    /// The reset handshake.
    pub channel: CycleChannel,
    /// Connections.
    pub links: Links,
    /// The other robots, to plan around.
    pub others: Vec<String>,
    /// The actor id.
    pub actor_id: u32,
}

impl ResetLoop<'_> {
    fn map(&mut self, bag: Option<(f64, f64)>) -> Result<CollisionMap, LoopError> {
        let mut map = CollisionMap::pen(
            Vector2::new(6.0, 5.0),
            Vector2::new(0.55, 0.25),
            self.cfg.safety_margin_m as f32,
        );
        for name in self.others.clone() {
            let pose = self.links.other_pose(&name)?;
            map = map.with_obstacle(Obstacle {
                obstacle_in_world: Pose2::iso(pose),
                shape: Cuboid::new(Vector2::new(0.65, 0.35)),
            });
        }
        if let Some(b) = bag {
            // The bag itself (0.3 x 0.2 m): walked up to, not into.
            map = LearnLoop::with_object(map, b, 0.15);
        }
        Ok(map)
    }

    fn go(
        &mut self,
        goal: Pose2,
        bag: Option<(f64, f64)>,
        rng: &mut StdRng,
    ) -> Result<bool, LoopError> {
        let map = self.map(bag)?;
        self.links.walk_to(&map, goal, &RrtSettings::default(), rng)
    }

    fn reset_once(
        &mut self,
        hint: Option<(f64, f64)>,
        rng: &mut StdRng,
    ) -> Result<bool, LoopError> {
        for attempt in 1..=self.cfg.grasp_attempts {
            let Some(seen) =
                self.links
                    .evaluate(self.transport, TaskKind::Sweep, None, None, false)?
            else {
                return Ok(false);
            };
            let Some(bag) = seen.state else {
                tracing::warn!(attempt, "the bag is not in view");
                // Walk up to where the sweeper last saw it and look there.
                if let Some(h) = hint {
                    let body = body_of(&self.links.observe()?);
                    let yaw = (h.1 - body.y).atan2(h.0 - body.x);
                    let map = self.map(None)?;
                    if let Some(stand) = free_pose_facing(&map, h, yaw, 1.3, 180.0) {
                        self.go(stand, Some(h), rng)?;
                    }
                }
                continue;
            };
            let body = body_of(&self.links.observe()?);
            let yaw = (bag.y - body.y).atan2(bag.x - body.x);
            let map = self.map(Some((bag.x, bag.y)))?;
            let Some(stand) = free_pose_facing(&map, (bag.x, bag.y), yaw, 0.85, 180.0) else {
                tracing::warn!(attempt, "no free pose next to the bag");
                continue;
            };
            if !self.go(stand, Some((bag.x, bag.y)), rng)? {
                tracing::warn!(attempt, "could not reach the bag");
                continue;
            }
            let reply = self.links.grasp([bag.x, bag.y, 0.2])?;
            if !reply.success {
                tracing::warn!(attempt, "grasp failed: {}", reply.reason);
                continue;
            }
            let r = self.cfg.reset_region;
            let drop = (rng.random_range(r[0]..=r[2]), rng.random_range(r[1]..=r[3]));
            let body = body_of(&self.links.observe()?);
            let yaw = (drop.1 - body.y).atan2(drop.0 - body.x);
            let carry = Pose2::new(drop.0 - 0.85 * yaw.cos(), drop.1 - 0.85 * yaw.sin(), yaw);
            let arrived = self.go(carry, None, rng)?;
            self.links.release()?;
            let h = self.cfg.reset_home;
            let _ = self.go(Pose2::new(h[0], h[1], h[2]), None, rng)?;
            return Ok(arrived);
        }
        Ok(false)
    }

    /// Answers reset requests until a signal.
    pub fn run(&mut self, summary: &mut Summary) -> Result<(), LoopError> {
        let mut rng = StdRng::seed_from_u64(self.cfg.seed ^ 0x5e5e7);
        let mut last = None;
        while self.transport.wait(Duration::from_millis(5)) {
            let m = match self.channel.try_recv() {
                Ok(Some(m)) => m,
                Ok(None) => continue,
                Err(e) => {
                    tracing::warn!("{e}");
                    continue;
                }
            };
            if m.kind() != Some(CycleKind::NeedsReset) || last == Some(m.cycle) {
                continue;
            }
            last = Some(m.cycle);
            tracing::info!(cycle = m.cycle, "resetting the bag");
            let hint = (m.object_x_m.is_finite() && m.object_y_m.is_finite())
                .then(|| (f64::from(m.object_x_m), f64::from(m.object_y_m)));
            let ok = match self.reset_once(hint, &mut rng) {
                Ok(ok) => ok,
                Err(LoopError::Stopped) => break,
                Err(e) => return Err(e),
            };
            let kind = if ok {
                CycleKind::ResetDone
            } else {
                CycleKind::ResetFailed
            };
            if ok {
                tracing::info!(cycle = m.cycle, "bag put back");
                summary.resets += 1;
            } else {
                summary.reset_failures += 1;
            }
            if let Err(e) = self.channel.send(CycleMessage::new(
                kind,
                self.actor_id,
                m.cycle,
                m.goal_index,
            )) {
                tracing::warn!("{e}");
            }
        }
        Ok(())
    }
}
