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
//! lease and the e-stop) and `RobotStateService` (power and e-stop
//! state). Every service but authentication refuses a call without a
//! token it issued. The directory lists only what is served.
//!
//! - [`identity`]: the emulator's root CA and the robot's certificate;
//! - [`body`]: the lease, the e-stop and the motors, which the services
//!   share;
//! - [`auth`], [`directory`], [`time_sync`], [`lease`], [`estop`],
//!   [`power`], [`robot_state`]: the services.

pub mod auth;
pub mod body;
pub mod directory;
pub mod estop;
pub mod identity;
pub mod lease;
pub mod power;
pub mod robot_state;
pub mod time_sync;

use std::collections::HashSet;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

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
}

/// What every service shares: the behaviour and the tokens issued.
#[derive(Debug)]
pub struct Robot {
    /// How it behaves.
    pub behaviour: Behaviour,
    tokens: Mutex<HashSet<String>>,
    clocks: time_sync::Clocks,
    body: Mutex<body::Body>,
    commands: AtomicU32,
}

impl Robot {
    /// A robot behaving as `behaviour` says.
    pub fn new(behaviour: Behaviour) -> Arc<Self> {
        Arc::new(Self {
            behaviour,
            tokens: Mutex::new(HashSet::new()),
            clocks: time_sync::Clocks::default(),
            body: Mutex::new(body::Body::default()),
            commands: AtomicU32::new(0),
        })
    }

    /// The body, locked.
    pub fn body(&self) -> std::sync::MutexGuard<'_, body::Body> {
        self.body.lock().unwrap_or_else(PoisonError::into_inner)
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
    use api::lease_service_server::LeaseServiceServer;
    use api::power_service_server::PowerServiceServer;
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
                robot.body().judge();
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

/// Runs `robot-bridge spot-emulator` on `listen` (loopback only) until
/// SIGINT/SIGTERM: writes its root CA and the login into `dir`
/// (`ca.pem`, `username`, `password`; the last readable by this user
/// alone), binds, prints `spot-emulator: listening on ADDR`, serves.
pub fn run(listen: SocketAddr, dir: &Path, behaviour: Behaviour) -> anyhow::Result<()> {
    if !listen.ip().is_loopback() {
        anyhow::bail!("--listen {listen}: the Spot emulator serves loopback only");
    }
    let identity = identity::Identity::generate()?;
    identity.write(dir, &behaviour)?;
    protocol::auth::tls_crypto();
    let tls = tonic::transport::ServerTlsConfig::new()
        .identity(tonic::transport::Identity::from_pem(
            &identity.robot_cert_pem,
            &identity.robot_key_pem,
        ))
        .timeout(protocol::incoming::HANDSHAKE_TIMEOUT);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(listen)
            .await
            .map_err(|e| anyhow::anyhow!("cannot listen on {listen}: {e}"))?;
        let addr = listener.local_addr()?;
        println!("spot-emulator: listening on {addr}");
        use std::io::Write;
        std::io::stdout().flush()?;
        let shutdown = async {
            shm_schemas::signal::terminated().await;
            tracing::info!("stopping");
        };
        serve(Robot::new(behaviour), listener, tls, shutdown).await?;
        anyhow::Ok(())
    })
}
