//! One robot's connection, as the Spot SDK makes it: every service on one
//! address over TLS, told apart by its authority (the HTTP/2 `:authority`
//! and the TLS server name, checked against the robot's root CA), each
//! call stamped `authorization: Bearer <token>` once authenticated,
//! messages up to the SDK's 100 MB, and the robot's answer header checked
//! on every reply. What a service says is wrong comes back as
//! [`SpotError`] naming the service.

use std::collections::HashMap;
use std::time::{Duration, SystemTime};

use protocol::auth::Bearer;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

use crate::bosdyn::api;
use crate::time::{self, ClockSkew, RoundTrip};

/// The largest message either side takes: the SDK's limit.
pub const MAX_MESSAGE_BYTES: usize = 100 * 1024 * 1024;

/// The authentication service's authority (known before the directory).
pub const AUTH_AUTHORITY: &str = "auth.spot.robot";
/// The directory's authority.
pub const API_AUTHORITY: &str = "api.spot.robot";

/// The directory's names of the services the bridge uses.
pub mod services {
    /// `AuthService`.
    pub const AUTH: &str = "auth";
    /// `DirectoryService`.
    pub const DIRECTORY: &str = "directory";
    /// `TimeSyncService`.
    pub const TIME_SYNC: &str = "time-sync";
    /// `RobotStateService`.
    pub const ROBOT_STATE: &str = "robot-state";
    /// `RobotCommandService`.
    pub const ROBOT_COMMAND: &str = "robot-command";
    /// `ManipulationApiService`.
    pub const MANIPULATION: &str = "manipulation";
    /// `ImageService`.
    pub const IMAGE: &str = "image";
    /// `LeaseService`.
    pub const LEASE: &str = "lease";
    /// `EstopService`.
    pub const ESTOP: &str = "estop";
    /// `PowerService`.
    pub const POWER: &str = "power";
    /// `GraphNavService`.
    pub const GRAPH_NAV: &str = "graph-nav-service";
}

/// The deadline of every call to a robot.
pub const CALL_TIMEOUT: Duration = Duration::from_secs(10);

/// Rounds of time sync after which an estimate that has not converged is
/// an error.
pub const TIME_SYNC_ROUNDS: u32 = 30;

/// What went wrong talking to a robot.
#[derive(Debug, thiserror::Error)]
pub enum SpotError {
    /// The call failed in gRPC (unreachable, refused, timed out).
    #[error("{service}: {} ({:?})", status.message(), status.code())]
    Rpc {
        /// The service.
        service: &'static str,
        /// What gRPC said.
        status: tonic::Status,
    },
    /// The robot's answer header names an error.
    #[error("{service}: {code}: {message}")]
    Robot {
        /// The service.
        service: &'static str,
        /// The header's code, by name.
        code: String,
        /// The robot's message.
        message: String,
    },
    /// The service answered with a status other than OK.
    #[error("{service}: {status}")]
    Refused {
        /// The service.
        service: &'static str,
        /// The answer's status, by name.
        status: String,
    },
    /// The address or the TLS settings cannot be used.
    #[error("the robot at {addr}: {reason}")]
    Endpoint {
        /// The address.
        addr: String,
        /// What is wrong.
        reason: String,
    },
    /// The directory lists no such service.
    #[error("the robot's directory lists no {service:?} service")]
    NoService {
        /// The name looked for.
        service: String,
    },
    /// A call that needs the token came before [`Spot::authenticate`].
    #[error("{service}: not authenticated (authenticate first)")]
    NoToken {
        /// The service.
        service: &'static str,
    },
    /// Someone else holds the lease.
    #[error(
        "LeaseService: the body's lease is held by {owner} (take it only on purpose: --take-lease)"
    )]
    LeaseHeld {
        /// Who holds it.
        owner: String,
    },
    /// The lease this bridge held is no longer the one in force.
    #[error(
        "LeaseService: the lease was lost ({status}; now held by {owner}); commands refused until it is acquired again"
    )]
    LeaseLost {
        /// Who holds it now.
        owner: String,
        /// The lease-use status, by name.
        status: String,
    },
    /// Time sync did not converge.
    #[error("TimeSyncService: no converged estimate after {rounds} rounds (last status {status})")]
    TimeSync {
        /// Rounds tried.
        rounds: u32,
        /// The last status, by name.
        status: String,
    },
}

