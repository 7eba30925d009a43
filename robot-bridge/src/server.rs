//! The gRPC services over one shared [`World`].
//!
//! In fast mode (the default) time waits for nobody: `Command` and
//! `NavigateTo` step the world themselves, as fast as the CPU allows, until
//! the simulated time their motion needs has passed, and the world stands
//! still while no request needs time. In real-time mode a physics thread
//! steps the world at `physics_hz` simulated steps per simulated second,
//! `speedup` times faster than the wall clock, and the same requests wait
//! (asynchronously) for it. In lockstep mode nothing moves until
//! `WorldService.Step`. Every mode runs the same physics steps of the same
//! length: only the wall time between them differs.
//!
//! Errors: an unknown robot, object or camera is NOT_FOUND; a NaN or
//! out-of-range field, or a wrong image size, is INVALID_ARGUMENT naming
//! the field. No request panics the world.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use tokio::sync::watch;
use tonic::{Request, Response, Status};

use protocol::auth::TokenCheck;
use protocol::channel::ROBOT_MAX_MESSAGE_BYTES;
use protocol::pb::robot as pb;
use protocol::pb::robot::camera_service_server::{CameraService, CameraServiceServer};
use protocol::pb::robot::robot_service_server::{RobotService, RobotServiceServer};
use protocol::pb::robot::world_service_server::{WorldService, WorldServiceServer};

use crate::config::{BridgeConfig, IMAGE_PX_RANGE, SceneKind, StepMode};
use crate::render::{BodyCamera, Camera, Culling, Lighting, RgbdFrame, render};
use crate::world::{
    Command, GraspHint, GraspOutcome, NavStatus, ObjectId, Pose2, Tag, World, WorldError,
};

#[derive(Debug, Clone, Copy, PartialEq)]
struct Timing {
    mode: StepMode,
    speedup: f64,
}

/// The world and its clock, shared by the services and the physics thread.
#[derive(Debug)]
pub struct Sim {
    world: Mutex<World>,
    timing: Mutex<Timing>,
    time_tx: watch::Sender<f64>,
    stop: AtomicBool,
}

impl Sim {
    /// A simulation of `world` under the world's configured timing.
    pub fn new(world: World) -> Arc<Self> {
        let cfg = world.config();
        let timing = Timing {
            mode: cfg.mode,
            speedup: cfg.speedup,
        };
        let (time_tx, _) = watch::channel(0.0);
        Arc::new(Self {
            world: Mutex::new(world),
            timing: Mutex::new(timing),
            time_tx,
            stop: AtomicBool::new(false),
        })
    }

