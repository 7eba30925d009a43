//! `PowerService`: motor power on and off under the lease. Powering on
//! while the e-stop stops the robot is `STATUS_ESTOPPED`; a lease not in
//! force is refused with its lease-use result. The emulated motors
//! change at once, so feedback is `STATUS_SUCCESS` for every command it
//! issued. Fans and safety stops are not emulated (unimplemented).

use std::sync::Arc;

use spot_api::bosdyn::api;
use tonic::{Request, Response, Status};

use super::Robot;

/// The service.
#[derive(Debug)]
pub struct Power(pub Arc<Robot>);

// prost keeps the first of a proto enum's aliased names: `On` and `Off`
// (deprecated) are the values of REQUEST_ON_MOTORS and REQUEST_OFF_MOTORS.
#[allow(deprecated)]
#[tonic::async_trait]
impl api::power_service_server::PowerService for Power {
    async fn power_command(
        &self,
        request: Request<api::PowerCommandRequest>,
    ) -> Result<Response<api::PowerCommandResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        use api::PowerCommandStatus as S;
        use api::power_command_request::Request as Wanted;
        let mut body = self.0.body();
        body.judge();
        let lease = body.use_lease(r.lease.as_ref());
        let status = if lease.status != api::lease_use_result::Status::Ok as i32 {
            S::StatusUnknown
        } else {
            match Wanted::try_from(r.request) {
                Ok(Wanted::On) if body.estop_reason().is_some() => S::StatusEstopped,
                Ok(Wanted::On) => {
                    body.motors_on = true;
                    S::StatusSuccess
                }
                Ok(Wanted::Off) => {
                    body.motors_on = false;
                    S::StatusSuccess
                }
                _ => {
                    return Err(Status::unimplemented(format!(
                        "power request {}: the emulator powers the motors only",
                        r.request
                    )));
                }
            }
        };
        let id = if status == S::StatusSuccess {
            self.0.next_command_id()
        } else {
            0
        };
        drop(body);
        Ok(Response::new(api::PowerCommandResponse {
            header: Some(self.0.header(r.header, received)),
            lease_use_result: Some(lease),
            status: status as i32,
            power_command_id: id,
            ..Default::default()
        }))
    }

    async fn power_command_feedback(
        &self,
        request: Request<api::PowerCommandFeedbackRequest>,
    ) -> Result<Response<api::PowerCommandFeedbackResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        let known = r.power_command_id != 0 && r.power_command_id <= self.0.last_command_id();
        let status = if known {
            api::PowerCommandStatus::StatusSuccess
        } else {
            api::PowerCommandStatus::StatusUnknown
        };
        Ok(Response::new(api::PowerCommandFeedbackResponse {
            header: Some(self.0.header(r.header, received)),
            status: status as i32,
            blocking_faults: vec![],
        }))
    }

    async fn fan_power_command(
        &self,
        _: Request<api::FanPowerCommandRequest>,
    ) -> Result<Response<api::FanPowerCommandResponse>, Status> {
        Err(Status::unimplemented("the emulator has no fans"))
    }

    async fn fan_power_command_feedback(
        &self,
        _: Request<api::FanPowerCommandFeedbackRequest>,
    ) -> Result<Response<api::FanPowerCommandFeedbackResponse>, Status> {
        Err(Status::unimplemented("the emulator has no fans"))
    }

    async fn get_fan_information(
        &self,
        _: Request<api::GetFanInformationRequest>,
    ) -> Result<Response<api::GetFanInformationResponse>, Status> {
        Err(Status::unimplemented("the emulator has no fans"))
    }

    async fn reset_safety_stop(
        &self,
        _: Request<api::ResetSafetyStopRequest>,
    ) -> Result<Response<api::ResetSafetyStopResponse>, Status> {
        Err(Status::unimplemented("the emulator has no safety stop"))
    }
}
