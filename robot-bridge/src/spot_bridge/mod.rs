//! `robot-bridge spot`: the robots' protocol (`RobotService`,
//! `CameraService`, and in simulation `WorldService`) served for one or
//! more Spots through the Spot API, so that the actor does not change
//! between the playpen and the robots.
//!
//! - [`robot`]: one Spot, from login to a sat-down, powered-off robot
//!   whose lease is back;
//! - [`images`]: a Spot camera's frames as the protocol's;
//! - here: the command line's options, the services, start and stop.
//!
//! The fixed third-person camera is another process's `CameraService`
//! (`--camera`, the laptop streaming the RealSense in the paper's set-up,
//! the playpen behind the emulator); `WorldService` is forwarded only to a
//! simulated playpen (`--world`), for evaluation starts and ground truth;
//! without one it is `UNIMPLEMENTED`, which tells the actor it drives real
//! robots. On SIGINT/SIGTERM every robot is stopped, sat down, powered off
//! and its lease given back before the bridge exits.

pub mod images;
pub mod robot;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use protocol::auth::{ClientAccess, TokenCheck};
use protocol::channel::ROBOT_MAX_MESSAGE_BYTES;
use protocol::pb::robot as pb;
use protocol::pb::robot::camera_service_server::{CameraService, CameraServiceServer};
use protocol::pb::robot::robot_service_server::{RobotService, RobotServiceServer};
use protocol::pb::robot::world_service_server::{WorldService, WorldServiceServer};
use protocol::robot::Playpen;
use tonic::{Request, Response, Status};

use robot::{Limits, SpotRobot};

/// Where a bridge finds its Spots and what it asks of them.
#[derive(Debug, Clone)]
pub struct Options {
    /// The task file.
    pub task: PathBuf,
    /// Where the bridge listens.
    pub listen: SocketAddr,
    /// Who may call it: the token its callers carry (required beyond
    /// loopback) and its TLS identity.
    pub access: crate::server::Access,
    /// Each robot of the task file and its Spot's `host:port`.
    pub spots: Vec<(String, String)>,
    /// The Spots' root CA, PEM.
    pub ca_pem: Vec<u8>,
    /// The login.
    pub username: String,
    /// Its password.
    pub password: String,
    /// `seed_tform_playpen`: x, y, yaw.
    pub playpen_in_map: [f64; 3],
    /// Take the lease from another owner.
    pub take_lease: bool,
    /// Our e-stop endpoint's timeout.
    pub estop_timeout: Duration,
    /// The oldest camera frame accepted.
    pub max_image_age: Duration,
    /// The fixed camera's `CameraService` and how to reach it.
    pub camera: Option<(String, ClientAccess)>,
    /// A simulated playpen's `WorldService` (emulation only).
    pub world: Option<(String, ClientAccess)>,
}

impl Options {
    /// The Spots of a Spot emulator's folder (`robot-bridge spot-emulator
    /// --dir DIR`): its robots' addresses, CA and login, its playpen as
    /// both the fixed camera and the world.
    pub fn from_emulator(mut self, dir: &Path) -> anyhow::Result<Self> {
        use crate::spot_emulator::{ADDRESSES_FILE, PLAYPEN_TOKEN_FILE, identity};
        use anyhow::Context;
        let read = |name: &str| {
            let path = dir.join(name);
            std::fs::read(&path).with_context(|| format!("reading {}", path.display()))
        };
        let addresses: crate::spot_emulator::Addresses =
            serde_json::from_slice(&read(ADDRESSES_FILE)?)
                .with_context(|| format!("{}", dir.join(ADDRESSES_FILE).display()))?;
        let text = |b: Vec<u8>| String::from_utf8_lossy(&b).trim().to_owned();
        if addresses.playpen_in_map != self.playpen_in_map {
            anyhow::bail!(
                "--playpen-in-map {:?}: the emulator in {} placed the playpen at {:?} on its map",
                self.playpen_in_map,
                dir.display(),
                addresses.playpen_in_map
            );
        }
        self.spots = addresses.robots;
        self.ca_pem = read(identity::CA_FILE)?;
        self.username = text(read(identity::USERNAME_FILE)?);
        self.password = text(read(identity::PASSWORD_FILE)?);
        let access = ClientAccess::from_files(Some(&dir.join(PLAYPEN_TOKEN_FILE)), None)?;
        self.camera = Some((addresses.playpen.clone(), access.clone()));
        self.world = Some((addresses.playpen, access));
        Ok(self)
    }
}

/// The services over the Spots.
#[derive(Debug, Clone)]
pub struct Bridge {
    robots: Arc<Vec<SpotRobot>>,
    camera: Option<Playpen>,
    world: Option<Playpen>,
}

impl Bridge {
    fn robot(&self, name: &str) -> Result<&SpotRobot, Status> {
        self.robots.iter().find(|r| r.name == name).ok_or_else(|| {
            let names: Vec<&str> = self.robots.iter().map(|r| r.name.as_str()).collect();
            Status::not_found(format!(
                "unknown robot {}; robots: {}",
                protocol::quote(name),
                names.join(", ")
            ))
        })
    }