/// Checks an answer's header: an error code other than OK is the
/// service's error.
pub fn check_header(
    service: &'static str,
    header: Option<&api::ResponseHeader>,
) -> Result<(), SpotError> {
    use api::common_error::Code;
    let Some(error) = header.and_then(|h| h.error.as_ref()) else {
        return Ok(());
    };
    match Code::try_from(error.code) {
        Ok(Code::Ok) | Ok(Code::Unspecified) => Ok(()),
        _ => Err(SpotError::Robot {
            service,
            code: status_name(error.code, Code::as_str_name),
            message: error.message.clone(),
        }),
    }
}

/// A channel with the token on every call.
pub type Authed = InterceptedService<Channel, Bearer>;

/// One robot (cloning it shares nothing but what it knows: the token,
/// the authorities, the clock estimate).
#[derive(Debug, Clone)]
pub struct Spot {
    addr: String,
    root_ca_pem: Vec<u8>,
    client_name: String,
    token: Option<Bearer>,
    authorities: HashMap<String, String>,
    clock: Option<ClockSkew>,
    /// One connection per authority, shared by every call and every clone.
    channels: std::sync::Arc<std::sync::Mutex<HashMap<String, Channel>>>,
}

impl Spot {
    /// The robot at `addr` (`host:port`; the SDK's is port 443), whose
    /// certificates `root_ca_pem` signed; `client_name` goes into every
    /// request header.
    pub fn new(addr: &str, root_ca_pem: Vec<u8>, client_name: &str) -> Self {
        Self {
            addr: addr.to_owned(),
            root_ca_pem,
            client_name: client_name.to_owned(),
            token: None,
            authorities: HashMap::new(),
            clock: None,
            channels: Default::default(),
        }
    }

    /// A channel to the service at `authority`: one connection per
    /// authority, made on first use and then shared (a retain, a check-in
    /// or a command pays no handshake).
    pub fn channel(&self, authority: &str) -> Result<Channel, SpotError> {
        let mut channels = self
            .channels
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(c) = channels.get(authority) {
            return Ok(c.clone());
        }
        let c = self.connect(authority)?;
        channels.insert(authority.to_owned(), c.clone());
        Ok(c)
    }

    fn connect(&self, authority: &str) -> Result<Channel, SpotError> {
        let fail = |reason: String| SpotError::Endpoint {
            addr: self.addr.clone(),
            reason,
        };
        protocol::auth::tls_crypto();
        let tls = tonic::transport::ClientTlsConfig::new()
            .ca_certificate(tonic::transport::Certificate::from_pem(&self.root_ca_pem))
            .domain_name(authority);
        let origin: tonic::codegen::http::Uri = format!("https://{authority}")
            .parse()
            .map_err(|e| fail(format!("authority {authority:?}: {e}")))?;
        Ok(protocol::channel::endpoint(&self.addr, "https")
            .map_err(|e| fail(e.source.to_string()))?
            // A link that drops (Wi-Fi) fails each call within its
            // deadline instead of hanging it, and is noticed by pings.
            .timeout(CALL_TIMEOUT)
            .http2_keep_alive_interval(Duration::from_secs(2))
            .keep_alive_timeout(Duration::from_secs(5))
            .keep_alive_while_idle(true)
            .origin(origin)
            .tls_config(tls)
            .map_err(|e| fail(format!("unusable TLS settings: {e}")))?
            .connect_lazy())
    }

    /// The header every request carries.
    pub fn header(&self) -> api::RequestHeader {
        api::RequestHeader {
            request_timestamp: Some(time::timestamp(SystemTime::now())),
            client_name: self.client_name.clone(),
            disable_rpc_logging: false,
        }
    }

    /// Logs in: the token every later call carries.
    pub async fn authenticate(&mut self, username: &str, password: &str) -> Result<(), SpotError> {
        const SERVICE: &str = "AuthService";
        let mut client =
            api::auth_service_client::AuthServiceClient::new(self.channel(AUTH_AUTHORITY)?)
                .max_decoding_message_size(MAX_MESSAGE_BYTES)
                .max_encoding_message_size(MAX_MESSAGE_BYTES);
        let reply = client
            .get_auth_token(api::GetAuthTokenRequest {
                header: Some(self.header()),
                username: username.to_owned(),
                password: password.to_owned(),
                token: String::new(),
            })
            .await
            .map_err(rpc(SERVICE))?
            .into_inner();
        check_header(SERVICE, reply.header.as_ref())?;
        use api::get_auth_token_response::Status;
        if reply.status != Status::Ok as i32 {
            return Err(SpotError::Refused {
                service: SERVICE,
                status: status_name(reply.status, Status::as_str_name),
            });
        }
        self.token = Some(Bearer::token(&reply.token).map_err(|_| SpotError::Refused {
            service: SERVICE,
            status: "a token that is no valid header value".to_owned(),
        })?);
        Ok(())
    }

