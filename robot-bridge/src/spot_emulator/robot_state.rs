//! `RobotStateService`: the motors' power and the e-stop's state (so far;
//! the kinematic state comes with the playpen behind the emulator).

use std::sync::Arc;

use spot_api::bosdyn::api;
use tonic::{Request, Response, Status};

use super::Robot;

/// The service.
#[derive(Debug)]
pub struct RobotState(pub Arc<Robot>);

// prost keeps the first of a proto enum's aliased names: `StateOn` and
// `StateOff` (deprecated) are MOTOR_POWER_STATE_ON and _OFF.
#[allow(deprecated)]
#[tonic::async_trait]
impl api::robot_state_service_server::RobotStateService for RobotState {
    async fn get_robot_state(
        &self,
        request: Request<api::RobotStateRequest>,
    ) -> Result<Response<api::RobotStateResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        let mut body = self.0.body();
        body.judge();
        let now = Some(spot_api::time::from_nanos(received));
        use api::e_stop_state::{State, Type};
        use api::power_state::MotorPowerState;
        let reason = body.estop_reason();
        let state = api::RobotState {
            power_state: Some(api::PowerState {
                timestamp: now,
                motor_power_state: if body.motors_on {
                    MotorPowerState::StateOn
                } else {
                    MotorPowerState::StateOff
                } as i32,
                motor_power_error_message: body.cut_because.clone(),
                ..Default::default()
            }),
            estop_states: vec![api::EStopState {
                timestamp: now,
                name: "software_estop".to_owned(),
                r#type: Type::Software as i32,
                state: if reason.is_some() {
                    State::Estopped
                } else {
                    State::NotEstopped
                } as i32,
                state_description: reason.unwrap_or_default(),
            }],
            ..Default::default()
        };
        drop(body);
        Ok(Response::new(api::RobotStateResponse {
            header: Some(self.0.header(r.header, received)),
            robot_state: Some(state),
        }))
    }

    async fn get_robot_metrics(
        &self,
        _: Request<api::RobotMetricsRequest>,
    ) -> Result<Response<api::RobotMetricsResponse>, Status> {
        Err(Status::unimplemented("the emulator keeps no metrics"))
    }

    async fn get_robot_hardware_configuration(
        &self,
        _: Request<api::RobotHardwareConfigurationRequest>,
    ) -> Result<Response<api::RobotHardwareConfigurationResponse>, Status> {
        Err(Status::unimplemented(
            "the emulator has no hardware configuration",
        ))
    }

    async fn get_robot_link_model(
        &self,
        _: Request<api::RobotLinkModelRequest>,
    ) -> Result<Response<api::RobotLinkModelResponse>, Status> {
        Err(Status::unimplemented("the emulator has no link models"))
    }
}