    fn world(&self) -> Result<Playpen, Status> {
        self.world.clone().ok_or_else(|| {
            Status::unimplemented("real robots: there is no world service (simulation only)")
        })
    }
}

#[tonic::async_trait]
impl RobotService for Bridge {
    async fn get_observation(
        &self,
        request: Request<pb::ObservationRequest>,
    ) -> Result<Response<pb::Observation>, Status> {
        let req = request.into_inner();
        Ok(Response::new(self.robot(&req.robot)?.observe(&req).await?))
    }

    async fn command(
        &self,
        request: Request<pb::CommandRequest>,
    ) -> Result<Response<pb::CommandReply>, Status> {
        let req = request.into_inner();
        Ok(Response::new(self.robot(&req.robot)?.command(&req).await?))
    }

    async fn grasp(
        &self,
        request: Request<pb::GraspRequest>,
    ) -> Result<Response<pb::GraspReply>, Status> {
        let req = request.into_inner();
        Ok(Response::new(self.robot(&req.robot)?.grasp(&req).await?))
    }

    async fn release(
        &self,
        request: Request<pb::RobotRequest>,
    ) -> Result<Response<pb::ReleaseReply>, Status> {
        let req = request.into_inner();
        Ok(Response::new(self.robot(&req.robot)?.release().await?))
    }

    async fn navigate_to(
        &self,
        request: Request<pb::NavigateRequest>,
    ) -> Result<Response<pb::NavigateReply>, Status> {
        let req = request.into_inner();
        let robot = self.robot(&req.robot)?;
        let reply = robot.navigate(&req).await;
        if let Err(e) = &reply {
            tracing::warn!("{}: navigation refused: {}", robot.name, e.message());
        }
        Ok(Response::new(reply?))
    }

    async fn stop(
        &self,
        request: Request<pb::RobotRequest>,
    ) -> Result<Response<pb::StopReply>, Status> {
        let req = request.into_inner();
        self.robot(&req.robot)?.stop().await?;
        Ok(Response::new(pb::StopReply {}))
    }
}

#[tonic::async_trait]
impl CameraService for Bridge {
    async fn get_image(
        &self,
        request: Request<pb::ImageRequest>,
    ) -> Result<Response<pb::RgbdImage>, Status> {
        let mut camera = self.camera.clone().ok_or_else(|| {
            Status::unavailable("no fixed camera: start the bridge with --camera HOST:PORT")
        })?;
        camera.cameras().get_image(request.into_inner()).await
    }
}

/// Every call forwarded to the simulated playpen as it is.
#[tonic::async_trait]
impl WorldService for Bridge {
    async fn reset(
        &self,
        request: Request<pb::ResetRequest>,
    ) -> Result<Response<pb::WorldTime>, Status> {
        self.world()?.world().reset(request.into_inner()).await
    }

    async fn set_object_pose(
        &self,
        request: Request<pb::ObjectPose>,
    ) -> Result<Response<pb::WorldTime>, Status> {
        self.world()?
            .world()
            .set_object_pose(request.into_inner())
            .await
    }

    async fn set_robot_pose(
        &self,
        request: Request<pb::RobotPose>,
    ) -> Result<Response<pb::WorldTime>, Status> {
        self.world()?
            .world()
            .set_robot_pose(request.into_inner())
            .await
    }

    async fn step(
        &self,
        request: Request<pb::StepRequest>,
    ) -> Result<Response<pb::WorldTime>, Status> {
        self.world()?.world().step(request.into_inner()).await
    }

    async fn set_timing(
        &self,
        request: Request<pb::TimingRequest>,
    ) -> Result<Response<pb::WorldTime>, Status> {
        let req = request.into_inner();
        // The Spots' clocks are the wall's: the playpen behind them keeps
        // real time.
        if req.mode != pb::TimeMode::TimeUnchanged as i32 || req.speedup != 0.0 {
            return Err(Status::failed_precondition(
                "behind Spots the playpen keeps real time: its timing cannot change",
            ));
        }
        self.world()?.world().set_timing(req).await
    }

    async fn ground_truth(
        &self,
        request: Request<pb::Empty>,
    ) -> Result<Response<pb::GroundTruthReply>, Status> {
        self.world()?
            .world()
            .ground_truth(request.into_inner())
            .await
    }

    async fn render(
        &self,
        request: Request<pb::RenderRequest>,
    ) -> Result<Response<pb::RgbdImage>, Status> {
        self.world()?.world().render(request.into_inner()).await
    }
}