    /// The world, locked. A panic while it was held (there should be none)
    /// does not make it unusable.
    pub fn world(&self) -> MutexGuard<'_, World> {
        self.world.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn timing(&self) -> Timing {
        *self.timing.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Runs the real-time clock until [`Sim::shutdown`]; call on its own
    /// thread.
    pub fn run_clock(&self) {
        let mut origin = Instant::now();
        let mut done = 0u64;
        let mut last = self.timing();
        while !self.stop.load(Ordering::Relaxed) {
            let timing = self.timing();
            if timing != last || timing.mode != StepMode::Realtime {
                origin = Instant::now();
                done = 0;
                last = timing;
            }
            if timing.mode != StepMode::Realtime {
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
            let dt = self.world().config().physics_dt();
            let due = (origin.elapsed().as_secs_f64() * timing.speedup / dt) as u64;
            if due > done {
                // At most 50 steps under one lock so requests get their turn.
                let n = (due - done).min(50);
                let t = {
                    let mut w = self.world();
                    for _ in 0..n {
                        w.step();
                    }
                    w.time_s()
                };
                done += n;
                self.time_tx.send_replace(t);
            } else {
                let wait = ((done + 1) as f64 * dt / timing.speedup
                    - origin.elapsed().as_secs_f64())
                .clamp(0.0, 0.01);
                std::thread::sleep(Duration::from_secs_f64(wait));
            }
        }
    }

    /// Runs [`Sim::run_clock`] on a thread of its own (`sim-clock`); it
    /// ends after [`Sim::shutdown`].
    pub fn spawn_clock(sim: &Arc<Self>) -> std::io::Result<std::thread::JoinHandle<()>> {
        let sim = sim.clone();
        std::thread::Builder::new()
            .name("sim-clock".into())
            .spawn(move || sim.run_clock())
    }

    /// Stops the clock thread.
    pub fn shutdown(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }

    /// Steps the world until simulated time reaches `t_s` (fast mode), at
    /// most `CHUNK` steps under one lock so that other requests get their
    /// turn; concurrent callers share the steps (each stops at its own
    /// time). Also stops early once `done` says so (checked every chunk).
    fn advance_to(&self, t_s: f64, done: impl Fn(&World) -> bool) {
        const CHUNK: usize = 16;
        loop {
            let t = {
                let mut w = self.world();
                if w.time_s() >= t_s - 1e-9 || done(&w) {
                    return;
                }
                for _ in 0..CHUNK {
                    if w.time_s() >= t_s - 1e-9 {
                        break;
                    }
                    w.step();
                }
                w.time_s()
            };
            self.time_tx.send_replace(t);
        }
    }

    /// Waits until simulated time reaches `t_s`: in fast mode by stepping
    /// the world there, in real time by waiting for the clock thread; in
    /// lockstep mode it returns at once.
    async fn wait_until(self: &Arc<Self>, t_s: f64) {
        let mut rx = self.time_tx.subscribe();
        loop {
            match self.timing().mode {
                StepMode::Lockstep => return,
                StepMode::Fast => {
                    let sim = self.clone();
                    let _ =
                        tokio::task::spawn_blocking(move || sim.advance_to(t_s, |_| false)).await;
                    return;
                }
                StepMode::Realtime => {}
            }
            if *rx.borrow_and_update() >= t_s - 1e-9 {
                return;
            }
            // The clock thread may have stopped: wake up now and then.
            let _ = tokio::time::timeout(Duration::from_millis(100), rx.changed()).await;
            if self.stop.load(Ordering::Relaxed) {
                return;
            }
        }
    }
}

fn status_of(e: WorldError) -> Status {
    match e {
        WorldError::UnknownRobot { .. } | WorldError::UnknownObject { .. } => {
            Status::not_found(e.to_string())
        }
        WorldError::InvalidArgument { .. } => Status::invalid_argument(e.to_string()),
    }
}

/// A requested image side: 0 is `configured`; others within the
/// protocol's range, else INVALID_ARGUMENT naming `field`.
pub(crate) fn image_px(requested: u32, configured: u32, field: &str) -> Result<u32, Status> {
    if requested == 0 {
        return Ok(configured);
    }
    if !IMAGE_PX_RANGE.contains(&requested) {
        return Err(Status::invalid_argument(format!(
            "{field} = {requested}: must be 0 (the configured size) or within {}..={}",
            IMAGE_PX_RANGE.start(),
            IMAGE_PX_RANGE.end()
        )));
    }
    Ok(requested)
}

fn pose_in(p: Option<pb::Pose2>, field: &str) -> Result<Pose2, Status> {
    Pose2::from_wire(p.as_ref(), field).map_err(|e| Status::invalid_argument(e.to_string()))
}

fn nav_out(s: NavStatus) -> pb::NavStatus {
    match s {
        NavStatus::Idle => pb::NavStatus::NavIdle,
        NavStatus::Running => pb::NavStatus::NavRunning,
        NavStatus::Arrived => pb::NavStatus::NavArrived,
        NavStatus::Blocked => pb::NavStatus::NavBlocked,
        NavStatus::TimedOut => pb::NavStatus::NavTimedOut,
        NavStatus::Cancelled => pb::NavStatus::NavCancelled,
    }
}

/// The cameras a world has: `third_person`, `map`, and each robot's five
/// body cameras (`front_left`, `front_right`, `left`, `right`, `back`;
/// named `<robot>/front_left` outside a robot's own request).
pub fn camera(world: &World, robot: Option<usize>, name: &str, px: u32) -> Result<Camera, Status> {
    match (name, robot, BodyCamera::named(name)) {
        ("" | "third_person", _, _) => Ok(Camera::third_person(px)),
        ("map", _, _) => Ok(Camera::overhead(px)),
        (_, Some(i), Some(mount)) => Ok(Camera::body(mount, name, px, world.robot_pose(i))),
        _ => {
            if let Some((robot, cam)) = name.split_once('/')
                && let Some(mount) = BodyCamera::named(cam)
            {
                let i = world.robot_index(robot).map_err(status_of)?;
                return Ok(Camera::body(mount, cam, px, world.robot_pose(i)));
            }
            let names: Vec<&str> = BodyCamera::ALL.iter().map(|c| c.name()).collect();
            Err(Status::not_found(format!(
                "unknown camera {}; cameras: third_person, map, {}, and <robot>/<camera> for \
                 each of those",
                protocol::quote(name),
                names.join(", ")
            )))
        }
    }
}

/// The grasp hint pixel (`u`, `v`, within the frame) of `frame` stands
/// for: the point it sees and the object there; `None` when it sees
/// nothing.
pub(crate) fn resolve_pixel(frame: &RgbdFrame, u: u32, v: u32) -> Option<GraspHint> {
    let k = (v * frame.camera.px + u) as usize;
    let z = f64::from(*frame.depth_m.get(k)?);
    if z <= 0.0 {
        return None;
    }
    let p = frame
        .camera
        .back_project(f64::from(u) + 0.5, f64::from(v) + 0.5, z);
    let object = match frame.tags[k] {
        Some(Tag::Object(id)) => Some(id),
        _ => None,
    };
    Some(GraspHint::Resolved {
        point: [p.x, p.y, p.z],
        object,
    })
}

/// What a render needs, taken from the world under its lock so that the
/// ray casting runs without it.
pub(crate) struct RenderJob {
    cameras: Vec<Camera>,
    boxes: Vec<crate::world::DrawBox>,
    lighting: Lighting,
    depth_noise_m: f64,
    seed: u64,
    time_s: f64,
}

impl RenderJob {
    pub(crate) fn new(
        world: &World,
        cameras: Vec<Camera>,
        overrides: &[(ObjectId, Pose2)],
    ) -> Self {
        let noise = &world.config().noise;
        Self {
            cameras,
            boxes: world.draw_boxes(overrides),
            lighting: Lighting::at(
                world.time_s(),
                noise.lighting_amplitude,
                noise.lighting_period_s,
            ),
            depth_noise_m: noise.depth_noise_m,
            seed: world
                .seed()
                .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                .wrapping_add(world.steps()),
            time_s: world.time_s(),
        }
    }

    pub(crate) fn run(&self) -> Vec<RgbdFrame> {
        self.cameras
            .iter()
            .enumerate()
            .map(|(k, cam)| {
                render(
                    cam,
                    &self.boxes,
                    self.lighting,
                    self.depth_noise_m,
                    self.seed.wrapping_add(k as u64 * 7919),
                    Culling::Screen,
                )
            })
            .collect()
    }
}

/// The three services.
#[derive(Debug, Clone)]
pub struct Services {
    sim: Arc<Sim>,
}

impl Services {
    /// Services over `sim`.
    pub fn new(sim: Arc<Sim>) -> Self {
        Self { sim }
    }

    fn robot(&self, name: &str) -> Result<usize, Status> {
        self.sim.world().robot_index(name).map_err(status_of)
    }

    /// Serves all three services on `listener` until `shutdown` resolves.
    pub async fn serve(
        self,
        listener: tokio::net::TcpListener,
        access: Access,
        shutdown: impl std::future::Future<Output = ()> + Send,
    ) -> Result<(), tonic::transport::Error> {
        self.serve_some(listener, access, true, shutdown).await
    }

    /// Serves the world and the cameras but not the robots on `listener`
    /// until `shutdown` resolves: the playpen behind the Spot emulator,
    /// whose robots are served as Spots.
    pub async fn serve_playpen(
        self,
        listener: tokio::net::TcpListener,
        access: Access,
        shutdown: impl std::future::Future<Output = ()> + Send,
    ) -> Result<(), tonic::transport::Error> {
        self.serve_some(listener, access, false, shutdown).await
    }

    async fn serve_some(
        self,
        listener: tokio::net::TcpListener,
        access: Access,
        robots: bool,
        shutdown: impl std::future::Future<Output = ()> + Send,
    ) -> Result<(), tonic::transport::Error> {
        use tonic::service::interceptor::InterceptedService;
        let incoming = protocol::incoming::guarded(listener);
        let check = TokenCheck::new(access.token);
        let mut builder = protocol::channel::server();
        if let Some(tls) = access.tls {
            builder = builder.tls_config(tls)?;
        }
        let robot = robots.then(|| {
            InterceptedService::new(
                RobotServiceServer::new(self.clone())
                    .max_decoding_message_size(ROBOT_MAX_MESSAGE_BYTES)
                    .max_encoding_message_size(ROBOT_MAX_MESSAGE_BYTES),
                check.clone(),
            )
        });
        builder
            .add_optional_service(robot)
            .add_service(InterceptedService::new(
                CameraServiceServer::new(self.clone())
                    .max_decoding_message_size(ROBOT_MAX_MESSAGE_BYTES)
                    .max_encoding_message_size(ROBOT_MAX_MESSAGE_BYTES),
                check.clone(),
            ))
            .add_service(InterceptedService::new(
                WorldServiceServer::new(self)
                    .max_decoding_message_size(ROBOT_MAX_MESSAGE_BYTES)
                    .max_encoding_message_size(ROBOT_MAX_MESSAGE_BYTES),
                check,
            ))
            .serve_with_incoming_shutdown(incoming, shutdown)
            .await
    }
}

/// Who may call the bridge: the bearer token every call must carry (none:
/// anyone who can reach it, so loopback only) and the TLS identity.
#[derive(Debug, Clone, Default)]
pub struct Access {
    /// The token.
    pub token: Option<String>,
    /// The certificate and key.
    pub tls: Option<tonic::transport::ServerTlsConfig>,
}

#[tonic::async_trait]
impl RobotService for Services {
    async fn get_observation(
        &self,
        request: Request<pb::ObservationRequest>,
    ) -> Result<Response<pb::Observation>, Status> {
        let req = request.into_inner();
        let i = self.robot(&req.robot)?;
        let (obs, job) = {
            let world = self.sim.world();
            let px = image_px(req.image_px, world.config().ego_px, "image_px")?;
            let obs = world.observe(i);
            let job = req.with_images.then(|| {
                let mounts = if req.surround {
                    &BodyCamera::ALL[..]
                } else {
                    &BodyCamera::ALL[..2]
                };
                let cams = mounts
                    .iter()
                    .map(|&m| Camera::body(m, m.name(), px, obs.body))
                    .collect();
                RenderJob::new(&world, cams, &[])
            });
            (obs, job)
        };
        let images = match job {
            Some(job) => job.run().iter().map(|f| f.to_wire(job.time_s)).collect(),
            None => Vec::new(),
        };
        Ok(Response::new(pb::Observation {
            robot: obs.name,
            body: Some(obs.body.to_wire()),
            hand: Some(obs.hand.to_wire()),
            gripper_open: obs.gripper_open,
            grasped_object: obs.holding.map(|o| o.name().to_owned()).unwrap_or_default(),
            images,
            sim_time_s: obs.time_s,
            nav: nav_out(obs.nav) as i32,
            clipped_commands: obs.clipped_commands,
        }))
    }

    async fn command(
        &self,
        request: Request<pb::CommandRequest>,
    ) -> Result<Response<pb::CommandReply>, Status> {
        let req = request.into_inner();
        let cmd =
            Command::from_request(&req).map_err(|e| Status::invalid_argument(e.to_string()))?;
        let i = self.robot(&req.robot)?;
        let (outcome, until) = {
            let mut world = self.sim.world();
            let outcome = world.command(i, &cmd).map_err(status_of)?;
            (outcome, world.time_s() + world.config().control_dt_s)
        };
        self.sim.wait_until(until).await;
        let mut world = self.sim.world();
        let mut events = outcome.events;
        events.extend(world.take_events(i));
        Ok(Response::new(pb::CommandReply {
            allowed_fraction: outcome.allowed_fraction,
            clipped: outcome.allowed_fraction < 1.0,
            events,
            body: Some(world.robot_pose(i).to_wire()),
            sim_time_s: world.time_s(),
        }))
    }

    async fn grasp(
        &self,
        request: Request<pb::GraspRequest>,
    ) -> Result<Response<pb::GraspReply>, Status> {
        let req = request.into_inner();
        let i = self.robot(&req.robot)?;
        let hint = match req.target {
            None => {
                return Err(Status::invalid_argument(
                    "target is missing: give a pixel or a point",
                ));
            }
            Some(pb::grasp_request::Target::Point(p)) => GraspHint::Point([p.x, p.y, p.z]),
            Some(pb::grasp_request::Target::Pixel(hint)) => {
                let job = {
                    let world = self.sim.world();
                    let configured = if hint.camera == "third_person" {
                        world.config().third_person_px
                    } else {
                        world.config().ego_px
                    };
                    let px = image_px(hint.image_px, configured, "pixel.image_px")?;
                    let cam = camera(&world, Some(i), &hint.camera, px)?;
                    for (field, value) in [("pixel.u", hint.u), ("pixel.v", hint.v)] {
                        if value >= px {
                            return Err(Status::invalid_argument(format!(
                                "{field} = {value}: must be below the image size {px}"
                            )));
                        }
                    }
                    RenderJob::new(&world, vec![cam], &[])
                };
                let Some(resolved) = resolve_pixel(&job.run()[0], hint.u, hint.v) else {
                    return Ok(Response::new(pb::GraspReply {
                        success: false,
                        object: String::new(),
                        reason: format!("pixel ({}, {}) sees nothing", hint.u, hint.v),
                    }));
                };
                resolved
            }
        };
        let outcome = self.sim.world().grasp(i, hint).map_err(status_of)?;
        Ok(Response::new(match outcome {
            GraspOutcome::Grasped(id) => pb::GraspReply {
                success: true,
                object: id.name().to_owned(),
                reason: String::new(),
            },
            GraspOutcome::Failed(reason) => pb::GraspReply {
                success: false,
                object: String::new(),
                reason,
            },
        }))
    }

    async fn release(
        &self,
        request: Request<pb::RobotRequest>,
    ) -> Result<Response<pb::ReleaseReply>, Status> {
        let i = self.robot(&request.into_inner().robot)?;
        let mut world = self.sim.world();
        let held = world.observe(i).holding;
        let outcome = world
            .release(i)
            .unwrap_or_else(|| "the hand held nothing".into());
        Ok(Response::new(pb::ReleaseReply {
            object: held.map(|o| o.name().to_owned()).unwrap_or_default(),
            outcome,
        }))
    }

    async fn navigate_to(
        &self,
        request: Request<pb::NavigateRequest>,
    ) -> Result<Response<pb::NavigateReply>, Status> {
        let req = request.into_inner();
        let i = self.robot(&req.robot)?;
        let waypoints = req
            .waypoints
            .iter()
            .enumerate()
            .map(|(k, w)| pose_in(Some(*w), &format!("waypoints[{k}]")))
            .collect::<Result<Vec<_>, _>>()?;
        self.sim
            .world()
            .navigate(i, &waypoints, req.timeout_s)
            .map_err(status_of)?;
        let deadline = self.sim.world().time_s() + req.timeout_s;
        let mut rx = self.sim.time_tx.subscribe();
        loop {
            let mode = self.sim.timing().mode;
            if mode == StepMode::Fast {
                // Walk until the navigation ends (or its timeout, which the
                // world enforces, is well past).
                let sim = self.sim.clone();
                let _ = tokio::task::spawn_blocking(move || {
                    sim.advance_to(deadline + 1.0, |w| w.observe(i).nav != NavStatus::Running)
                })
                .await;
            }
            {
                let world = self.sim.world();
                let obs = world.observe(i);
                let realtime = mode == StepMode::Realtime;
                if obs.nav != NavStatus::Running || !realtime || world.time_s() > deadline + 1.0 {
                    return Ok(Response::new(pb::NavigateReply {
                        status: nav_out(obs.nav) as i32,
                        body: Some(obs.body.to_wire()),
                        sim_time_s: obs.time_s,
                    }));
                }
            }
            let _ = tokio::time::timeout(Duration::from_millis(100), rx.changed()).await;
        }
    }

    async fn stop(
        &self,
        request: Request<pb::RobotRequest>,
    ) -> Result<Response<pb::StopReply>, Status> {
        let i = self.robot(&request.into_inner().robot)?;
        self.sim.world().stop(i);
        Ok(Response::new(pb::StopReply {}))
    }
}

#[tonic::async_trait]
impl CameraService for Services {
    async fn get_image(
        &self,
        request: Request<pb::ImageRequest>,
    ) -> Result<Response<pb::RgbdImage>, Status> {
        let req = request.into_inner();
        let job = {
            let world = self.sim.world();
            let px = image_px(req.image_px, world.config().third_person_px, "image_px")?;
            let cam = camera(&world, None, &req.camera, px)?;
            RenderJob::new(&world, vec![cam], &[])
        };
        Ok(Response::new(job.run()[0].to_wire(job.time_s)))
    }
}

impl Services {
    fn time(&self) -> pb::WorldTime {
        let timing = self.sim.timing();
        let world = self.sim.world();
        pb::WorldTime {
            sim_time_s: world.time_s(),
            steps: world.steps(),
            mode: match timing.mode {
                StepMode::Fast => pb::TimeMode::TimeFast,
                StepMode::Realtime => pb::TimeMode::TimeRealtime,
                StepMode::Lockstep => pb::TimeMode::TimeLockstep,
            } as i32,
            speedup: timing.speedup,
            physics_hz: world.config().physics_hz,
        }
    }
}

#[tonic::async_trait]
impl WorldService for Services {
    async fn reset(
        &self,
        request: Request<pb::ResetRequest>,
    ) -> Result<Response<pb::WorldTime>, Status> {
        let req = request.into_inner();
        let scene = if req.scene.is_empty() {
            self.sim.world().config().scene
        } else {
            SceneKind::from_name(&req.scene).ok_or_else(|| {
                Status::not_found(format!(
                    "unknown scene {}; scenes: chair, dustpan, sweep",
                    protocol::quote(&req.scene)
                ))
            })?
        };
        self.sim.world().reset(scene, req.seed);
        self.sim.time_tx.send_replace(0.0);
        Ok(Response::new(self.time()))
    }

    async fn set_object_pose(
        &self,
        request: Request<pb::ObjectPose>,
    ) -> Result<Response<pb::WorldTime>, Status> {
        let req = request.into_inner();
        let pose = pose_in(req.pose, "pose")?;
        self.sim
            .world()
            .set_object_pose(&req.object, pose)
            .map_err(status_of)?;
        Ok(Response::new(self.time()))
    }

    async fn set_robot_pose(
        &self,
        request: Request<pb::RobotPose>,
    ) -> Result<Response<pb::WorldTime>, Status> {
        let req = request.into_inner();
        let pose = pose_in(req.pose, "pose")?;
        let i = self.robot(&req.robot)?;
        self.sim
            .world()
            .set_robot_pose(i, pose)
            .map_err(status_of)?;
        Ok(Response::new(self.time()))
    }

    async fn step(
        &self,
        request: Request<pb::StepRequest>,
    ) -> Result<Response<pb::WorldTime>, Status> {
        let steps = request.into_inner().steps;
        if self.sim.timing().mode == StepMode::Realtime {
            return Err(Status::failed_precondition(
                "Step needs lockstep or fast mode (the clock thread steps the world in real \
                 time); call SetTiming(TIME_LOCKSTEP) or SetTiming(TIME_FAST) first",
            ));
        }
        if steps == 0 || steps > 100_000 {
            return Err(Status::invalid_argument(format!(
                "steps = {steps}: must be within 1..=100000"
            )));
        }
        let t = {
            let mut world = self.sim.world();
            for _ in 0..steps {
                world.step();
            }
            world.time_s()
        };
        self.sim.time_tx.send_replace(t);
        Ok(Response::new(self.time()))
    }

    async fn set_timing(
        &self,
        request: Request<pb::TimingRequest>,
    ) -> Result<Response<pb::WorldTime>, Status> {
        let req = request.into_inner();
        let mode = match pb::TimeMode::try_from(req.mode) {
            Ok(pb::TimeMode::TimeUnchanged) => None,
            Ok(pb::TimeMode::TimeRealtime) => Some(StepMode::Realtime),
            Ok(pb::TimeMode::TimeLockstep) => Some(StepMode::Lockstep),
            Ok(pb::TimeMode::TimeFast) => Some(StepMode::Fast),
            Err(_) => {
                return Err(Status::invalid_argument(format!(
                    "mode = {}: not a TimeMode",
                    req.mode
                )));
            }
        };
        if req.speedup != 0.0
            && !(req.speedup.is_finite() && (0.01..=1000.0).contains(&req.speedup))
        {
            return Err(Status::invalid_argument(format!(
                "speedup = {}: must be 0 (unchanged) or within 0.01..=1000",
                req.speedup
            )));
        }
        {
            let mut timing = self.sim.timing.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(mode) = mode {
                timing.mode = mode;
            }
            if req.speedup != 0.0 {
                timing.speedup = req.speedup;
            }
        }
        Ok(Response::new(self.time()))
    }

    async fn ground_truth(
        &self,
        _request: Request<pb::Empty>,
    ) -> Result<Response<pb::GroundTruthReply>, Status> {
        let world = self.sim.world();
        let objects = world
            .ground_truth()
            .into_iter()
            .map(|o| pb::ObjectState {
                object: o.id.name().to_owned(),
                pose: Some(o.pose.to_wire()),
                part_height_m: o.part_height_m,
                upright: o.upright,
                held_by: o.held_by.unwrap_or_default(),
            })
            .collect();
        let robots = (0..world.robot_names().len())
            .map(|i| pb::RobotPose {
                robot: world.observe(i).name,
                pose: Some(world.robot_pose(i).to_wire()),
            })
            .collect();
        Ok(Response::new(pb::GroundTruthReply {
            objects,
            robots,
            sim_time_s: world.time_s(),
        }))
    }

    async fn render(
        &self,
        request: Request<pb::RenderRequest>,
    ) -> Result<Response<pb::RgbdImage>, Status> {
        let req = request.into_inner();
        let mut overrides = Vec::new();
        for (k, o) in req.overrides.iter().enumerate() {
            let id = ObjectId::from_name(&o.object).ok_or_else(|| {
                Status::not_found(format!(
                    "overrides[{k}].object = {}: not an object (chair, bag, dustpan, broom)",
                    protocol::quote(&o.object)
                ))
            })?;
            overrides.push((id, pose_in(o.pose, &format!("overrides[{k}].pose"))?));
        }
        let job = {
            let world = self.sim.world();
            let px = image_px(req.image_px, world.config().third_person_px, "image_px")?;
            let cam = camera(&world, None, &req.camera, px)?;
            RenderJob::new(&world, vec![cam], &overrides)
        };
        Ok(Response::new(job.run()[0].to_wire(job.time_s)))
    }
}

/// Runs `robot-bridge sim` on `listen` until SIGINT/SIGTERM: binds, prints
/// `robot-bridge: listening on ADDR` (the bound address, so port 0 works),
/// serves, and stops the clock thread on the way out.
pub fn run_sim(
    cfg: BridgeConfig,
    robots: &[shm_schemas::robots::RobotEntry],
    listen: SocketAddr,
    access: Access,
) -> anyhow::Result<()> {
    protocol::channel::refuse_open_listen(listen, access.token.is_some())?;
    if let Some(tls) = &access.tls {
        // A bad certificate or key is an error before "listening".
        protocol::channel::server()
            .tls_config(tls.clone())
            .map_err(|e| anyhow::anyhow!("the TLS certificate or key is unusable: {e}"))?;
    }
    let sim = Sim::new(World::new(cfg, robots));
    let clock = Sim::spawn_clock(&sim)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let result = runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(listen)
            .await
            .map_err(|e| anyhow::anyhow!("cannot listen on {listen}: {e}"))?;
        let addr = listener.local_addr()?;
        println!("robot-bridge: listening on {addr}");
        use std::io::Write;
        std::io::stdout().flush()?;
        let shutdown = async {
            shm_schemas::signal::terminated().await;
            tracing::info!("stopping");
        };
        Services::new(sim.clone())
            .serve(listener, access, shutdown)
            .await?;
        anyhow::Ok(())
    });
    sim.shutdown();
    let _ = clock.join();
    result
}
