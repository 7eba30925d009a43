//! The actor's connections: the robot bridge (robot, world service, camera
//! frames) and the reward server, every call named by address in its error,
//! reward calls retried with back-off. The bridge's and the reward server's
//! wire types stay here as far as possible.

use std::time::{Duration, Instant};

use learner::frames::FrameGeometry;
use protocol::auth::ClientAccess;
use protocol::pb::reward as rpb;
use protocol::pb::robot as bpb;
use protocol::robot::{Playpen, Robot};
use protocol::{Command, Pose2};
use rand::rngs::StdRng;
use shm_schemas::{FrameSource, TransitionSendError, Transport};

use super::observation::body_of;
use crate::config::ActorConfig;
use crate::planning::{CollisionMap, RrtSettings, StepOut, plan_stepping_out};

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
#[derive(Debug, Clone, PartialEq)]
pub struct Seen {
    /// The object's state, when a detection was accepted.
    pub state: Option<rpb::ObjectState>,
    /// The step's reward (only with a state).
    pub reward: Option<f64>,
    /// The step meets the task's success condition.
    pub success: bool,
    /// Why each refused detection was refused (`camera: reason`); with no
    /// state, why the object was not found (none: nothing was detected).
    pub rejected: Vec<String>,
    /// What was looked at, kept only while [`Links::keep`] says so
    /// (recordings, evaluation videos).
    pub kept: Option<Looked>,
}

/// Why each refused detection of `reply` was refused, as `camera: reason`.
pub fn refusals(reply: &rpb::EvaluateReply) -> Vec<String> {
    reply
        .rejected
        .iter()
        .map(|d| format!("{}: {}", d.camera, d.rejected_because))
        .collect()
}

/// The frames the reward server was given and all it said of them.
#[derive(Debug, Clone, PartialEq)]
pub struct Looked {
    /// The frames, as sent.
    pub frames: Vec<rpb::RgbdImage>,
    /// The reply: accepted and refused detections (with their masks), the
    /// reward's terms.
    pub reply: rpb::EvaluateReply,
}

/// How the actor's walks (auto-nav: [`Links::walk_to`]) ended, counted
/// over its run and written into its summary (`walks`): a pre-grasp pose
/// that could not be reached is a skipped episode's usual cause.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct WalkCounts {
    /// The robot arrived (or already stood there).
    pub arrived: u64,
    /// The planner found no path (from the robot or from a pose it could
    /// step out to).
    pub no_path: u64,
    /// The walk stopped making progress: something held the robot (a
    /// railing, an object against its body).
    pub blocked: u64,
    /// The walk ran out of time.
    pub timed_out: u64,
    /// Any other end (cancelled, refused).
    pub other: u64,
}

/// Seconds per stage, summed over the actor's run, written into its
/// summary (`stage_s`): where the time of a sample goes.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct StageTimes {
    /// Reading the robot's state from the bridge.
    pub observe: f64,
    /// Planning paths (RRT*) for auto-nav.
    pub planning: f64,
    /// Commands and navigation: the robot's motion (simulated physics in
    /// the playpen).
    pub motion: f64,
    /// Camera frames from the bridge (rendered in the playpen).
    pub render: f64,
    /// The reward server (detection, segmentation, depth, reward).
    pub reward: f64,
    /// The policy's forward pass.
    pub policy: f64,
    /// Sending transitions to the learner.
    pub transport: f64,
    /// Waiting for the learner (the update-to-data ratio; the pacer's
    /// count, filled in at the end).
    pub learner_wait: f64,
}

/// How the bridge's world keeps time (`None` in [`Links::clock`]: no world
/// service, a real robot).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlaypenClock {
    /// Time moves when a request needs it.
    Fast {
        /// Physics steps per simulated second.
        physics_hz: f64,
    },
    /// Real time times `speedup`.
    Realtime {
        /// Simulated seconds per wall second.
        speedup: f64,
    },
    /// Time moves only on `Step`.
    Lockstep {
        /// Physics steps per simulated second.
        physics_hz: f64,
    },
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
    clock: Option<PlaypenClock>,
    /// Where this actor's time went, by stage.
    pub times: StageTimes,
    /// How its walks ended.
    pub walks: WalkCounts,
    /// How the last walk ended, in words (for the warnings of callers).
    pub last_walk: &'static str,
    /// Keep the frames and the whole reply of each evaluation (with the
    /// detections' masks) in [`Seen::kept`].
    pub keep: bool,
    /// Photographs of the goals, one per goal (`[task] goal_photos`).
    goal_photos: Option<Vec<rpb::RgbdImage>>,
    /// The goal states made from them, each with its photograph's index.
    photo_goals: Vec<(rpb::ObjectState, usize)>,
}

