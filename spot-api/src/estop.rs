//! Our own e-stop endpoint: registered with a timeout (short by default,
//! [`DEFAULT_TIMEOUT`]) and checked in at a third of it, each check-in
//! answering the robot's last challenge with its complement. Should the
//! check-ins stop (the bridge hangs, the link drops), the robot cuts the
//! motors once the timeout passes. On the way out the keeper asks for a
//! settle-then-cut stop.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use crate::bosdyn::api;
use crate::client::{Spot, SpotError, check_header, rpc, services, status_name};
use crate::time;

/// The endpoint's timeout unless told otherwise.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(3);

/// The role of the endpoint the bridge registers.
pub const ROLE: &str = "PDB_rooted";

const SERVICE: &str = "EstopService";

type Client = api::estop_service_client::EstopServiceClient<crate::client::Authed>;

fn client(spot: &Spot) -> Result<Client, SpotError> {
    Ok(api::estop_service_client::EstopServiceClient::new(
        spot.service(SERVICE, services::ESTOP)?,
    ))
}

/// Sets a configuration with one endpoint slot of `timeout` and registers
/// an endpoint named `name` in it; the robot's answer (with its unique id).
/// The configuration replaces the robot's, as the SDK's simple set-up
/// does: other e-stop endpoints (a tablet's) must register again.
pub async fn register(
    spot: &Spot,
    name: &str,
    timeout: Duration,
) -> Result<api::EstopEndpoint, SpotError> {
    let mut c = client(spot)?;
    let active = c
        .get_estop_config(api::GetEstopConfigRequest {
            header: Some(spot.header()),
            target_config_id: String::new(),
        })
        .await
        .map_err(rpc(SERVICE))?
        .into_inner();
    check_header(SERVICE, active.header.as_ref())?;
    let slot = api::EstopEndpoint {
        role: ROLE.to_owned(),
        name: name.to_owned(),
        unique_id: String::new(),
        timeout: Some(time::duration_from_nanos(timeout.as_nanos() as i128)),
        cut_power_timeout: Some(time::duration_from_nanos((timeout * 2).as_nanos() as i128)),
    };
    let set = c
        .set_estop_config(api::SetEstopConfigRequest {
            header: Some(spot.header()),
            config: Some(api::EstopConfig {
                endpoints: vec![slot.clone()],
                unique_id: String::new(),
            }),
            target_config_id: active
                .active_config
                .map(|c| c.unique_id)
                .unwrap_or_default(),
        })
        .await
        .map_err(rpc(SERVICE))?
        .into_inner();
    check_header(SERVICE, set.header.as_ref())?;
    use api::set_estop_config_response::Status as SetStatus;
    if set.status != SetStatus::Success as i32 {
        return Err(SpotError::Refused {
            service: SERVICE,
            status: status_name(set.status, SetStatus::as_str_name),
        });
    }
    let config = set.active_config.unwrap_or_default();
    let reg = c
        .register_estop_endpoint(api::RegisterEstopEndpointRequest {
            header: Some(spot.header()),
            target_endpoint: config.endpoints.first().cloned(),
            target_config_id: config.unique_id,
            new_endpoint: Some(slot),
        })
        .await
        .map_err(rpc(SERVICE))?
        .into_inner();
    check_header(SERVICE, reg.header.as_ref())?;
    use api::register_estop_endpoint_response::Status as RegStatus;
    match (RegStatus::try_from(reg.status), reg.new_endpoint) {
        (Ok(RegStatus::Success), Some(e)) => Ok(e),
        _ => Err(SpotError::Refused {
            service: SERVICE,
            status: status_name(reg.status, RegStatus::as_str_name),
        }),
    }
}

