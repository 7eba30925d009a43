//! `robot-bridge spot-emulator`: the Spot API served from this machine, on
//! loopback, over TLS with its own root CA, as a robot serves it, so the
//! Spot path can be tested end to end without a robot.
//!
//! Served so far: `AuthService` (a user name and password give a token),
//! `DirectoryService` (the services below, by authority),
//! `TimeSyncService` (the robot's clock, skewed by a knob, converging
//! after a number of samples), `LeaseService` (the body's lease, which
//! another client may take), `EstopService` (endpoints, challenges,
//! timeouts that cut the motors), `PowerService` (motor power under the
//! lease and the e-stop), `RobotCommandService` (body velocity until an
//! end time on the robot's clock, and stop) and `RobotStateService`
//! (power, e-stop, the body's pose), `ImageService` (the five body
//! cameras, colour as JPEG and depth as U16). Behind the robots stands the
//! playpen of a task file, on a real-time clock; its frame is the
//! robots' `vision` frame (GraphNav's calibration to it is not served
//! yet). Every service but authentication refuses a call without a
//! token it issued. The directory lists only what is served.
//!
//! - [`identity`]: the emulator's root CA and the robot's certificate;
//! - [`body`]: the lease, the e-stop and the motors, which the services
//!   share;
//! - [`auth`], [`directory`], [`time_sync`], [`lease`], [`estop`],
//!   [`power`], [`command`], [`robot_state`], [`image`]: the services.

pub mod auth;
pub mod body;
pub mod command;
pub mod directory;
pub mod estop;
pub mod graph_nav;
pub mod identity;
pub mod image;
pub mod lease;
pub mod manipulation;
pub mod power;
pub mod robot_state;
pub mod time_sync;

use std::collections::HashSet;
use std::path::Path;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use nalgebra::Isometry3;
use spot_api::bosdyn::api;
use tonic::{Request, Status};

/// How the emulated robot behaves.
#[derive(Debug, Clone)]
pub struct Behaviour {
    /// The login it takes.
    pub username: String,
    /// Its password.
    pub password: String,
    /// Its clock minus this machine's, nanoseconds.
    pub clock_skew_ns: i128,
    /// Time-sync rounds with a measured round trip before its estimate
    /// is OK.
    pub time_sync_samples: u32,
    /// Where the playpen's frame lies on the robot's GraphNav map (its
    /// `seed` frame): x, y, yaw.
    pub playpen_in_map: [f64; 3],
    /// Fault: every grasp fails (`MANIP_STATE_GRASP_FAILED`).
    pub refuse_grasps: bool,
    /// Fault: frames are this much older than they are (stale frames),
    /// seconds.
    pub image_lag_s: f64,
    /// Fault: each image request takes this much longer (slow frames).
    pub image_delay: std::time::Duration,
    /// Fault: e-stop check-ins this long after the first are lost on the
    /// way (answered UNAVAILABLE, never counted).
    pub drop_estop_checkins_after: Option<std::time::Duration>,
}

impl Behaviour {
    /// A well-behaved robot taking `username` and `password`, its clock
    /// in step with this machine's, its map's frame the playpen's.
    pub fn new(username: String, password: String) -> Self {
        Self {
            username,
            password,
            clock_skew_ns: 0,
            time_sync_samples: 3,
            playpen_in_map: [0.0; 3],
            refuse_grasps: false,
            image_lag_s: 0.0,
            image_delay: std::time::Duration::ZERO,
            drop_estop_checkins_after: None,
        }
    }
}

/// The body frame's height above the floor when standing, metres.
pub const BODY_HEIGHT_M: f64 = 0.5;

/// Where an emulated robot stands: its index in the playpen's world.
#[derive(Debug, Clone)]
pub struct Place {
    /// The playpen, on its real-time clock.
    pub sim: Arc<crate::server::Sim>,
    /// The robot's index in it.
    pub index: usize,
    /// Its name in the task file.
    pub name: String,
}

/// What every service of one robot shares: the behaviour, the tokens
/// issued, the body's lease and e-stop, and where it stands.
#[derive(Debug)]
pub struct Robot {
    /// How it behaves.
    pub behaviour: Behaviour,
    /// Where it stands in the playpen.
    pub place: Place,
    tokens: Mutex<HashSet<String>>,
    clocks: time_sync::Clocks,
    body: Mutex<body::Body>,
    commands: AtomicU32,
    /// The `vision` frame in the playpen: where the body stood when the
    /// emulator started (a Spot's odometry starts where it boots).
    pub playpen_tform_vision: Isometry3<f64>,
    /// The fiducial GraphNav localised on last (none: not localised).
    pub localized_at: Mutex<Option<u32>>,
    /// Each grasp's outcome, by manipulation command id.
    pub grasps: Mutex<std::collections::HashMap<i32, api::ManipulationFeedbackState>>,
    /// When our first e-stop check-in arrived (the fault knob counts from
    /// there).
    pub first_checkin: Mutex<Option<std::time::Instant>>,
}