/// A bridge failure at `addr`, or the stop when a signal cut the call short.
pub(crate) fn bridge_err(addr: &str, e: impl std::fmt::Display) -> LoopError {
    // Shutting down: a call cut short by the stop is not a failure.
    if shm_schemas::signal::termination_requested() {
        return LoopError::Stopped;
    }
    LoopError::Bridge {
        addr: addr.to_owned(),
        message: e.to_string(),
    }
}

/// Frames as they arrived, one buffer per source in payload order: each is
/// written once, straight from the received message into the loaned
/// shared-memory sample (no buffer in between).
pub type FrameParts = Vec<Vec<u8>>;

/// An image's RGB bytes, taken out of the message; they must have the
/// layout's size.
fn take_rgb(
    image: &mut bpb::RgbdImage,
    source: &learner::frames::SourceSlice,
    addr: &str,
) -> Result<Vec<u8>, LoopError> {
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
    Ok(std::mem::take(&mut image.rgb))
}

impl Links {
    /// Connects to the bridge and the reward server, retrying every second
    /// (saying so) until both answer or a signal arrives.
    pub fn connect(
        transport: &Transport,
        cfg: &ActorConfig,
        robot_name: &str,
    ) -> Result<Self, LoopError> {
        // One worker thread keeps the connections alive (HTTP/2 pings
        // answered, a closed connection noticed) while this thread blocks
        // outside the runtime, waiting for the learner or between steps; a
        // current-thread runtime let the servers' keepalive drop them.
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .map_err(|e| bridge_err(&cfg.bridge, e))?;
        let bridge_access = ClientAccess::from_files(
            cfg.bridge_token_file.as_deref(),
            cfg.bridge_ca_file.as_deref(),
        )
        .map_err(|e| bridge_err(&cfg.bridge, e))?;
        let reward_access = ClientAccess::from_files(
            cfg.reward_token_file.as_deref(),
            cfg.reward_ca_file.as_deref(),
        )
        .map_err(|e| LoopError::RewardRefused {
            addr: cfg.reward.clone(),
            message: e.to_string(),
        })?;
        let mut said = false;
        loop {
            let robot = rt.block_on(Robot::connect_with(&cfg.bridge, robot_name, &bridge_access));
            let pen = rt.block_on(Playpen::connect_with(&cfg.bridge, &bridge_access));
            // The reward server is reached lazily: an outage is handled
            // per call (pause, retry, truncate), never by guessing.
            let _runtime = rt.enter();
            let reward = reward_access
                .endpoint(&cfg.reward)
                .map(|e| e.connect_timeout(Duration::from_secs(2)).connect_lazy())
                .map_err(|e| e.to_string());
            match (robot, pen, reward) {
                (Ok(robot), Ok(mut pen), Ok(channel)) => {
                    let clock = rt
                        .block_on(pen.timing())
                        .map_err(|e| bridge_err(&cfg.bridge, e))?
                        .map(clock_of);
                    return Ok(Self {
                        rt,
                        robot,
                        pen,
                        reward: protocol::reward::client(channel, &reward_access.bearer),
                        bridge_addr: cfg.bridge.clone(),
                        reward_addr: cfg.reward.clone(),
                        attempts: cfg.reward_attempts,
                        backoff: Duration::from_millis(cfg.reward_backoff_ms),
                        clock,
                        times: StageTimes::default(),
                        walks: WalkCounts::default(),
                        last_walk: "none yet",
                        keep: false,
                        goal_photos: None,
                        photo_goals: Vec::new(),
                    });
                }
                (Err(protocol::robot::BridgeError::Access(e)), _, _) => {
                    return Err(bridge_err(&cfg.bridge, e));
                }
                (Err(protocol::robot::BridgeError::Status(s)), _, _)
                    if matches!(
                        s.code(),
                        tonic::Code::NotFound | tonic::Code::Unauthenticated
                    ) =>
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

    /// How the playpen keeps time; `None` on a real robot (no world
    /// service).
    pub fn clock(&self) -> Option<PlaypenClock> {
        self.clock
    }

    /// Lets `seconds` of the robot's time pass (a pause to let things
    /// settle): simulated time in the playpen's fast and lockstep modes
    /// (no wall time), wall time scaled by the speedup in real time, wall
    /// time on a real robot. `Err(Stopped)` when a signal arrived.
    pub fn pause(&mut self, transport: &Transport, seconds: f64) -> Result<(), LoopError> {
        let wall = match self.clock {
            Some(PlaypenClock::Fast { physics_hz } | PlaypenClock::Lockstep { physics_hz }) => {
                let steps = (seconds * physics_hz).round().clamp(1.0, 100_000.0) as u32;
                let addr = self.bridge_addr.clone();
                let step = self.pen.world().step(bpb::StepRequest { steps });
                Self::call(&self.rt, &addr, step)?;
                return Ok(());
            }
            Some(PlaypenClock::Realtime { speedup }) => seconds / speedup,
            None => seconds,
        };
        if transport.wait(Duration::from_secs_f64(wall)) {
            Ok(())
        } else {
            Err(LoopError::Stopped)
        }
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
        let started = Instant::now();
        let obs = Self::call(&self.rt, &self.bridge_addr, self.robot.observe(false));
        self.times.observe += started.elapsed().as_secs_f64();
        obs
    }

    /// Another robot's body pose (to plan around it).
    pub fn other_pose(&mut self, name: &str) -> Result<Pose2, LoopError> {
        let mut other = self.robot.peer(name);
        let obs = Self::call(&self.rt, &self.bridge_addr, other.observe(false))?;
        Ok(body_of(&obs))
    }

    /// Plans with RRT* over `map` from where the robot is to `goal` and
    /// walks the path; `false` when no path was found or the walk did not
    /// arrive. A start inside the margin (which the planner refuses) first
    /// steps out ([`plan_stepping_out`] with [`StepOut::WALK`]); with no free pose
    /// to step to, it walks straight to a free goal.
    pub fn walk_to(
        &mut self,
        map: &CollisionMap,
        goal: Pose2,
        settings: &RrtSettings,
        rng: &mut StdRng,
    ) -> Result<bool, LoopError> {
        let body = Pose2::iso(body_of(&self.observe()?));
        let started = Instant::now();
        let (start, path) =
            plan_stepping_out(map, body, Pose2::iso(goal), settings, StepOut::WALK, rng);
        self.times.planning += started.elapsed().as_secs_f64();
        let lead = (start != body).then(|| Pose2::from_iso(&start));
        let waypoints: Vec<Pose2> = match path {
            Some(path) => lead
                .into_iter()
                .chain(path.iter().skip(1).map(Pose2::from_iso))
                .collect(),
            None if map.is_free(&Pose2::iso(goal)) && !map.is_free(&start) => vec![goal],
            None => {
                tracing::debug!(
                    from = ?Pose2::from_iso(&start),
                    body_free = map.is_free(&body),
                    start_free = map.is_free(&start),
                    goal_free = map.is_free(&Pose2::iso(goal)),
                    "no path to {goal:?}"
                );
                self.walks.no_path += 1;
                self.last_walk = "the planner found no path";
                return Ok(false);
            }
        };
        if waypoints.is_empty() {
            self.walks.arrived += 1;
            self.last_walk = "arrived";
            return Ok(true);
        }
        let status = bpb::NavStatus::try_from(self.navigate(&waypoints, 60.0)?);
        let (count, words) = match status {
            Ok(bpb::NavStatus::NavArrived) => (&mut self.walks.arrived, "arrived"),
            Ok(bpb::NavStatus::NavBlocked) => (
                &mut self.walks.blocked,
                "the walk was blocked (no progress: a railing or an object held the robot)",
            ),
            Ok(bpb::NavStatus::NavTimedOut) => (&mut self.walks.timed_out, "the walk timed out"),
            _ => (&mut self.walks.other, "the walk ended otherwise"),
        };
        *count += 1;
        self.last_walk = words;
        let arrived = status == Ok(bpb::NavStatus::NavArrived);
        if !arrived {
            tracing::debug!(
                ?status,
                from = ?Pose2::from_iso(&start),
                waypoints = waypoints.len(),
                "the walk to {goal:?} did not arrive"
            );
        }
        Ok(arrived)
    }

    /// One control step.
    pub fn command(&mut self, c: &Command) -> Result<bpb::CommandReply, LoopError> {
        let started = Instant::now();
        let reply = Self::call(&self.rt, &self.bridge_addr, self.robot.command(c));
        self.times.motion += started.elapsed().as_secs_f64();
        reply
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
        let started = Instant::now();
        let nav = async { refused(self.robot.navigate_to(waypoints, timeout_s).await) };
        let status = Self::call(&self.rt, &self.bridge_addr, nav)?.status;
        self.times.motion += started.elapsed().as_secs_f64();
        Ok(status)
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

    /// The third-person frame, and with `ego` the robot's five body
    /// cameras (the front pair, its flanks and its back: the object may be
    /// beside or behind it, hidden from the fixed camera by its body).
    fn frames(&mut self, ego: bool) -> Result<Vec<rpb::RgbdImage>, LoopError> {
        let started = Instant::now();
        let frames = self.frames_untimed(ego);
        self.times.render += started.elapsed().as_secs_f64();
        frames
    }

    fn frames_untimed(&mut self, ego: bool) -> Result<Vec<rpb::RgbdImage>, LoopError> {
        let addr = self.bridge_addr.clone();
        let third = self
            .rt
            .block_on(self.pen.third_person(0))
            .map_err(|e| bridge_err(&addr, e))?;
        let mut frames = vec![third];
        if ego {
            let obs = self
                .rt
                .block_on(self.robot.observe_surround())
                .map_err(|e| bridge_err(&addr, e))?;
            frames.extend(obs.images);
        }
        Ok(frames)
    }

    /// Where `object` and every robot truly are (`WorldService.GroundTruth`):
    /// in the playpen only, for the records of a lost detection, never a
    /// source of reward. `None` on a real robot or when the world does not
    /// know `object`.
    pub fn truth(&mut self, object: &str) -> Result<Option<runfiles::record::Truth>, LoopError> {
        if self.clock.is_none() {
            return Ok(None);
        }
        let addr = self.bridge_addr.clone();
        let reply = self
            .rt
            .block_on(self.pen.world().ground_truth(bpb::Empty {}))
            .map_err(|e| bridge_err(&addr, e))?
            .into_inner();
        let pose = |p: Option<bpb::Pose2>| p.map_or([f64::NAN; 3], |p| [p.x, p.y, p.yaw]);
        let Some(o) = reply.objects.into_iter().find(|o| o.object == object) else {
            return Ok(None);
        };
        Ok(Some(runfiles::record::Truth {
            object: pose(o.pose),
            robots: reply
                .robots
                .into_iter()
                .map(|r| (r.robot, pose(r.pose)))
                .collect(),
        }))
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
    pub fn frame_set(&mut self, geometry: &FrameGeometry) -> Result<FrameParts, LoopError> {
        let started = Instant::now();
        let set = self.frame_set_untimed(geometry);
        self.times.render += started.elapsed().as_secs_f64();
        set
    }

    fn frame_set_untimed(&mut self, geometry: &FrameGeometry) -> Result<FrameParts, LoopError> {
        let addr = self.bridge_addr.clone();
        let mut set = Vec::with_capacity(geometry.step.len());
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
                    let images = ego.as_mut().map(|imgs| {
                        let k = imgs.iter().position(|i| i.camera.ends_with(name));
                        k.map(|k| imgs.swap_remove(k))
                    });
                    images
                        .flatten()
                        .ok_or_else(|| bridge_err(&addr, format!("no {name} camera image")))?
                }
                _ => self
                    .rt
                    .block_on(self.pen.third_person(s.width as u32))
                    .map_err(|e| bridge_err(&addr, e))?,
            };
            let mut image = image;
            set.push(take_rgb(&mut image, s, &addr)?);
        }
        Ok(set)
    }

    /// Takes the goals from photographs, one per goal in order (the
    /// third-person camera's frames, `[task] goal_photos`), instead of
    /// rendering them.
    pub fn use_goal_photos(&mut self, photos: Vec<rpb::RgbdImage>) {
        self.goal_photos = Some(photos);
    }

    /// The goal frames of the pixel profile, per goal source of
    /// `geometry`: the goal's photograph where the goal came from one,
    /// else `object` rendered at `pose` by the third-person camera.
    pub fn goal_frames(
        &mut self,
        geometry: &FrameGeometry,
        object: &str,
        pose: Pose2,
    ) -> Result<FrameParts, LoopError> {
        let addr = self.bridge_addr.clone();
        let mut set = Vec::with_capacity(geometry.goal.len());
        let photo = self
            .photo_goals
            .iter()
            .find(|(g, _)| (g.x, g.y, g.yaw) == (pose.x, pose.y, pose.yaw))
            .and_then(|(_, k)| self.goal_photos.as_ref().map(|p| p[*k].clone()));
        if let Some(photo) = photo {
            for s in &geometry.goal {
                let mut image = protocol::recorded::resized(&photo, s.width as u32)
                    .map_err(|e| bridge_err(&addr, format!("goal photograph: {e}")))?;
                set.push(take_rgb(&mut image, s, &addr)?);
            }
            return Ok(set);
        }
        for s in &geometry.goal {
            let mut image = self
                .rt
                .block_on(self.pen.goal_image(object, pose, s.width as u32))
                .map_err(|e| bridge_err(&addr, e))?;
            set.push(take_rgb(&mut image, s, &addr)?);
        }
        Ok(set)
    }

    /// Asks the reward server about the current frames: the fixed
    /// third-person camera (whose whole view of the pen gives the best
    /// estimate), and the robot's five body cameras too when it sees
    /// nothing (the robot may stand in its way). An outage is retried with
    /// doubling back-off; `Ok(None)` when it stays away.
    pub fn evaluate(
        &mut self,
        transport: &Transport,
        task: &str,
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
        task: &str,
        goal: Option<rpb::ObjectState>,
        previous: Option<rpb::ObjectState>,
        last_step: bool,
        ego: bool,
    ) -> Result<Option<Seen>, LoopError> {
        let mut backoff = self.backoff;
        for attempt in 1..=self.attempts {
            let frames = self.frames(ego)?;
            let sent = self.keep.then(|| frames.clone());
            let request = rpb::EvaluateRequest {
                task: task.to_owned(),
                frames,
                previous,
                goal,
                last_step,
                masks: self.keep,
            };
            let started = Instant::now();
            let reply = self.rt.block_on(self.reward.evaluate(request));
            self.times.reward += started.elapsed().as_secs_f64();
            match reply {
                Ok(reply) => {
                    let r = reply.into_inner();
                    let rejected = refusals(&r);
                    return Ok(Some(Seen {
                        state: r.state,
                        reward: r.reward,
                        success: r.success,
                        rejected,
                        kept: sent.map(|frames| Looked { frames, reply: r }),
                    }));
                }
                // A malformed request or a refused token is not an outage:
                // retrying cannot help.
                Err(s)
                    if matches!(
                        s.code(),
                        tonic::Code::InvalidArgument | tonic::Code::Unauthenticated
                    ) =>
                {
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

    /// The state of goal `k` from its goal image, as the paper extracts
    /// it: the goal's photograph where `[task] goal_photos` gives them,
    /// else the simulated playpen's rendering of `object` at `pose`.
    pub fn goal_from_image(
        &mut self,
        task: &str,
        object: &str,
        k: usize,
        pose: Pose2,
    ) -> Result<rpb::ObjectState, LoopError> {
        let addr = self.bridge_addr.clone();
        let photo = match &self.goal_photos {
            Some(photos) => Some(photos.get(k).cloned().ok_or_else(|| {
                bridge_err(
                    &addr,
                    format!("goal {k}: {} goal photographs", photos.len()),
                )
            })?),
            None => None,
        };
        let image = match photo.clone() {
            Some(p) => p,
            None => self
                .rt
                .block_on(self.pen.goal_image(object, pose, 0))
                .map_err(|e| bridge_err(&addr, e))?,
        };
        let reply = self
            .rt
            .block_on(self.reward.goal_from_image(rpb::GoalRequest {
                task: task.to_owned(),
                frames: vec![image],
            }))
            .map_err(|s| LoopError::RewardRefused {
                addr: self.reward_addr.clone(),
                message: format!("goal image: {}", s.message()),
            })?;
        let goal = reply
            .into_inner()
            .goal
            .ok_or_else(|| LoopError::RewardRefused {
                addr: self.reward_addr.clone(),
                message: "goal image: no goal in the reply".into(),
            })?;
        if photo.is_some() {
            self.photo_goals.push((goal, k));
        }
        Ok(goal)
    }
}

fn clock_of(t: bpb::WorldTime) -> PlaypenClock {
    match bpb::TimeMode::try_from(t.mode) {
        Ok(bpb::TimeMode::TimeRealtime) => PlaypenClock::Realtime { speedup: t.speedup },
        Ok(bpb::TimeMode::TimeLockstep) => PlaypenClock::Lockstep {
            physics_hz: t.physics_hz,
        },
        _ => PlaypenClock::Fast {
            physics_hz: t.physics_hz,
        },
    }
}
