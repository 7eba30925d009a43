//! One Spot behind the robots' protocol: logged in, its clock synced, its
//! lease kept, our e-stop endpoint checked in, powered and standing,
//! localised on its GraphNav map; each protocol call carried out through
//! the Spot API, every pose in the playpen's frame
//! (`playpen_tform_vision` = `playpen_tform_seed` × `seed_tform_vision`,
//! the latter refreshed from GraphNav at most every
//! [`LOCALISATION_EVERY`]). Heights are above the floor: the ground
//! plane estimate's frame (`gpe`) where the robot gives it, else the
//! `vision` frame's z = 0.

use std::sync::{Mutex, PoisonError};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Point3};
use protocol::pb::robot as pb;
use protocol::{Command, Gripper, HandPose, Pose2};
use spot_api::client::{Spot, SpotError, TIME_SYNC_ROUNDS};
use spot_api::command::Limbs;
use spot_api::estop::EstopKeeper;
use spot_api::frames::{from_planar, planar};
use spot_api::lease::{LeaseKeeper, RETAIN_EVERY};
use spot_api::manipulation::Target;
use tonic::Status;

use crate::server::image_px;
use crate::world::{HAND_X_RANGE, HAND_Y_RANGE, HAND_Z_RANGE, clearance, railing_fraction};

/// How often the map's frame is read again from GraphNav.
pub const LOCALISATION_EVERY: Duration = Duration::from_secs(1);
/// How often each image source's rate is logged.
pub const RATE_EVERY: Duration = Duration::from_secs(30);
/// How long a grasp may take.
pub const GRASP_WITHIN: Duration = Duration::from_secs(15);
/// The longest a trajectory command runs before it is sent again (a
/// robot refuses end times far ahead).
const TRAJECTORY_SLICE: Duration = Duration::from_secs(8);
/// A navigation that gains no ground for this long is blocked.
const NAV_STALL: Duration = Duration::from_secs(3);
/// How close counts as at a waypoint: metres, and radians at the last.
const ARRIVED_M: f64 = 0.1;
const ARRIVED_RAD: f64 = 0.15;

/// The limits and frames a bridge applies, from the task file and the
/// command line.
#[derive(Debug, Clone)]
pub struct Limits {
    /// One control step's length, seconds.
    pub control_dt_s: f64,
    /// Base speed limit, m/s.
    pub max_speed_mps: f64,
    /// Yaw-rate limit, rad/s.
    pub max_yaw_rate_rps: f64,
    /// Clearance kept from the railings, metres.
    pub railing_margin_m: f64,
    /// The ego cameras' side when a request says 0, pixels.
    pub ego_px: u32,
    /// Where the playpen's frame lies on the map (`seed_tform_playpen`).
    pub playpen_in_map: [f64; 3],
    /// The oldest frame taken.
    pub max_image_age: Duration,
    /// What the task's hand grasps (named in replies).
    pub object: String,
}

/// One Spot, ready to practise.
#[derive(Debug)]
pub struct SpotRobot {
    /// Its name in the task file.
    pub name: String,
    spot: Spot,
    lease: Mutex<Option<LeaseKeeper>>,
    estop: Mutex<Option<EstopKeeper>>,
    limits: Limits,
    seed_tform_vision: Mutex<(Isometry3<f64>, Instant)>,
    /// What the hand holds, as far as the bridge knows.
    held: Mutex<Option<String>>,
    nav: Mutex<pb::NavStatus>,
    clipped: std::sync::atomic::AtomicU64,
    started: Instant,
    /// Bumped by every `Stop`, `Command` and the bridge's stop: a walk or
    /// a grasp under way ends when it changes.
    moves: tokio::sync::watch::Sender<u64>,
    /// Frames received per image source since the window's start.
    rates: Mutex<(Instant, std::collections::BTreeMap<String, u32>)>,
}