/// Runs `robot-bridge spot` until SIGINT/SIGTERM: readies every robot of
/// the task file on its Spot, prints `robot-bridge: listening on ADDR`,
/// serves, and on the way out stops, sits, powers off and returns the
/// lease of each.
pub fn run(opts: Options) -> anyhow::Result<()> {
    protocol::channel::refuse_open_listen(opts.listen, opts.access.token.is_some())?;
    if let Some(tls) = &opts.access.tls {
        // A bad certificate or key is an error before any robot moves.
        protocol::channel::server()
            .tls_config(tls.clone())
            .map_err(|e| anyhow::anyhow!("the TLS certificate or key is unusable: {e}"))?;
    }
    let file = taskfile::TaskFile::load(&opts.task)?;
    let cfg = file.bridge()?.clone();
    let robots = file.robots().entries().to_vec();
    for entry in &robots {
        if !opts.spots.iter().any(|(n, _)| *n == entry.name) {
            anyhow::bail!(
                "{}: robot {} has no Spot (give --spot {}=HOST:PORT)",
                opts.task.display(),
                entry.name,
                entry.name
            );
        }
    }
    let limits = Limits {
        control_dt_s: cfg.control_dt_s,
        max_speed_mps: cfg.max_speed_mps,
        max_yaw_rate_rps: cfg.max_yaw_rate_rps,
        railing_margin_m: cfg.railing_margin_m,
        ego_px: cfg.ego_px,
        playpen_in_map: opts.playpen_in_map,
        max_image_age: opts.max_image_age,
        // What the task's hand grasps: the sweep's grasps are the
        // resetting robot's, of the bag.
        object: match cfg.scene {
            crate::config::SceneKind::Chair => "chair",
            crate::config::SceneKind::Dustpan => "dustpan",
            crate::config::SceneKind::Sweep => "bag",
        }
        .to_owned(),
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        // Bound before any robot stands up: a port in use stands nobody.
        let listener = tokio::net::TcpListener::bind(opts.listen)
            .await
            .map_err(|e| anyhow::anyhow!("cannot listen on {}: {e}", opts.listen))?;
        let connect = |upstream: &Option<(String, ClientAccess)>| {
            let upstream = upstream.clone();
            async move {
                match upstream {
                    Some((addr, access)) => Playpen::connect_with(&addr, &access)
                        .await
                        .map(Some)
                        .map_err(|e| anyhow::anyhow!("the playpen at {addr}: {e}")),
                    None => Ok(None),
                }
            }
        };
        let camera = connect(&opts.camera).await?;
        let world = connect(&opts.world).await?;
        let mut ready = Vec::new();
        for entry in &robots {
            let addr = opts
                .spots
                .iter()
                .find(|(n, _)| *n == entry.name)
                .map(|(_, a)| a.clone())
                .unwrap_or_default();
            let started = SpotRobot::start(
                &entry.name,
                &addr,
                (&opts.username, &opts.password, &opts.ca_pem),
                opts.take_lease,
                opts.estop_timeout,
                limits.clone(),
            )
            .await;
            match started {
                Ok(r) => ready.push(r),
                Err(e) => {
                    for r in &ready {
                        let _ = r.finish().await;
                    }
                    return Err(e);
                }
            }
        }
        let bridge = Bridge {
            robots: Arc::new(ready),
            camera,
            world,
        };
        let served = serve(bridge.clone(), listener, &opts).await;
        let mut sat = true;
        for r in bridge.robots.iter() {
            sat &= r.finish().await;
        }
        served?;
        if !sat {
            anyhow::bail!(
                "not every robot sat down, powered off and returned its lease (see above)"
            );
        }
        Ok(())
    })
}

async fn serve(
    bridge: Bridge,
    listener: tokio::net::TcpListener,
    opts: &Options,
) -> anyhow::Result<()> {
    use tonic::service::interceptor::InterceptedService;
    println!("robot-bridge: listening on {}", listener.local_addr()?);
    use std::io::Write;
    std::io::stdout().flush()?;
    let check = TokenCheck::new(opts.access.token.clone());
    let mut server = protocol::channel::server();
    if let Some(tls) = &opts.access.tls {
        server = server.tls_config(tls.clone())?;
    }
    server
        .add_service(InterceptedService::new(
            RobotServiceServer::new(bridge.clone())
                .max_decoding_message_size(ROBOT_MAX_MESSAGE_BYTES)
                .max_encoding_message_size(ROBOT_MAX_MESSAGE_BYTES),
            check.clone(),
        ))
        .add_service(InterceptedService::new(
            CameraServiceServer::new(bridge.clone())
                .max_decoding_message_size(ROBOT_MAX_MESSAGE_BYTES)
                .max_encoding_message_size(ROBOT_MAX_MESSAGE_BYTES),
            check.clone(),
        ))
        .add_service(InterceptedService::new(
            WorldServiceServer::new(bridge.clone())
                .max_decoding_message_size(ROBOT_MAX_MESSAGE_BYTES)
                .max_encoding_message_size(ROBOT_MAX_MESSAGE_BYTES),
            check,
        ))
        .serve_with_incoming_shutdown(protocol::incoming::guarded(listener), async move {
            shm_schemas::signal::terminated().await;
            // Calls under way (a walk, a grasp) end now rather than when
            // they would have: the server waits for them before it stops.
            for r in bridge.robots.iter() {
                r.halt().await;
            }
        })
        .await?;
    tracing::info!("stopping: every robot sits down and powers off");
    Ok(())
}