    /// `authority`'s channel with the token on every call.
    pub fn authed(&self, service: &'static str, authority: &str) -> Result<Authed, SpotError> {
        let token = self.token.as_ref().ok_or(SpotError::NoToken { service })?;
        Ok(token.on(self.channel(authority)?))
    }

    /// A channel to the directory's `name` service (its authority from
    /// [`Spot::list_services`]) with the token; `service` names it in
    /// errors.
    pub fn service(&self, service: &'static str, name: &str) -> Result<Authed, SpotError> {
        let authority = self.authority(name)?.to_owned();
        self.authed(service, &authority)
    }

    /// The directory's services; their authorities are kept for
    /// [`Spot::authority`].
    pub async fn list_services(&mut self) -> Result<Vec<api::ServiceEntry>, SpotError> {
        const SERVICE: &str = "DirectoryService";
        let mut client = api::directory_service_client::DirectoryServiceClient::new(
            self.authed(SERVICE, API_AUTHORITY)?,
        )
        .max_decoding_message_size(MAX_MESSAGE_BYTES);
        let reply = client
            .list_service_entries(api::ListServiceEntriesRequest {
                header: Some(self.header()),
            })
            .await
            .map_err(rpc(SERVICE))?
            .into_inner();
        check_header(SERVICE, reply.header.as_ref())?;
        self.authorities = reply
            .service_entries
            .iter()
            .map(|e| (e.name.clone(), e.authority.clone()))
            .collect();
        Ok(reply.service_entries)
    }

    /// The authority the directory gives `service`.
    pub fn authority(&self, service: &str) -> Result<&str, SpotError> {
        self.authorities
            .get(service)
            .map(String::as_str)
            .ok_or_else(|| SpotError::NoService {
                service: service.to_owned(),
            })
    }

    /// Exchanges time-sync rounds until the robot says its estimate has
    /// converged (`STATUS_MORE_SAMPLES_NEEDED` and a service not ready yet
    /// mean another round), at most `max_rounds`; keeps the estimate.
    pub async fn sync_time(&mut self, max_rounds: u32) -> Result<ClockSkew, SpotError> {
        const SERVICE: &str = "TimeSyncService";
        use api::time_sync_state::Status;
        let authority = self.authority(services::TIME_SYNC)?.to_owned();
        let mut client = api::time_sync_service_client::TimeSyncServiceClient::new(
            self.authed(SERVICE, &authority)?,
        );
        let mut previous = None;
        let mut clock_identifier = String::new();
        let mut last = String::from("none");
        for _ in 0..max_rounds {
            let client_tx = time::timestamp(SystemTime::now());
            let reply = client
                .time_sync_update(api::TimeSyncUpdateRequest {
                    header: Some(self.header()),
                    previous_round_trip: previous.take(),
                    clock_identifier: clock_identifier.clone(),
                })
                .await
                .map_err(rpc(SERVICE))?
                .into_inner();
            let client_rx = time::timestamp(SystemTime::now());
            check_header(SERVICE, reply.header.as_ref())?;
            clock_identifier = reply.clock_identifier.clone();
            let state = reply.state.unwrap_or_default();
            last = status_name(state.status, Status::as_str_name);
            match Status::try_from(state.status) {
                Ok(Status::Ok) => {
                    let estimate = state.best_estimate.unwrap_or_default();
                    let skew = ClockSkew {
                        skew_ns: estimate.clock_skew.as_ref().map_or(0, time::duration_nanos),
                        round_trip_ns: estimate
                            .round_trip_time
                            .as_ref()
                            .map_or(0, time::duration_nanos),
                    };
                    self.clock = Some(skew);
                    return Ok(skew);
                }
                Ok(Status::MoreSamplesNeeded) => {}
                Ok(Status::ServiceNotReady) => tokio::time::sleep(Duration::from_millis(100)).await,
                _ => {
                    return Err(SpotError::Refused {
                        service: SERVICE,
                        status: last,
                    });
                }
            }
            let header = reply.header.unwrap_or_default();
            previous = Some(api::TimeSyncRoundTrip {
                client_tx: Some(client_tx),
                server_rx: header.request_received_timestamp,
                server_tx: header.response_timestamp,
                client_rx: Some(client_rx),
            });
        }
        Err(SpotError::TimeSync {
            rounds: max_rounds,
            status: last,
        })
    }