/// Sends the robot a stop when dropped while armed: a walk cut short (its
/// caller gone, an error) leaves no trajectory running.
struct StopOnDrop<'a> {
    robot: &'a SpotRobot,
    lease: Option<spot_api::bosdyn::api::Lease>,
}

impl StopOnDrop<'_> {
    fn disarm(mut self) {
        self.lease = None;
    }
}

impl Drop for StopOnDrop<'_> {
    fn drop(&mut self) {
        if let Some(lease) = self.lease.take() {
            let spot = self.robot.spot.clone();
            let name = self.robot.name.clone();
            tokio::spawn(async move {
                if let Err(e) = spot_api::command::stop(&spot, &lease).await {
                    tracing::error!("{name}: stopping after a walk cut short: {e}");
                }
            });
        }
    }
}

fn spot_status(robot: &str, e: SpotError) -> Status {
    let s = Status::from(e);
    Status::new(s.code(), format!("{robot}: {}", s.message()))
}

/// The Spot camera behind a protocol camera name.
fn spot_camera(name: &str) -> Option<&'static str> {
    Some(match name {
        "front_left" => "frontleft",
        "front_right" => "frontright",
        "left" => "left",
        "right" => "right",
        "back" => "back",
        _ => return None,
    })
}

impl SpotRobot {
    /// Connects to the Spot at `addr` as `name` and readies it: login,
    /// time sync, the lease (taken from another owner only with `take`),
    /// our e-stop endpoint (`estop_timeout`), power, stand, localisation
    /// from a fiducial. What was acquired is given back on failure.
    pub async fn start(
        name: &str,
        addr: &str,
        login: (&str, &str, &[u8]),
        take: bool,
        estop_timeout: Duration,
        limits: Limits,
    ) -> anyhow::Result<Self> {
        use anyhow::Context;
        let (username, password, ca) = login;
        let mut spot = Spot::new(addr, ca.to_vec(), &format!("autopractice-bridge-{name}"));
        spot.authenticate(username, password)
            .await
            .with_context(|| format!("{name} at {addr}: login"))?;
        spot.list_services()
            .await
            .with_context(|| format!("{name} at {addr}: the directory"))?;
        spot.sync_time(TIME_SYNC_ROUNDS)
            .await
            .with_context(|| format!("{name} at {addr}: time sync"))?;
        let lease = LeaseKeeper::start(&spot, take, RETAIN_EVERY)
            .await
            .with_context(|| format!("{name} at {addr}: the lease"))?;
        let robot = Self {
            name: name.to_owned(),
            spot,
            lease: Mutex::new(Some(lease)),
            estop: Mutex::new(None),
            limits,
            seed_tform_vision: Mutex::new((Isometry3::identity(), Instant::now())),
            held: Mutex::new(None),
            nav: Mutex::new(pb::NavStatus::NavIdle),
            clipped: std::sync::atomic::AtomicU64::new(0),
            started: Instant::now(),
            moves: tokio::sync::watch::channel(0).0,
            rates: Mutex::new((Instant::now(), std::collections::BTreeMap::new())),
        };
        match robot.ready(estop_timeout).await {
            Ok(()) => Ok(robot),
            Err(e) => {
                let _ = robot.finish().await;
                Err(e.context(format!("{name} at {addr}")))
            }
        }
    }

    async fn ready(&self, estop_timeout: Duration) -> anyhow::Result<()> {
        use anyhow::Context;
        let estop = EstopKeeper::start(
            &self.spot,
            &format!("autopractice-{}", self.name),
            estop_timeout,
        )
        .await
        .context("the e-stop endpoint")?;
        *self.estop.lock().unwrap_or_else(PoisonError::into_inner) = Some(estop);
        let lease = self
            .lease_now()
            .map_err(|s| anyhow::anyhow!(s.message().to_owned()))?;
        spot_api::power::power(&self.spot, &lease, true)
            .await
            .context("powering on")?;
        spot_api::command::stand(&self.spot, &lease)
            .await
            .context("standing up")?;
        spot_api::graph_nav::localize_at_fiducial(&self.spot)
            .await
            .context("localising on the map from a fiducial")?;
        self.refresh_localisation(true)
            .await
            .map_err(|s| anyhow::anyhow!(s.message().to_owned()))?;
        tracing::info!("{}: powered, standing, localised", self.name);
        Ok(())
    }

