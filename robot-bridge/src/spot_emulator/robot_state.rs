//! `RobotStateService`: the motors' power, the e-stop's state, a battery
//! that never runs down and the
//! body's pose in the `vision` and `odom` frames (both the playpen's in
//! the emulator), with the acquisition time on the robot's clock.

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
            kinematic_state: Some(kinematics(&self.0, now)),
            // The emulated battery never runs down.
            battery_states: vec![api::BatteryState {
                timestamp: now,
                identifier: "emulated".to_owned(),
                charge_percentage: Some(100.0),
                ..Default::default()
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

/// The body's pose in the playpen as the frame tree a Spot reports:
/// `vision` at the root, `body` and `odom` under it.
fn kinematics(robot: &Robot, at: Option<spot_api::prost_types::Timestamp>) -> api::KinematicState {
    let pose = robot.place.sim.world().robot_pose(robot.place.index);
    let (s, c) = (pose.yaw / 2.0).sin_cos();
    let body = api::Se3Pose {
        position: Some(api::Vec3 {
            x: pose.x,
            y: pose.y,
            z: 0.0,
        }),
        rotation: Some(api::Quaternion {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }),
    };
    let identity = api::Se3Pose {
        position: Some(api::Vec3::default()),
        rotation: Some(api::Quaternion {
            w: 1.0,
            ..Default::default()
        }),
    };
    let edge = |parent: &str, pose: api::Se3Pose| api::frame_tree_snapshot::ParentEdge {
        parent_frame_name: parent.to_owned(),
        parent_tform_child: Some(pose),
    };
    let edges = [
        ("vision".to_owned(), edge("", identity)),
        ("odom".to_owned(), edge("vision", identity)),
        ("body".to_owned(), edge("vision", body)),
    ];
    api::KinematicState {
        acquisition_timestamp: at,
        transforms_snapshot: Some(api::FrameTreeSnapshot {
            child_to_parent_edge_map: edges.into_iter().collect(),
        }),
        ..Default::default()
    }
}