impl Robot {
    /// A robot behaving as `behaviour` says, standing at `place`.
    pub fn new(behaviour: Behaviour, place: Place) -> Arc<Self> {
        let start = place.sim.world().robot_pose(place.index);
        Arc::new(Self {
            behaviour,
            place,
            tokens: Mutex::new(HashSet::new()),
            clocks: time_sync::Clocks::default(),
            body: Mutex::new(body::Body::default()),
            commands: AtomicU32::new(0),
            playpen_tform_vision: spot_api::frames::from_planar([start.x, start.y, start.yaw], 0.0),
            localized_at: Mutex::new(None),
            grasps: Mutex::new(std::collections::HashMap::new()),
            first_checkin: Mutex::new(None),
        })
    }

    /// A playpen pose in the `vision` frame.
    pub fn in_vision(&self, playpen: &Isometry3<f64>) -> Isometry3<f64> {
        self.playpen_tform_vision.inverse() * playpen
    }

    /// A planar pose in the `vision` frame, in the playpen.
    pub fn vision_to_playpen(&self, p: [f64; 3]) -> crate::world::Pose2 {
        let [x, y, yaw] = spot_api::frames::planar(
            &(self.playpen_tform_vision * spot_api::frames::from_planar(p, 0.0)),
        );
        crate::world::Pose2::new(x, y, yaw)
    }

    /// The body in the `vision` frame now (standing: [`BODY_HEIGHT_M`]
    /// above the floor, which is the vision frame's z = 0).
    pub fn body_in_vision(&self) -> Isometry3<f64> {
        let pose = self.place.sim.world().robot_pose(self.place.index);
        self.in_vision(&spot_api::frames::from_planar(
            [pose.x, pose.y, pose.yaw],
            BODY_HEIGHT_M,
        ))
    }

    /// The body, locked.
    pub fn body(&self) -> std::sync::MutexGuard<'_, body::Body> {
        self.body.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// What a command needs, judged now: whether `lease` is the one in
    /// force (as a lease-use result), and whether the motors are on.
    pub fn lease_and_motors(&self, lease: Option<&api::Lease>) -> (api::LeaseUseResult, bool) {
        let mut body = self.body();
        body.judge();
        (body.use_lease(lease), body.motors_on)
    }

    /// Judges the e-stop ([`body::Body::judge`]); with the motors off the
    /// body stands still.
    pub fn judge(&self) {
        let on = {
            let mut body = self.body();
            body.judge();
            body.motors_on
        };
        if !on {
            let mut world = self.place.sim.world();
            let now = world.time_s();
            let _ = world.hold_velocity(self.place.index, [0.0; 3], now);
        }
    }

    /// A fresh command id (from 1).
    pub fn next_command_id(&self) -> u32 {
        self.commands.fetch_add(1, Ordering::Relaxed) + 1
    }

    /// The last command id given (0: none).
    pub fn last_command_id(&self) -> u32 {
        self.commands.load(Ordering::Relaxed)
    }

    /// This machine's time on the robot's clock, nanoseconds since 1970.
    pub fn now_ns(&self) -> i128 {
        spot_api::time::nanos(&spot_api::time::timestamp(std::time::SystemTime::now()))
            + self.behaviour.clock_skew_ns
    }

    /// An answer header for `request`, received at `received_ns` (robot
    /// clock), with no error.
    pub fn header(
        &self,
        request: Option<api::RequestHeader>,
        received_ns: i128,
    ) -> api::ResponseHeader {
        api::ResponseHeader {
            request_header: request,
            request_received_timestamp: Some(spot_api::time::from_nanos(received_ns)),
            response_timestamp: Some(spot_api::time::from_nanos(self.now_ns())),
            error: Some(api::CommonError {
                code: api::common_error::Code::Ok as i32,
                message: String::new(),
                data: None,
            }),
            request: None,
        }
    }

    fn issue(&self, token: String) {
        self.tokens
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .insert(token);
    }

    fn issued(&self, token: &str) -> bool {
        self.tokens
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .contains(token)
    }
}

/// Refuses a call whose `authorization: Bearer <token>` names no token
/// the robot issued.
#[derive(Debug, Clone)]
pub struct IssuedToken(Arc<Robot>);

impl tonic::service::Interceptor for IssuedToken {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        let token = request
            .metadata()
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        match token {
            Some(t) if self.0.issued(t) => Ok(request),
            Some(_) => Err(Status::unauthenticated(
                "the token was not issued by this robot",
            )),
            None => Err(Status::unauthenticated(
                "a user token is required (authenticate first)",
            )),
        }
    }
}