    /// Stops, sits and powers off (straight off only if that fails), ends
    /// the e-stop endpoint and gives the lease back; each failure is
    /// logged, none stops the rest. `true` when every step succeeded.
    pub async fn finish(&self) -> bool {
        self.moves.send_modify(|m| *m += 1);
        let mut ok = true;
        let lease = self
            .lease
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take();
        match lease.as_ref().map(LeaseKeeper::lease) {
            Some(Ok(l)) => {
                if let Err(e) = spot_api::command::stop(&self.spot, &l).await {
                    tracing::error!("{}: stop: {e}", self.name);
                    ok = false;
                }
                if let Err(e) = spot_api::command::safe_power_off(&self.spot, &l).await {
                    tracing::error!("{}: safe power-off: {e}; cutting power", self.name);
                    ok = false;
                    if let Err(e) = spot_api::power::power(&self.spot, &l, false).await {
                        tracing::error!("{}: power off: {e}", self.name);
                    }
                }
            }
            Some(Err(e)) => {
                tracing::error!(
                    "{}: not sat down or powered off by this bridge: {e}",
                    self.name
                );
                ok = false;
            }
            None => {}
        }
        let estop = self
            .estop
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take();
        if let Some(estop) = estop
            && let Err(e) = estop.finish().await
        {
            tracing::warn!("{}: ending the e-stop endpoint: {e}", self.name);
            ok = false;
        }
        if let Some(keeper) = lease
            && let Err(e) = keeper.finish().await
        {
            tracing::warn!("{}: giving the lease back: {e}", self.name);
            ok = false;
        }
        if ok {
            tracing::info!("{}: sat down, powered off, lease returned", self.name);
        }
        ok
    }

    /// Ends any walk or grasp under way and stops the robot (the bridge
    /// is stopping).
    pub async fn halt(&self) {
        self.moves.send_modify(|m| *m += 1);
        if let Ok(l) = self.lease_now()
            && let Err(e) = spot_api::command::stop(&self.spot, &l).await
        {
            tracing::error!("{}: stop: {e}", self.name);
        }
    }

    /// A future that ends once the robot is told to move otherwise than
    /// since `epoch`.
    async fn superseded(&self, epoch: u64) {
        let mut rx = self.moves.subscribe();
        let _ = rx.wait_for(|m| *m != epoch).await;
    }

    fn lease_now(&self) -> Result<spot_api::bosdyn::api::Lease, Status> {
        match &*self.lease.lock().unwrap_or_else(PoisonError::into_inner) {
            Some(keeper) => keeper.lease().map_err(|e| spot_status(&self.name, e)),
            None => Err(Status::unavailable(format!(
                "{}: the bridge is stopping",
                self.name
            ))),
        }
    }