    /// The converged clock estimate ([`Spot::sync_time`]), if any.
    pub fn clock(&self) -> Option<ClockSkew> {
        self.clock
    }
}

/// A gRPC failure of `service`.
pub fn rpc(service: &'static str) -> impl FnOnce(tonic::Status) -> SpotError {
    move |status| SpotError::Rpc { service, status }
}

/// An enum value's proto name, or its number.
pub fn status_name<E: TryFrom<i32>>(value: i32, name: impl Fn(&E) -> &'static str) -> String {
    E::try_from(value).map_or_else(|_| format!("status {value}"), |e| name(&e).to_owned())
}

/// The four timestamps of a round trip a client reported, in nanoseconds
/// (`None` when one is missing).
pub fn round_trip(r: &api::TimeSyncRoundTrip) -> Option<RoundTrip> {
    Some(RoundTrip {
        client_tx: time::nanos(r.client_tx.as_ref()?),
        server_rx: time::nanos(r.server_rx.as_ref()?),
        server_tx: time::nanos(r.server_tx.as_ref()?),
        client_rx: time::nanos(r.client_rx.as_ref()?),
    })
}

/// How a Spot error reaches the actor over the robots' protocol: the
/// status code that says what to do about it, with the Spot service and
/// its message named.
impl From<SpotError> for tonic::Status {
    fn from(e: SpotError) -> Self {
        use tonic::Code;
        let code = match &e {
            // gRPC's own code says it best (unavailable, deadline, ...).
            SpotError::Rpc { status, .. } => status.code(),
            SpotError::Robot { code, .. } if code == "CODE_INVALID_REQUEST" => {
                Code::InvalidArgument
            }
            SpotError::Robot { .. } => Code::Internal,
            // The robot is there but will not do it now: an e-stop, the
            // motors off, the lease elsewhere.
            SpotError::Refused { .. }
            | SpotError::LeaseHeld { .. }
            | SpotError::LeaseLost { .. } => Code::FailedPrecondition,
            SpotError::Endpoint { .. } | SpotError::TimeSync { .. } => Code::Unavailable,
            SpotError::NoService { .. } => Code::Unimplemented,
            SpotError::NoToken { .. } => Code::Unauthenticated,
        };
        tonic::Status::new(code, e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spot_errors_become_statuses_that_name_the_service() {
        let cases = [
            (
                SpotError::Rpc {
                    service: "ImageService",
                    status: tonic::Status::deadline_exceeded("slow"),
                },
                tonic::Code::DeadlineExceeded,
                "ImageService: slow",
            ),
            (
                SpotError::Refused {
                    service: "PowerService",
                    status: "STATUS_ESTOPPED".to_owned(),
                },
                tonic::Code::FailedPrecondition,
                "PowerService: STATUS_ESTOPPED",
            ),
            (
                SpotError::LeaseLost {
                    owner: "tablet".to_owned(),
                    status: "STATUS_OLDER".to_owned(),
                },
                tonic::Code::FailedPrecondition,
                "now held by tablet",
            ),
            (
                SpotError::Robot {
                    service: "RobotCommandService",
                    code: "CODE_INVALID_REQUEST".to_owned(),
                    message: "no end time".to_owned(),
                },
                tonic::Code::InvalidArgument,
                "RobotCommandService: CODE_INVALID_REQUEST: no end time",
            ),
            (
                SpotError::TimeSync {
                    rounds: 3,
                    status: "STATUS_MORE_SAMPLES_NEEDED".to_owned(),
                },
                tonic::Code::Unavailable,
                "TimeSyncService",
            ),
        ];
        for (e, code, says) in cases {
            let s = tonic::Status::from(e);
            assert_eq!(s.code(), code, "{s:?}");
            assert!(s.message().contains(says), "{s:?}");
        }
    }

    #[test]
    fn an_answer_header_with_an_error_is_the_services_error() {
        assert!(check_header("X", None).is_ok());
        let header = api::ResponseHeader {
            error: Some(api::CommonError {
                code: api::common_error::Code::InternalServerError as i32,
                message: "boom".to_owned(),
                data: None,
            }),
            ..Default::default()
        };
        let e = check_header("LeaseService", Some(&header)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "LeaseService: CODE_INTERNAL_SERVER_ERROR: boom"
        );
    }
}