/// Serves the emulated robot on `listener` over `tls` until `shutdown`.
pub async fn serve(
    robot: Arc<Robot>,
    listener: tokio::net::TcpListener,
    tls: tonic::transport::ServerTlsConfig,
    shutdown: impl std::future::Future<Output = ()> + Send,
) -> Result<(), tonic::transport::Error> {
    use api::auth_service_server::AuthServiceServer;
    use api::directory_service_server::DirectoryServiceServer;
    use api::estop_service_server::EstopServiceServer;
    use api::graph_nav::graph_nav_service_server::GraphNavServiceServer;
    use api::image_service_server::ImageServiceServer;
    use api::lease_service_server::LeaseServiceServer;
    use api::manipulation_api_service_server::ManipulationApiServiceServer;
    use api::power_service_server::PowerServiceServer;
    use api::robot_command_service_server::RobotCommandServiceServer;
    use api::robot_state_service_server::RobotStateServiceServer;
    use api::time_sync_service_server::TimeSyncServiceServer;
    use spot_api::client::MAX_MESSAGE_BYTES;
    use tonic::service::interceptor::InterceptedService;
    let check = IssuedToken(robot.clone());
    // The e-stop acts on its own, as on the robot: a missed check-in cuts
    // the motors within a tick, whether or not anyone calls.
    let judge = {
        let robot = robot.clone();
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(ESTOP_TICK);
            loop {
                tick.tick().await;
                robot.judge();
            }
        })
    };
    let served = protocol::channel::server()
        .tls_config(tls)?
        .add_service(
            AuthServiceServer::new(auth::Auth(robot.clone()))
                .max_decoding_message_size(MAX_MESSAGE_BYTES),
        )
        .add_service(InterceptedService::new(
            DirectoryServiceServer::new(directory::Directory(robot.clone()))
                .max_decoding_message_size(MAX_MESSAGE_BYTES),
            check.clone(),
        ))
        .add_service(InterceptedService::new(
            TimeSyncServiceServer::new(time_sync::TimeSync(robot.clone()))
                .max_decoding_message_size(MAX_MESSAGE_BYTES),
            check.clone(),
        ))
        .add_service(InterceptedService::new(
            LeaseServiceServer::new(lease::Lease(robot.clone()))
                .max_decoding_message_size(MAX_MESSAGE_BYTES),
            check.clone(),
        ))
        .add_service(InterceptedService::new(
            EstopServiceServer::new(estop::Estop(robot.clone()))
                .max_decoding_message_size(MAX_MESSAGE_BYTES),
            check.clone(),
        ))
        .add_service(InterceptedService::new(
            PowerServiceServer::new(power::Power(robot.clone()))
                .max_decoding_message_size(MAX_MESSAGE_BYTES),
            check.clone(),
        ))
        .add_service(InterceptedService::new(
            ImageServiceServer::new(image::Image(robot.clone()))
                .max_decoding_message_size(MAX_MESSAGE_BYTES)
                .max_encoding_message_size(MAX_MESSAGE_BYTES),
            check.clone(),
        ))
        .add_service(InterceptedService::new(
            RobotCommandServiceServer::new(command::Command(robot.clone()))
                .max_decoding_message_size(MAX_MESSAGE_BYTES),
            check.clone(),
        ))
        .add_service(InterceptedService::new(
            ManipulationApiServiceServer::new(manipulation::Manipulation(robot.clone()))
                .max_decoding_message_size(MAX_MESSAGE_BYTES),
            check.clone(),
        ))
        .add_service(InterceptedService::new(
            GraphNavServiceServer::new(graph_nav::GraphNav(robot.clone()))
                .max_decoding_message_size(MAX_MESSAGE_BYTES),
            check.clone(),
        ))
        .add_service(InterceptedService::new(
            RobotStateServiceServer::new(robot_state::RobotState(robot))
                .max_decoding_message_size(MAX_MESSAGE_BYTES)
                .max_encoding_message_size(MAX_MESSAGE_BYTES),
            check,
        ))
        .serve_with_incoming_shutdown(protocol::incoming::guarded(listener), shutdown)
        .await;
    judge.abort();
    served
}

/// How often the emulated robot judges its e-stop.
pub const ESTOP_TICK: std::time::Duration = std::time::Duration::from_millis(50);

/// What the emulator writes into its folder for the Spot bridge: each
/// robot's address, the playpen's (its `WorldService` and the fixed
/// third-person camera, for evaluation and goal images) and the file of
/// the token the playpen takes. The CA and the login lie beside it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Addresses {
    /// Robot name to `host:port`, in the task file's order.
    pub robots: Vec<(String, String)>,
    /// The playpen's `host:port`.
    pub playpen: String,
    /// Where the playpen lies on the robots' map (`--playpen-in-map`).
    pub playpen_in_map: [f64; 3],
}