    /// What the hand holds, locked.
    fn held(&self) -> std::sync::MutexGuard<'_, Option<String>> {
        self.held.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn err(&self) -> impl Fn(SpotError) -> Status + '_ {
        |e| spot_status(&self.name, e)
    }

    async fn refresh_localisation(&self, now: bool) -> Result<(), Status> {
        let due = now
            || self
                .seed_tform_vision
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .1
                .elapsed()
                > LOCALISATION_EVERY;
        if !due {
            return Ok(());
        }
        match spot_api::graph_nav::seed_tform_vision(&self.spot)
            .await
            .map_err(self.err())?
        {
            Some(t) => {
                *self
                    .seed_tform_vision
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner) = (t, Instant::now());
                Ok(())
            }
            None => Err(Status::failed_precondition(format!(
                "{}: GraphNav: not localised on the map (no pose is given outside the playpen frame)",
                self.name
            ))),
        }
    }

    /// `playpen_tform_vision` now.
    async fn playpen_tform_vision(&self) -> Result<Isometry3<f64>, Status> {
        self.refresh_localisation(false).await?;
        let seed_vision = self
            .seed_tform_vision
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .0;
        Ok(from_planar(self.limits.playpen_in_map, 0.0).inverse() * seed_vision)
    }

    fn time_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    /// The body in the playpen, the hand relative to it, the claw, and
    /// the body's height above the floor.
    async fn state(&self) -> Result<(Pose2, HandPose, bool, bool, f64), Status> {
        let state = spot_api::power::robot_state(&self.spot)
            .await
            .map_err(self.err())?;
        let (vision_body, body_hand) =
            spot_api::frames::body_and_hand(&state).ok_or_else(|| {
                Status::internal(format!(
                    "{}: the robot state has no body in vision",
                    self.name
                ))
            })?;
        let playpen_vision = self.playpen_tform_vision().await?;
        let [x, y, yaw] = planar(&(playpen_vision * vision_body));
        let floor = spot_api::frames::floor_in_vision(&state);
        let hand = body_hand.map_or(HandPose::default(), |h| {
            let [hx, hy, hyaw] = planar(&h);
            HandPose {
                x: hx,
                y: hy,
                z: (vision_body * h).translation.vector.z - floor,
                yaw: hyaw,
            }
        });
        let claw = state.manipulator_state.unwrap_or_default();
        Ok((
            Pose2::new(x, y, yaw),
            hand,
            claw.gripper_open_percentage > 50.0,
            claw.is_gripper_holding_item,
            vision_body.translation.vector.z - floor,
        ))
    }

    /// `GetObservation`.
    pub async fn observe(&self, req: &pb::ObservationRequest) -> Result<pb::Observation, Status> {
        let (body, hand, open, holding, _) = self.state().await?;
        if !holding {
            *self.held() = None;
        }
        let images = if req.with_images {
            let px = image_px(req.image_px, self.limits.ego_px, "image_px")?;
            let cameras: &[&str] = if req.surround {
                &["front_left", "front_right", "left", "right", "back"]
            } else {
                &["front_left", "front_right"]
            };
            self.frames(cameras, px).await?
        } else {
            Vec::new()
        };
        let object = self.held().clone();
        Ok(pb::Observation {
            robot: self.name.clone(),
            body: Some(body.to_wire()),
            hand: Some(hand.to_wire()),
            gripper_open: open,
            grasped_object: object.unwrap_or_default(),
            images,
            sim_time_s: self.time_s(),
            nav: *self.nav.lock().unwrap_or_else(PoisonError::into_inner) as i32,
            clipped_commands: self.clipped.load(std::sync::atomic::Ordering::Relaxed),
        })
    }

    /// Colour and depth of `cameras` (protocol names) at `px` pixels, in
    /// the playpen's frame.
    async fn frames(&self, cameras: &[&str], px: u32) -> Result<Vec<pb::RgbdImage>, Status> {
        let mut names = Vec::new();
        for c in cameras {
            let s =
                spot_camera(c).ok_or_else(|| Status::not_found(format!("unknown camera {c}")))?;
            names.push(format!("{s}_fisheye_image"));
            names.push(format!("{s}_depth_in_visual_frame"));
        }
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let shots = spot_api::image::get(&self.spot, &refs, self.limits.max_image_age)
            .await
            .map_err(self.err())?;
        self.count_frames(&names);
        let playpen_vision = self.playpen_tform_vision().await?;
        let mut out = Vec::new();
        for (camera, pair) in cameras.iter().zip(shots.chunks_exact(2)) {
            let frame = super::images::to_rgbd(
                camera,
                &pair[0],
                &pair[1],
                &playpen_vision,
                px,
                self.time_s(),
            )
            .map_err(|e| Status::new(e.code(), format!("{}: {}", self.name, e.message())))?;
            out.push(frame);
        }
        Ok(out)
    }

    /// Counts a frame of each of `sources` and logs each source's rate
    /// every [`RATE_EVERY`].
    fn count_frames(&self, sources: &[String]) {
        let mut rates = self.rates.lock().unwrap_or_else(PoisonError::into_inner);
        for s in sources {
            *rates.1.entry(s.clone()).or_default() += 1;
        }
        let elapsed = rates.0.elapsed();
        if elapsed >= RATE_EVERY {
            let each: Vec<String> = rates
                .1
                .iter()
                .map(|(s, n)| format!("{s} {:.1} Hz", f64::from(*n) / elapsed.as_secs_f64()))
                .collect();
            tracing::info!("{}: image rates: {}", self.name, each.join(", "));
            *rates = (Instant::now(), std::collections::BTreeMap::new());
        }
    }

    /// `Command`: one control step, clipped at the railings, held for the
    /// step's length; answers once the step has run.
    pub async fn command(&self, req: &pb::CommandRequest) -> Result<pb::CommandReply, Status> {
        let c = Command::from_request(req).map_err(|e| Status::invalid_argument(e.to_string()))?;
        let l = &self.limits;
        let dt = l.control_dt_s;
        let (lin, ang) = (
            l.max_speed_mps * dt * (1.0 + 1e-6),
            l.max_yaw_rate_rps * dt * (1.0 + 1e-6),
        );
        let checks: [(&str, f64, [f64; 2]); 7] = [
            ("base_dx_m", c.base_dx_m, [-lin, lin]),
            ("base_dy_m", c.base_dy_m, [-lin, lin]),
            ("base_dyaw_rad", c.base_dyaw_rad, [-ang, ang]),
            ("hand_x_m", c.hand.x, HAND_X_RANGE),
            ("hand_y_m", c.hand.y, HAND_Y_RANGE),
            ("hand_z_m", c.hand.z, HAND_Z_RANGE),
            (
                "hand_yaw_rad",
                c.hand.yaw,
                [-std::f64::consts::PI, std::f64::consts::PI],
            ),
        ];
        for (field, v, [lo, hi]) in checks {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(Status::invalid_argument(format!(
                    "{field} = {v}: must be within {lo:.4}..={hi:.4} for one control step"
                )));
            }
        }
        let lease = self.lease_now()?;
        let (body, _, _, _, body_z) = self.state().await?;
        let vel = [c.base_dx_m / dt, c.base_dy_m / dt, c.base_dyaw_rad / dt];
        let allowed = railing_fraction(l.railing_margin_m, body, vel, dt);
        if allowed < 1.0 {
            self.clipped
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        let mut events = Vec::new();
        let gripper_open = match c.gripper {
            Gripper::Keep => None,
            Gripper::Close => Some(0.0),
            Gripper::Open => {
                if let Some(o) = self.held().take() {
                    events.push(format!("released the {o}"));
                }
                Some(1.0)
            }
        };
        let limbs = Limbs {
            hand: Some([c.hand.x, c.hand.y, c.hand.z - body_z, c.hand.yaw]),
            gripper_open,
        };
        let hold = Duration::from_secs_f64(dt);
        let started = Instant::now();
        // A walk under way ends: this step is the robot's motion now.
        self.moves.send_modify(|m| *m += 1);
        *self.nav.lock().unwrap_or_else(PoisonError::into_inner) = pb::NavStatus::NavIdle;
        spot_api::command::step(&self.spot, &lease, vel.map(|v| v * allowed), hold, limbs)
            .await
            .map_err(self.err())?;
        tokio::time::sleep(hold.saturating_sub(started.elapsed())).await;
        let (body, ..) = self.state().await?;
        Ok(pb::CommandReply {
            allowed_fraction: allowed,
            clipped: allowed < 1.0,
            events,
            body: Some(body.to_wire()),
            sim_time_s: self.time_s(),
        })
    }

    /// `Grasp`: the pixel, or the point as a front camera's frame shows
    /// it (the point itself in the vision frame where neither shows it),
    /// grasped by the robot's grasp planner.
    pub async fn grasp(&self, req: &pb::GraspRequest) -> Result<pb::GraspReply, Status> {
        let lease = self.lease_now()?;
        let failed = |reason: String| pb::GraspReply {
            success: false,
            object: String::new(),
            reason,
        };
        let target = match &req.target {
            None => {
                return Err(Status::invalid_argument(
                    "target is missing: give a pixel or a point",
                ));
            }
            Some(pb::grasp_request::Target::Point(p)) => {
                for (axis, v) in [("x", p.x), ("y", p.y), ("z", p.z)] {
                    if !v.is_finite() {
                        return Err(Status::invalid_argument(format!(
                            "point.{axis} = {v}: must be finite"
                        )));
                    }
                }
                match self.pixel_of([p.x, p.y, p.z]).await? {
                    Some(t) => Target::Pixel(t),
                    // Out of the front cameras' view (above them, say):
                    // the point itself, in the vision frame.
                    None => {
                        let vision = self.playpen_tform_vision().await?.inverse()
                            * Point3::new(p.x, p.y, p.z);
                        Target::Point {
                            frame: "vision".to_owned(),
                            xyz: [vision.x, vision.y, vision.z],
                        }
                    }
                }
            }
            Some(pb::grasp_request::Target::Pixel(h)) => Target::Pixel(self.pixel_target(h).await?),
        };
        let epoch = *self.moves.borrow();
        let outcome = tokio::select! {
            r = spot_api::manipulation::grasp(&self.spot, &lease, &target, GRASP_WITHIN) => r,
            () = self.superseded(epoch) => {
                let _ = spot_api::command::stop(&self.spot, &lease).await;
                return Ok(failed("stopped before the grasp ended".to_owned()));
            }
        };
        match outcome.map_err(self.err())? {
            Ok(()) => {
                *self.held() = Some(self.limits.object.clone());
                Ok(pb::GraspReply {
                    success: true,
                    object: self.limits.object.clone(),
                    reason: String::new(),
                })
            }
            Err(why) => Ok(failed(format!("ManipulationApiService: {why}"))),
        }
    }

    /// The grasp target of a playpen point: its pixel in the first front
    /// camera that sees it.
    async fn pixel_of(
        &self,
        p: [f64; 3],
    ) -> Result<Option<spot_api::manipulation::PixelTarget>, Status> {
        let playpen_vision = self.playpen_tform_vision().await?;
        for camera in ["frontleft", "frontright"] {
            let name = format!("{camera}_fisheye_image");
            let shot =
                spot_api::image::get(&self.spot, &[name.as_str()], self.limits.max_image_age)
                    .await
                    .map_err(self.err())?
                    .remove(0);
            let (Some(vision_sensor), Some([fx, fy, cx, cy])) =
                (shot.vision_tform_sensor(), shot.intrinsics)
            else {
                continue;
            };
            let c = (playpen_vision * vision_sensor).inverse() * Point3::from(p);
            if c.z <= 0.0 {
                continue;
            }
            let (u, v) = (fx * c.x / c.z + cx, fy * c.y / c.z + cy);
            if u >= 0.0 && v >= 0.0 && u < f64::from(shot.width) && v < f64::from(shot.height) {
                return Ok(Some(spot_api::manipulation::PixelTarget {
                    pixel: [u, v],
                    sensor_frame: shot.sensor_frame,
                    snapshot: shot.snapshot,
                    intrinsics: [fx, fy, cx, cy],
                }));
            }
        }
        Ok(None)
    }

    /// The grasp target of a pixel hint of a front camera's frame at
    /// `image_px` (0: the configured size), scaled to the source's size.
    async fn pixel_target(
        &self,
        h: &pb::PixelHint,
    ) -> Result<spot_api::manipulation::PixelTarget, Status> {
        let camera = match h.camera.as_str() {
            "front_left" | "front_right" => spot_camera(&h.camera).unwrap_or_default(),
            other => {
                return Err(Status::invalid_argument(format!(
                    "pixel.camera = {}: a Spot grasps from front_left or front_right",
                    protocol::quote(other)
                )));
            }
        };
        let px = image_px(h.image_px, self.limits.ego_px, "pixel.image_px")?;
        for (field, value) in [("pixel.u", h.u), ("pixel.v", h.v)] {
            if value >= px {
                return Err(Status::invalid_argument(format!(
                    "{field} = {value}: must be below the image size {px}"
                )));
            }
        }
        let name = format!("{camera}_fisheye_image");
        let shot = spot_api::image::get(&self.spot, &[name.as_str()], self.limits.max_image_age)
            .await
            .map_err(self.err())?
            .remove(0);
        let intrinsics = shot.intrinsics.ok_or_else(|| {
            Status::failed_precondition(format!("{}: {name} has no pinhole model", self.name))
        })?;
        let scale = f64::from(shot.width) / f64::from(px);
        Ok(spot_api::manipulation::PixelTarget {
            pixel: [
                (f64::from(h.u) + 0.5) * scale,
                (f64::from(h.v) + 0.5) * scale,
            ],
            sensor_frame: shot.sensor_frame,
            snapshot: shot.snapshot,
            intrinsics,
        })
    }

    /// `Release`: the claw opened.
    pub async fn release(&self) -> Result<pb::ReleaseReply, Status> {
        let lease = self.lease_now()?;
        let limbs = Limbs {
            hand: None,
            gripper_open: Some(1.0),
        };
        spot_api::command::step(
            &self.spot,
            &lease,
            [0.0; 3],
            Duration::from_millis(200),
            limbs,
        )
        .await
        .map_err(self.err())?;
        let held = self.held().take();
        Ok(pb::ReleaseReply {
            outcome: match &held {
                Some(o) => format!("released the {o}"),
                None => "the hand held nothing".to_owned(),
            },
            object: held.unwrap_or_default(),
        })
    }

    /// `NavigateTo`: each waypoint walked to by the robot's trajectory
    /// controller in the vision frame; arrived, blocked (no ground gained
    /// for [`NAV_STALL`]) or timed out.
    pub async fn navigate(&self, req: &pb::NavigateRequest) -> Result<pb::NavigateReply, Status> {
        if req.waypoints.is_empty() {
            return Err(Status::invalid_argument(
                "waypoints = []: at least one waypoint",
            ));
        }
        if !(req.timeout_s.is_finite() && req.timeout_s > 0.0 && req.timeout_s <= 3600.0) {
            return Err(Status::invalid_argument(format!(
                "timeout_s = {}: must be within (0, 3600]",
                req.timeout_s
            )));
        }
        let mut waypoints = Vec::new();
        for (i, w) in req.waypoints.iter().enumerate() {
            let field = format!("waypoints[{i}]");
            let w = Pose2::from_wire(Some(w), &field)
                .map_err(|e| Status::invalid_argument(e.to_string()))?;
            if clearance(w) < self.limits.railing_margin_m {
                return Err(Status::invalid_argument(format!(
                    "{field} = ({:.3}, {:.3}, {:.3}): puts the robot's footprint into the railings",
                    w.x, w.y, w.yaw
                )));
            }
            waypoints.push(w);
        }
        let lease = self.lease_now()?;
        let deadline = Instant::now() + Duration::from_secs_f64(req.timeout_s);
        *self.nav.lock().unwrap_or_else(PoisonError::into_inner) = pb::NavStatus::NavRunning;
        let guard = StopOnDrop {
            robot: self,
            lease: Some(lease.clone()),
        };
        let walked = self.walk(&lease, &waypoints, deadline).await;
        let status = match walked {
            Ok(pb::NavStatus::NavArrived) => {
                guard.disarm();
                pb::NavStatus::NavArrived
            }
            // The guard stops the robot (timed out, blocked, cancelled).
            Ok(other) => {
                drop(guard);
                other
            }
            Err(e) => {
                drop(guard);
                *self.nav.lock().unwrap_or_else(PoisonError::into_inner) = pb::NavStatus::NavIdle;
                return Err(e);
            }
        };
        *self.nav.lock().unwrap_or_else(PoisonError::into_inner) = status;
        let (body, ..) = self.state().await?;
        Ok(pb::NavigateReply {
            status: status as i32,
            body: Some(body.to_wire()),
            sim_time_s: self.time_s(),
        })
    }

    async fn walk(
        &self,
        lease: &spot_api::bosdyn::api::Lease,
        waypoints: &[Pose2],
        deadline: Instant,
    ) -> Result<pb::NavStatus, Status> {
        let epoch = *self.moves.borrow();
        let l = &self.limits;
        let speeds = [l.max_speed_mps, l.max_speed_mps, l.max_yaw_rate_rps];
        for (k, w) in waypoints.iter().enumerate() {
            let last = k + 1 == waypoints.len();
            let (mut best, mut best_at) = (f64::INFINITY, Instant::now());
            let mut sent: Option<Instant> = None;
            loop {
                let (body, ..) = self.state().await?;
                let d = (body.x - w.x).hypot(body.y - w.y);
                let dyaw = crate::world::wrap_angle(body.yaw - w.yaw).abs();
                if d <= ARRIVED_M * if last { 1.0 } else { 2.5 } && (!last || dyaw <= ARRIVED_RAD) {
                    break;
                }
                if *self.moves.borrow() != epoch {
                    tracing::info!("{}: navigation cancelled", self.name);
                    return Ok(pb::NavStatus::NavCancelled);
                }
                if Instant::now() >= deadline {
                    tracing::warn!(
                        "{}: navigation timed out {d:.2} m from waypoint {k} of {}",
                        self.name,
                        waypoints.len()
                    );
                    return Ok(pb::NavStatus::NavTimedOut);
                }
                if d + dyaw * 0.3 < best - 0.02 {
                    (best, best_at) = (d + dyaw * 0.3, Instant::now());
                } else if best_at.elapsed() > NAV_STALL {
                    tracing::warn!(
                        "{}: navigation blocked {d:.2} m, {dyaw:.2} rad from waypoint {k} of {} (no ground gained for {:.0} s)",
                        self.name,
                        waypoints.len(),
                        NAV_STALL.as_secs_f64()
                    );
                    return Ok(pb::NavStatus::NavBlocked);
                }
                if sent.is_none_or(|t| t.elapsed() >= TRAJECTORY_SLICE) {
                    let goal = self.playpen_tform_vision().await?.inverse()
                        * from_planar([w.x, w.y, w.yaw], 0.0);
                    let within = TRAJECTORY_SLICE
                        .min(deadline.saturating_duration_since(Instant::now()))
                        .max(Duration::from_millis(100));
                    spot_api::command::trajectory(
                        &self.spot,
                        lease,
                        "vision",
                        planar(&goal),
                        speeds,
                        within,
                    )
                    .await
                    .map_err(self.err())?;
                    sent = Some(Instant::now());
                }
                tokio::select! {
                    () = tokio::time::sleep(Duration::from_millis(100)) => {}
                    () = self.superseded(epoch) => {}
                }
            }
        }
        Ok(pb::NavStatus::NavArrived)
    }

    /// `Stop`.
    pub async fn stop(&self) -> Result<(), Status> {
        self.moves.send_modify(|m| *m += 1);
        let lease = self.lease_now()?;
        spot_api::command::stop(&self.spot, &lease)
            .await
            .map_err(self.err())?;
        *self.nav.lock().unwrap_or_else(PoisonError::into_inner) = pb::NavStatus::NavCancelled;
        Ok(())
    }
}
