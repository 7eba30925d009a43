//! Motor power under the lease, and the robot state that reports it.

use std::time::{Duration, Instant};

use crate::bosdyn::api;
use crate::client::{Spot, SpotError, check_header, rpc, services, status_name};

const SERVICE: &str = "PowerService";

/// How long a power command may take.
pub const POWER_TIMEOUT: Duration = Duration::from_secs(20);

/// Powers the motors on or off with `lease`, waiting on the command's
/// feedback until it succeeds ([`POWER_TIMEOUT`] at most).
// prost keeps the first of a proto enum's aliased names: `On` and `Off`
// (deprecated) are the values of REQUEST_ON_MOTORS and REQUEST_OFF_MOTORS.
#[allow(deprecated)]
pub async fn power(spot: &Spot, lease: &api::Lease, on: bool) -> Result<(), SpotError> {
    use api::PowerCommandStatus as S;
    use api::power_command_request::Request as Wanted;
    let mut c =
        api::power_service_client::PowerServiceClient::new(spot.service(SERVICE, services::POWER)?);
    let r = c
        .power_command(api::PowerCommandRequest {
            header: Some(spot.header()),
            lease: Some(lease.clone()),
            request: if on { Wanted::On } else { Wanted::Off } as i32,
        })
        .await
        .map_err(rpc(SERVICE))?
        .into_inner();
    check_header(SERVICE, r.header.as_ref())?;
    crate::lease::lease_use(r.lease_use_result.as_ref())?;
    let started = Instant::now();
    let mut status = r.status;
    loop {
        match S::try_from(status) {
            Ok(S::StatusSuccess) => return Ok(()),
            Ok(S::StatusInProgress | S::StatusCommandInProgress)
                if started.elapsed() < POWER_TIMEOUT =>
            {
                tokio::time::sleep(Duration::from_millis(100)).await;
                let f = c
                    .power_command_feedback(api::PowerCommandFeedbackRequest {
                        header: Some(spot.header()),
                        power_command_id: r.power_command_id,
                    })
                    .await
                    .map_err(rpc(SERVICE))?
                    .into_inner();
                check_header(SERVICE, f.header.as_ref())?;
                status = f.status;
            }
            _ => {
                return Err(SpotError::Refused {
                    service: SERVICE,
                    status: status_name(status, S::as_str_name),
                });
            }
        }
    }
}

/// The robot's state.
pub async fn robot_state(spot: &Spot) -> Result<api::RobotState, SpotError> {
    const SERVICE: &str = "RobotStateService";
    let r = api::robot_state_service_client::RobotStateServiceClient::new(
        spot.service(SERVICE, services::ROBOT_STATE)?,
    )
    .max_decoding_message_size(crate::client::MAX_MESSAGE_BYTES)
    .get_robot_state(api::RobotStateRequest {
        header: Some(spot.header()),
    })
    .await
    .map_err(rpc(SERVICE))?
    .into_inner();
    check_header(SERVICE, r.header.as_ref())?;
    Ok(r.robot_state.unwrap_or_default())
}

/// Whether the motors are on, and the robot's word on why not.
// See `power`: `StateOn` is MOTOR_POWER_STATE_ON.
#[allow(deprecated)]
pub fn motors(state: &api::RobotState) -> (bool, String) {
    let p = state.power_state.clone().unwrap_or_default();
    (
        p.motor_power_state == api::power_state::MotorPowerState::StateOn as i32,
        p.motor_power_error_message,
    )
}