/// One check-in at `level` answering `challenge`; the next challenge.
/// A wrong answer (the first check-in knows no challenge yet) is retried
/// once with the challenge the robot gave.
pub async fn check_in(
    spot: &Spot,
    endpoint: &api::EstopEndpoint,
    challenge: u64,
    level: api::EstopStopLevel,
) -> Result<u64, SpotError> {
    let mut c = client(spot)?;
    let mut challenge = challenge;
    for _ in 0..2 {
        let r = c
            .estop_check_in(api::EstopCheckInRequest {
                header: Some(spot.header()),
                endpoint: Some(endpoint.clone()),
                challenge,
                response: !challenge,
                stop_level: level as i32,
            })
            .await
            .map_err(rpc(SERVICE))?
            .into_inner();
        check_header(SERVICE, r.header.as_ref())?;
        use api::estop_check_in_response::Status;
        match Status::try_from(r.status) {
            Ok(Status::Ok) => return Ok(r.challenge),
            Ok(Status::IncorrectChallengeResponse) => challenge = r.challenge,
            _ => {
                return Err(SpotError::Refused {
                    service: SERVICE,
                    status: status_name(r.status, Status::as_str_name),
                });
            }
        }
    }
    Err(SpotError::Refused {
        service: SERVICE,
        status: "STATUS_INCORRECT_CHALLENGE_RESPONSE twice".to_owned(),
    })
}

/// Checks an endpoint in at a third of its timeout in the background.
#[derive(Debug)]
pub struct EstopKeeper {
    spot: Spot,
    endpoint: api::EstopEndpoint,
    challenge: Arc<Mutex<u64>>,
    task: tokio::task::JoinHandle<()>,
}

impl EstopKeeper {
    /// Registers an endpoint ([`register`]), checks it in once at no stop
    /// and keeps checking in.
    pub async fn start(spot: &Spot, name: &str, timeout: Duration) -> Result<Self, SpotError> {
        let endpoint = register(spot, name, timeout).await?;
        let first = check_in(spot, &endpoint, 0, api::EstopStopLevel::EstopLevelNone).await?;
        let challenge = Arc::new(Mutex::new(first));
        let task = tokio::spawn(check_in_loop(
            spot.clone(),
            endpoint.clone(),
            challenge.clone(),
            timeout / 3,
        ));
        Ok(Self {
            spot: spot.clone(),
            endpoint,
            challenge,
            task,
        })
    }

    /// Stops checking in without a word, as a hung bridge would: the robot
    /// cuts the motors once the timeout passes.
    pub fn abandon(self) {
        self.task.abort();
    }

    /// Stops checking in after asking for a settle-then-cut stop.
    pub async fn finish(self) -> Result<(), SpotError> {
        self.task.abort();
        let _ = self.task.await;
        let challenge = *self
            .challenge
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        check_in(
            &self.spot,
            &self.endpoint,
            challenge,
            api::EstopStopLevel::EstopLevelSettleThenCut,
        )
        .await
        .map(|_| ())
    }
}

async fn check_in_loop(
    spot: Spot,
    endpoint: api::EstopEndpoint,
    challenge: Arc<Mutex<u64>>,
    every: Duration,
) {
    let mut tick = tokio::time::interval(every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        let last = *challenge.lock().unwrap_or_else(PoisonError::into_inner);
        match check_in(&spot, &endpoint, last, api::EstopStopLevel::EstopLevelNone).await {
            Ok(next) => *challenge.lock().unwrap_or_else(PoisonError::into_inner) = next,
            Err(e) => tracing::warn!("e-stop check-in: {e}"),
        }
    }
}

/// The e-stop system's stop level, by name, and the robot's word on it.
pub async fn system_status(spot: &Spot) -> Result<(String, String), SpotError> {
    let r = client(spot)?
        .get_estop_system_status(api::GetEstopSystemStatusRequest {
            header: Some(spot.header()),
        })
        .await
        .map_err(rpc(SERVICE))?
        .into_inner();
    check_header(SERVICE, r.header.as_ref())?;
    let status = r.status.unwrap_or_default();
    Ok((
        status_name(status.stop_level, api::EstopStopLevel::as_str_name),
        status.stop_level_details,
    ))
}