/// The file [`Addresses`] is written to.
pub const ADDRESSES_FILE: &str = "addresses.json";
/// The playpen's token file.
pub const PLAYPEN_TOKEN_FILE: &str = "playpen.token";
/// The line the emulator prints once everything listens.
pub const READY_LINE: &str = "spot-emulator: ready";

/// Prints `line` on stdout, flushed; a reader that went away (a closed
/// pipe) is no reason to stop serving.
fn announce(line: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}").and_then(|()| out.flush());
}

/// Runs `robot-bridge spot-emulator` until SIGINT/SIGTERM: the playpen of
/// `task` (seeded with `seed` when given) on a real-time clock (a
/// robot's time is the wall's), each of its robots a Spot on a port of
/// its own on `host` (loopback only), and the playpen's world and fixed
/// camera on one more port under a token. Writes the root CA, the login
/// every robot takes, the playpen's token and the addresses into `dir`
/// (`ca.pem`, `username`, `password`, `playpen.token`, `addresses.json`;
/// the secrets readable by this user alone), then prints `spot-emulator:
/// <robot> listening on ADDR` per robot in the task file's order,
/// `spot-emulator: playpen listening on ADDR` and [`READY_LINE`].
pub fn run(
    task: &Path,
    host: std::net::IpAddr,
    dir: &Path,
    behaviour: Behaviour,
    seed: Option<u64>,
) -> anyhow::Result<()> {
    if !host.is_loopback() {
        anyhow::bail!("--host {host}: the Spot emulator serves loopback only");
    }
    let file = taskfile::TaskFile::load(task)?;
    let mut cfg = file.bridge()?.clone();
    cfg.mode = taskfile::bridge::StepMode::Realtime;
    cfg.speedup = 1.0;
    if let Some(seed) = seed {
        cfg.seed = seed;
    }
    cfg.validate(task)?;
    let robots = file.robots().entries().to_vec();
    let sim = crate::server::Sim::new(crate::world::World::new(cfg, &robots));
    let identity = identity::Identity::generate()?;
    identity.write(dir, &behaviour)?;
    let playpen_token = format!("{:032x}", rand::random::<u128>());
    identity::write_file(&dir.join(PLAYPEN_TOKEN_FILE), &playpen_token, true)?;
    let tls = protocol::auth::server_tls_pem(&identity.robot_cert_pem, &identity.robot_key_pem);
    let clock = crate::server::Sim::spawn_clock(&sim)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let result = runtime.block_on(async {
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
        let shutdown = || {
            let mut stop = stop_rx.clone();
            async move {
                let _ = stop.wait_for(|s| *s).await;
            }
        };
        let bind = || async {
            tokio::net::TcpListener::bind((host, 0))
                .await
                .map_err(|e| anyhow::anyhow!("cannot listen on {host}: {e}"))
        };
        let mut served = Vec::new();
        let mut addresses = Addresses {
            robots: Vec::new(),
            playpen: String::new(),
            playpen_in_map: behaviour.playpen_in_map,
        };
        for (index, entry) in robots.iter().enumerate() {
            let listener = bind().await?;
            let addr = listener.local_addr()?;
            announce(&format!(
                "spot-emulator: {} listening on {addr}",
                entry.name
            ));
            addresses
                .robots
                .push((entry.name.clone(), addr.to_string()));
            let place = Place {
                sim: sim.clone(),
                index,
                name: entry.name.clone(),
            };
            served.push(tokio::spawn(serve(
                Robot::new(behaviour.clone(), place),
                listener,
                tls.clone(),
                shutdown(),
            )));
        }
        let listener = bind().await?;
        addresses.playpen = listener.local_addr()?.to_string();
        announce(&format!(
            "spot-emulator: playpen listening on {}",
            addresses.playpen
        ));
        let access = crate::server::Access {
            token: Some(playpen_token),
            tls: None,
        };
        let playpen = tokio::spawn(crate::server::Services::new(sim.clone()).serve_playpen(
            listener,
            access,
            shutdown(),
        ));
        identity::write_file(
            &dir.join(ADDRESSES_FILE),
            &serde_json::to_string_pretty(&addresses)?,
            false,
        )?;
        announce(READY_LINE);
        shm_schemas::signal::terminated().await;
        tracing::info!("stopping");
        stop_tx.send_replace(true);
        for s in served {
            s.await??;
        }
        playpen.await??;
        anyhow::Ok(())
    });
    sim.shutdown();
    let _ = clock.join();
    result
}
